"""zerotouch.nn: the PyTorch twin of the Rust decoder, for training and export.

Needs the ``torch`` extra (``pip install "zerotouch[torch]"``); ``import zerotouch``
never imports it. Train a :class:`ZeroTouchDecoder`, set its training-set
normalization statistics (:func:`compute_normalization`,
:meth:`ZeroTouchDecoder.set_normalization`), optimize :func:`decoder_losses`, then
:meth:`ZeroTouchDecoder.export` a checkpoint for ``zerotouch.ContactDecoder.load``.
"""

from __future__ import annotations

try:
    import torch  # noqa: F401
except ImportError as exc:  # pragma: no cover - exercised in a subprocess test
    raise ImportError(
        'zerotouch.nn needs PyTorch: pip install "zerotouch[torch]"'
    ) from exc

from zerotouch.nn.checkpoint import export, read_config
from zerotouch.nn.config import ATTENTION_VARIANTS, DENSE_VARIANTS, VARIANTS, DecoderConfig
from zerotouch.nn.losses import (
    LossWeights,
    contact_loss,
    decoder_losses,
    deformation_loss,
    fstar_loss,
    fstar_mask,
    wrench_loss,
)
from zerotouch.nn.model import DecoderOutput, ZeroTouchDecoder, from_checkpoint
from zerotouch.nn.stats import NormalizationStats, compute_normalization

__all__ = [
    "VARIANTS",
    "ATTENTION_VARIANTS",
    "DENSE_VARIANTS",
    "DecoderConfig",
    "ZeroTouchDecoder",
    "DecoderOutput",
    "export",
    "from_checkpoint",
    "read_config",
    "NormalizationStats",
    "compute_normalization",
    "LossWeights",
    "decoder_losses",
    "wrench_loss",
    "deformation_loss",
    "contact_loss",
    "fstar_loss",
    "fstar_mask",
]

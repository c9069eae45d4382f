"""The bundled model: a visual encoder and decoders trained on simulated grasp data.

``zerotouch-sim/`` is a model folder (the layout ``zerotouch grasp-bench --model DIR``
reads):

- ``encoder/config.json`` + ``encoder/model.safetensors``: a small DINOv2-architecture
  ViT (patch 8 on the 64x64 wrist renders), written by
  ``transformers.Dinov2Model.save_pretrained`` and run by
  :class:`zerotouch.VisualEncoder`;
- ``decoder.safetensors``: the ``full`` decoder (SPEC section 1 checkpoint,
  ``visual_dim`` = the encoder's hidden size), trained jointly with the encoder;
- ``ablation/<variant>.safetensors``: the five ablation variants, trained on the
  frozen encoder's cached tokens;
- ``training.json``: the training record (settings, per-epoch history, checkpoint
  selection, timings, dataset description, test-split results).

All are made by ``scripts/train_bundled_model.py`` on simulated data (MuJoCo scene of
:mod:`zerotouch.sim`). They are meant for the demo, the notebooks and tests -- not
for a real robot, whose decoder is trained on real wrist images.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from zerotouch._core import VARIANTS

__all__ = ["default_checkpoint_path", "bundled_training_summary", "bundled_model_dir", "BUNDLED_VARIANTS"]

BUNDLED_VARIANTS: tuple[str, ...] = VARIANTS
"""Variants shipped with the package: all five, in SPEC order (``zerotouch._core.VARIANTS``)."""

_DIR = Path(__file__).resolve().parent / "zerotouch-sim"


def bundled_model_dir() -> Path:
    """The bundled model folder (``encoder/``, ``decoder.safetensors``, ``ablation/``, ``training.json``).

    Load it with ``zerotouch.ZeroTouch.load(d / "encoder", d / "decoder.safetensors",
    shortest_edge=S, crop_size=S)``, ``S`` = ``image_size`` of ``encoder/config.json``
    (or :func:`zerotouch.encoders.bundled_encoder` for tokens alone).

    Raises:
        zerotouch.CheckpointNotFoundError: the folder is missing from the install.
    """
    from zerotouch.errors import CheckpointNotFoundError

    if not (_DIR / "decoder.safetensors").is_file():
        raise CheckpointNotFoundError(f"bundled model not found: {_DIR}")
    return _DIR


def default_checkpoint_path(variant: str = "full") -> Path:
    """Path of a bundled decoder checkpoint (the default model is the ``full`` variant).

    ``full`` is the model folder's ``decoder.safetensors``; every other variant is
    ``ablation/<variant>.safetensors``. All read the bundled encoder's tokens
    (:func:`zerotouch.encoders.bundled_encoder`).

    Args:
        variant: one of :data:`BUNDLED_VARIANTS`.

    Returns:
        The ``.safetensors`` path inside the installed package.

    Raises:
        ValueError: unknown variant.
        zerotouch.CheckpointNotFoundError: the file is missing from the install.
    """
    from zerotouch.errors import CheckpointNotFoundError

    if variant not in BUNDLED_VARIANTS:
        raise ValueError(f"variant: expected one of {list(BUNDLED_VARIANTS)}, found {variant!r}")
    path = _DIR / "decoder.safetensors" if variant == "full" else _DIR / "ablation" / f"{variant}.safetensors"
    if not path.is_file():
        raise CheckpointNotFoundError(f"bundled checkpoint not found: {path}")
    return path


def bundled_training_summary() -> dict[str, Any]:
    """The training record of the bundled model (settings, history, scores, timings).

    Returns:
        The parsed ``zerotouch-sim/training.json``.
    """
    return json.loads((_DIR / "training.json").read_text())

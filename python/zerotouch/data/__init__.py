"""Bundled model files: small ZeroTouch decoders trained on simulated grasp data.

``zerotouch-sim-<variant>.safetensors`` are the five ablation variants (SPEC section 1
checkpoints) trained by ``scripts/train_bundled_checkpoint.py`` on episodes from the
MuJoCo scene with frozen patch-encoder tokens (:mod:`zerotouch.encoders`), and
``zerotouch-sim-training.json`` records their settings, per-epoch history and the
validation scores used for checkpoint selection. They are meant for the demo, the
notebooks and tests -- not for a real robot, whose decoder is trained on real wrist
images with DINOv2 tokens.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from zerotouch._core import VARIANTS

__all__ = ["default_checkpoint_path", "bundled_training_summary", "BUNDLED_VARIANTS"]

BUNDLED_VARIANTS: tuple[str, ...] = VARIANTS
"""Variants shipped with the package: all five, in SPEC order (``zerotouch._core.VARIANTS``)."""

_DIR = Path(__file__).resolve().parent


def default_checkpoint_path(variant: str = "full") -> Path:
    """Path of a bundled checkpoint (the default model is the ``full`` variant).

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
    path = _DIR / f"zerotouch-sim-{variant}.safetensors"
    if not path.is_file():
        raise CheckpointNotFoundError(f"bundled checkpoint not found: {path}")
    return path


def bundled_training_summary() -> dict[str, Any]:
    """The training record of the bundled checkpoints (settings, history, scores).

    Returns:
        The parsed ``zerotouch-sim-training.json``.
    """
    return json.loads((_DIR / "zerotouch-sim-training.json").read_text())

"""zerotouch: force-aware robotic grasping from vision.

A Rust core with a numpy-in/numpy-out Python face for the ZeroTouch method:

- :mod:`zerotouch.labels` -- F* (desired grasp-compression force) labels from
  recorded force traces, and the pre-contact mask.
- :mod:`zerotouch.metrics` -- the paper's episode-level offline metrics, streaming
  accumulation, bootstrap and Wilson intervals, and table reports.
- :mod:`zerotouch.control` -- the grasp-termination controller
  (:class:`TerminationController`), offline replay and the force-crossing study;
  :mod:`zerotouch.plotting` draws the force-crossing and wrench figures (needs
  the ``plot`` extra).
- :mod:`zerotouch.synthetic` -- a seeded synthetic grasp-episode generator.
- :mod:`zerotouch.nn` -- the PyTorch twin for training and export (needs the
  ``torch`` extra; never imported by ``import zerotouch``).
- :mod:`zerotouch.datasets` -- LeRobot v3.0 datasets (writer, reader of any
  dataset, ``zerotouch train`` / ``evaluate``); :mod:`zerotouch.lerobot` -- a lerobot
  policy whose gripper ZeroTouch closes; :mod:`zerotouch.distributed` -- evaluation
  and grasp trials on Ray (``ray`` extra). None is imported by ``import zerotouch``.
- :class:`VisualEncoder` -- the DINOv2 ViT encoder in Rust (transformers or timm
  weights, preprocessing included); :class:`ZeroTouch` goes from RGB images to
  contact in one call; :mod:`zerotouch.vision` caches a dataset's tokens.
"""

from __future__ import annotations

from zerotouch import _core, control, labels, metrics, report, synthetic
from zerotouch._core import ContactDecoder, Prediction, TerminationController
from zerotouch._core import EncoderOutput, VisualEncoder, ZeroTouch
from zerotouch.data import default_checkpoint_path
from zerotouch.errors import (
    CheckpointError,
    CheckpointNotFoundError,
    InvalidInputError,
    ZeroTouchError,
)

__version__: str = _core.__version__

__all__ = [
    "default_checkpoint_path",
    "__version__",
    "ZeroTouchError",
    "InvalidInputError",
    "CheckpointError",
    "CheckpointNotFoundError",
    "labels",
    "synthetic",
    "TerminationController",
    "control",
    "metrics",
    "report",
    "ContactDecoder",
    "Prediction",
    "VisualEncoder",
    "EncoderOutput",
    "ZeroTouch",
]

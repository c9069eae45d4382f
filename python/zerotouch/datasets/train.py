"""Train a ZeroTouch decoder from any LeRobot v3.0 dataset (``zerotouch train``).

The recipe of :mod:`zerotouch.training` (the paper's losses, normalization from the
training split, selection on the validation split) on a dataset read with
:func:`zerotouch.datasets.load_lerobot`:

* splits: the dataset's episode splits (``zerotouch.episode`` metadata, then
  ``info["splits"]``); with no ``validation`` split, the last ``val_fraction`` of the
  training episodes (at least one) validate, so frames of one episode never land in
  two splits;
* F* labels: :func:`zerotouch.labels.extract_fstar` on the dataset's ``Fz`` and
  gripper traces, with its per-episode ``success`` when it has one (else every
  episode counts as a success);
* visual tokens: :class:`zerotouch.encoders.PatchEncoder` (patch 16) on the camera;
* without tactile maps only the variants without a tactile head train
  (``state_only``, ``pooled_rgb``, ``attention_film``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from zerotouch.errors import InvalidInputError

__all__ = ["DatasetTrainResult", "split_episodes", "train_dataset"]

_NO_TACTILE_VARIANTS = ("state_only", "pooled_rgb", "attention_film")
GRID = (18, 24)


@dataclass(frozen=True)
class DatasetTrainResult:
    """What :func:`train_dataset` returns.

    Attributes:
        checkpoint: path of the exported safetensors checkpoint.
        record: path of ``training.json`` (config, splits, per-epoch history).
        best_epoch: selected epoch.
        train_episodes, val_episodes: episode ids of the two splits.
        seconds: wall time.
    """

    checkpoint: Path
    record: Path
    best_epoch: int
    train_episodes: tuple[int, ...]
    val_episodes: tuple[int, ...]
    seconds: float


def split_episodes(ds: Any, *, val_fraction: float = 0.2) -> tuple[Any, Any]:
    """(train, validation) subsets of a :class:`~zerotouch.datasets.GraspDataset`.

    Uses the ``validation`` split when there is one, else holds out the last
    ``val_fraction`` of the ``train`` episodes (whole episodes).
    """
    if not 0.0 < val_fraction < 1.0:
        raise InvalidInputError(f"val_fraction: expected in (0, 1), found {val_fraction}")
    splits = set(ds.episodes["split"])
    if "train" not in splits:
        raise InvalidInputError(f"dataset: expected a 'train' split, found {sorted(splits)}")
    train = ds.split("train")
    if "validation" in splits:
        return train, ds.split("validation")
    ids = np.unique(train.episode_index)
    if len(ids) < 2:
        raise InvalidInputError(f"dataset: expected at least 2 training episodes to hold one out, found {len(ids)}")
    n_val = max(1, int(round(val_fraction * len(ids))))
    val_ids = ids[-n_val:]
    is_val = np.isin(train.episode_index, val_ids)
    return train.select(~is_val), train.select(is_val)


def training_data(ds: Any, variant: str, *, encoder: Any = None) -> Any:
    """:class:`zerotouch.training.TrainingData` of one split (any LeRobot dataset)."""
    from zerotouch.training import TrainingData, encode_images, fstar_targets

    n = len(ds)
    if ds.has_images:
        if encoder is None:  # the documented default of this command: the patch encoder, patch 16
            from zerotouch.encoders import PatchEncoder

            encoder = PatchEncoder(patch=16)
        visual = encode_images(ds, encoder)
    elif variant == "state_only":
        visual = np.zeros((n, 1, 384), np.float16)
    else:
        raise InvalidInputError(f"dataset: the {variant!r} variant needs a camera, found none (use variant 'state_only' or pass image_key)")
    if ds.deformation is None or ds.contact is None:
        if variant not in _NO_TACTILE_VARIANTS:
            raise InvalidInputError(f"variant: the dataset has no tactile maps, expected one of {list(_NO_TACTILE_VARIANTS)}, found {variant!r}")
        deformation = np.zeros((n, *GRID, 3), np.float32)
        contact = np.zeros((n, *GRID), np.float32)
    else:
        deformation, contact = ds.deformation, ds.contact
    fstar, mask, _ = fstar_targets(ds)
    return TrainingData(
        visual=visual, gripper=ds.gripper.astype(np.float32), gravity=ds.gravity.astype(np.float32),
        wrench=ds.wrench.astype(np.float32), deformation=deformation.astype(np.float32),
        contact=contact.astype(np.float32), fstar=fstar, fstar_mask=mask, episode_index=ds.episode_index,
    )


def train_dataset(
    root: str | Path,
    out: str | Path,
    *,
    config: Any = None,
    val_fraction: float = 0.2,
    progress: bool = True,
    **load_kwargs: Any,
) -> DatasetTrainResult:
    """Train a decoder on a LeRobot dataset and export its checkpoint.

    Args:
        root: dataset folder.
        out: output folder (created): ``decoder.safetensors`` and ``training.json``.
        config: a :class:`zerotouch.training.TrainConfig` (default: its defaults; the
            ``attention_film`` variant when the dataset has no tactile maps).
        val_fraction: held-out share of the training episodes without a validation split.
        progress: show a progress bar.
        **load_kwargs: feature-name mapping passed to :func:`~zerotouch.datasets.load_lerobot`
            (``state_key``, ``wrench_key``, ``image_key``, ...).

    Returns:
        A :class:`DatasetTrainResult`.
    """
    from zerotouch.datasets.lerobot import load_lerobot
    from zerotouch.training import TrainConfig, train

    t0 = time.perf_counter()
    ds = load_lerobot(root, **load_kwargs)
    cfg = config if config is not None else TrainConfig()
    if config is None and (ds.deformation is None or ds.contact is None):
        cfg = replace(cfg, variant="attention_film" if ds.has_images else "state_only")
    tr, va = split_episodes(ds, val_fraction=val_fraction)
    result = train(training_data(tr, cfg.variant), training_data(va, cfg.variant), cfg, progress=progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = result.export(out / "decoder.safetensors")
    train_ids = tuple(int(e) for e in np.unique(tr.episode_index))
    val_ids = tuple(int(e) for e in np.unique(va.episode_index))
    record = out / "training.json"
    record.write_text(json.dumps({
        "dataset": str(Path(root)), "config": asdict(cfg), "best_epoch": result.best_epoch,
        "train_episodes": list(train_ids), "val_episodes": list(val_ids), "history": result.history,
        "seconds": time.perf_counter() - t0,
    }, indent=2))
    return DatasetTrainResult(ckpt, record, result.best_epoch, train_ids, val_ids, time.perf_counter() - t0)

"""Evaluate a decoder checkpoint on a LeRobot dataset (``zerotouch evaluate``).

Runs the Rust :class:`zerotouch.ContactDecoder` over every frame (visual tokens from
:class:`zerotouch.encoders.PatchEncoder`, patch 16, as in training), takes the F*
references from the dataset's force and success columns
(:func:`zerotouch.training.fstar_targets`) and writes the paper's offline table
(Table I) per split with episode-level bootstrap intervals.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zerotouch.errors import InvalidInputError

__all__ = ["DatasetEvaluation", "evaluate_dataset", "predict_frames"]

SPLIT_COLUMNS = {"train": "Train", "validation": "Val", "test": "Test"}


@dataclass(frozen=True)
class DatasetEvaluation:
    """What :func:`evaluate_dataset` returns.

    Attributes:
        table: the offline :class:`zerotouch.report.Table` (with intervals).
        results: split column name -> :class:`zerotouch.metrics.MetricsResult`.
        markdown: path of ``offline.md`` (None without ``out``).
    """

    table: Any
    results: dict[str, Any]
    markdown: Path | None


def predict_frames(decoder: Any, visual: NDArray[Any], gripper: NDArray[Any], gravity: NDArray[Any], *, batch: int = 256) -> dict[str, NDArray[np.float32]]:
    """The decoder's outputs over many frames, in batches (``wrench``, ``fstar``, ...)."""
    if not 0 < batch <= 1 << 16:
        raise InvalidInputError(f"batch: expected in [1, 65536], found {batch}")
    out: dict[str, list[NDArray[np.float32]]] = {}
    for s in range(0, len(gripper), batch):
        p = decoder.predict(np.asarray(visual[s : s + batch], dtype=np.float32), gripper[s : s + batch], gravity[s : s + batch])
        for k in ("wrench", "fstar", "deformation", "contact"):
            v = getattr(p, k)
            if v is not None:
                out.setdefault(k, []).append(np.asarray(v))
    return {k: np.concatenate(v) for k, v in out.items()}



def split_inputs(ds: Any, decoder: Any, path: Path | None = None) -> dict[str, Any]:
    """Per-frame arrays :func:`zerotouch.report.evaluate_split` needs for ``ds``."""
    from zerotouch.datasets.train import training_data

    data = training_data(ds, decoder.variant)
    pred = predict_frames(decoder, data.visual, data.gripper, data.gravity)
    kw: dict[str, Any] = {
        "wrench_pred": pred["wrench"], "wrench_target": data.wrench,
        "fstar_pred": pred["fstar"], "fstar_reference": data.fstar, "fz": data.wrench[:, 2],
    }
    if "deformation" in pred and ds.deformation is not None:
        scale = np.asarray(decoder.normalization["deform_scale"], np.float32)
        kw.update(deformation_pred=pred["deformation"] * scale, deformation_target=ds.deformation, deformation_scale=scale)
    return kw


def evaluate_dataset(
    root: str | Path,
    model: str | Path | Any,
    *,
    out: str | Path | None = None,
    ci: bool = True,
    n_resamples: int = 2000,
    seed: int = 0,
    **load_kwargs: Any,
) -> DatasetEvaluation:
    """Offline metrics of a decoder on every split of a LeRobot dataset.

    Args:
        root: dataset folder.
        model: checkpoint path or a loaded :class:`zerotouch.ContactDecoder`.
        out: folder for ``offline.md``, ``offline.tex`` and ``metrics.json`` (optional).
        ci: show the episode-level bootstrap intervals.
        n_resamples: bootstrap resamples.
        seed: bootstrap seed.
        **load_kwargs: feature-name mapping for :func:`~zerotouch.datasets.load_lerobot`.

    Returns:
        A :class:`DatasetEvaluation`.
    """
    import zerotouch
    from zerotouch.datasets.lerobot import load_lerobot
    from zerotouch.report import evaluate_split, offline_table

    path = None if hasattr(model, "predict") else Path(model)
    decoder = model if path is None else zerotouch.ContactDecoder.load(str(path))
    ds = load_lerobot(root, **load_kwargs)
    present = list(dict.fromkeys(ds.episodes["split"]))
    order = [s for s in SPLIT_COLUMNS if s in present] + [s for s in present if s not in SPLIT_COLUMNS]
    results: dict[str, Any] = {}
    for s in order:
        part = ds.split(str(s))
        results[SPLIT_COLUMNS.get(str(s), str(s))] = evaluate_split(part.episode_index, **split_inputs(part, decoder, path))
    table = offline_table(results, ci=ci, n_resamples=n_resamples, seed=seed)
    md = None
    if out is not None:
        o = Path(out)
        o.mkdir(parents=True, exist_ok=True)
        md = o / "offline.md"
        md.write_text(table.to_markdown() + "\n")
        (o / "offline.tex").write_text(table.to_latex() + "\n")
        summary = {name: {k: float(v) for k, v in r.aggregates().items()} for name, r in results.items()}
        (o / "metrics.json").write_text(json.dumps({"dataset": str(root), "model": str(model), "splits": summary}, indent=2))
    return DatasetEvaluation(table, results, md)

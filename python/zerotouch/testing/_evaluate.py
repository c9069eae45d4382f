"""Evaluate a model on one split of a dataset: predictions -> :class:`Evaluation`."""

from __future__ import annotations

import dataclasses
import os
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from zerotouch.errors import InvalidInputError
from zerotouch.testing._assertions import Evaluation

__all__ = ["evaluate", "select_split"]

# Visual tokens of the last few (dataset, split) pairs run through a decoder, so that
# several decoders evaluated on one split encode its images once.
_TOKENS: list[tuple[weakref.ref[Any], str | None, np.ndarray]] = []
_TOKENS_KEPT = 2


def _tokens(dataset: Any, split: str | None, data: Any) -> np.ndarray:
    from zerotouch.training import encode_images

    for ref, sp, tok in _TOKENS:
        if ref() is dataset and sp == split and tok.shape[0] == len(data):
            return tok
    tok = encode_images(data)
    try:
        ref = weakref.ref(dataset)
    except TypeError:
        return tok
    _TOKENS.insert(0, (ref, split, tok))
    del _TOKENS[_TOKENS_KEPT:]
    return tok


def _select_frames(data: Any, mask: np.ndarray) -> Any:
    """A dataclass of per-frame arrays restricted to ``mask`` (per-episode tables follow)."""
    n = mask.shape[0]
    kept = np.unique(np.asarray(data.episode_index)[mask])
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(data):
        v = getattr(data, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n:
            changes[f.name] = v[mask]
        elif dataclasses.is_dataclass(v) and not isinstance(v, type) and hasattr(v, "episode"):
            ep = np.asarray(v.episode)
            keep = np.isin(ep, kept)
            sub: dict[str, Any] = {}
            for g in dataclasses.fields(v):
                w = getattr(v, g.name)
                if isinstance(w, np.ndarray) and w.shape[:1] == ep.shape:
                    sub[g.name] = w[keep]
                elif isinstance(w, list) and len(w) == ep.shape[0]:
                    sub[g.name] = [x for x, k in zip(w, keep, strict=True) if k]
            changes[f.name] = dataclasses.replace(v, **sub)
    return dataclasses.replace(data, **changes)


def select_split(dataset: Any, split: str | None) -> Any:
    """The frames of one split.

    Args:
        dataset: a :class:`zerotouch.datasets.GraspDataset` (``.split(name)``) or
            :class:`zerotouch.synthetic.SyntheticEpisodes` (``.split_mask(name)``).
        split: split name, or None for the whole dataset.

    Returns:
        The same kind of object, restricted to the split.
    """
    if split is None:
        return dataset
    split_mask = getattr(dataset, "split_mask", None)
    if callable(split_mask) and dataclasses.is_dataclass(dataset):
        mask = np.asarray(split_mask(split), dtype=bool)
        if not mask.any():
            names = sorted(set(np.asarray(getattr(dataset, "split", [])).tolist()))
            raise InvalidInputError(f"split: expected one of {names}, found {split!r}")
        return _select_frames(dataset, mask)
    by_name = getattr(dataset, "split", None)
    if callable(by_name):
        try:
            return by_name(split)
        except ValueError as e:
            raise InvalidInputError(str(e)) from None
    raise InvalidInputError(
        f"dataset: expected a GraspDataset or SyntheticEpisodes (something with split selection), "
        f"found {type(dataset).__name__}"
    )


def _get(pred: Any, key: str) -> Any:
    if isinstance(pred, Mapping):
        return pred.get(key)
    return getattr(pred, key, None)


def _decoder_predictions(model: Any, data: Any, tokens: Any) -> tuple[dict[str, np.ndarray], Any]:
    """Run a ContactDecoder (or a checkpoint path / bundled variant name) over a GraspDataset."""
    import zerotouch
    from zerotouch.pipeline import predict_dataset

    scale = None
    if isinstance(model, str | os.PathLike):
        name = os.fspath(model)
        path = Path(name) if os.sep in name or name.endswith(".safetensors") else zerotouch.default_checkpoint_path(name)
        model = zerotouch.ContactDecoder.load(str(path))
    if not hasattr(data, "images") or not getattr(data, "has_images", False):
        raise InvalidInputError(
            f"dataset: expected wrist images to run a ContactDecoder (a GraspDataset), found {type(data).__name__}"
        )
    norm = getattr(model, "normalization", None)
    if scale is None and isinstance(norm, Mapping) and "deform_scale" in norm:
        scale = np.asarray(norm["deform_scale"], dtype=np.float32)
    out = predict_dataset(model, tokens(), data.gripper, data.gravity)
    if "deformation" in out:
        if scale is None:
            del out["deformation"]  # normalized units and no scale to compare with the sensor maps
        else:
            out["deformation"] = out["deformation"] * scale
    return out, scale


def evaluate(
    model: Any,
    dataset: Any,
    split: str | None = None,
    *,
    label: str | None = None,
    deformation_scale: Any = None,
) -> Evaluation:
    """Evaluate a model on one split: wrench, deformation (when predicted) and F* metrics.

    The targets come from the dataset: the recorded wrench, the deformation maps
    (if both the model and the dataset have them) and the F* reference labels
    (:func:`zerotouch.labels.extract_fstar` on the recorded ``Fz`` and gripper,
    with the episodes' success flags), evaluated on the pre-contact frames
    (:func:`zerotouch.labels.precontact_mask`), as in the paper's protocol.

    Args:
        model: one of
            - a callable ``model(split_data)`` returning predictions with
              ``wrench`` (N, 6), ``fstar`` (N,) and optionally ``deformation``
              (attributes or keys; e.g. :func:`zerotouch.synthetic.simulate_predictions`
              wrapped in a lambda);
            - a :class:`zerotouch.ContactDecoder`, a checkpoint path, or a bundled
              variant name (``"full"``, ...), run on the dataset's wrist images
              (encoded with the bundled model's encoder,
              :func:`zerotouch.encoders.bundled_encoder`, as the bundled
              decoders were trained).
        dataset: a :class:`zerotouch.datasets.GraspDataset` or
            :class:`zerotouch.synthetic.SyntheticEpisodes`.
        split: split name (``None``: every frame).
        label: text naming the model and dataset in messages.
        deformation_scale: optional (3,) divisor of the deformation error (default:
            the checkpoint's ``norm.deform_scale`` for decoders, none otherwise).

    Returns:
        An :class:`~zerotouch.testing.Evaluation`.
    """
    from zerotouch import labels as zl
    from zerotouch.report import evaluate_split

    data = select_split(dataset, split)
    scale = deformation_scale
    if callable(model) and not hasattr(model, "predict"):
        pred = model(data)
    else:
        pred, ckpt_scale = _decoder_predictions(model, data, lambda: _tokens(dataset, split, data))
        scale = ckpt_scale if scale is None else scale
    wrench, fstar, deformation = _get(pred, "wrench"), _get(pred, "fstar"), _get(pred, "deformation")
    if wrench is None and fstar is None:
        raise InvalidInputError(f"model: expected predictions with 'wrench' and/or 'fstar', found {type(pred).__name__}")
    episode_index = np.asarray(data.episode_index, dtype=np.int64)
    fz = np.asarray(data.fz, dtype=np.float32)
    kw: dict[str, Any] = {}
    if wrench is not None:
        kw.update(wrench_pred=wrench, wrench_target=data.wrench)
    target_deformation = getattr(data, "deformation", None)
    if deformation is not None and target_deformation is not None:
        kw.update(deformation_pred=deformation, deformation_target=target_deformation, deformation_scale=scale)
    if fstar is not None:
        success = _success(data)
        lab = zl.extract_fstar(fz, np.asarray(data.gripper, np.float32), episode_index, success=success)
        kw.update(
            fstar_pred=fstar,
            fstar_reference=lab.per_frame(episode_index),
            eligible=np.asarray(zl.precontact_mask(fz, episode_index), dtype=bool),
        )
    result = evaluate_split(episode_index, **kw)
    if label is None:
        label = f"{_name(model)} on {type(dataset).__name__}"
    return Evaluation(result, split, label)


def _success(data: Any) -> Any:
    s = getattr(data, "success", None)
    if isinstance(s, np.ndarray) and s.shape == np.shape(data.episode_index):
        return s.astype(bool)
    flags = getattr(data, "fstar_success", None)  # GraspDataset: success and demonstration
    if callable(flags):
        f = flags()
        return None if f is None else np.asarray(f).astype(bool)
    return None


def _name(model: Any) -> str:
    if isinstance(model, str | os.PathLike):
        return os.fspath(model)
    variant = getattr(model, "variant", None)
    if isinstance(variant, str):
        return f"ContactDecoder({variant})"
    return getattr(model, "__name__", type(model).__name__)

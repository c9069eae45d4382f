"""Grasp termination: the controller, offline replay and the force-crossing study.

The controller itself is :class:`zerotouch.TerminationController` (a Rust state
machine, re-exported here). This module adds two offline tools over recorded
episodes, both computed per episode in Rust, in parallel:

- :func:`replay` -- at which frame would the termination rule have stopped?
- :func:`crossing_analysis` -- the paper's force-crossing study: the predicted
  crossing (F̂z vs the latched F̂*) against the sensor-reference crossing
  (Fz vs the F* label), in frames and seconds, and the true force at the
  predicted stop versus F*.

Closing start. Both tools need, per episode, the frame at which closing starts
(``start_closing()`` is called immediately before that frame's ``step``; the
frames before it are the approach frames whose F̂* predictions are collected).
``closing_start`` may be

- an integer array with one frame offset per episode, aligned with the ascending
  episode ids (-1 = closing never starts);
- a boolean array with one entry per frame: each episode's first ``True`` frame
  (none -> -1);
- a mapping ``{episode_id: offset}`` (missing ids -> -1);
- an :class:`zerotouch.labels.FstarLabels` (its ``onset``: the first contact frame,
  so the approach window is the pre-contact frames of SPEC section 3).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from zerotouch import _core
from zerotouch._core import (
    CONTROLLER_STATES,
    DEFAULT_FSTAR_BOUNDS,
    MAX_FSTAR_SCALE,
    STOP_REASONS,
    CrossingAnalysis,
    ReplayResult,
    TerminationController,
)

__all__ = [
    "TerminationController",
    "ReplayResult",
    "CrossingAnalysis",
    "replay",
    "crossing_analysis",
    "CONTROLLER_STATES",
    "STOP_REASONS",
    "DEFAULT_FSTAR_BOUNDS",
    "MAX_FSTAR_SCALE",
    "CONTROLLER_FILE",
    "calibrate_fstar_scale",
    "folder_fstar_scale",
    "STATES",
    "REASONS",
]

#: Controller states (an alias of :data:`zerotouch._core.CONTROLLER_STATES`).
STATES = CONTROLLER_STATES
#: Every value ``TerminationController.reason`` can take ("" = no transition yet);
#: an alias of :data:`zerotouch._core.STOP_REASONS`.
REASONS = STOP_REASONS


#: The file of a model folder that holds its controller settings (``fstar_scale``).
CONTROLLER_FILE = "controller.json"


def _fstar_ratios(pred: npt.NDArray[np.float64], ref: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``F*_e / F̂*_e`` per episode; ``inf`` where the prediction asks for no compression."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.isfinite(pred) & (pred < 0), ref / pred, np.inf)


def calibrate_fstar_scale(fstar_pred: Any, fstar_reference: Any, *, coverage: float = 0.95) -> float:
    """A grip safety factor for :class:`TerminationController` from held-out episodes.

    Split-conformal: with ``r_e = F*_e / F̂*_e`` (label over prediction, both
    compressions, so negative) on ``n`` held-out episodes, the factor is the
    ``ceil((n + 1) * coverage)``-th smallest ``r_e``. On a new episode drawn like
    them, ``fstar_scale * F̂*`` then asks for at least the label's compression with
    probability ``coverage`` or more. An episode whose prediction asks for no
    compression (``F̂* >= 0``) is never covered (``r_e = inf``).

    Args:
        fstar_pred: (E,) predicted F* per episode, N (e.g. the median over its
            pre-contact frames, as the controller latches it).
        fstar_reference: (E,) F* label per episode, N (negative).
        coverage: the fraction of episodes to cover, in (0, 1).

    Returns:
        The factor (it may be below 1: a model that asks for too much is scaled down).

    Raises:
        ValueError: mismatched or empty inputs, a non-finite or non-negative label,
            a coverage outside (0, 1), too few episodes for that coverage
            (``ceil((n + 1) * coverage) > n``), or a factor above ``MAX_FSTAR_SCALE``.
    """
    pred = np.asarray(fstar_pred, dtype=np.float64).reshape(-1)
    ref = np.asarray(fstar_reference, dtype=np.float64).reshape(-1)
    if pred.shape != ref.shape or pred.size == 0:
        raise ValueError(f"fstar_pred, fstar_reference: expected two (E,) arrays with E >= 1, found {pred.shape} and {ref.shape}")
    if not (np.isfinite(ref).all() and (ref < 0).all()):
        raise ValueError(f"fstar_reference: expected finite negative labels (compression), found {ref[~(np.isfinite(ref) & (ref < 0))][:3].tolist()}")
    if not (isinstance(coverage, (int, float)) and not isinstance(coverage, bool) and 0.0 < coverage < 1.0):
        raise ValueError(f"coverage: expected a fraction in (0, 1), found {coverage!r}")
    n = pred.size
    rank = int(np.ceil((n + 1) * coverage))
    if rank > n:
        need = max(n + 1, int(np.ceil(coverage / (1.0 - coverage) - 1e-9)))  # ceil((m+1)c) <= m
        raise ValueError(f"fstar_pred: expected at least {need} episodes for coverage {coverage}, found {n}")
    scale = float(np.sort(_fstar_ratios(pred, ref))[rank - 1])
    if not scale <= MAX_FSTAR_SCALE:
        raise ValueError(f"fstar_scale: expected a calibrated factor <= {MAX_FSTAR_SCALE}, found {scale} (the predictions ask for far less than the labels)")
    return scale


def folder_fstar_scale(folder: Any) -> float:
    """The grip safety factor of a model folder: ``controller.json``'s ``fstar_scale``, or 1.0.

    Args:
        folder: a model folder (``encoder/``, ``decoder.safetensors``, optionally
            ``controller.json``).

    Raises:
        ValueError: ``controller.json`` is not a JSON object or its ``fstar_scale``
            is not a valid factor (the controller's own check names it).
    """
    path = Path(folder) / CONTROLLER_FILE
    if not path.is_file():
        return 1.0
    try:
        settings = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: expected a JSON object, found unreadable JSON ({e})") from e
    if not isinstance(settings, dict):
        raise ValueError(f"{path}: expected a JSON object, found {type(settings).__name__}")
    scale = settings.get("fstar_scale", 1.0)
    # the controller's check is the one rule: it raises InvalidInputError naming fstar_scale
    TerminationController(step=1e-3, closed_position=1.0, fstar_scale=scale)
    return float(scale)


def _closing_start(closing_start: Any) -> Any:
    """Normalise the accepted ``closing_start`` forms to what the core takes."""
    if hasattr(closing_start, "onset") and hasattr(closing_start, "episode"):
        return dict(zip(np.asarray(closing_start.episode).tolist(),
                        np.asarray(closing_start.onset).tolist()))
    if isinstance(closing_start, Mapping):
        return dict(closing_start)
    return closing_start


def replay(
    fz_hat: Any,
    fstar_hat: Any,
    gripper: Any,
    episode_index: Any,
    closing_start: Any,
    *,
    return_commands: bool = False,
    **controller_config: Any,
) -> ReplayResult:
    """Replay recorded episodes through a fresh controller each (in parallel, in Rust).

    Every frame of an episode is one ``step(fz_hat, fstar_hat, gripper)`` in time
    order, with ``start_closing()`` called just before the episode's closing-start
    frame. The recorded gripper trace is *not* driven by the controller's commands:
    replay asks "at which frame would the rule have stopped", using the recorded
    measured positions. The result equals running :class:`TerminationController`
    frame by frame in Python on each episode.

    Args:
        fz_hat: (N,) estimated normal force F̂z per frame, N.
        fstar_hat: (N,) F̂* prediction per frame, N (only approach frames are used).
        gripper: (N,) measured gripper position per frame.
        episode_index: (N,) int64 episode id per frame.
        closing_start: where closing starts per episode (see the module docs:
            per-episode offsets, per-frame bool, mapping or FstarLabels).
        return_commands: also return the per-frame commanded positions.
        **controller_config: the :class:`TerminationController` keywords
            (``step`` and ``closed_position`` are required), e.g. ``**ctl.config``.

    Returns:
        A :class:`ReplayResult`.
    """
    return _core.replay_episodes(
        fz_hat,
        fstar_hat,
        gripper,
        episode_index,
        _closing_start(closing_start),
        return_commands=return_commands,
        **controller_config,
    )


def _reference_fstar(reference: Any) -> Any:
    if hasattr(reference, "fstar") and hasattr(reference, "episode"):
        fstar = np.asarray(reference.fstar, dtype=np.float64)
        if hasattr(reference, "eligible"):
            fstar = np.where(np.asarray(reference.eligible, dtype=bool), fstar, np.nan)
        return dict(zip(np.asarray(reference.episode).tolist(), fstar.tolist()))
    if isinstance(reference, Mapping):
        return dict(reference)
    return reference


def _aggregate(
    values: npt.NDArray[np.float64],
    name: str,
    out: dict[str, Any],
    n_resamples: int,
    confidence: float,
    seed: int,
) -> None:
    mean = float(np.mean(values)) if values.size else float("nan")
    out[name] = mean
    if n_resamples <= 0:
        return
    if values.size == 0:
        out[f"{name}_ci"] = (float("nan"), float("nan"))
        return
    from zerotouch.metrics import bootstrap_ci

    low, high = bootstrap_ci(values, n_resamples=n_resamples, confidence=confidence, seed=seed)
    out[f"{name}_ci"] = (float(low), float(high))


def crossing_analysis(
    fz: Any,
    fz_hat: Any,
    fstar_hat: Any,
    gripper: Any,
    episode_index: Any,
    *,
    fstar_reference: Any = None,
    closing_start: Any = None,
    timestamp: Any = None,
    sample_rate: float | None = None,
    fstar_window: int = 5,
    fstar_bounds: tuple[float, float] = DEFAULT_FSTAR_BOUNDS,
    label_options: Mapping[str, Any] | None = None,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> CrossingAnalysis:
    """The force-crossing study: predicted versus sensor-reference crossings.

    Per episode, from its closing-start frame ``k``: F̂* is latched exactly as the
    controller does (median of the last ``fstar_window`` finite ``fstar_hat`` values
    before ``k``, clamped to ``fstar_bounds``); the predicted crossing is the first
    frame ``t >= k`` with ``fz_hat[t] <= F̂*``; the reference crossing is the first
    frame ``t >= k`` with ``fz[t] <= F*``. Aggregates follow the episode-level
    protocol: each episode counts once, and means are over the episodes that have
    both crossings; the others are counted.

    Args:
        fz: (N,) recorded (sensor) normal force, N.
        fz_hat: (N,) predicted normal force, N.
        fstar_hat: (N,) per-frame F̂* prediction, N.
        gripper: (N,) measured gripper position, used only to compute the F* labels
            (may be None when ``fstar_reference`` and the closing start are given).
        episode_index: (N,) int64 episode id per frame.
        fstar_reference: the reference F*: None (computed with
            :func:`zerotouch.labels.extract_fstar` from ``fz`` and ``gripper``), an
            ``FstarLabels`` (ineligible episodes have no reference), a mapping
            ``{episode_id: F*}`` or a per-episode array aligned with the ascending
            ids (NaN = none).
        closing_start: see the module docs; None uses the label onset (the first
            contact frame) from the labels.
        timestamp: (N,) per-frame time in seconds, for errors in seconds.
        sample_rate: frames per second, instead of ``timestamp``.
        fstar_window: F̂* window length (as the controller's).
        fstar_bounds: F̂* clamp (as the controller's).
        label_options: keyword arguments for ``extract_fstar`` (e.g. ``success``).
        n_resamples: bootstrap resamples for the intervals (0 = no intervals).
        confidence: bootstrap interval confidence.
        seed: bootstrap seed.

    Returns:
        A :class:`CrossingAnalysis`; its ``summary`` dict holds ``episodes``,
        ``both`` (episodes with both crossings), ``no_predicted``, ``no_reference``,
        and the means (with ``*_ci`` bootstrap intervals) ``error_frames``,
        ``abs_error_frames``, ``error_seconds``, ``abs_error_seconds`` (NaN without
        timing), ``force_error`` and ``abs_force_error`` (N).
    """
    labels = None
    if fstar_reference is None or (
        closing_start is None and not hasattr(fstar_reference, "onset")
    ):
        from zerotouch.labels import extract_fstar

        labels = extract_fstar(fz, gripper, episode_index, **dict(label_options or {}))
    if fstar_reference is None:
        fstar_reference = labels
    if closing_start is None:
        closing_start = labels if labels is not None else fstar_reference
    result = _core.crossing_episodes(
        fz,
        fz_hat,
        fstar_hat,
        episode_index,
        _closing_start(closing_start),
        _reference_fstar(fstar_reference),
        fstar_window=fstar_window,
        fstar_bounds=fstar_bounds,
        timestamp=timestamp,
        sample_rate=sample_rate,
    )
    pred, ref = result.predicted_frame, result.reference_frame
    both = (pred >= 0) & (ref >= 0)
    error_frames, error_seconds = result.error_frames, result.error_seconds
    force_error = result.force_error

    summary: dict[str, Any] = {
        "episodes": int(len(result)),
        "both": int(both.sum()),
        "no_predicted": int((pred < 0).sum()),
        "no_reference": int((ref < 0).sum()),
    }
    timed = timestamp is not None or sample_rate is not None
    for name, values in [
        ("error_frames", error_frames),
        ("abs_error_frames", np.abs(error_frames)),
        ("error_seconds", error_seconds),
        ("abs_error_seconds", np.abs(error_seconds)),
        ("force_error", force_error),
        ("abs_force_error", np.abs(force_error)),
    ]:
        if "seconds" in name and not timed:
            summary[name] = float("nan")
            if n_resamples > 0:
                summary[f"{name}_ci"] = (float("nan"), float("nan"))
            continue
        _aggregate(values[both], name, summary, n_resamples, confidence, seed)
    return result.with_summary(summary)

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

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from zerotouch import _core
from zerotouch._core import TerminationController

__all__ = [
    "TerminationController",
    "ReplayResult",
    "CrossingAnalysis",
    "replay",
    "crossing_analysis",
    "STATES",
    "REASONS",
]

#: Controller states.
STATES = ("approach", "closing", "holding", "fault")
#: Every value ``TerminationController.reason`` can take ("" = no transition yet).
REASONS = (
    "",
    "start_closing",
    "target_reached",
    "no_target",
    "closed_without_target",
    "timeout",
    "slip",
)


def _episode_ids(episode_index: Any) -> npt.NDArray[np.int64]:
    ids = np.asarray(episode_index)
    return np.unique(ids).astype(np.int64, copy=False)


def _per_episode(value: Any, ids: npt.NDArray[np.int64], fill: float) -> Any:
    """A mapping {episode id: value} as an array aligned with ``ids``."""
    return np.array([value.get(int(i), fill) for i in ids])


def _closing_start(closing_start: Any, episode_index: Any) -> Any:
    """Normalise the accepted ``closing_start`` forms to what the core takes."""
    if hasattr(closing_start, "onset") and hasattr(closing_start, "episode"):
        ids = _episode_ids(episode_index)
        onset = dict(zip(np.asarray(closing_start.episode).tolist(),
                         np.asarray(closing_start.onset).tolist()))
        return _per_episode(onset, ids, -1).astype(np.int64)
    if isinstance(closing_start, Mapping):
        ids = _episode_ids(episode_index)
        return _per_episode(closing_start, ids, -1).astype(np.int64)
    return closing_start


@dataclass(frozen=True)
class ReplayResult:
    """Per-episode outcome of :func:`replay`, episodes in ascending id order.

    Attributes:
        episode: (E,) int64 episode ids.
        closing_start: (E,) int64 frame offset at which closing started (-1 never).
        stop_frame: (E,) int64 frame offset of the first entry into "holding"
            (the frame at which the rule stopped), -1 if it never stopped.
        fault_frame: (E,) int64 frame offset of the entry into "fault", -1 if none.
        state: final state per episode (see :data:`STATES`).
        reason: reason of the last transition per episode (see :data:`REASONS`).
        target: (E,) float64 latched F̂* in N (NaN if none).
        hold_position: (E,) float64 held position at the end (NaN if none).
        n_events: (E,) int64 number of transitions.
        commands: (N,) float64 commanded position per frame, aligned with the
            input frames, or None unless ``return_commands=True``.
    """

    episode: npt.NDArray[np.int64]
    closing_start: npt.NDArray[np.int64]
    stop_frame: npt.NDArray[np.int64]
    fault_frame: npt.NDArray[np.int64]
    state: list[str]
    reason: list[str]
    target: npt.NDArray[np.float64]
    hold_position: npt.NDArray[np.float64]
    n_events: npt.NDArray[np.int64]
    commands: npt.NDArray[np.float64] | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.episode)

    def counts(self) -> dict[str, int]:
        """Number of episodes per final state.

        Returns:
            ``{state: count}`` over all four states.
        """
        return {s: self.state.count(s) for s in STATES}

    def to_pandas(self) -> Any:
        """The per-episode table as a pandas DataFrame (needs pandas).

        Returns:
            One row per episode (``commands`` is left out).
        """
        import pandas as pd

        return pd.DataFrame(
            {
                "episode": self.episode,
                "closing_start": self.closing_start,
                "stop_frame": self.stop_frame,
                "fault_frame": self.fault_frame,
                "state": self.state,
                "reason": self.reason,
                "target": self.target,
                "hold_position": self.hold_position,
                "n_events": self.n_events,
            }
        )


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
    out = _core.replay_episodes(
        fz_hat,
        fstar_hat,
        gripper,
        episode_index,
        _closing_start(closing_start, episode_index),
        return_commands=return_commands,
        **controller_config,
    )
    return ReplayResult(*out)


@dataclass(frozen=True)
class CrossingAnalysis:
    """Per-episode force crossings (:func:`crossing_analysis`) and their aggregate.

    Frame fields are offsets within the episode (-1 = none); error fields are NaN
    where an episode lacks either crossing.

    Attributes:
        episode: (E,) int64 episode ids, ascending.
        closing_start: (E,) int64 frame offset at which closing starts.
        fstar: (E,) float64 reference F*, N (NaN = none).
        fstar_hat: (E,) float64 latched F̂*, N (NaN = none).
        predicted_frame: (E,) first frame >= closing start with F̂z <= F̂*.
        reference_frame: (E,) first frame >= closing start with Fz <= F*.
        error_frames: (E,) float64 predicted_frame - reference_frame
            (positive = the rule stops late).
        error_seconds: (E,) float64 the same in seconds (NaN without timing).
        fz_at_predicted: (E,) float64 recorded Fz at the predicted crossing, N.
        force_error: (E,) float64 fz_at_predicted - F*, N (negative = the rule
            stops with more compression than the target).
        summary: the aggregate dict (see :func:`crossing_analysis`).
    """

    episode: npt.NDArray[np.int64]
    closing_start: npt.NDArray[np.int64]
    fstar: npt.NDArray[np.float64]
    fstar_hat: npt.NDArray[np.float64]
    predicted_frame: npt.NDArray[np.int64]
    reference_frame: npt.NDArray[np.int64]
    error_frames: npt.NDArray[np.float64]
    error_seconds: npt.NDArray[np.float64]
    fz_at_predicted: npt.NDArray[np.float64]
    force_error: npt.NDArray[np.float64]
    summary: dict[str, Any] = field(repr=False)

    def __len__(self) -> int:
        return len(self.episode)

    def row(self, episode: int) -> dict[str, Any]:
        """One episode's entries (e.g. to pass as ``crossing=`` when plotting).

        Args:
            episode: the episode id.

        Returns:
            ``{field: value}`` for that episode.
        """
        hits = np.flatnonzero(self.episode == episode)
        if hits.size == 0:
            raise KeyError(episode)
        i = int(hits[0])
        names = [
            "episode", "closing_start", "fstar", "fstar_hat", "predicted_frame",
            "reference_frame", "error_frames", "error_seconds", "fz_at_predicted",
            "force_error",
        ]
        return {n: getattr(self, n)[i].item() for n in names}

    def to_pandas(self) -> Any:
        """The per-episode table as a pandas DataFrame (needs pandas).

        Returns:
            One row per episode.
        """
        import pandas as pd

        return pd.DataFrame({n: getattr(self, n) for n in [
            "episode", "closing_start", "fstar", "fstar_hat", "predicted_frame",
            "reference_frame", "error_frames", "error_seconds", "fz_at_predicted",
            "force_error",
        ]})


def _reference_fstar(reference: Any, ids: npt.NDArray[np.int64]) -> npt.NDArray[np.float32]:
    if hasattr(reference, "fstar") and hasattr(reference, "episode"):
        fstar = np.asarray(reference.fstar, dtype=np.float64)
        if hasattr(reference, "eligible"):
            fstar = np.where(np.asarray(reference.eligible, dtype=bool), fstar, np.nan)
        by_id = dict(zip(np.asarray(reference.episode).tolist(), fstar.tolist()))
        return _per_episode(by_id, ids, np.nan).astype(np.float32)
    if isinstance(reference, Mapping):
        return _per_episode(reference, ids, np.nan).astype(np.float32)
    return np.asarray(reference, dtype=np.float32)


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
    fstar_bounds: tuple[float, float] = (-40.0, -0.05),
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
    from zerotouch.errors import InvalidInputError

    if timestamp is not None and sample_rate is not None:
        raise InvalidInputError(
            "timestamp: expected None when sample_rate is given, found an array"
        )
    if sample_rate is not None and not (np.isfinite(sample_rate) and sample_rate > 0):
        raise InvalidInputError(f"sample_rate: expected a finite value > 0, found {sample_rate}")
    ids = _episode_ids(episode_index)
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
    (episode, start, fstar_hat_e, fstar, pred, ref, pred_idx, ref_idx, fz_pred) = (
        _core.crossing_episodes(
            fz,
            fz_hat,
            fstar_hat,
            episode_index,
            _closing_start(closing_start, episode_index),
            _reference_fstar(fstar_reference, ids),
            fstar_window=fstar_window,
            fstar_bounds=fstar_bounds,
        )
    )
    both = (pred >= 0) & (ref >= 0)
    error_frames = np.where(both, (pred - ref).astype(np.float64), np.nan)
    if timestamp is not None:
        t = np.asarray(timestamp, dtype=np.float64)
        if t.shape != (np.asarray(episode_index).shape[0],):
            raise InvalidInputError(
                f"timestamp: expected shape ({np.asarray(episode_index).shape[0]},), "
                f"found {t.shape}"
            )
        error_seconds = np.full(len(episode), np.nan)
        error_seconds[both] = t[pred_idx[both]] - t[ref_idx[both]]
    elif sample_rate is not None:
        error_seconds = error_frames / float(sample_rate)
    else:
        error_seconds = np.full(len(episode), np.nan)
    force_error = fz_pred - fstar

    summary: dict[str, Any] = {
        "episodes": int(len(episode)),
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
    return CrossingAnalysis(
        episode=episode,
        closing_start=start,
        fstar=fstar,
        fstar_hat=fstar_hat_e,
        predicted_frame=pred,
        reference_frame=ref,
        error_frames=error_frames,
        error_seconds=error_seconds,
        fz_at_predicted=fz_pred,
        force_error=force_error,
        summary=summary,
    )

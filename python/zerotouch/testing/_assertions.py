"""Uncertainty-aware assertions on the episode-level metrics (see :mod:`zerotouch.testing`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from zerotouch.errors import InvalidInputError
from zerotouch.metrics import AGGREGATES, WRENCH_COMPONENTS, bootstrap_ci, wilson_interval

__all__ = [
    "METRICS",
    "MODES",
    "Evaluation",
    "MetricAssertionError",
    "MetricCheck",
    "WorstEpisode",
    "assert_metric",
    "assert_no_regression",
    "assert_success_rate",
    "assert_success_no_regression",
    "episode_values",
    "recorded_checks",
]

METRICS: tuple[str, ...] = AGGREGATES
"""Metric names accepted by the assertions: ``Fx`` ... ``Mz``, ``deformation``,
``fstar_mae``, ``fstar_signed`` (plus the aliases of :data:`ALIASES`)."""

ALIASES: dict[str, str] = {
    "fstar": "fstar_mae",
    "F*": "fstar_mae",
    "fstar_abs": "fstar_mae",
    "deformation_mae": "deformation",
}

MODES: tuple[str, ...] = ("confidence", "point")
"""``confidence``: the bootstrap / Wilson bound must clear the threshold;
``point``: the point estimate must."""

_MAX_RESAMPLES = 1_000_000
_N_WORST = 5

# Every check made in this process, in order, and a stack of collectors (the pytest
# plugin pushes one per test, so nested in-process pytest runs keep their own checks).
_CHECKS: list[MetricCheck] = []
_SINKS: list[list[MetricCheck]] = []


@dataclass(frozen=True)
class Evaluation:
    """A metrics result together with where it came from.

    Attributes:
        result: the :class:`~zerotouch.metrics.MetricsResult` of the split.
        split: the split's name (shown in failure messages and the summary).
        label: free text naming the model and the dataset.
    """

    result: Any
    split: str | None = None
    label: str = ""


@dataclass(frozen=True)
class WorstEpisode:
    """One episode listed in a failure message.

    Attributes:
        episode: episode id.
        value: its per-episode value (regressions: the change, new - baseline).
        detail: extra text (frames, F* prediction and reference, baseline and new value).
    """

    episode: int
    value: float
    detail: str = ""


@dataclass(frozen=True)
class MetricCheck:
    """The outcome of one assertion (one metric).

    Attributes:
        kind: ``"metric"``, ``"regression"``, ``"success_rate"`` or ``"success_regression"``.
        metric: metric name (canonical, see :data:`METRICS`), or the success-rate name.
        split: split name or None.
        value: point estimate (regressions: mean change new - baseline over shared episodes).
        low, high: the interval at ``confidence`` (NaN when there is none).
        below, above: the thresholds (regressions: ``below`` is the margin).
        confidence: interval coverage.
        mode: ``"confidence"`` or ``"point"``.
        passed: whether the assertion held.
        n: episodes (or trials) behind the value.
        worst: the worst episodes (at most 5).
        nodeid: the pytest test that made the check (set by the plugin).
    """

    kind: str
    metric: str
    split: str | None
    value: float
    low: float
    high: float
    below: float | None
    above: float | None
    confidence: float
    mode: str
    passed: bool
    n: int
    worst: tuple[WorstEpisode, ...] = ()
    nodeid: str = ""
    note: str = field(default="", compare=False)

    def interval_text(self, digits: int = 4) -> str:
        """``[low, high]`` formatted, or ``n/a``."""
        if math.isnan(self.low) and math.isnan(self.high):
            return "n/a"
        return f"[{self.low:.{digits}g}, {self.high:.{digits}g}]"

    def threshold_text(self, digits: int = 4) -> str:
        """The threshold(s) in words, e.g. ``< 0.9`` or ``in (0.8, 1)``."""
        if self.kind in ("regression", "success_regression"):
            return f"margin {self.below:.{digits}g}"
        parts = []
        if self.above is not None:
            parts.append(f"> {self.above:.{digits}g}")
        if self.below is not None:
            parts.append(f"< {self.below:.{digits}g}")
        return " and ".join(parts)


class MetricAssertionError(AssertionError):
    """A zerotouch assertion failed; ``checks`` holds the failing :class:`MetricCheck` s."""

    def __init__(self, message: str, checks: Sequence[MetricCheck]) -> None:
        super().__init__(message)
        self.checks = tuple(checks)


MetricAssertionError.__module__ = "zerotouch.testing"


def recorded_checks() -> list[MetricCheck]:
    """Every check made in this process so far, in order (a copy)."""
    return list(_CHECKS)


def _record(check: MetricCheck) -> None:
    _CHECKS.append(check)
    if _SINKS:
        _SINKS[-1].append(check)


# --------------------------------------------------------------------- inputs


def _canonical(name: Any) -> str:
    if not isinstance(name, str):
        raise InvalidInputError(f"name: expected a metric name (str), found {type(name).__name__}")
    canon = ALIASES.get(name, name)
    if canon not in METRICS:
        raise InvalidInputError(f"name: expected one of {list(METRICS)}, found {name!r}")
    return canon


def _unwrap(result: Any, split: str | None, arg: str = "result") -> tuple[Any, str | None]:
    """(the metrics-like object, the split) from a MetricsResult / Evaluation / Baseline."""
    if isinstance(result, Evaluation):
        return result.result, split if split is not None else result.split
    if result is None:
        raise InvalidInputError(f"{arg}: expected a MetricsResult, Evaluation or Baseline, found None")
    own = getattr(result, "split", None)
    return result, split if split is not None else (own if isinstance(own, str) else None)


def _check_mode(mode: Any) -> str:
    if mode not in MODES:
        raise InvalidInputError(f"mode: expected one of {list(MODES)}, found {mode!r}")
    return str(mode)


def _check_confidence(confidence: Any) -> float:
    try:
        c = float(confidence)
    except (TypeError, ValueError):
        raise InvalidInputError(f"confidence: expected a number in (0, 1), found {confidence!r}") from None
    if not 0.0 < c < 1.0:
        raise InvalidInputError(f"confidence: expected a value in (0, 1), found {confidence!r}")
    return c


def _check_resamples(n_resamples: Any) -> int:
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int | np.integer):
        raise InvalidInputError(f"n_resamples: expected an integer, found {n_resamples!r}")
    if not 1 <= int(n_resamples) <= _MAX_RESAMPLES:
        raise InvalidInputError(f"n_resamples: expected 1 <= n_resamples <= {_MAX_RESAMPLES}, found {n_resamples}")
    return int(n_resamples)


def _check_threshold(arg: str, value: Any) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{arg}: expected a finite number or None, found {value!r}") from None
    if not math.isfinite(v):
        raise InvalidInputError(f"{arg}: expected a finite number or None, found {value!r}")
    return v


@dataclass(frozen=True)
class _Column:
    episode: np.ndarray  # (E,) int64
    values: np.ndarray  # (E,) float64, NaN = not counted
    frames: np.ndarray | None  # (E,) int64
    value: float  # the aggregate
    extra: dict[str, np.ndarray]  # e.g. F* prediction / reference


def episode_values(result: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode values of metric ``name`` in ``result``.

    Args:
        result: a :class:`~zerotouch.metrics.MetricsResult`, :class:`Evaluation` or
            :class:`~zerotouch.testing.Baseline`.
        name: a metric name (:data:`METRICS` or an alias such as ``"fstar"``).

    Returns:
        ``(episode, values)``: (E,) int64 ids and (E,) float64 values (NaN = the
        episode does not count, e.g. no F* reference).
    """
    col = _column(_unwrap(result, None)[0], _canonical(name))
    return col.episode.copy(), col.values.copy()


def _field(obj: Any, key: str) -> Any:
    """``obj[key]`` of a mapping, else ``obj.key``; None when absent."""
    if obj is None:
        return None
    if isinstance(obj, Mapping):
        return obj.get(key)
    return getattr(obj, key, None)


def _column(res: Any, name: str) -> _Column:
    # A Baseline (or anything else) that knows its own per-episode columns.
    own = getattr(res, "column", None)
    if callable(own) and not hasattr(res, "wrench"):
        episode, values, value = own(name)
        return _Column(np.asarray(episode, np.int64), np.asarray(values, np.float64), None, float(value), {})
    if name in WRENCH_COMPONENTS:
        table, column = getattr(res, "wrench", None), name
        agg = _field(getattr(res, "wrench_mae", None), name)
    elif name == "deformation":
        table, column, agg = getattr(res, "deformation", None), "mae", getattr(res, "deformation_mae", None)
    else:
        table = getattr(res, "fstar", None)
        column = "abs_error" if name == "fstar_mae" else "signed_error"
        agg = _field(getattr(res, "fstar_errors", None), "mae" if name == "fstar_mae" else "signed")
    if table is None:
        raise InvalidInputError(
            f"name: the result has no {name!r} metric (it was evaluated without "
            f"{'wrench' if name in WRENCH_COMPONENTS else name.split('_')[0]} predictions)"
        )
    episode = np.asarray(table.episode, dtype=np.int64)
    values = np.asarray(table.values[column], dtype=np.float64)
    extra: dict[str, np.ndarray] = {}
    if name.startswith("fstar"):
        extra = {k: np.asarray(table.values[k], np.float64) for k in ("prediction", "reference")}
    frames = np.asarray(table.frames, dtype=np.int64)
    finite = values[np.isfinite(values)]
    value = float(agg) if agg is not None else (float(finite.mean()) if finite.size else math.nan)
    return _Column(episode, values, frames, value, extra)


# ------------------------------------------------------------------ messages


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None:
        return "-"
    return "nan" if math.isnan(x) else f"{x:.{digits}g}"


def _worst(col: _Column, *, largest: bool, k: int = _N_WORST) -> tuple[WorstEpisode, ...]:
    ok = np.flatnonzero(np.isfinite(col.values))
    order = ok[np.argsort(col.values[ok], kind="stable")]
    if largest:
        order = order[::-1]
    out = []
    for i in order[:k]:
        parts = []
        if col.frames is not None:
            parts.append(f"{int(col.frames[i])} frames")
        if "prediction" in col.extra:
            parts.append(f"predicted F* {_fmt(col.extra['prediction'][i])} N, reference {_fmt(col.extra['reference'][i])} N")
        out.append(WorstEpisode(int(col.episode[i]), float(col.values[i]), ", ".join(parts)))
    return tuple(out)


def _worst_lines(worst: Sequence[WorstEpisode], label: str, total: int, heading: str) -> list[str]:
    if not worst:
        return []
    lines = [f"  {heading} ({len(worst)} of {total}):"]
    for w in worst:
        detail = f"  ({w.detail})" if w.detail else ""
        lines.append(f"    episode {w.episode:>6}  {label} {_fmt(w.value)}{detail}")
    return lines


def _split_text(split: str | None) -> str:
    return f"split {split!r}" if split is not None else "split (unnamed)"


# ---------------------------------------------------------------- assertions


def _decide(value: float, low: float, high: float, below: float | None, above: float | None, mode: str) -> tuple[bool, list[str]]:
    """Whether the thresholds hold, and the reasons when not."""
    why: list[str] = []
    if math.isnan(value):
        return False, ["no episode has a value"]
    lo, hi = (value, value) if mode == "point" else (low, high)
    what_hi = "the value" if mode == "point" else "the upper bound"
    what_lo = "the value" if mode == "point" else "the lower bound"
    if below is not None and not hi < below:
        why.append(f"{what_hi} {_fmt(hi)} is not below {_fmt(below)}")
    if above is not None and not lo > above:
        why.append(f"{what_lo} {_fmt(lo)} is not above {_fmt(above)}")
    return not why, why


def assert_metric(
    result: Any,
    name: str,
    *,
    below: float | None = None,
    above: float | None = None,
    confidence: float = 0.95,
    mode: str = "confidence",
    split: str | None = None,
    n_resamples: int = 2000,
    seed: int = 0,
) -> MetricCheck:
    """Assert that an episode-level metric clears a threshold, with its uncertainty.

    The value is the result's aggregate (e.g. ``result.wrench_mae["Fz"]``); the
    interval is the episode-level percentile bootstrap
    (:func:`zerotouch.metrics.bootstrap_ci`, seeded, so the check is
    deterministic) at ``confidence``, the same interval the report tables show.
    In ``"confidence"`` mode the upper bound must be below ``below`` (and the
    lower bound above ``above``); in ``"point"`` mode the value must.

    Args:
        result: a :class:`~zerotouch.metrics.MetricsResult` or an :class:`Evaluation`.
        name: metric, one of :data:`METRICS` (``Fx`` ... ``Mz``, ``deformation``,
            ``fstar_mae``, ``fstar_signed``) or an alias (``fstar`` = ``fstar_mae``).
        below: the value must be below this (errors).
        above: the value must be above this (e.g. a signed error's lower limit).
        confidence: two-sided coverage of the interval in (0, 1).
        mode: ``"confidence"`` or ``"point"``.
        split: split name for messages (default: the :class:`Evaluation`'s).
        n_resamples: bootstrap resamples (1 to 1e6).
        seed: bootstrap seed.

    Returns:
        The :class:`MetricCheck` (also recorded for the pytest summary).

    Raises:
        MetricAssertionError: the threshold is not cleared; the message names the
            metric, value, interval, threshold, split and the 5 worst episodes.
        InvalidInputError: bad arguments (unknown metric, neither threshold, ...).
    """
    __tracebackhide__ = True
    canon = _canonical(name)
    res, split = _unwrap(result, split)
    b, a = _check_threshold("below", below), _check_threshold("above", above)
    if b is None and a is None:
        raise InvalidInputError("below, above: expected at least one threshold, found neither")
    conf, mode, n_res = _check_confidence(confidence), _check_mode(mode), _check_resamples(n_resamples)
    col = _column(res, canon)
    n = int(np.isfinite(col.values).sum())
    low, high = bootstrap_ci(col.values, n_resamples=n_res, confidence=conf, seed=int(seed))
    passed, why = _decide(col.value, low, high, b, a, mode)
    worst = _worst(col, largest=b is not None)
    check = MetricCheck("metric", canon, split, col.value, low, high, b, a, conf, mode, passed, n, worst)
    _record(check)
    if not passed:
        lines = [
            f"zerotouch: {canon} on {_split_text(split)} fails {check.threshold_text()} ({mode} mode)",
            f"  value {_fmt(col.value)}, {conf:.0%} bootstrap interval {check.interval_text()} "
            f"over {n} episodes ({n_res} resamples)",
            *(f"  {w}" for w in why),
            *_worst_lines(worst, canon, n, "worst episodes"),
        ]
        raise MetricAssertionError("\n".join(lines), [check])
    return check


def _margin_for(margin: float | Mapping[str, float], name: str) -> float:
    if isinstance(margin, Mapping):
        m = margin.get(name, 0.0)
    else:
        m = margin
    v = _check_threshold("margin", m)
    return 0.0 if v is None else v


def assert_no_regression(
    result: Any,
    baseline: Any,
    metrics: Sequence[str] = ("Fz", "fstar_mae"),
    *,
    margin: float | Mapping[str, float] = 0.0,
    confidence: float = 0.95,
    mode: str = "confidence",
    split: str | None = None,
    n_resamples: int = 2000,
    seed: int = 0,
) -> list[MetricCheck]:
    """Assert that error metrics did not get worse than a baseline, episode by episode.

    For each metric the per-episode change ``d_e = new_e - baseline_e`` is taken
    over the episodes both results share (and both have a value for); its mean
    and a paired percentile bootstrap interval (episodes resampled together,
    :func:`zerotouch.metrics.bootstrap_ci` of ``d``) are computed. A regression is
    a change above ``margin``: in ``"confidence"`` mode the interval's lower bound
    must exceed it (so noise between two evaluations does not fail), in
    ``"point"`` mode the mean change.

    Args:
        result: the new :class:`~zerotouch.metrics.MetricsResult` / :class:`Evaluation`.
        baseline: the reference: a ``MetricsResult``, ``Evaluation`` or
            :class:`~zerotouch.testing.Baseline` (JSON snapshot).
        metrics: error metrics to compare (lower is better; not ``fstar_signed``).
        margin: tolerated worsening (metric units), one number or per metric.
        confidence: two-sided coverage of the paired interval.
        mode: ``"confidence"`` or ``"point"``.
        split: split name for messages (default: the result's).
        n_resamples: bootstrap resamples.
        seed: bootstrap seed.

    Returns:
        One :class:`MetricCheck` per metric (value = mean change).

    Raises:
        MetricAssertionError: a metric regressed (every regressed metric is
            listed, with the 5 episodes that got most worse), or no episode is shared.
    """
    __tracebackhide__ = True
    res, split = _unwrap(result, split)
    base, _ = _unwrap(baseline, None, "baseline")
    if isinstance(metrics, str):
        metrics = [metrics]
    names = [_canonical(m) for m in metrics]
    if not names:
        raise InvalidInputError("metrics: expected at least one metric name, found none")
    if "fstar_signed" in names:
        raise InvalidInputError(
            "metrics: expected error metrics (lower is better), found 'fstar_signed'; "
            "compare 'fstar_mae' or use assert_metric with below/above"
        )
    conf, mode, n_res = _check_confidence(confidence), _check_mode(mode), _check_resamples(n_resamples)
    checks, failed, lines = [], [], []
    for name in names:
        m = _margin_for(margin, name)
        new, old = _column(res, name), _column(base, name)
        shared, i_new, i_old = np.intersect1d(new.episode, old.episode, assume_unique=True, return_indices=True)
        v_new, v_old = new.values[i_new], old.values[i_old]
        ok = np.isfinite(v_new) & np.isfinite(v_old)
        shared, v_new, v_old = shared[ok], v_new[ok], v_old[ok]
        d = v_new - v_old
        n = int(d.size)
        if n == 0:
            mean, low, high = math.nan, math.nan, math.nan
        else:
            mean = float(d.mean())
            low, high = bootstrap_ci(d, n_resamples=n_res, confidence=conf, seed=int(seed))
        bound = mean if mode == "point" else low
        passed = n > 0 and not bound > m
        frames = None if new.frames is None else new.frames[i_new][ok]
        diff_col = _Column(shared, d, None, mean, {})
        worst_idx = [w for w in _worst(diff_col, largest=True) if w.value > 0]
        worst = tuple(
            WorstEpisode(
                w.episode,
                w.value,
                f"baseline {_fmt(float(v_old[j]))} -> {_fmt(float(v_new[j]))}"
                + ("" if frames is None else f", {int(frames[j])} frames"),
            )
            for w in worst_idx
            for j in [int(np.searchsorted(shared, w.episode))]
        )
        check = MetricCheck("regression", name, split, mean, low, high, m, None, conf, mode, passed, n, worst)
        _record(check)
        checks.append(check)
        if passed:
            continue
        failed.append(check)
        only_new, only_old = np.setdiff1d(new.episode, old.episode).size, np.setdiff1d(old.episode, new.episode).size
        lines += [
            f"zerotouch: {name} regressed on {_split_text(split)} ({mode} mode)",
            f"  mean change {_fmt(mean)} (new {_fmt(new.value)} vs baseline {_fmt(old.value)}), "
            f"{conf:.0%} paired bootstrap interval {check.interval_text()} over {n} shared episodes, "
            f"margin {_fmt(m)}",
        ]
        if n == 0:
            lines.append("  no episode is shared by the result and the baseline")
        else:
            what = "the mean change" if mode == "point" else "the lower bound"
            lines.append(f"  {what} {_fmt(bound)} is above the margin {_fmt(m)}")
        if only_new or only_old:
            lines.append(f"  episodes only in the result: {only_new}, only in the baseline: {only_old}")
        lines += _worst_lines(worst, f"{name} change", n, "episodes that got most worse")
    if failed:
        raise MetricAssertionError("\n".join(lines), failed)
    return checks


# ------------------------------------------------------------- success rates


def _successes(successes: Any, n: Any, trials: Any, arg: str) -> tuple[int, int, np.ndarray | None, np.ndarray | None]:
    """(k, n, per-trial outcomes or None, trial ids or None)."""
    if isinstance(successes, bool):
        raise InvalidInputError(f"{arg}: expected a success count or per-trial outcomes, found a bool")
    if isinstance(successes, int | np.integer):
        if n is None or isinstance(n, bool) or not isinstance(n, int | np.integer):
            raise InvalidInputError(f"n: expected the number of trials (int) with a success count, found {n!r}")
        return int(successes), int(n), None, None
    if n is not None:
        raise InvalidInputError("n: expected None with per-trial outcomes (n is their length)")
    outcome = np.asarray(successes)
    if outcome.ndim != 1 or outcome.size == 0:
        raise InvalidInputError(f"{arg}: expected a non-empty 1-d array of outcomes, found shape {list(outcome.shape)}")
    if outcome.dtype != np.bool_:
        if not np.isin(outcome, (0, 1)).all():
            raise InvalidInputError(f"{arg}: expected bool (or 0/1) outcomes, found dtype {outcome.dtype}")
        outcome = outcome.astype(bool)
    ids = None
    if trials is not None:
        ids = np.asarray(trials)
        if ids.shape != outcome.shape:
            raise InvalidInputError(f"trials: expected shape {list(outcome.shape)}, found {list(ids.shape)}")
    return int(outcome.sum()), int(outcome.size), outcome, ids


def _failed_trials(outcome: np.ndarray | None, ids: np.ndarray | None, k: int = _N_WORST) -> tuple[WorstEpisode, ...]:
    if outcome is None:
        return ()
    out = []
    for i in np.flatnonzero(~outcome)[:k]:
        label = str(i) if ids is None else str(ids[i])
        out.append(WorstEpisode(int(i), 0.0, f"trial {label}"))
    return tuple(out)


def assert_success_rate(
    successes: Any,
    n: int | None = None,
    *,
    above: float | None = None,
    below: float | None = None,
    confidence: float = 0.95,
    mode: str = "confidence",
    name: str = "success",
    split: str | None = None,
    trials: Any = None,
) -> MetricCheck:
    """Assert that a closed-loop success rate clears a threshold (Wilson interval).

    Args:
        successes: the success count ``k`` (with ``n``), or per-trial outcomes (bool).
        n: number of trials when ``successes`` is a count.
        above: the rate must be above this (e.g. 0.8).
        below: the rate must be below this (e.g. a failure mode's rate).
        confidence: coverage of the Wilson score interval
            (:func:`zerotouch.metrics.wilson_interval`).
        mode: ``"confidence"`` (the Wilson lower bound must be above ``above``) or ``"point"``.
        name: name of the rate in messages (e.g. ``"success (can)"``).
        split: condition / split name for messages.
        trials: optional trial ids, per outcome (listed for failed trials).

    Returns:
        The :class:`MetricCheck`.

    Raises:
        MetricAssertionError: the threshold is not cleared (the message lists up
            to 5 failed trials when outcomes are given).
    """
    __tracebackhide__ = True
    k, n_trials, outcome, ids = _successes(successes, n, trials, "successes")
    b, a = _check_threshold("below", below), _check_threshold("above", above)
    if b is None and a is None:
        raise InvalidInputError("below, above: expected at least one threshold, found neither")
    conf, mode = _check_confidence(confidence), _check_mode(mode)
    low, high = wilson_interval(k, n_trials, confidence=conf)
    rate = k / n_trials
    passed, why = _decide(rate, low, high, b, a, mode)
    worst = _failed_trials(outcome, ids)
    check = MetricCheck("success_rate", str(name), split, rate, low, high, b, a, conf, mode, passed, n_trials, worst)
    _record(check)
    if not passed:
        lines = [
            f"zerotouch: {name} rate on {_split_text(split)} fails {check.threshold_text()} ({mode} mode)",
            f"  {k}/{n_trials} = {_fmt(rate)}, {conf:.0%} Wilson interval {check.interval_text()}",
            *(f"  {w}" for w in why),
        ]
        if worst:
            shown = ", ".join(w.detail for w in worst)
            lines.append(f"  failed trials ({len(worst)} of {n_trials - k}): {shown}")
        raise MetricAssertionError("\n".join(lines), [check])
    return check


def newcombe_interval(k1: int, n1: int, k2: int, n2: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """Newcombe's hybrid score interval of ``k1/n1 - k2/n2`` (from the two Wilson intervals).

    Args:
        k1, n1: successes and trials of the first rate.
        k2, n2: successes and trials of the second rate.
        confidence: coverage.

    Returns:
        ``(low, high)`` of the difference.
    """
    l1, u1 = wilson_interval(k1, n1, confidence=confidence)
    l2, u2 = wilson_interval(k2, n2, confidence=confidence)
    p1, p2 = k1 / n1, k2 / n2
    d = p1 - p2
    return (d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2))


def assert_success_no_regression(
    successes: Any,
    baseline: Any,
    *,
    n: int | None = None,
    baseline_n: int | None = None,
    margin: float = 0.0,
    confidence: float = 0.95,
    mode: str = "confidence",
    name: str = "success",
    split: str | None = None,
) -> MetricCheck:
    """Assert that a success rate did not drop below a baseline's by more than ``margin``.

    The change ``new - baseline`` gets Newcombe's hybrid score interval (built
    from the two Wilson intervals; the trials of the two runs are independent).
    A regression is a drop beyond ``margin``: in ``"confidence"`` mode the
    interval's upper bound is below ``-margin``, in ``"point"`` mode the change.

    Args:
        successes: new success count (with ``n``) or per-trial outcomes.
        baseline: baseline success count (with ``baseline_n``) or outcomes.
        n, baseline_n: trial counts when counts are given.
        margin: tolerated drop of the rate (0-1).
        confidence: coverage.
        mode: ``"confidence"`` or ``"point"``.
        name: name of the rate in messages.
        split: condition / split name for messages.

    Returns:
        The :class:`MetricCheck` (value = change of the rate).
    """
    __tracebackhide__ = True
    k1, n1, _, _ = _successes(successes, n, None, "successes")
    k0, n0, _, _ = _successes(baseline, baseline_n, None, "baseline")
    m = _check_threshold("margin", margin) or 0.0
    conf, mode = _check_confidence(confidence), _check_mode(mode)
    low, high = newcombe_interval(k1, n1, k0, n0, confidence=conf)
    change = k1 / n1 - k0 / n0
    bound = change if mode == "point" else high
    passed = not bound < -m
    check = MetricCheck("success_regression", str(name), split, change, low, high, m, None, conf, mode, passed, n1)
    _record(check)
    if not passed:
        what = "the change" if mode == "point" else "the upper bound"
        raise MetricAssertionError(
            "\n".join([
                f"zerotouch: {name} rate regressed on {_split_text(split)} ({mode} mode)",
                f"  {k1}/{n1} = {_fmt(k1 / n1)} vs baseline {k0}/{n0} = {_fmt(k0 / n0)}: change {_fmt(change)}, "
                f"{conf:.0%} Newcombe interval {check.interval_text()}, margin {_fmt(m)}",
                f"  {what} {_fmt(bound)} is below -{_fmt(m)}",
            ]),
            [check],
        )
    return check

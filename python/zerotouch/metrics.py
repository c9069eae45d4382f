"""The paper's episode-level offline metrics (SPEC section 4), and beyond.

Every metric is computed per episode first, then averaged over episodes, so each
grasp counts once whatever its length:

- :func:`wrench_mae` -- per component ``Fx, Fy, Fz, Mx, My, Mz``, the frame-wise
  ``|pred - target|`` averaged within each episode, then across episodes. An
  optional frame ``mask`` selects frames; episodes left with no frame are dropped
  (see :func:`wrench_per_episode` for their ids and count).
- :func:`deformation_mae` -- per frame, the mean over all cells and the 3
  channels of ``|pred - target|`` (channel ``c`` divided by ``scale[c]`` where
  given), then the same episode averaging.
- :func:`fstar_errors` -- per episode, the prediction is the median of the
  per-frame ``pred_fstar`` over the episode's eligible frames; the absolute error
  ``|F̂* - F*|`` and signed error ``F̂* - F*`` are averaged over the episodes that
  have both a reference and at least one eligible frame.
- :func:`reduction_percent` -- the ablation's ``100 (baseline - value) / baseline``.

The computation is in Rust, in float64, with exact (correctly rounded) per-episode
sums, so results do not depend on frame order, chunking or sharding:
:class:`MetricsAccumulator` fed chunk by chunk, or merged from shards in any
order, gives bit-identical numbers to one pass (for the pre-contact F*
eligibility of shards that split an episode, pass ``frame_index``; without it a
merge whose result would depend on the order is refused). :func:`bootstrap_ci` (episode-level percentile
bootstrap) and :func:`wilson_interval` (success counts) give uncertainty.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Any

import numpy as np

from zerotouch import _core
from zerotouch.errors import InvalidInputError

__all__ = [
    "WRENCH_COMPONENTS",
    "EpisodeTable",
    "MetricsResult",
    "MetricsAccumulator",
    "wrench_mae",
    "wrench_per_episode",
    "deformation_mae",
    "deformation_per_episode",
    "fstar_errors",
    "fstar_per_episode",
    "reduction_percent",
    "bootstrap_ci",
    "wilson_interval",
]

WRENCH_COMPONENTS: tuple[str, ...] = _core.WRENCH_COMPONENTS
"""Wrench component names in SPEC order (N for forces, N m for moments)."""

EpisodeTable = _core.EpisodeTable
"""Per-episode errors of one metric, episodes in ascending id order (a frozen
class of the core; the arrays are read-only).

Attributes:
    metric: ``"wrench"``, ``"deformation"`` or ``"fstar"``.
    episode: (E,) int64 episode ids.
    values: column name -> (E,) float64 per-episode values. Wrench: ``Fx`` ...
        ``Mz`` (MAE); deformation: ``mae``; F*: ``prediction`` (median over
        eligible frames, NaN if none), ``reference`` (NaN if none),
        ``abs_error`` and ``signed_error`` (NaN unless the episode has both).
    frames: (E,) int64 frames used per episode (F*: eligible frames).
    dropped: int64 ids of episodes that did not enter the aggregate: wrench /
        deformation: left with no frame after masking (not in ``episode``);
        F*: have a reference but no eligible frame (still rows of the table).
    n_dropped: number of dropped episodes.

Methods: ``len(table)``, ``to_pandas()`` (a DataFrame indexed by ``episode``,
the value columns plus ``frames``, ``df.attrs["dropped"]`` the dropped ids;
needs pandas); it pickles.
"""


def _fstar_core(
    pred_fstar: Any, reference: Any, episode_index: Any, eligible: Any, fz: Any, threshold: float
) -> MetricsResult:
    return _core.fstar_table(
        pred_fstar, reference, episode_index, eligible=eligible, fz=fz, contact_threshold=threshold
    )


def wrench_per_episode(
    pred: Any, target: Any, episode_index: Any, *, mask: Any = None
) -> EpisodeTable:
    """Per-episode wrench MAE.

    Args:
        pred: (N, 6) predicted wrench ``Fx, Fy, Fz, Mx, My, Mz`` (N, N m).
        target: (N, 6) reference wrench.
        episode_index: (N,) int64 episode id per frame (frames of an episode in
            time order; episodes may be interleaved or unsorted).
        mask: optional (N,) bool; only ``True`` frames count.

    Returns:
        An :class:`EpisodeTable` with columns ``Fx`` ... ``Mz``; episodes left
        with no frame are listed in ``dropped``.

    Raises:
        InvalidInputError: wrong shapes/lengths/dtypes, empty or non-finite input.
    """
    table = _core.wrench_table(pred, target, episode_index, mask=mask).wrench
    assert table is not None
    return table


def wrench_mae(pred: Any, target: Any, episode_index: Any, *, mask: Any = None) -> dict[str, float]:
    """Episode-averaged wrench MAE per component (SPEC section 4).

    Args:
        pred: (N, 6) predicted wrench ``Fx, Fy, Fz, Mx, My, Mz`` (N, N m).
        target: (N, 6) reference wrench.
        episode_index: (N,) int64 episode id per frame.
        mask: optional (N,) bool frame mask; episodes left with no frame are
            dropped (their count: ``wrench_per_episode(...).n_dropped``).

    Returns:
        ``{"Fx": .., "Fy": .., "Fz": .., "Mx": .., "My": .., "Mz": ..}`` (floats;
        NaN when the mask leaves no episode).
    """
    out = _core.wrench_table(pred, target, episode_index, mask=mask).wrench_mae
    assert out is not None
    return out


def deformation_per_episode(
    pred: Any, target: Any, episode_index: Any, *, scale: Any = None, mask: Any = None
) -> EpisodeTable:
    """Per-episode deformation MAE.

    Args:
        pred: (N, gh, gw, 3) or (N, G, 3) predicted deformation ``(dz, dx, dy)``.
        target: reference deformation, same shape as ``pred``.
        episode_index: (N,) int64 episode id per frame.
        scale: optional (3,) per-channel divisor (e.g. the checkpoint's
            ``norm.deform_scale`` to evaluate sensor-unit maps in normalized units).
        mask: optional (N,) bool frame mask.

    Returns:
        An :class:`EpisodeTable` with column ``mae``.
    """
    table = _core.deformation_table(pred, target, episode_index, scale=scale, mask=mask).deformation
    assert table is not None
    return table


def deformation_mae(
    pred: Any, target: Any, episode_index: Any, *, scale: Any = None, mask: Any = None
) -> float:
    """Episode-averaged deformation MAE (SPEC section 4).

    Args:
        pred: (N, gh, gw, 3) or (N, G, 3) predicted deformation (any grid).
        target: reference deformation, same shape as ``pred``.
        episode_index: (N,) int64 episode id per frame.
        scale: optional (3,) per-channel divisor of ``|pred - target|``.
        mask: optional (N,) bool frame mask (episodes left with no frame are dropped).

    Returns:
        The MAE as a float (NaN when the mask leaves no episode).
    """
    out = _core.deformation_table(pred, target, episode_index, scale=scale, mask=mask).deformation_mae
    assert out is not None
    return out


def fstar_per_episode(
    pred_fstar: Any,
    reference: Any,
    episode_index: Any,
    *,
    eligible: Any = None,
    fz: Any = None,
    contact_threshold: float = 0.2,
) -> EpisodeTable:
    """Per-episode F* prediction, reference and errors.

    Args:
        pred_fstar: (N,) per-frame F* prediction (N; must be finite).
        reference: (N,) per-frame reference F* (NaN = none; the finite values of
            an episode must agree), e.g. ``FstarLabels.fstar`` broadcast to frames.
        episode_index: (N,) int64 episode id per frame.
        eligible: optional (N,) bool, frames whose predictions enter the median.
        fz: optional (N,) measured normal force; when given (and ``eligible`` is
            not), the eligible frames are the pre-contact frames of SPEC section 3:
            strictly before the episode's first frame with ``fz <= -contact_threshold``.
            With neither ``eligible`` nor ``fz``, every frame is eligible.
        contact_threshold: contact threshold (N) used with ``fz``.

    Returns:
        An :class:`EpisodeTable` with one row per episode and columns
        ``prediction``, ``reference``, ``abs_error``, ``signed_error``.
    """
    table = _fstar_core(pred_fstar, reference, episode_index, eligible, fz, contact_threshold).fstar
    assert table is not None
    return table


def fstar_errors(
    pred_fstar: Any,
    reference: Any,
    episode_index: Any,
    *,
    eligible: Any = None,
    fz: Any = None,
    contact_threshold: float = 0.2,
) -> dict[str, float | int]:
    """Episode-level F* errors (SPEC section 4).

    The per-episode prediction is the median (mean of the middle two for an even
    count) of ``pred_fstar`` over the episode's eligible frames.

    Eligible frames: ``eligible`` where given. SPEC's default is the pre-contact
    frames, which need the measured force: pass ``fz`` (and optionally
    ``contact_threshold``) to get exactly that. With neither ``eligible`` nor
    ``fz``, every frame of the episode is eligible (``eligible=None`` means "all
    frames"); predictions of a model evaluated only before contact are then used
    as they are.

    Args:
        pred_fstar: (N,) per-frame F* prediction (N).
        reference: (N,) per-frame reference F* (NaN = no reference).
        episode_index: (N,) int64 episode id per frame.
        eligible: optional (N,) bool eligible frames (exclusive with ``fz``).
        fz: optional (N,) measured normal force for the pre-contact default.
        contact_threshold: contact threshold (N) used with ``fz``.

    Returns:
        ``{"mae": .., "signed": .., "episodes": n}``: mean ``|F̂* - F*|``, mean
        ``F̂* - F*`` (negative = the model asks for stronger compression) over the
        ``n`` episodes with a reference and at least one eligible frame (NaN
        errors when ``n == 0``).
    """
    out = _fstar_core(pred_fstar, reference, episode_index, eligible, fz, contact_threshold).fstar_errors
    assert out is not None
    return out


def reduction_percent(baseline: float, value: float) -> float:
    """The ablation's relative error reduction, ``100 (baseline - value) / baseline``.

    Args:
        baseline: the baseline error (e.g. the state-only model's Fz MAE).
        value: the compared model's error.

    Returns:
        The reduction in percent (positive = better than the baseline).

    Raises:
        InvalidInputError: ``baseline`` is zero, subnormal (``|baseline| <
            2.2250738585072014e-308``) or non-finite, ``value`` is non-finite or
            not a number, or the result does not fit in a float64.
    """
    return float(_core.reduction_percent(baseline, value))


def bootstrap_ci(
    per_episode_values: Any,
    *,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Episode-level percentile bootstrap interval of the mean.

    Episodes are resampled with replacement ``n_resamples`` times (numpy
    ``default_rng(seed)``, so the result is reproducible), the mean of each
    resample is taken, and the ``(1 - confidence) / 2`` and
    ``(1 + confidence) / 2`` quantiles of those means are returned. NaN entries
    (episodes without a value, e.g. no F* reference) are dropped first.

    Args:
        per_episode_values: 1-d per-episode values (e.g. ``table.values["Fz"]``).
        n_resamples: number of bootstrap resamples (>= 1).
        confidence: interval coverage in (0, 1).
        seed: seed of the resampling generator.

    Returns:
        ``(low, high)``; ``(nan, nan)`` when no finite value is left.

    Raises:
        InvalidInputError: not 1-d, infinite values, or bad ``n_resamples`` /
            ``confidence``.
    """
    v = np.asarray(per_episode_values, dtype=np.float64)
    if v.ndim != 1:
        raise InvalidInputError(
            f"per_episode_values: expected a 1-d array, found shape {list(v.shape)}"
        )
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int | np.integer) or n_resamples < 1:
        raise InvalidInputError(f"n_resamples: expected an integer >= 1, found {n_resamples!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise InvalidInputError(f"confidence: expected a value in (0, 1), found {confidence!r}")
    v = v[~np.isnan(v)]
    if np.isinf(v).any():
        raise InvalidInputError("per_episode_values: expected finite values or NaN, found inf")
    if v.size == 0:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(int(n_resamples), v.size))
    means = v[idx].mean(axis=1)
    alpha = (1.0 - float(confidence)) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return (float(low), float(high))


def wilson_interval(k: int, n: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials.

    ``center = (p + z²/2n) / (1 + z²/n)``, ``half = z sqrt(p(1-p)/n + z²/4n²) / (1 + z²/n)``
    with ``p = k/n`` and ``z`` the two-sided normal quantile of ``confidence``.

    Args:
        k: number of successes, ``0 <= k <= n``.
        n: number of trials, ``n >= 1``.
        confidence: interval coverage in (0, 1).

    Returns:
        ``(low, high)``, within [0, 1]. E.g. ``wilson_interval(19, 20)`` is about
        ``(0.764, 0.991)``.

    Raises:
        InvalidInputError: non-integer or out-of-range ``k``/``n``, bad ``confidence``.
    """
    for name, v in (("k", k), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise InvalidInputError(f"{name}: expected an integer, found {v!r}")
    if n < 1:
        raise InvalidInputError(f"n: expected an integer >= 1, found {n}")
    if not 0 <= k <= n:
        raise InvalidInputError(f"k: expected an integer in [0, {n}], found {k}")
    if not 0.0 < float(confidence) < 1.0:
        raise InvalidInputError(f"confidence: expected a value in (0, 1), found {confidence!r}")
    z = NormalDist().inv_cdf(0.5 + float(confidence) / 2.0)
    p = k / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, center - half), min(1.0, center + half))


AGGREGATES: tuple[str, ...] = _core.AGGREGATES
"""Names of the aggregates of a :class:`MetricsResult` (``aggregates()`` keys)."""

MetricsResult = _core.MetricsResult
"""Per-episode tables and aggregates of one set of episodes, e.g. a split (a
frozen class of the core).

Attributes:
    episodes: (E,) int64 ids of every episode seen (read-only).
    wrench: per-episode wrench :class:`EpisodeTable`, or None if no wrench was given.
    deformation: per-episode deformation table, or None.
    fstar: per-episode F* table, or None.
    wrench_mae: ``{"Fx": .., ..., "Mz": ..}``, or None.
    deformation_mae: float, or None.
    fstar_errors: ``{"mae": .., "signed": .., "episodes": n}``, or None.
    n_episodes: number of episodes seen.

Methods:
    ``aggregates()``: every available aggregate by name (see :data:`AGGREGATES`;
    only those whose inputs were given). ``per_episode(name)``: the (E,) float64
    per-episode values whose NaN-dropping mean is aggregate ``name`` (KeyError
    for an unknown name or a metric not computed). ``intervals(*, n_resamples=2000,
    confidence=0.95, seed=0)``: aggregate name -> :func:`bootstrap_ci` interval
    of its per-episode values (the same seed for every aggregate). It pickles.
"""


class MetricsAccumulator:
    """Streaming, mergeable, picklable accumulator of all the episode metrics.

    Feed a dataset chunk by chunk with :meth:`update` (frames of an episode in
    time order; an episode may span chunks), combine shards evaluated by separate
    workers with :meth:`merge`, and read tables and aggregates with
    :meth:`compute`. The numbers are bit-identical to one pass over all frames.

    The state per episode is the exact sums and counts of the errors, plus the
    eligible F* predictions (one float32 per eligible frame -- the exact median
    needs them; eligible frames are the short pre-contact phase). It pickles to
    a compact versioned byte string.

    Args:
        deformation_scale: optional (3,) per-channel divisor of the deformation error.
        contact_threshold: contact threshold (N) for the pre-contact F* eligibility
            derived from ``fz``.

    Example:
        >>> acc = MetricsAccumulator()
        >>> for chunk in chunks:  # doctest: +SKIP
        ...     acc.update(chunk.episode, wrench_pred=chunk.pred, wrench_target=chunk.target)
        >>> acc.compute().wrench_mae  # doctest: +SKIP
    """

    def __init__(self, *, deformation_scale: Any = None, contact_threshold: float = 0.2) -> None:
        self._state = _core.MetricsState(
            deformation_scale=deformation_scale, contact_threshold=contact_threshold
        )

    def update(
        self,
        episode_index: Any,
        *,
        wrench_pred: Any = None,
        wrench_target: Any = None,
        mask: Any = None,
        deformation_pred: Any = None,
        deformation_target: Any = None,
        fstar_pred: Any = None,
        fstar_reference: Any = None,
        eligible: Any = None,
        fz: Any = None,
        frame_index: Any = None,
    ) -> None:
        """Fold in one chunk of frames. On error the state is unchanged.

        Args:
            episode_index: (N,) int64 episode id per frame.
            wrench_pred, wrench_target: optional (N, 6) wrench prediction and target.
            mask: optional (N,) bool frame mask for the wrench and deformation metrics.
            deformation_pred, deformation_target: optional (N, gh, gw, 3) or (N, G, 3).
            fstar_pred, fstar_reference: optional (N,) per-frame F* prediction and
                reference (NaN = none).
            eligible: optional (N,) bool eligible F* frames (exclusive with ``fz``).
            fz: optional (N,) measured normal force: eligible = frames before the
                episode's contact onset (tracked across chunks). With neither,
                every frame is eligible.
            frame_index: optional (N,) int64 position of each frame within its
                episode (e.g. the dataset's ``frame_index``; distinct per
                episode, increasing in time). With it, frames may come in any
                order and shards may hold any subset of an episode's frames
                (strided, round-robin) and be merged in any order: the result
                equals one pass bit for bit. Without it, an episode's frames
                must arrive in time order, and merging shards that share an
                episode whose F* eligibility would depend on the merge order is
                an :class:`InvalidInputError`. Give it for all F* chunks of an
                episode or for none.
        """
        self._state.update(
            episode_index,
            wrench_pred=wrench_pred,
            wrench_target=wrench_target,
            mask=mask,
            deformation_pred=deformation_pred,
            deformation_target=deformation_target,
            fstar_pred=fstar_pred,
            fstar_reference=fstar_reference,
            eligible=eligible,
            fz=fz,
            frame_index=frame_index,
        )

    def merge(self, other: MetricsAccumulator) -> MetricsAccumulator:
        """Fold in another accumulator (a shard) with the same settings.

        The result does not depend on the merge order. An episode present in
        both is combined exactly: sums and counts add (an overflowing count is
        an error); its F* frames are combined by position when ``frame_index``
        was given, and otherwise only when the order cannot matter (else
        :class:`InvalidInputError` asks for ``frame_index``). ``acc.merge(acc)``
        merges a snapshot of ``acc``; it is safe to call from several threads.

        Args:
            other: the accumulator to add (unchanged).

        Returns:
            ``self``, for chaining.
        """
        if not isinstance(other, MetricsAccumulator):
            raise InvalidInputError(
                f"other: expected a MetricsAccumulator, found {type(other).__name__}"
            )
        self._state.merge(other._state)
        return self

    def compute(self) -> MetricsResult:
        """Per-episode tables and aggregates of everything seen so far.

        Returns:
            A :class:`MetricsResult`.
        """
        return self._state.compute()

    def copy(self) -> MetricsAccumulator:
        """An independent copy.

        Returns:
            A new accumulator with the same state.
        """
        new = MetricsAccumulator.__new__(MetricsAccumulator)
        new._state = self._state.copy()
        return new

    def __len__(self) -> int:
        return len(self._state)

    def __getstate__(self) -> dict[str, bytes]:
        return {"state": bytes(self._state.to_bytes())}

    def __setstate__(self, state: dict[str, bytes]) -> None:
        self._state = _core.MetricsState.from_bytes(state["state"])

    def __repr__(self) -> str:
        scale, threshold = self._state.config()
        return (
            f"MetricsAccumulator(episodes={len(self)}, deformation_scale={scale}, "
            f"contact_threshold={threshold:.6g})"
        )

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
from collections.abc import Mapping
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import TYPE_CHECKING, Any

import numpy as np

from zerotouch import _core
from zerotouch.errors import InvalidInputError

if TYPE_CHECKING:
    import pandas as pd  # type: ignore[import-untyped]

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

WRENCH_COMPONENTS: tuple[str, ...] = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
"""Wrench component names in SPEC order (N for forces, N m for moments)."""


@dataclass(frozen=True)
class EpisodeTable:
    """Per-episode errors of one metric, episodes in ascending id order.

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
    """

    metric: str
    episode: np.ndarray
    values: dict[str, np.ndarray]
    frames: np.ndarray
    dropped: np.ndarray

    def __len__(self) -> int:
        return int(self.episode.shape[0])

    @property
    def n_dropped(self) -> int:
        """Number of dropped episodes (see ``dropped``)."""
        return int(self.dropped.shape[0])

    def to_pandas(self) -> pd.DataFrame:
        """The table as a DataFrame indexed by ``episode`` (needs pandas).

        Returns:
            One row per episode, the value columns plus ``frames``;
            ``df.attrs["dropped"]`` lists the dropped episode ids.
        """
        import pandas as pd

        df = pd.DataFrame(dict(self.values), index=pd.Index(self.episode, name="episode"))
        df["frames"] = self.frames
        df.attrs["dropped"] = self.dropped.tolist()
        return df


def _wrench_table(d: Mapping[str, Any]) -> EpisodeTable:
    mae = d["mae"]
    return EpisodeTable(
        "wrench",
        d["episode"],
        {name: mae[:, i] for i, name in enumerate(WRENCH_COMPONENTS)},
        d["frames"],
        d["dropped"],
    )


def _deformation_table(d: Mapping[str, Any]) -> EpisodeTable:
    return EpisodeTable("deformation", d["episode"], {"mae": d["mae"]}, d["frames"], d["dropped"])


def _fstar_table(d: Mapping[str, Any]) -> EpisodeTable:
    signed = d["signed_error"]
    has_ref = np.isfinite(d["reference"])
    dropped = d["episode"][has_ref & (d["frames"] == 0)]
    return EpisodeTable(
        "fstar",
        d["episode"],
        {
            "prediction": d["prediction"],
            "reference": d["reference"],
            "abs_error": np.abs(signed),
            "signed_error": signed,
        },
        d["frames"],
        dropped,
    )


def _fstar_summary(d: Mapping[str, Any]) -> dict[str, float | int]:
    return {"mae": float(d["mae"]), "signed": float(d["signed"]), "episodes": int(d["episodes"])}


def _fstar_core(
    pred_fstar: Any, reference: Any, episode_index: Any, eligible: Any, fz: Any, threshold: float
) -> Mapping[str, Any]:
    return _core.fstar_table(  # type: ignore[no-any-return]
        pred_fstar, reference, episode_index, eligible=eligible, fz=fz, contact_threshold=threshold
    )["fstar"]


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
    return _wrench_table(_core.wrench_table(pred, target, episode_index, mask=mask)["wrench"])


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
    d = _core.wrench_table(pred, target, episode_index, mask=mask)["wrench"]
    return {name: float(v) for name, v in zip(WRENCH_COMPONENTS, d["aggregate"], strict=True)}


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
    d = _core.deformation_table(pred, target, episode_index, scale=scale, mask=mask)
    return _deformation_table(d["deformation"])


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
    d = _core.deformation_table(pred, target, episode_index, scale=scale, mask=mask)
    return float(d["deformation"]["aggregate"])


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
    d = _fstar_core(pred_fstar, reference, episode_index, eligible, fz, contact_threshold)
    return _fstar_table(d)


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
    d = _fstar_core(pred_fstar, reference, episode_index, eligible, fz, contact_threshold)
    return _fstar_summary(d)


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


AGGREGATES: tuple[str, ...] = (*WRENCH_COMPONENTS, "deformation", "fstar_mae", "fstar_signed")
"""Names of the aggregates of a :class:`MetricsResult` (``aggregates()`` keys)."""


@dataclass(frozen=True)
class MetricsResult:
    """Per-episode tables and aggregates of one set of episodes (e.g. a split).

    Attributes:
        episodes: (E,) int64 ids of every episode seen.
        wrench: per-episode wrench table, or None if no wrench was given.
        deformation: per-episode deformation table, or None.
        fstar: per-episode F* table, or None.
        wrench_mae: ``{"Fx": .., ..., "Mz": ..}``, or None.
        deformation_mae: float, or None.
        fstar_errors: ``{"mae": .., "signed": .., "episodes": n}``, or None.
    """

    episodes: np.ndarray
    wrench: EpisodeTable | None = None
    deformation: EpisodeTable | None = None
    fstar: EpisodeTable | None = None
    wrench_mae: dict[str, float] | None = None
    deformation_mae: float | None = None
    fstar_errors: dict[str, float | int] | None = field(default=None)

    @property
    def n_episodes(self) -> int:
        """Number of episodes seen."""
        return int(self.episodes.shape[0])

    def aggregates(self) -> dict[str, float]:
        """Every available aggregate by name (see :data:`AGGREGATES`).

        Returns:
            ``Fx`` ... ``Mz``, ``deformation``, ``fstar_mae``, ``fstar_signed``
            (only those whose inputs were given).
        """
        out: dict[str, float] = {}
        if self.wrench_mae is not None:
            out.update(self.wrench_mae)
        if self.deformation_mae is not None:
            out["deformation"] = self.deformation_mae
        if self.fstar_errors is not None:
            out["fstar_mae"] = float(self.fstar_errors["mae"])
            out["fstar_signed"] = float(self.fstar_errors["signed"])
        return out

    def per_episode(self, name: str) -> np.ndarray:
        """The per-episode values behind aggregate ``name`` (NaN = not counted).

        Args:
            name: one of :data:`AGGREGATES`.

        Returns:
            (E,) float64 values whose NaN-dropping mean is the aggregate.

        Raises:
            KeyError: unknown name or metric not computed.
        """
        if name in WRENCH_COMPONENTS and self.wrench is not None:
            return self.wrench.values[name]
        if name == "deformation" and self.deformation is not None:
            return self.deformation.values["mae"]
        if name == "fstar_mae" and self.fstar is not None:
            return self.fstar.values["abs_error"]
        if name == "fstar_signed" and self.fstar is not None:
            return self.fstar.values["signed_error"]
        raise KeyError(f"no per-episode values for {name!r} (available: {list(self.aggregates())})")

    def intervals(
        self, *, n_resamples: int = 2000, confidence: float = 0.95, seed: int = 0
    ) -> dict[str, tuple[float, float]]:
        """Episode-level bootstrap interval (:func:`bootstrap_ci`) of every aggregate.

        Args:
            n_resamples: bootstrap resamples.
            confidence: interval coverage.
            seed: resampling seed (the same for every aggregate).

        Returns:
            aggregate name -> ``(low, high)``.
        """
        return {
            name: bootstrap_ci(
                self.per_episode(name), n_resamples=n_resamples, confidence=confidence, seed=seed
            )
            for name in self.aggregates()
        }


def _result(d: Mapping[str, Any]) -> MetricsResult:
    w, df, fs = d["wrench"], d["deformation"], d["fstar"]
    return MetricsResult(
        episodes=d["episodes"],
        wrench=None if w is None else _wrench_table(w),
        deformation=None if df is None else _deformation_table(df),
        fstar=None if fs is None else _fstar_table(fs),
        wrench_mae=None
        if w is None
        else {n: float(v) for n, v in zip(WRENCH_COMPONENTS, w["aggregate"], strict=True)},
        deformation_mae=None if df is None else float(df["aggregate"]),
        fstar_errors=None if fs is None else _fstar_summary(fs),
    )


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
        return _result(self._state.compute())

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

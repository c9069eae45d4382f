"""F* labels: the desired grasp-compression force of each recorded episode.

The rule (SPEC section 3, after the paper's section III): for every successful
trial, find the first contact frame (``onset``), the first frame after it from
which the gripper stays still for ``stable_frames`` frames (``closure_end``), and
take the median normal force over the following window in which the gripper
stays where it stopped and contact is kept. Compression is negative, so a
stronger grasp has a more negative F*.

Per episode, with ``contact[t] = fz[t] <= -contact_threshold`` (or a given mask):

1. ``success`` false -> ineligible, reason ``"unsuccessful"``.
2. ``onset`` = first contact frame; none -> ``"no_contact"``.
3. ``closure_end`` = first ``t >= onset`` with
   ``max(|gripper[t:t+stable_frames+1] - gripper[t]|) <= stable_tol``, where
   ``t + stable_frames`` must be a frame of the episode; none -> ``"never_settled"``.
4. ``settle_start = closure_end + settle_delay``; ``settle_end`` = first
   ``u >= settle_start`` with ``|gripper[u] - gripper[closure_end]| > stable_tol``
   or no contact at ``u``; if there is none, the episode length.
   ``settle_end - settle_start < min_frames`` -> ``"window_too_short"``.
5. ``F* = median(fz[settle_start:settle_end])`` (numpy's median).

Decisions beyond SPEC (documented here and in the docstrings):

- When ``settle_start`` is at or beyond the episode end, ``settle_end`` is the
  episode length (so ``settle_end - settle_start <= 0``) and the reason is
  ``"window_too_short"``; an empty window never yields a label, even with
  ``min_frames=0``.
- ``success`` as a mapping must have an entry for every episode in
  ``episode_index`` (a missing id is an error naming ``success``); entries for
  other ids are ignored, so one mapping can serve every split of a dataset.
- Non-finite ``fz`` or ``gripper`` values are an error naming the argument and
  the first offending index.
- Comparisons happen in float32 (inputs are converted to float32), as numpy
  does for float32 arrays compared with Python floats.

The computation runs in Rust, episodes in parallel, with the GIL released.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from zerotouch import _core
from zerotouch.errors import InvalidInputError

if TYPE_CHECKING:
    import pandas  # type: ignore[import-untyped]

__all__ = ["FstarLabels", "extract_fstar", "precontact_mask", "REASONS"]

#: The possible values of :attr:`FstarLabels.reason` ("" = eligible).
REASONS: tuple[str, ...] = (
    "",
    "unsuccessful",
    "no_contact",
    "never_settled",
    "window_too_short",
)

_INDEX_FIELDS = ("onset", "closure_end", "settle_start", "settle_end")


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


@dataclass(frozen=True, repr=False, eq=False)
class FstarLabels:
    """Per-episode F* labels, one entry per episode in ascending id order.

    The arrays are read-only.

    Attributes:
        episode: (E,) int64 episode ids, ascending.
        fstar: (E,) float32 settled compression force F* in N (negative =
            compression), NaN where the episode is ineligible.
        eligible: (E,) bool, true where the episode has a label.
        onset: (E,) int64 first contact frame (offset within the episode), -1
            where undefined.
        closure_end: (E,) int64 frame where the gripper stopped closing, -1
            where undefined.
        settle_start: (E,) int64 first frame of the settling window
            (``closure_end + settle_delay``; may lie beyond the episode end),
            -1 where undefined.
        settle_end: (E,) int64 exclusive end of the settling window, -1 where
            undefined.
        reason: one string per episode: "" if eligible, else "unsuccessful",
            "no_contact", "never_settled" or "window_too_short".
    """

    episode: npt.NDArray[np.int64]
    fstar: npt.NDArray[np.float32]
    eligible: npt.NDArray[np.bool_]
    onset: npt.NDArray[np.int64]
    closure_end: npt.NDArray[np.int64]
    settle_start: npt.NDArray[np.int64]
    settle_end: npt.NDArray[np.int64]
    reason: list[str]

    def __len__(self) -> int:
        return int(self.episode.shape[0])

    def __repr__(self) -> str:
        n = len(self)
        counts: dict[str, int] = {}
        for r in self.reason:
            if r:
                counts[r] = counts.get(r, 0) + 1
        eligible = int(self.eligible.sum())
        parts = [f"{n} episodes", f"{eligible} eligible"]
        parts += [f"{k}={v}" for k, v in sorted(counts.items())]
        if eligible:
            f = self.fstar[self.eligible]
            parts.append(f"F* median {float(np.median(f)):.3f} N [{float(f.min()):.3f}, {float(f.max()):.3f}]")
        return f"FstarLabels({', '.join(parts)})"

    def per_frame(self, episode_index: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """Broadcast each episode's F* to its frames.

        The result is the ``reference`` argument of
        :func:`zerotouch.metrics.fstar_errors`.

        Args:
            episode_index: (N,) episode id per frame; every id must be one of
                :attr:`episode`.

        Returns:
            (N,) float32: the F* of each frame's episode, NaN where that episode is
            ineligible.

        Raises:
            InvalidInputError: ``episode_index`` is not 1-d integer, or holds an id
                these labels do not have.
        """
        ids = _episode_ids(episode_index)
        pos = np.minimum(np.searchsorted(self.episode, ids), len(self) - 1)
        known = self.episode[pos] == ids
        if not known.all():
            i = int(np.flatnonzero(~known)[0])
            raise InvalidInputError(
                f"episode_index: expected ids of the labelled episodes, found episode {int(ids[i])} at index {i}"
            )
        return self.fstar[pos]

    def to_dict(self) -> dict[str, Any]:
        """The labels as a dict of per-episode arrays (and the ``reason`` list).

        Returns:
            {"episode", "fstar", "eligible", "onset", "closure_end",
            "settle_start", "settle_end", "reason"} -> values.
        """
        return {
            "episode": self.episode,
            "fstar": self.fstar,
            "eligible": self.eligible,
            **{k: getattr(self, k) for k in _INDEX_FIELDS},
            "reason": list(self.reason),
        }

    def to_pandas(self) -> pandas.DataFrame:
        """The labels as a pandas DataFrame indexed by episode id (needs pandas).

        Returns:
            DataFrame with columns fstar, eligible, onset, closure_end,
            settle_start, settle_end, reason; index ``episode``.
        """
        import pandas as pd

        data = self.to_dict()
        episode = data.pop("episode")
        return pd.DataFrame(data, index=pd.Index(episode, name="episode"))


def _episode_ids(episode_index: npt.ArrayLike) -> npt.NDArray[np.int64]:
    ids = np.asarray(episode_index)
    if ids.ndim != 1:
        raise InvalidInputError(f"episode_index: expected a 1-d array, found shape {ids.shape}")
    if ids.size and ids.dtype.kind not in "biu":
        raise InvalidInputError(f"episode_index: expected an integer array, found dtype {ids.dtype}")
    return ids.astype(np.int64, copy=False)


def extract_fstar(
    fz: npt.ArrayLike,
    gripper: npt.ArrayLike,
    episode_index: npt.ArrayLike,
    *,
    success: npt.ArrayLike | Mapping[int, bool] | None = None,
    contact_threshold: float = 0.2,
    stable_tol: float = 1e-3,
    stable_frames: int = 5,
    settle_delay: int = 0,
    min_frames: int = 5,
    contact: npt.ArrayLike | None = None,
) -> FstarLabels:
    """Extract the F* label of every episode (SPEC section 3).

    Args:
        fz: (N,) normal force per frame in N (compression negative); finite.
        gripper: (N,) or (N, 1) gripper position per frame (any units; finite).
        episode_index: (N,) int episode id per frame. Frames of one episode are in
            time order; episodes may be interleaved or unsorted.
        success: trial outcome: None (every trial succeeded), a per-frame (N,)
            bool array that is constant within each episode, or a mapping
            episode id -> bool with an entry for every episode (other ids are
            ignored).
        contact_threshold: contact is ``fz <= -contact_threshold`` (N, >= 0).
        stable_tol: largest gripper motion counted as stationary (>= 0).
        stable_frames: frames after ``t`` over which the gripper must stay within
            ``stable_tol`` of ``gripper[t]`` for ``t`` to be ``closure_end`` (>= 0).
        settle_delay: frames skipped after ``closure_end`` (>= 0).
        min_frames: shortest settling window that gives a label (>= 0; an empty
            window never does).
        contact: optional (N,) bool contact mask used instead of the
            ``contact_threshold`` test.

    Returns:
        FstarLabels, one entry per episode in ascending id order.

    Raises:
        InvalidInputError: empty input, mismatched lengths, wrong rank,
            non-finite ``fz``/``gripper``, ``success`` not constant within an
            episode or missing an episode, or an invalid parameter. The message
            names the argument and gives expected versus found.
    """
    (episode, fstar, eligible, onset, closure_end, settle_start, settle_end, reason) = _core.extract_fstar(
        fz,
        gripper,
        episode_index,
        success=success,
        contact=contact,
        contact_threshold=contact_threshold,
        stable_tol=stable_tol,
        stable_frames=stable_frames,
        settle_delay=settle_delay,
        min_frames=min_frames,
    )
    return FstarLabels(
        episode=_readonly(episode),
        fstar=_readonly(fstar),
        eligible=_readonly(eligible),
        onset=_readonly(onset),
        closure_end=_readonly(closure_end),
        settle_start=_readonly(settle_start),
        settle_end=_readonly(settle_end),
        reason=reason,
    )


def precontact_mask(
    fz: npt.ArrayLike,
    episode_index: npt.ArrayLike,
    *,
    contact_threshold: float = 0.2,
    contact: npt.ArrayLike | None = None,
) -> npt.NDArray[np.bool_]:
    """Frames eligible to supervise and evaluate the F* head (SPEC section 3).

    Args:
        fz: (N,) normal force per frame in N (compression negative); finite.
        episode_index: (N,) int episode id per frame (frames of an episode in time
            order; episodes may be interleaved).
        contact_threshold: contact is ``fz <= -contact_threshold`` (N, >= 0).
        contact: optional (N,) bool contact mask used instead of the threshold
            test (``fz`` is then only checked for length).

    Returns:
        (N,) bool: true for every frame strictly before its episode's first
        contact frame, and for every frame of an episode without contact.

    Raises:
        InvalidInputError: empty input, mismatched lengths, wrong rank, non-finite
            ``fz`` or an invalid ``contact_threshold``.
    """
    return _core.precontact_mask(fz, episode_index, contact_threshold=contact_threshold, contact=contact)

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

import numpy as np
import numpy.typing as npt

from zerotouch import _core

__all__ = ["FstarLabels", "extract_fstar", "precontact_mask", "REASONS"]

#: The possible values of :attr:`FstarLabels.reason` ("" = eligible), from the core.
REASONS: tuple[str, ...] = _core.FSTAR_REASONS

FstarLabels = _core.FstarLabels
"""Per-episode F* labels (a frozen class of the core), one entry per episode in
ascending id order; the arrays are read-only.

Attributes:
    episode: (E,) int64 episode ids, ascending.
    fstar: (E,) float32 settled compression force F* in N (negative =
        compression), NaN where the episode is ineligible.
    eligible: (E,) bool, true where the episode has a label.
    onset, closure_end, settle_start, settle_end: (E,) int64 frame offsets
        within the episode (``settle_start`` may lie beyond the episode end;
        ``settle_end`` is exclusive), -1 where undefined.
    reason: one string per episode: "" if eligible, else one of :data:`REASONS`.

Methods: ``len(labels)``, ``per_frame(episode_index)`` (each frame's episode
F*, NaN where ineligible: the ``reference`` of
:func:`zerotouch.metrics.fstar_errors`), ``to_dict()``, ``to_pandas()``; it
pickles.
"""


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
    return _core.extract_fstar(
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

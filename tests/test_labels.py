"""F* labels (SPEC section 3) against an independent loop-based numpy reference."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import zerotouch
from zerotouch.labels import FstarLabels, extract_fstar, precontact_mask
from zerotouch.synthetic import generate_episodes

# --------------------------------------------------------------------------------------
# Reference: SPEC section 3 transcribed literally, one episode at a time, with loops.
# --------------------------------------------------------------------------------------


def reference_episode(fz, g, contact, success, *, stable_tol, stable_frames, settle_delay, min_frames):
    """Returns (fstar, onset, closure_end, settle_start, settle_end, reason)."""
    nan = float("nan")
    if not success:
        return nan, -1, -1, -1, -1, "unsuccessful"
    n = len(fz)
    onset = -1
    for t in range(n):
        if contact[t]:
            onset = t
            break
    if onset < 0:
        return nan, -1, -1, -1, -1, "no_contact"
    tol = np.float32(stable_tol)
    closure_end = -1
    for t in range(onset, n):
        if t + stable_frames > n - 1:
            break
        worst = max(abs(g[u] - g[t]) for u in range(t, t + stable_frames + 1))
        if worst <= tol:
            closure_end = t
            break
    if closure_end < 0:
        return nan, onset, -1, -1, -1, "never_settled"
    settle_start = closure_end + settle_delay
    settle_end = n
    for u in range(settle_start, n):
        if abs(g[u] - g[closure_end]) > tol or not contact[u]:
            settle_end = u
            break
    # An empty window never yields a label (the package's documented choice).
    if settle_end - settle_start < max(min_frames, 1):
        return nan, onset, closure_end, settle_start, settle_end, "window_too_short"
    fstar = float(np.median(fz[settle_start:settle_end]))
    return fstar, onset, closure_end, settle_start, settle_end, ""


def reference(
    fz,
    gripper,
    episode_index,
    *,
    success=None,
    contact=None,
    contact_threshold=0.2,
    stable_tol=1e-3,
    stable_frames=5,
    settle_delay=0,
    min_frames=5,
):
    fz = np.asarray(fz, dtype=np.float32)
    gripper = np.asarray(gripper, dtype=np.float32).reshape(-1)
    episode_index = np.asarray(episode_index, dtype=np.int64)
    if contact is None:
        contact = fz <= -contact_threshold
    rows = []
    for ep in sorted(set(episode_index.tolist())):
        idx = np.flatnonzero(episode_index == ep)
        if success is None:
            ok = True
        elif isinstance(success, dict):
            ok = bool(success[ep])
        else:
            ok = bool(np.asarray(success)[idx[0]])
        rows.append(
            (ep,)
            + reference_episode(
                fz[idx],
                gripper[idx],
                np.asarray(contact)[idx],
                ok,
                stable_tol=stable_tol,
                stable_frames=stable_frames,
                settle_delay=settle_delay,
                min_frames=min_frames,
            )
        )
    return rows


def assert_matches(labels: FstarLabels, rows) -> None:
    assert len(labels) == len(rows)
    for i, (ep, fstar, onset, ce, ss, se, reason) in enumerate(rows):
        assert labels.episode[i] == ep
        assert labels.reason[i] == reason, (ep, labels.reason[i], reason)
        assert labels.eligible[i] == (reason == "")
        assert (labels.onset[i], labels.closure_end[i], labels.settle_start[i], labels.settle_end[i]) == (
            onset,
            ce,
            ss,
            se,
        ), ep
        if math.isnan(fstar):
            assert math.isnan(labels.fstar[i])
        else:
            # numpy's float32 median and the package's agree to the last bit.
            assert labels.fstar[i] == np.float32(fstar), (ep, labels.fstar[i], fstar)


def episode(hold, *, approach=3, closing=(0.1, 0.2, 0.3), closing_fz=(-0.5, -1.0, -2.0), release=True):
    """An episode: `approach` still frames with no force, closing frames, the hold
    (gripper still at 0.35, forces `hold`), then two release frames."""
    fz = [0.0] * approach + list(closing_fz) + list(hold)
    g = [0.0] * approach + list(closing) + [0.35] * len(hold)
    if release:
        fz += [-1.0, 0.0]
        g += [0.2, 0.0]
    return np.array(fz, np.float32), np.array(g, np.float32)


def labels_of(fz, g, **kwargs):
    return extract_fstar(fz, g, np.zeros(len(fz), np.int64), **kwargs)


# --------------------------------------------------------------------------------------
# Hand-computed cases.
# --------------------------------------------------------------------------------------


def test_eligible_episode_hand_computed():
    fz, g = episode([-3.0, -2.5, -2.2, -2.0, -2.1, -2.0])
    lab = labels_of(fz, g)
    assert lab.reason == [""]
    assert lab.eligible.tolist() == [True]
    assert (lab.onset[0], lab.closure_end[0], lab.settle_start[0], lab.settle_end[0]) == (3, 6, 6, 12)
    # Sorted window: -3, -2.5, -2.2, -2.1, -2.0, -2.0 -> mean of -2.2 and -2.1.
    assert lab.fstar[0] == np.float32(np.median(np.float32([-2.2, -2.1])))
    assert lab.fstar.dtype == np.float32


def test_reason_unsuccessful():
    fz, g = episode([-2.0] * 8)
    lab = labels_of(fz, g, success=np.zeros(len(fz), bool))
    assert lab.reason == ["unsuccessful"]
    assert np.isnan(lab.fstar[0])
    assert lab.onset[0] == -1 and lab.settle_end[0] == -1


def test_reason_no_contact():
    fz = np.array([0.0, -0.1, -0.19, 0.3, -0.15], np.float32)
    lab = labels_of(fz, np.zeros(5, np.float32))
    assert lab.reason == ["no_contact"]
    assert lab.onset[0] == -1


def test_contact_threshold_is_inclusive():
    fz = np.full(8, -0.2, np.float32)
    lab = labels_of(fz, np.zeros(8, np.float32))
    assert lab.reason == [""] and lab.onset[0] == 0 and lab.fstar[0] == np.float32(-0.2)


def test_reason_never_settled():
    # Five still frames at the end: t + stable_frames never lands inside the episode.
    fz, g = episode([-2.0] * 5, release=False)
    lab = labels_of(fz, g)
    assert lab.reason == ["never_settled"]
    assert (lab.onset[0], lab.closure_end[0], lab.settle_start[0]) == (3, -1, -1)
    # Six still frames: t + 5 is the last frame, closure_end exists.
    fz, g = episode([-2.0] * 6, release=False)
    lab = labels_of(fz, g)
    assert (lab.closure_end[0], lab.settle_start[0], lab.settle_end[0]) == (6, 6, 12)
    assert lab.reason == [""]


def test_gripper_creeping_never_settles():
    # The gripper keeps moving by 2 * stable_tol per frame after contact.
    n = 30
    g = np.arange(n, dtype=np.float32) * 2e-3
    fz = np.full(n, -1.0, np.float32)
    assert labels_of(fz, g).reason == ["never_settled"]


def test_reason_window_too_short_contact_lost():
    fz, g = episode([-2.0] * 8)
    fz[3 + 3 + 4] = -0.1  # contact lost 4 frames into the hold
    lab = labels_of(fz, g)
    assert lab.reason == ["window_too_short"]
    assert (lab.closure_end[0], lab.settle_start[0], lab.settle_end[0]) == (6, 6, 10)
    assert np.isnan(lab.fstar[0])


def test_window_exactly_min_frames():
    fz, g = episode([-2.0, -3.0, -4.0, -5.0, -6.0, -7.0, -8.0, -0.1])
    lab = labels_of(fz, g, min_frames=7)
    assert (lab.settle_start[0], lab.settle_end[0]) == (6, 13)
    assert lab.reason == [""] and lab.fstar[0] == np.float32(-5.0)
    assert labels_of(fz, g, min_frames=8).reason == ["window_too_short"]


def test_median_of_even_count():
    fz, g = episode([-1.0, -4.0, -2.0, -3.0, -0.5, -0.5, -0.1])
    # closure_end = 6; contact is lost at frame 12: window [-1, -4, -2, -3, -0.5, -0.5].
    lab = labels_of(fz, g)
    window = fz[lab.settle_start[0] : lab.settle_end[0]]
    assert window.size % 2 == 0
    assert lab.fstar[0] == np.median(window)
    assert lab.fstar[0] == np.float32((-2.0 + -1.0) / 2)


def test_settle_delay_pushes_past_the_end():
    fz, g = episode([-2.0] * 6)
    n = len(fz)
    lab = labels_of(fz, g, settle_delay=100)
    assert lab.reason == ["window_too_short"]
    assert lab.settle_start[0] == 106 and lab.settle_end[0] == n
    # settle_delay landing exactly on the end: empty window.
    lab = labels_of(fz, g, settle_delay=n - 6, min_frames=0)
    assert lab.settle_start[0] == n and lab.settle_end[0] == n and lab.reason == ["window_too_short"]
    lab = labels_of(fz, g, settle_delay=1)
    assert (lab.settle_start[0], lab.settle_end[0]) == (7, 12) and lab.reason == [""]
    assert labels_of(fz, g, settle_delay=2).reason == ["window_too_short"]


def test_settle_window_ends_when_gripper_moves():
    fz, g = episode([-2.0] * 10)
    g[12] += 2e-3  # the gripper slips mid-hold
    lab = labels_of(fz, g)
    assert lab.settle_end[0] == 12


def test_stable_frames_zero_settles_at_onset():
    fz, g = episode([-2.0] * 6)
    lab = labels_of(fz, g, stable_frames=0)
    assert lab.closure_end[0] == lab.onset[0] == 3
    # gripper[3] = 0.1 but gripper[4] = 0.2: the window is one frame long.
    assert lab.settle_end[0] == 4
    assert lab.reason == ["window_too_short"]
    assert labels_of(fz, g, stable_frames=0, min_frames=1).fstar[0] == np.float32(-0.5)


def test_given_contact_mask_overrides_threshold():
    fz, g = episode([-2.0] * 8)
    contact = np.zeros(len(fz), bool)
    contact[7:12] = True
    lab = labels_of(fz, g, contact=contact)
    assert (lab.onset[0], lab.closure_end[0], lab.settle_end[0]) == (7, 7, 12)
    pre = precontact_mask(fz, np.zeros(len(fz), np.int64), contact=contact)
    assert pre.tolist() == [True] * 7 + [False] * (len(fz) - 7)


def test_success_per_frame_and_mapping():
    fz_a, g_a = episode([-2.0] * 6)
    fz_b, g_b = episode([-4.0] * 6)
    fz = np.concatenate([fz_a, fz_b])
    g = np.concatenate([g_a, g_b])
    ids = np.repeat([7, 3], len(fz_a))
    frames = np.repeat([True, False], len(fz_a))
    lab = extract_fstar(fz, g, ids, success=frames)
    assert lab.episode.tolist() == [3, 7]
    assert lab.reason == ["unsuccessful", ""]
    lab = extract_fstar(fz, g, ids, success={3: True, 7: False, 99: True})
    assert lab.reason == ["", "unsuccessful"]
    assert lab.fstar[0] == np.float32(-4.0)
    lab = extract_fstar(fz, g, ids, success={np.int64(3): np.bool_(True), 7: True})
    assert lab.eligible.tolist() == [True, True]


def test_precontact_mask_hand_computed():
    fz = np.array([0.0, -0.3, 0.0, 0.0, -0.1, -0.5, 0.0, 0.0], np.float32)
    ids = np.array([1, 1, 2, 2, 2, 2, 3, 1])
    pre = precontact_mask(fz, ids)
    assert pre.dtype == np.bool_ and pre.shape == (8,)
    assert pre.tolist() == [True, False, True, True, True, False, True, False]
    assert precontact_mask(fz, ids, contact_threshold=0.4).tolist() == [True] * 5 + [False, True, True]


def test_per_frame_broadcast_and_tables():
    fz_a, g_a = episode([-2.0] * 6)
    fz = np.concatenate([fz_a, fz_a, fz_a])
    g = np.concatenate([g_a, g_a, g_a])
    ids = np.repeat([5, 1, 9], len(fz_a))
    lab = extract_fstar(fz, g, ids, success={1: True, 5: False, 9: True})
    ref = lab.per_frame(ids)
    assert ref.dtype == np.float32 and ref.shape == fz.shape
    assert np.isnan(ref[ids == 5]).all() and (ref[ids != 5] == np.float32(-2.0)).all()
    with pytest.raises(zerotouch.InvalidInputError, match="episode_index.*episode 4"):
        lab.per_frame([1, 4])
    d = lab.to_dict()
    assert d["episode"].tolist() == [1, 5, 9] and d["reason"] == ["", "unsuccessful", ""]
    df = lab.to_pandas()
    assert df.index.name == "episode" and df.loc[5, "reason"] == "unsuccessful"
    assert "3 episodes" in repr(lab) and "unsuccessful=1" in repr(lab)
    assert not lab.fstar.flags.writeable
    with pytest.raises(AttributeError):
        lab.fstar = lab.fstar  # type: ignore[misc]


def test_module_is_reachable_from_package():
    assert zerotouch.labels.extract_fstar is extract_fstar
    assert "labels" in zerotouch.__all__ and "synthetic" in zerotouch.__all__


# --------------------------------------------------------------------------------------
# Against the reference on generated data.
# --------------------------------------------------------------------------------------


def random_episodes(rng, n_episodes, max_len=40):
    """Coarse random traces: gripper moving in steps or holding still, forces on a
    0.1 N grid (so ties, contact flips and every reason occur)."""
    fz, g, ids = [], [], []
    for ep in range(n_episodes):
        n = int(rng.integers(1, max_len))
        moves = rng.random(n) < rng.uniform(0.05, 0.6)
        g.append(np.cumsum(moves * rng.choice([5e-4, 2e-3, 0.01], n)).astype(np.float32))
        fz.append((rng.integers(-40, 4, n) / 10).astype(np.float32))
        ids.append(np.full(n, ep * 3 - 5))
    return np.concatenate(fz), np.concatenate(g), np.concatenate(ids)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(
    "params",
    [
        {},
        {"stable_frames": 0, "min_frames": 1},
        {"stable_frames": 2, "settle_delay": 3, "min_frames": 2},
        {"contact_threshold": 1.0, "stable_tol": 2e-3, "min_frames": 0},
    ],
)
def test_matches_reference_on_random_traces(seed, params):
    rng = np.random.default_rng(seed)
    fz, g, ids = random_episodes(rng, 60)
    success = rng.random(len(fz)) < 2  # all True, but passed through the per-frame path
    lab = extract_fstar(fz, g, ids, success=success, **params)
    assert_matches(lab, reference(fz, g, ids, **params))


def test_reference_covers_every_reason():
    rng = np.random.default_rng(0)
    fz, g, ids = random_episodes(rng, 300)
    reasons = {r[-1] for r in reference(fz, g, ids)}
    assert reasons == {"", "no_contact", "never_settled", "window_too_short"}


def test_matches_reference_on_synthetic_episodes():
    data = generate_episodes(40, seed=11, unsuccessful_fraction=0.2)
    lab = extract_fstar(data.fz, data.gripper, data.episode_index, success=data.success)
    assert_matches(lab, reference(data.fz, data.gripper, data.episode_index, success=data.success))
    success = dict(zip(data.episodes.episode.tolist(), data.episodes.success.tolist()))
    lab2 = extract_fstar(data.fz, data.gripper, data.episode_index, success=success)
    assert lab2.reason == lab.reason


# --------------------------------------------------------------------------------------
# Properties.
# --------------------------------------------------------------------------------------


def labels_equal(a: FstarLabels, b: FstarLabels) -> None:
    for name in ("episode", "eligible", "onset", "closure_end", "settle_start", "settle_end"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.fstar, b.fstar)  # NaN == NaN here
    assert a.reason == b.reason


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_episodes=st.integers(1, 12))
def test_permuting_episode_blocks_changes_nothing(seed, n_episodes):
    rng = np.random.default_rng(seed)
    fz, g, ids = random_episodes(rng, n_episodes)
    base = extract_fstar(fz, g, ids)
    order = rng.permutation(np.unique(ids))
    perm = np.concatenate([np.flatnonzero(ids == ep) for ep in order])
    labels_equal(base, extract_fstar(fz[perm], g[perm], ids[perm]))
    assert_matches(base, reference(fz, g, ids))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_episodes=st.integers(1, 12))
def test_interleaving_frames_changes_nothing(seed, n_episodes):
    rng = np.random.default_rng(seed)
    fz, g, ids = random_episodes(rng, n_episodes)
    base = extract_fstar(fz, g, ids)
    # A random interleaving that keeps each episode's frames in time order: shuffle
    # the per-frame owners, then give each slot its owner's next frame.
    queues = {ep: list(np.flatnonzero(ids == ep)) for ep in np.unique(ids)}
    order = [queues[ep].pop(0) for ep in rng.permutation(ids)]
    order = np.array(order)
    labels_equal(base, extract_fstar(fz[order], g[order], ids[order]))
    pre = precontact_mask(fz, ids)
    np.testing.assert_array_equal(precontact_mask(fz[order], ids[order]), pre[order])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_fortran_and_strided_input_give_the_same_answer(seed):
    rng = np.random.default_rng(seed)
    fz, g, ids = random_episodes(rng, 8)
    base = extract_fstar(fz, g, ids)
    # Strided views: every other element of a twice-as-long buffer.
    def strided(a):
        buf = np.zeros(2 * len(a), a.dtype)
        buf[::2] = a
        return buf[::2]

    labels_equal(base, extract_fstar(strided(fz), strided(g), strided(ids)))
    # Gripper as a Fortran-ordered (N, 1) column sliced out of an (N, 3) array.
    g_cols = np.asfortranarray(np.stack([g + 1, g, g - 1], axis=1))
    labels_equal(base, extract_fstar(fz, g_cols[:, 1:2], ids))
    np.testing.assert_array_equal(precontact_mask(strided(fz), strided(ids)), precontact_mask(fz, ids))
    # float64 and list input convert the same way.
    labels_equal(base, extract_fstar(fz.astype(np.float64), g.tolist(), ids.astype(np.int32)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_precontact_mask_matches_reference(seed):
    rng = np.random.default_rng(seed)
    fz, _, ids = random_episodes(rng, 10)
    want = np.zeros(len(fz), bool)
    for ep in np.unique(ids):
        idx = np.flatnonzero(ids == ep)
        for i in idx:
            if fz[i] <= np.float32(-0.2):
                break
            want[i] = True
    np.testing.assert_array_equal(precontact_mask(fz, ids), want)
    # Exactly the frames before onset, as the labels report it.
    lab = extract_fstar(fz, np.zeros_like(fz), ids)
    for ep, onset in zip(lab.episode, lab.onset):
        idx = np.flatnonzero(ids == ep)
        n_pre = len(idx) if onset < 0 else onset
        assert want[idx].sum() == n_pre


# --------------------------------------------------------------------------------------
# Errors.
# --------------------------------------------------------------------------------------

FZ, G = episode([-2.0] * 6)
IDS = np.zeros(len(FZ), np.int64)


def raises(match):
    return pytest.raises(zerotouch.InvalidInputError, match=match)


def test_error_length_mismatch():
    with raises(r"^gripper: expected length 14, found length 13"):
        extract_fstar(FZ, G[:-1], IDS)
    with raises(r"^episode_index: expected length 14.*found length 3"):
        extract_fstar(FZ, G, IDS[:3])
    with raises(r"^contact: expected length 14"):
        extract_fstar(FZ, G, IDS, contact=[True])
    with raises(r"^success: expected length 14"):
        extract_fstar(FZ, G, IDS, success=[True, False])
    with raises(r"^episode_index"):
        precontact_mask(FZ, IDS[:2])


def test_error_empty_input():
    with raises(r"^fz: expected at least one frame, found 0 frames"):
        extract_fstar([], [], [])
    with raises(r"^fz: expected at least one frame"):
        precontact_mask(np.zeros(0, np.float32), np.zeros(0, np.int64))


def test_error_non_finite():
    bad = FZ.copy()
    bad[4] = np.nan
    with raises(r"^fz: expected finite values, found NaN at index 4"):
        extract_fstar(bad, G, IDS)
    with raises(r"^fz: expected finite values.*index 4"):
        precontact_mask(bad, IDS)
    bad_g = G.copy()
    bad_g[7] = np.inf
    with raises(r"^gripper: expected finite values, found inf at index 7"):
        extract_fstar(FZ, bad_g, IDS)


def test_error_wrong_rank_and_dtype():
    with raises(r"^fz: expected a 1-d array, found shape \[14, 1\]"):
        extract_fstar(FZ[:, None], G, IDS)
    with raises(r"^gripper: expected shape \(N,\) or \(N, 1\), found shape \[14, 2\]"):
        extract_fstar(FZ, np.stack([G, G], 1), IDS)
    with raises(r"^episode_index: expected an integer array"):
        extract_fstar(FZ, G, IDS.astype(np.float64))
    with raises(r"^fz: expected a numeric array"):
        extract_fstar(np.array(["a"] * 14), G, IDS)
    with raises(r"^success: expected a 1-d array"):
        extract_fstar(FZ, G, IDS, success=np.ones((14, 1), bool))
    with raises(r"^contact: expected a boolean array"):
        extract_fstar(FZ, G, IDS, contact=np.ones(14))


def test_error_success_not_constant_or_missing():
    ids = np.repeat([0, 1], 7)
    flags = np.ones(14, bool)
    flags[9] = False
    with raises(r"^success: expected one value per episode \(constant within episode 1\)"):
        extract_fstar(FZ, G, ids, success=flags)
    with raises(r"^success: expected an entry for every episode id, found no entry for episode 1"):
        extract_fstar(FZ, G, ids, success={0: True})
    with raises(r"^success: expected boolean values"):
        extract_fstar(FZ, G, ids, success={0: True, 1: "yes"})
    with raises(r"^success: expected integer episode ids"):
        extract_fstar(FZ, G, ids, success={0.5: True, 1: True})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"stable_frames": -1}, r"^stable_frames: expected a non-negative integer, found -1"),
        ({"settle_delay": -3}, r"^settle_delay: expected a non-negative integer, found -3"),
        ({"min_frames": 2.5}, r"^min_frames: expected a non-negative integer, found 2.5"),
        ({"stable_frames": True}, r"^stable_frames: expected a non-negative integer, found True"),
        ({"contact_threshold": -0.1}, r"^contact_threshold: expected a finite number >= 0, found -0.1"),
        ({"contact_threshold": float("nan")}, r"^contact_threshold: expected a finite number >= 0, found NaN"),
        ({"stable_tol": float("inf")}, r"^stable_tol: expected a finite number >= 0, found inf"),
        ({"stable_tol": "x"}, r"^stable_tol: expected a finite number >= 0, found 'x'"),
    ],
)
def test_error_invalid_parameters(kwargs, match):
    with raises(match):
        extract_fstar(FZ, G, IDS, **kwargs)


def test_error_invalid_threshold_in_precontact_mask():
    with raises(r"^contact_threshold: expected a finite number >= 0"):
        precontact_mask(FZ, IDS, contact_threshold=-1.0)


def test_errors_are_value_errors():
    with pytest.raises(ValueError, match=re.escape("gripper")):
        extract_fstar(FZ, G[:3], IDS)


def test_threads_share_the_extension():
    """Calls from several threads (the GIL is released during labelling) give the
    same labels as one call."""
    from concurrent.futures import ThreadPoolExecutor

    data = generate_episodes(200, seed=4, unsuccessful_fraction=0.1)
    args = (data.fz, data.gripper, data.episode_index)
    base = extract_fstar(*args, success=data.success)
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda _: extract_fstar(*args, success=data.success), range(8)))
    for lab in results:
        labels_equal(base, lab)

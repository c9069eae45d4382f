"""zerotouch.metrics against independent numpy references (SPEC section 4)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import zerotouch
from zerotouch import metrics as m

COMPONENTS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


# ---------------------------------------------------------------- references
def ref_wrench(pred, target, ep, mask=None):
    """Loop over episodes: per-episode mean |err| per component, then mean."""
    rows, kept, dropped = [], [], []
    for e in np.unique(ep):
        sel = ep == e
        if mask is not None:
            sel = sel & mask
        if not sel.any():
            dropped.append(e)
            continue
        d = np.abs(pred[sel].astype(np.float64) - target[sel].astype(np.float64))
        rows.append(d.mean(axis=0))
        kept.append(e)
    return np.array(rows), np.array(kept), np.array(dropped, dtype=np.int64)


def ref_deformation(pred, target, ep, scale=None, mask=None):
    d = np.abs(pred.astype(np.float64) - target.astype(np.float64))
    if scale is not None:
        d = d / np.asarray(scale, dtype=np.float64)
    frame = d.reshape(d.shape[0], -1).mean(axis=1)
    vals = []
    for e in np.unique(ep):
        sel = ep == e
        if mask is not None:
            sel = sel & mask
        if sel.any():
            vals.append(frame[sel].mean())
    return float(np.mean(vals)) if vals else float("nan")


def ref_precontact(fz, ep, threshold=0.2):
    eligible = np.zeros(len(fz), dtype=bool)
    for e in np.unique(ep):
        idx = np.flatnonzero(ep == e)
        contact = fz[idx] <= -np.float32(threshold)
        onset = int(np.argmax(contact)) if contact.any() else len(idx)
        eligible[idx[:onset]] = True
    return eligible


def ref_fstar(pred, reference, ep, eligible=None):
    errs = []
    for e in np.unique(ep):
        sel = ep == e
        el = sel if eligible is None else sel & eligible
        r = reference[sel]
        r = r[~np.isnan(r)]
        if el.any() and r.size:
            est = np.median(pred[el].astype(np.float64))
            errs.append(est - float(r[0]))
    errs = np.array(errs)
    if errs.size == 0:
        return float("nan"), float("nan"), 0
    return float(np.abs(errs).mean()), float(errs.mean()), len(errs)


def make_data(seed, n_eps=6, max_len=20, shuffle=True):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, max_len, n_eps)
    ids = rng.choice(1000, n_eps, replace=False)
    ep = np.repeat(ids, lengths).astype(np.int64)
    ref = np.repeat(
        np.where(rng.random(n_eps) < 0.7, -rng.random(n_eps) * 5, np.nan), lengths
    ).astype(np.float32)
    if shuffle:  # interleave episodes while keeping each episode's time order
        order = np.argsort(rng.random(len(ep)), kind="stable")
        ep, ref = ep[order], ref[order]
    n = len(ep)
    return dict(
        ep=ep,
        ref=ref,
        wp=rng.normal(size=(n, 6)).astype(np.float32),
        wt=rng.normal(size=(n, 6)).astype(np.float32),
        dp=rng.normal(size=(n, 4, 5, 3)).astype(np.float32),
        dt=rng.normal(size=(n, 4, 5, 3)).astype(np.float32),
        fp=(rng.normal(size=n) - 3).astype(np.float32),
        fz=np.where(rng.random(n) < 0.3, -1.0, 0.0).astype(np.float32),
        rng=rng,
    )


# ---------------------------------------------------------------- wrench
def test_wrench_hand_computed() -> None:
    pred = np.array([[1, 0, 0, 0, 0, 0], [3, 0, 0, 0, 0, 0], [10, 0, 0, 0, 0, 2]], np.float32)
    target = np.zeros((3, 6), np.float32)
    ep = np.array([4, 4, 9])
    # Episode 4: Fx (1 + 3) / 2 = 2; episode 9: 10. Episode mean (2 + 10) / 2 = 6
    # (frame mean would be 14 / 3).
    out = m.wrench_mae(pred, target, ep)
    assert list(out) == list(COMPONENTS)
    assert out["Fx"] == 6.0 and out["Mz"] == 1.0 and out["Fy"] == 0.0
    assert all(isinstance(v, float) for v in out.values())


@pytest.mark.parametrize("seed", range(5))
def test_wrench_matches_reference(seed: int) -> None:
    d = make_data(seed)
    rows, kept, _ = ref_wrench(d["wp"], d["wt"], d["ep"])
    out = m.wrench_mae(d["wp"], d["wt"], d["ep"])
    np.testing.assert_allclose([out[c] for c in COMPONENTS], rows.mean(axis=0), rtol=1e-12)
    table = m.wrench_per_episode(d["wp"], d["wt"], d["ep"])
    np.testing.assert_array_equal(table.episode, np.sort(np.unique(d["ep"])))
    np.testing.assert_allclose(np.stack([table.values[c] for c in COMPONENTS], 1), rows, rtol=1e-12)
    np.testing.assert_array_equal(table.frames, np.unique(d["ep"], return_counts=True)[1])


def test_wrench_mask_drops_and_counts_episodes() -> None:
    d = make_data(3)
    ep = d["ep"]
    first = np.sort(np.unique(ep))[0]
    mask = (ep != first) & (d["rng"].random(len(ep)) < 0.7)
    rows, kept, dropped = ref_wrench(d["wp"], d["wt"], ep, mask)
    table = m.wrench_per_episode(d["wp"], d["wt"], ep, mask=mask)
    np.testing.assert_array_equal(table.episode, kept)
    np.testing.assert_array_equal(table.dropped, dropped)
    assert table.n_dropped == len(dropped) >= 1
    out = m.wrench_mae(d["wp"], d["wt"], ep, mask=mask)
    np.testing.assert_allclose(out["Fz"], rows[:, 2].mean(), rtol=1e-12)
    all_masked = m.wrench_mae(d["wp"], d["wt"], ep, mask=np.zeros(len(ep), bool))
    assert all(np.isnan(v) for v in all_masked.values())


def test_wrench_per_episode_to_pandas() -> None:
    import pandas  # noqa: F401  (a test dependency: the test must not be skipped)
    d = make_data(1)
    df = m.wrench_per_episode(d["wp"], d["wt"], d["ep"]).to_pandas()
    assert list(df.columns) == [*COMPONENTS, "frames"]
    assert df.index.name == "episode"
    assert len(df) == len(np.unique(d["ep"]))


# ---------------------------------------------------------------- deformation
@pytest.mark.parametrize("seed", range(3))
def test_deformation_matches_reference(seed: int) -> None:
    d = make_data(seed)
    scale = np.array([0.5, 2.0, 3.0], np.float32)
    mask = d["rng"].random(len(d["ep"])) < 0.8
    for kw in ({}, {"scale": scale}, {"mask": mask}, {"scale": scale, "mask": mask}):
        got = m.deformation_mae(d["dp"], d["dt"], d["ep"], **kw)
        want = ref_deformation(d["dp"], d["dt"], d["ep"], **kw)
        np.testing.assert_allclose(got, want, rtol=1e-12)
    # (N, G, 3) layout gives the same numbers as (N, gh, gw, 3).
    n = len(d["ep"])
    flat = m.deformation_mae(d["dp"].reshape(n, 20, 3), d["dt"].reshape(n, 20, 3), d["ep"])
    assert flat == m.deformation_mae(d["dp"], d["dt"], d["ep"])


def test_deformation_hand_computed() -> None:
    pred = np.zeros((2, 1, 2, 3), np.float32)
    pred[0, 0, 0] = [3, 6, 9]  # frame 0 mean = 18 / 6 = 3
    target = np.zeros_like(pred)
    ep = np.array([1, 1])
    assert m.deformation_mae(pred, target, ep) == 1.5
    # Scaled by (3, 6, 9): frame 0 mean = 3 / 6 = 0.5; episode mean 0.25.
    assert m.deformation_mae(pred, target, ep, scale=[3, 6, 9]) == 0.25


def test_non_contiguous_layouts_give_identical_answers() -> None:
    d = make_data(7)
    ep, dp, dt = d["ep"], d["dp"], d["dt"]
    want = m.deformation_mae(dp, dt, ep, scale=[1, 2, 3])
    assert m.deformation_mae(np.asfortranarray(dp), dt, ep, scale=[1, 2, 3]) == want
    assert m.deformation_mae(dp, np.asfortranarray(dt), ep, scale=[1, 2, 3]) == want
    big = np.zeros((dp.shape[0] * 2, 4, 5, 6), np.float32)
    big[::2, :, :, ::2] = dp
    strided = big[::2, :, :, ::2]
    assert not strided.flags.c_contiguous
    assert m.deformation_mae(strided, dt, ep, scale=[1, 2, 3]) == want
    w = m.wrench_mae(d["wp"], d["wt"], ep)
    assert m.wrench_mae(np.asfortranarray(d["wp"]), d["wt"], ep) == w
    wide = np.zeros((len(ep), 12), np.float32)
    wide[:, ::2] = d["wp"]
    assert m.wrench_mae(wide[:, ::2], d["wt"], ep) == w
    fs = m.fstar_errors(d["fp"], d["ref"], ep)
    fp2 = np.zeros(2 * len(ep), np.float32)
    fp2[::2] = d["fp"]
    ep2 = np.zeros(2 * len(ep), np.int64)
    ep2[::2] = ep
    assert m.fstar_errors(fp2[::2], d["ref"], ep2[::2]) == fs


def test_accepts_lists_and_torch_like_arrays() -> None:
    out = m.wrench_mae([[1.0] * 6], [[0.0] * 6], [0])
    assert out["Fx"] == 1.0
    assert m.deformation_mae(np.ones((1, 2, 3), np.float64), np.zeros((1, 2, 3)), [3]) == 1.0


# ---------------------------------------------------------------- F*
def test_fstar_hand_computed() -> None:
    nan = np.nan
    # Episode 0: eligible preds -2, -4, -9 -> median -4; reference -3: err -1.
    # Episode 1: preds -1, -2 -> median -1.5 (mean of middle two); ref -2.5: err +1.
    # Episode 2: no reference -> not counted.
    pred = np.array([-2, -4, -9, -1, -2, -7], np.float32)
    ref = np.array([-3, -3, -3, -2.5, -2.5, nan], np.float32)
    ep = np.array([0, 0, 0, 1, 1, 2])
    out = m.fstar_errors(pred, ref, ep)
    assert out == {"mae": 1.0, "signed": 0.0, "episodes": 2}
    # Only the first two frames of episode 0 eligible: median -3 -> error 0.
    eligible = np.array([1, 1, 0, 1, 1, 1], bool)
    assert m.fstar_errors(pred, ref, ep, eligible=eligible) == {
        "mae": 0.5,
        "signed": 0.5,
        "episodes": 2,
    }
    table = m.fstar_per_episode(pred, ref, ep, eligible=eligible)
    np.testing.assert_array_equal(table.values["prediction"], [-3.0, -1.5, -7.0])
    np.testing.assert_array_equal(table.values["reference"], [-3.0, -2.5, nan])
    np.testing.assert_array_equal(table.values["signed_error"], [0.0, 1.0, nan])
    np.testing.assert_array_equal(table.frames, [2, 2, 1])


def test_fstar_precontact_from_fz() -> None:
    pred = np.array([-2, -4, -100, -1, -5], np.float32)
    ref = np.array([-3, -3, -3, -1, -1], np.float32)
    fz = np.array([0.0, -0.1, -2.0, -0.5, 0.0], np.float32)  # ep 1 in contact at once
    ep = np.array([0, 0, 0, 1, 1])
    out = m.fstar_errors(pred, ref, ep, fz=fz)
    assert out == {"mae": 0.0, "signed": 0.0, "episodes": 1}
    table = m.fstar_per_episode(pred, ref, ep, fz=fz)
    np.testing.assert_array_equal(table.dropped, [1])
    # A lower threshold: ep 0's -0.1 N frame counts as contact.
    assert m.fstar_errors(pred, ref, ep, fz=fz, contact_threshold=0.05)["mae"] == 1.0
    none = m.fstar_errors(pred, np.full(5, np.nan, np.float32), ep)
    assert none["episodes"] == 0 and np.isnan(none["mae"]) and np.isnan(none["signed"])


@pytest.mark.parametrize("seed", range(5))
def test_fstar_matches_reference(seed: int) -> None:
    d = make_data(seed)
    want = ref_fstar(d["fp"], d["ref"], d["ep"])
    got = m.fstar_errors(d["fp"], d["ref"], d["ep"])
    np.testing.assert_allclose([got["mae"], got["signed"]], want[:2], rtol=1e-12)
    assert got["episodes"] == want[2]
    el = ref_precontact(d["fz"], d["ep"])
    want = ref_fstar(d["fp"], d["ref"], d["ep"], el)
    got = m.fstar_errors(d["fp"], d["ref"], d["ep"], fz=d["fz"])
    np.testing.assert_allclose([got["mae"], got["signed"]], want[:2], rtol=1e-12)
    assert got == m.fstar_errors(d["fp"], d["ref"], d["ep"], eligible=el)


def test_reduction_percent() -> None:
    # The paper's ablation: 2.017 -> 0.531 N is a 73.7 % reduction.
    assert round(m.reduction_percent(2.017, 0.531), 1) == 73.7
    assert m.reduction_percent(2.0, 1.0) == 50.0
    assert m.reduction_percent(2.0, 3.0) == -50.0
    with pytest.raises(zerotouch.InvalidInputError, match="baseline"):
        m.reduction_percent(0.0, 1.0)
    with pytest.raises(zerotouch.InvalidInputError, match="value"):
        m.reduction_percent(1.0, float("nan"))


# ---------------------------------------------------------------- errors
def test_errors_name_the_argument() -> None:
    p = np.zeros((4, 6), np.float32)
    ep = np.array([0, 0, 1, 1])
    err = zerotouch.InvalidInputError
    with pytest.raises(err, match=r"pred: expected shape \[3, 6\].*episode_index.*found shape \[4, 6\]"):
        m.wrench_mae(p, p, ep[:3])
    with pytest.raises(err, match=r"pred_fstar: expected length 3.*found length 4"):
        m.fstar_errors(p[:, 0], p[:, 0], ep[:3])
    with pytest.raises(err, match=r"target: expected shape \[4, 6\].*found shape \[3, 6\]"):
        m.wrench_mae(p, p[:3], ep)
    with pytest.raises(err, match=r"pred: expected a 2-d array"):
        m.wrench_mae(p.ravel(), p, ep)
    with pytest.raises(err, match="episode_index: expected at least one frame"):
        m.wrench_mae(p[:0], p[:0], ep[:0])
    bad = p.copy()
    bad[2, 3] = np.nan
    with pytest.raises(err, match=r"target: expected finite values, found NaN"):
        m.wrench_mae(p, bad, ep)
    with pytest.raises(err, match=r"pred: expected finite"):
        m.wrench_mae(np.where(bad == 0, np.inf, bad), p, ep)
    with pytest.raises(err, match="mask: expected length 4"):
        m.wrench_mae(p, p, ep, mask=[True])
    with pytest.raises(err, match="episode_index: expected an integer array"):
        m.wrench_mae(p, p, ep.astype(float))
    with pytest.raises(err, match="pred: expected a numeric array"):
        m.wrench_mae(np.full((4, 6), "a"), p, ep)
    with pytest.raises(err, match="mask: expected a boolean array"):
        m.wrench_mae(p, p, ep, mask=np.ones(4))
    d = np.zeros((4, 2, 2, 3), np.float32)
    with pytest.raises(err, match=r"target: expected the shape of pred"):
        m.deformation_mae(d, d[:, :1], ep)
    with pytest.raises(err, match=r"pred: expected a \(N, gh, gw, 3\)"):
        m.deformation_mae(d[..., :2], d[..., :2], ep)
    dn = d.copy()
    dn[3, 1, 0, 2] = np.nan
    with pytest.raises(err, match=r"pred: expected finite values, found NaN in frame 3"):
        m.deformation_mae(dn, d, ep)
    with pytest.raises(err, match="scale"):
        m.deformation_mae(d, d, ep, scale=[1, 0, 1])
    with pytest.raises(err, match="scale"):
        m.deformation_mae(d, d, ep, scale=[1, 1])
    f = np.zeros(4, np.float32)
    with pytest.raises(err, match="pred_fstar: expected finite"):
        m.fstar_errors(np.array([0, np.nan, 0, 0], np.float32), f, ep)
    with pytest.raises(err, match="reference: expected finite values or NaN"):
        m.fstar_errors(f, np.array([0, np.inf, 0, 0], np.float32), ep)
    with pytest.raises(err, match="reference: expected one reference F\\* per episode"):
        m.fstar_errors(f, np.array([0, 1, 0, 0], np.float32), ep)
    with pytest.raises(err, match="eligible"):
        m.fstar_errors(f, f, ep, eligible=np.ones(4, bool), fz=f)
    with pytest.raises(err, match="fz: expected finite"):
        m.fstar_errors(f, f, ep, fz=np.array([0, np.nan, 0, 0]))
    assert issubclass(err, ValueError)


# ---------------------------------------------------------------- accumulator
def feed(acc, d, lo, hi, with_fz=True):
    s = slice(lo, hi)
    acc.update(
        d["ep"][s],
        wrench_pred=d["wp"][s],
        wrench_target=d["wt"][s],
        mask=d["mask"][s],
        deformation_pred=d["dp"][s],
        deformation_target=d["dt"][s],
        fstar_pred=d["fp"][s],
        fstar_reference=d["ref"][s],
        fz=d["fz"][s] if with_fz else None,
        frame_index=d["pos"][s] if "pos" in d else None,
    )


def assert_same(a: m.MetricsResult, b: m.MetricsResult) -> None:
    """Bit-identical results (NaN equal to NaN)."""
    np.testing.assert_array_equal(a.episodes, b.episodes)
    assert repr(a.aggregates()) == repr(b.aggregates())
    assert a.fstar_errors == b.fstar_errors or repr(a.fstar_errors) == repr(b.fstar_errors)
    for ta, tb in ((a.wrench, b.wrench), (a.deformation, b.deformation), (a.fstar, b.fstar)):
        assert (ta is None) == (tb is None)
        if ta is None or tb is None:
            continue
        np.testing.assert_array_equal(ta.episode, tb.episode)
        np.testing.assert_array_equal(ta.frames, tb.frames)
        np.testing.assert_array_equal(ta.dropped, tb.dropped)
        for k in ta.values:
            np.testing.assert_array_equal(ta.values[k], tb.values[k])


def one_pass(d) -> m.MetricsResult:
    acc = m.MetricsAccumulator()
    feed(acc, d, 0, len(d["ep"]))
    return acc.compute()


def test_accumulator_one_pass_matches_functions() -> None:
    d = make_data(11)
    d["mask"] = d["rng"].random(len(d["ep"])) < 0.9
    r = one_pass(d)
    assert r.wrench_mae == m.wrench_mae(d["wp"], d["wt"], d["ep"], mask=d["mask"])
    assert r.deformation_mae == m.deformation_mae(d["dp"], d["dt"], d["ep"], mask=d["mask"])
    assert r.fstar_errors == m.fstar_errors(d["fp"], d["ref"], d["ep"], fz=d["fz"])
    assert r.n_episodes == len(np.unique(d["ep"]))
    assert set(r.aggregates()) == set(m.AGGREGATES)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), cuts=st.lists(st.integers(1, 200), max_size=6))
def test_chunked_accumulation_equals_one_pass(seed: int, cuts: list[int]) -> None:
    d = make_data(seed, n_eps=5, max_len=25)
    n = len(d["ep"])
    d["mask"] = d["rng"].random(n) < 0.8
    bounds = sorted({0, n, *(c % n for c in cuts)})
    acc = m.MetricsAccumulator()
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=False):
        if hi > lo:
            feed(acc, d, lo, hi)
    assert_same(acc.compute(), one_pass(d))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), cuts=st.lists(st.integers(1, 200), min_size=1, max_size=4))
def test_merged_shards_equal_one_pass(seed: int, cuts: list[int]) -> None:
    d = make_data(seed, n_eps=5, max_len=25)
    n = len(d["ep"])
    d["mask"] = np.ones(n, bool)
    d["pos"] = np.arange(n)  # frame positions (increasing in time within each episode)
    bounds = sorted({0, n, *(c % n for c in cuts)})
    shards = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=False):
        shard = m.MetricsAccumulator()
        feed(shard, d, lo, hi)
        shards.append(pickle.loads(pickle.dumps(shard)))  # as if from another process
    total = m.MetricsAccumulator()
    for shard in shards:
        total.merge(shard)
    assert_same(total.compute(), one_pass(d))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_permuting_episode_blocks_changes_nothing(seed: int) -> None:
    d = make_data(seed, shuffle=False)
    n = len(d["ep"])
    d["mask"] = d["rng"].random(n) < 0.8
    ids = np.unique(d["ep"])
    order = d["rng"].permutation(ids)
    perm = np.concatenate([np.flatnonzero(d["ep"] == e) for e in order])
    p = {k: (v[perm] if isinstance(v, np.ndarray) else v) for k, v in d.items()}
    assert_same(one_pass(p), one_pass(d))


@settings(max_examples=40, deadline=None)
@given(
    values=st.lists(st.integers(-64, 64), min_size=12, max_size=60),
    shift=st.integers(-400, 400),
)
def test_adding_a_constant_to_pred_and_target_changes_nothing(values, shift) -> None:
    # Values on a 1/8 grid: every sum below is exact in float32, so equality is exact.
    k = len(values) // 12 * 12
    v = np.array(values[:k], np.float32) / 8
    pred, target = v[: k // 2].reshape(-1, 6), v[k // 2 :].reshape(-1, 6)
    ep = np.arange(pred.shape[0]) // 2
    c = np.float32(shift / 4)
    assert m.wrench_mae(pred + c, target + c, ep) == m.wrench_mae(pred, target, ep)
    dp, dt = pred.reshape(-1, 2, 3), target.reshape(-1, 2, 3)
    assert m.deformation_mae(dp + c, dt + c, ep) == m.deformation_mae(dp, dt, ep)
    fs, ref = pred[:, 0], target[::2, 0].repeat(2)[: len(ep)]
    assert m.fstar_errors(fs + c, ref + c, ep) == m.fstar_errors(fs, ref, ep)


def test_accumulator_pickle_round_trip_and_merge_rules() -> None:
    d = make_data(5)
    d["mask"] = np.ones(len(d["ep"]), bool)
    acc = m.MetricsAccumulator(deformation_scale=[1, 2, 3], contact_threshold=0.3)
    feed(acc, d, 0, len(d["ep"]))
    back = pickle.loads(pickle.dumps(acc))
    assert_same(back.compute(), acc.compute())
    assert len(back) == len(acc) == len(np.unique(d["ep"]))
    assert "contact_threshold=0.3" in repr(back)
    copy = acc.copy()
    feed(copy, d, 0, 3)
    assert_same(back.compute(), acc.compute())  # the copy is independent
    with pytest.raises(zerotouch.InvalidInputError, match="other: expected an accumulator"):
        acc.merge(m.MetricsAccumulator())
    with pytest.raises(zerotouch.InvalidInputError, match="state"):
        zerotouch._core.MetricsState.from_bytes(acc._state.to_bytes()[:-3])
    with pytest.raises(zerotouch.InvalidInputError, match="state"):
        zerotouch._core.MetricsState.from_bytes(b"garbage")
    # A failed update leaves the state untouched.
    before = acc.compute()
    with pytest.raises(zerotouch.InvalidInputError):
        acc.update(d["ep"], fstar_pred=d["fp"], fstar_reference=d["ref"] + 1)
    assert_same(acc.compute(), before)
    with pytest.raises(zerotouch.InvalidInputError, match="wrench_target"):
        acc.update(d["ep"], wrench_pred=d["wp"])
    empty = m.MetricsAccumulator().compute()
    assert empty.n_episodes == 0 and empty.wrench is None and empty.aggregates() == {}


def test_accumulator_precontact_across_chunks() -> None:
    # Contact starts in chunk 1 of episode 0; its later chunk-2 frames are not eligible.
    ep = np.array([0, 0, 0, 0, 0])
    fz = np.array([0, -1, 0, 0, 0], np.float32)
    pred = np.array([-2, -50, -50, -50, -50], np.float32)
    ref = np.full(5, -2.0, np.float32)
    acc = m.MetricsAccumulator()
    acc.update(ep[:2], fstar_pred=pred[:2], fstar_reference=ref[:2], fz=fz[:2])
    acc.update(ep[2:], fstar_pred=pred[2:], fstar_reference=ref[2:], fz=fz[2:])
    assert acc.compute().fstar_errors == {"mae": 0.0, "signed": 0.0, "episodes": 1}


# ---------------------------------------------------------------- intervals
def test_bootstrap_ci_reproducible_and_contains_mean() -> None:
    rng = np.random.default_rng(0)
    v = rng.gamma(2.0, 0.3, size=46)
    a = m.bootstrap_ci(v, seed=3)
    assert a == m.bootstrap_ci(v, seed=3)
    assert a != m.bootstrap_ci(v, seed=4)
    assert a[0] < v.mean() < a[1]
    wide = m.bootstrap_ci(v, confidence=0.99, seed=3)
    assert wide[0] <= a[0] and wide[1] >= a[1]
    # Independent reference of the same procedure.
    idx = np.random.default_rng(3).integers(0, 46, size=(2000, 46))
    np.testing.assert_allclose(a, np.quantile(v[idx].mean(1), [0.025, 0.975]))
    with_nan = np.concatenate([v, [np.nan, np.nan]])
    assert m.bootstrap_ci(with_nan, seed=3) == a
    assert all(np.isnan(m.bootstrap_ci([np.nan])))
    assert m.bootstrap_ci([2.5]) == (2.5, 2.5)
    with pytest.raises(zerotouch.InvalidInputError, match="confidence"):
        m.bootstrap_ci(v, confidence=1.0)
    with pytest.raises(zerotouch.InvalidInputError, match="n_resamples"):
        m.bootstrap_ci(v, n_resamples=0)
    with pytest.raises(zerotouch.InvalidInputError, match="per_episode_values"):
        m.bootstrap_ci(np.ones((2, 2)))


def test_result_intervals_cover_every_aggregate() -> None:
    d = make_data(2, n_eps=12)
    d["mask"] = np.ones(len(d["ep"]), bool)
    r = one_pass(d)
    iv = r.intervals(n_resamples=500, seed=1)
    assert set(iv) == set(r.aggregates())
    for name, (lo, hi) in iv.items():
        assert lo <= r.aggregates()[name] <= hi, name


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        # Hand-computed: z = 1.959964, p = k / n,
        # (p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n).
        (19, 20, 0.763869, 0.991119),
        (16, 20, 0.583983, 0.919342),
        (10, 20, 0.299298, 0.700702),
        (0, 20, 0.0, 0.161125),
        (20, 20, 0.838875, 1.0),
    ],
)
def test_wilson_interval_hand_computed(k: int, n: int, low: float, high: float) -> None:
    lo, hi = m.wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-6) and hi == pytest.approx(high, abs=1e-6)


def test_wilson_interval_errors() -> None:
    lo90, hi90 = m.wilson_interval(19, 20, confidence=0.9)
    lo95, hi95 = m.wilson_interval(19, 20)
    assert lo95 < lo90 and hi90 < hi95
    for bad in ((21, 20), (-1, 20), (1, 0), (1.5, 20)):
        with pytest.raises(zerotouch.InvalidInputError):
            m.wilson_interval(*bad)  # type: ignore[arg-type]


def test_releases_the_gil_and_is_threadsafe() -> None:
    from concurrent.futures import ThreadPoolExecutor

    d = make_data(9, n_eps=40, max_len=60)
    want = m.deformation_mae(d["dp"], d["dt"], d["ep"])
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda _: m.deformation_mae(d["dp"], d["dt"], d["ep"]), range(8)))
    assert got == [want] * 8


# ---------------------------------------------------------------- typed results
def small_result() -> m.MetricsResult:
    """Two episodes, hand-computable: wrench, deformation and F* (episode 7 has
    a reference but no eligible frame, so it is dropped from the F* aggregate)."""
    ep = np.array([3, 3, 7, 7], dtype=np.int64)
    wp = np.zeros((4, 6), np.float32)
    wt = np.zeros((4, 6), np.float32)
    wt[:, 2] = [1.0, 3.0, -2.0, -2.0]  # Fz |err|: episode 3 -> 2.0, episode 7 -> 2.0
    wt[:, 0] = [0.0, 0.0, 4.0, 0.0]  # Fx |err|: episode 3 -> 0.0, episode 7 -> 2.0
    dp = np.zeros((4, 2, 2, 3), np.float32)
    dt = np.full((4, 2, 2, 3), 0.5, np.float32)
    dt[2:] = 1.5
    acc = m.MetricsAccumulator()
    acc.update(
        ep,
        wrench_pred=wp,
        wrench_target=wt,
        deformation_pred=dp,
        deformation_target=dt,
        fstar_pred=np.array([-3.0, -5.0, -1.0, -1.0], np.float32),
        fstar_reference=np.array([-6.0, -6.0, -2.0, -2.0], np.float32),
        eligible=np.array([True, True, False, False]),
    )
    return acc.compute()


def test_results_are_typed_frozen_core_classes() -> None:
    r = small_result()
    assert m.MetricsResult is zerotouch._core.MetricsResult
    assert m.EpisodeTable is zerotouch._core.EpisodeTable
    assert m.WRENCH_COMPONENTS == COMPONENTS
    assert m.AGGREGATES == (*COMPONENTS, "deformation", "fstar_mae", "fstar_signed")
    assert isinstance(r, m.MetricsResult) and isinstance(r.wrench, m.EpisodeTable)
    for obj, name in ((r, "wrench_mae"), (r.wrench, "episode"), (r.fstar, "values")):
        with pytest.raises(AttributeError):
            setattr(obj, name, None)
    for a in (r.episodes, r.wrench.episode, r.wrench.frames, r.wrench.values["Fz"]):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a[0] = 0
    # values is a fresh dict each time: mutating it leaves the table unchanged
    r.wrench.values.pop("Fz")
    assert list(r.wrench.values) == list(COMPONENTS)


def test_typed_results_hand_computed() -> None:
    r = small_result()
    assert r.n_episodes == 2 and r.episodes.tolist() == [3, 7]
    w = r.wrench
    assert w.metric == "wrench" and len(w) == 2 and w.n_dropped == 0
    assert w.episode.dtype == np.int64 and w.frames.tolist() == [2, 2]
    assert w.values["Fz"].dtype == np.float64 and w.values["Fz"].tolist() == [2.0, 2.0]
    assert w.values["Fx"].tolist() == [0.0, 2.0]
    assert r.wrench_mae == {"Fx": 1.0, "Fy": 0.0, "Fz": 2.0, "Mx": 0.0, "My": 0.0, "Mz": 0.0}
    assert r.deformation.metric == "deformation" and list(r.deformation.values) == ["mae"]
    assert r.deformation.values["mae"].tolist() == [0.5, 1.5] and r.deformation_mae == 1.0
    f = r.fstar
    assert f.metric == "fstar"
    assert list(f.values) == ["prediction", "reference", "abs_error", "signed_error"]
    assert f.values["prediction"][0] == -4.0 and np.isnan(f.values["prediction"][1])
    assert f.values["reference"].tolist() == [-6.0, -2.0]
    assert f.values["signed_error"][0] == 2.0 and f.values["abs_error"][0] == 2.0
    assert f.frames.tolist() == [2, 0] and f.dropped.tolist() == [7] and f.n_dropped == 1
    assert r.fstar_errors == {"mae": 2.0, "signed": 2.0, "episodes": 1}
    assert isinstance(r.fstar_errors["episodes"], int)
    assert r.aggregates() == {**r.wrench_mae, "deformation": 1.0, "fstar_mae": 2.0, "fstar_signed": 2.0}
    assert list(r.aggregates()) == list(m.AGGREGATES)
    assert r.per_episode("Fx").tolist() == [0.0, 2.0]
    assert r.per_episode("fstar_signed")[0] == 2.0
    with pytest.raises(KeyError, match="'nope'"):
        r.per_episode("nope")
    only = m.wrench_per_episode(np.zeros((2, 6)), np.ones((2, 6)), [1, 2])
    assert only.metric == "wrench" and only.values["Mz"].tolist() == [1.0, 1.0]
    alone = m.MetricsAccumulator()
    alone.update([1], wrench_pred=np.zeros((1, 6)), wrench_target=np.ones((1, 6)))
    res = alone.compute()
    assert res.deformation is None and res.fstar is None
    assert res.deformation_mae is None and res.fstar_errors is None
    with pytest.raises(KeyError, match="deformation"):
        res.per_episode("deformation")


def test_typed_results_to_pandas_repr_pickle_and_intervals() -> None:
    r = small_result()
    df = r.fstar.to_pandas()
    assert df.index.name == "episode" and df.index.tolist() == [3, 7]
    assert list(df.columns) == ["prediction", "reference", "abs_error", "signed_error", "frames"]
    assert df["frames"].tolist() == [2, 0] and df.attrs["dropped"] == [7]
    text = repr(r)
    assert text.startswith("MetricsResult(episodes=array([3, 7])")
    assert "wrench=EpisodeTable(metric='wrench', episode=array([3, 7])" in text
    assert "fstar_errors={'mae': 2.0, 'signed': 2.0, 'episodes': 1}" in text
    back = pickle.loads(pickle.dumps(r))
    assert type(back) is m.MetricsResult and repr(back) == repr(r)
    assert_same(back, r)
    assert not back.wrench.values["Fz"].flags.writeable
    with pytest.raises(zerotouch.InvalidInputError, match="metric"):
        m.EpisodeTable._from_state(("bogus", [1], [], [1], []))
    # intervals: a numpy percentile bootstrap written here, per aggregate
    iv = r.intervals(n_resamples=50, seed=3)
    assert list(iv) == list(r.aggregates())
    for name, (lo, hi) in iv.items():
        v = r.per_episode(name)
        v = v[~np.isnan(v)]
        means = v[np.random.default_rng(3).integers(0, v.size, size=(50, v.size))].mean(axis=1)
        assert (lo, hi) == tuple(np.quantile(means, [0.025, 0.975]))
    assert r.intervals() == r.intervals(n_resamples=2000, confidence=0.95, seed=0)
    with pytest.raises(zerotouch.InvalidInputError, match="n_resamples"):
        r.intervals(n_resamples=0)

"""Boundary defects of the metrics bindings: merge order, thread safety, state
validation, id range, reduction_percent and argument conversion errors."""

from __future__ import annotations

import pickle
import struct
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import zerotouch
from zerotouch import metrics as m

Err = zerotouch.InvalidInputError


def data(seed: int, n_eps: int = 5, max_len: int = 20):
    """Frames in time order per episode (episodes interleaved), plus positions."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, max_len, n_eps)
    ids = rng.choice(1000, n_eps, replace=False)
    ep = np.repeat(ids, lengths).astype(np.int64)
    ref = np.repeat(np.where(rng.random(n_eps) < 0.8, -rng.random(n_eps) * 5, np.nan), lengths)
    order = np.argsort(rng.random(len(ep)), kind="stable")
    ep, ref = ep[order], ref[order].astype(np.float32)
    n = len(ep)
    return dict(
        ep=ep,
        ref=ref,
        wp=rng.normal(size=(n, 6)).astype(np.float32),
        wt=rng.normal(size=(n, 6)).astype(np.float32),
        mask=rng.random(n) < 0.85,
        dp=rng.normal(size=(n, 3, 3)).astype(np.float32),
        dt=rng.normal(size=(n, 3, 3)).astype(np.float32),
        fp=(rng.normal(size=n) - 3).astype(np.float32),
        fz=np.where(rng.random(n) < 0.3, -1.0, 0.0).astype(np.float32),
        pos=np.arange(n, dtype=np.int64),
    )


def feed(acc: m.MetricsAccumulator, d, rows, positions: bool = True) -> None:
    acc.update(
        d["ep"][rows],
        wrench_pred=d["wp"][rows],
        wrench_target=d["wt"][rows],
        mask=d["mask"][rows],
        deformation_pred=d["dp"][rows],
        deformation_target=d["dt"][rows],
        fstar_pred=d["fp"][rows],
        fstar_reference=d["ref"][rows],
        fz=d["fz"][rows],
        frame_index=d["pos"][rows] if positions else None,
    )


def fingerprint(r: m.MetricsResult) -> str:
    """Every number of a result, exactly (repr of float64 round-trips; NaN == NaN)."""
    parts = [repr(r.episodes.tolist()), repr(r.aggregates()), repr(r.fstar_errors)]
    for t in (r.wrench, r.deformation, r.fstar):
        assert t is not None
        parts += [repr(t.episode.tolist()), repr(t.frames.tolist()), repr(t.dropped.tolist())]
        parts += [f"{k}={v.tolist()!r}" for k, v in t.values.items()]
    return "\n".join(parts)


def one_pass(d) -> m.MetricsResult:
    acc = m.MetricsAccumulator()
    feed(acc, d, np.arange(len(d["ep"])), positions=False)
    return acc.compute()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n_shards=st.integers(1, 5), data_=st.data())
def test_random_partition_merged_in_random_order_equals_one_pass(seed, n_shards, data_) -> None:
    d = data(seed)
    n = len(d["ep"])
    shard_of = np.array(data_.draw(st.lists(st.integers(0, n_shards - 1), min_size=n, max_size=n)))
    order = data_.draw(st.permutations(range(n_shards)))
    shards = []
    for k in range(n_shards):
        rows = np.flatnonzero(shard_of == k)
        acc = m.MetricsAccumulator()
        if rows.size:
            # Within a shard, frames in any order and in two chunks.
            rows = rows[np.random.default_rng(seed + k).permutation(rows.size)]
            half = rows.size // 2
            for part in (rows[:half], rows[half:]):
                if part.size:
                    feed(acc, d, part)
        shards.append(pickle.loads(pickle.dumps(acc)))
    total = m.MetricsAccumulator()
    for k in order:
        total.merge(shards[k])
    assert fingerprint(total.compute()) == fingerprint(one_pass(d))


def test_strided_and_reversed_shards_without_positions_are_refused() -> None:
    # Episode 0: contact at frame 2. Round-robin shards (0, 2, 4 / 1, 3, 5) or
    # contiguous shards merged in reverse cannot be ordered without positions.
    ep = np.zeros(6, np.int64)
    fz = np.array([0, 0, -1, 0, 0, 0], np.float32)
    fp = np.array([-1, -2, -3, -4, -5, -6], np.float32)
    ref = np.full(6, -1.5, np.float32)

    def shard(rows, positions):
        acc = m.MetricsAccumulator()
        acc.update(ep[rows], fstar_pred=fp[rows], fstar_reference=ref[rows], fz=fz[rows],
                   frame_index=rows if positions else None)
        return acc

    for a, b in (([0, 2, 4], [1, 3, 5]), ([3, 4, 5], [0, 1, 2])):
        with pytest.raises(Err, match="frame_index"):
            shard(a, False).merge(shard(b, False))
        got = shard(a, True).merge(shard(b, True)).compute()
        assert got.fstar is not None
        assert got.fstar.values["prediction"].tolist() == [-1.5]  # median(-1, -2)
        assert got.fstar_errors == {"mae": 0.0, "signed": 0.0, "episodes": 1}


def test_merge_into_itself_and_concurrent_updates() -> None:
    d = data(3)
    n = len(d["ep"])
    acc = m.MetricsAccumulator()
    acc.update(d["ep"], wrench_pred=d["wp"], wrench_target=d["wt"])
    before = acc.compute()
    acc.merge(acc)  # a snapshot of itself: every frame counted twice
    after = acc.compute()
    assert after.wrench is not None and before.wrench is not None
    np.testing.assert_array_equal(after.wrench.frames, 2 * before.wrench.frames)
    assert after.wrench_mae == before.wrench_mae
    # With positions, merging into itself repeats positions: a clean error.
    pos = m.MetricsAccumulator()
    feed(pos, d, np.arange(n))
    with pytest.raises(Err, match="frame_index"):
        pos.merge(pos)

    # Four threads updating one accumulator: no error, the one-pass numbers.
    shared = m.MetricsAccumulator()
    parts = np.array_split(np.arange(n), 8)
    errors: list[BaseException] = []

    def work(k: int) -> None:
        try:
            for p in parts[k::4]:
                feed(shared, d, p)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert fingerprint(shared.compute()) == fingerprint(one_pass(d))


def test_uint64_ids_beyond_int64_are_rejected() -> None:
    ids = np.array([2**63, 2**63 + 1], dtype=np.uint64)
    w = np.zeros((2, 6), np.float32)
    with pytest.raises(Err, match="episode_index: expected integers in the int64 range"):
        m.wrench_mae(w, w, ids)
    with pytest.raises(Err, match="episode_index"):
        zerotouch.labels.extract_fstar(np.zeros(2), np.zeros(2), ids)
    # uint64 ids in range are exact.
    ok = np.array([2**63 - 1, 5], dtype=np.uint64)
    assert m.wrench_per_episode(w, w, ok).episode.tolist() == [5, 2**63 - 1]


def test_reduction_percent_tiny_baseline() -> None:
    with pytest.raises(Err, match="baseline"):
        m.reduction_percent(1e-320, 1.0)
    with pytest.raises(Err, match="value"):
        m.reduction_percent(1e-300, 1e300)
    assert m.reduction_percent(1.7e308, -1.7e308) == 200.0
    assert m.reduction_percent(2.0, 1.0) == 50.0
    with pytest.raises(Err, match="baseline: expected a finite number, found .x."):
        m.reduction_percent("x", 1.0)  # type: ignore[arg-type]


# Layout of a version-2 state with one wrench-only episode: magic 4, version 4,
# scale flag 1, threshold 4, episode count 8, id 8, flags 1, reference 4,
# wrench frames 8, then 6 sums (u32 count + f64 partials) ...
FLAGS = 4 + 4 + 1 + 4 + 8 + 8
FRAMES = FLAGS + 1 + 4
PARTIAL = FRAMES + 8 + 4


def wrench_state() -> bytes:
    acc = m.MetricsAccumulator()
    w = np.ones((2, 6), np.float32)
    acc.update(np.array([4, 4]), wrench_pred=w, wrench_target=0 * w)
    return bytes(acc._state.to_bytes())


def patched(raw: bytes, at: int, value: bytes) -> bytes:
    return raw[:at] + value + raw[at + len(value):]


def test_invalid_state_bytes_are_rejected() -> None:
    raw = wrench_state()
    load = zerotouch._core.MetricsState.from_bytes
    assert len(load(raw)) == 1
    with pytest.raises(Err, match="state: .*frame count"):
        load(patched(raw, FRAMES, struct.pack("<Q", 2**63)))
    with pytest.raises(Err, match="state: .*error sum"):
        load(patched(raw, PARTIAL, struct.pack("<d", -2.0)))
    with pytest.raises(Err, match="state: .*flag"):
        load(patched(raw, FLAGS, bytes([raw[FLAGS] | 0x80])))
    with pytest.raises(Err, match="state"):
        load(patched(raw, FRAMES, struct.pack("<Q", 2**64 - 1)))
    # Two valid but huge counts: the merge is refused, not wrapped.
    big = load(patched(raw, FRAMES, struct.pack("<Q", 2**62 + 1)))
    assert big.compute().wrench.frames.tolist() == [2**62 + 1]
    with pytest.raises(Err, match="frames"):
        big.merge(load(patched(raw, FRAMES, struct.pack("<Q", 2**62 + 1))))
    assert big.compute().wrench.frames.tolist() == [2**62 + 1]


def test_conversion_errors_name_the_argument() -> None:
    f = np.zeros(4, np.float32)
    ep = np.zeros(4, np.int64)
    with pytest.raises(Err, match="contact_threshold: expected a finite number >= 0, found 'x'"):
        m.fstar_errors(f, f, ep, fz=f, contact_threshold="x")  # type: ignore[arg-type]
    with pytest.raises(Err, match="contact_threshold"):
        m.MetricsAccumulator(contact_threshold=-1.0)
    with pytest.raises(Err, match="stable_frames: expected a non-negative integer, found -1"):
        zerotouch.labels.extract_fstar(f, f, ep, stable_frames=-1)
    with pytest.raises(Err, match="min_frames: expected a non-negative integer <= 4294967295"):
        zerotouch.labels.extract_fstar(f, f, ep, min_frames=2**70)
    with pytest.raises(Err, match="settle_delay"):
        zerotouch.labels.extract_fstar(f, f, ep, settle_delay=1.5)  # type: ignore[arg-type]
    with pytest.raises(Err, match="frame_index: expected an integer array"):
        m.MetricsAccumulator().update(ep, fstar_pred=f, fstar_reference=f, frame_index=f)


def test_fstar_labels_typed_result_pickles_and_reasons_come_from_core() -> None:
    assert zerotouch._core.FSTAR_REASONS == (
        "", "unsuccessful", "no_contact", "never_settled", "window_too_short"
    )
    assert zerotouch.labels.REASONS is zerotouch._core.FSTAR_REASONS
    g = np.r_[np.linspace(0, 1, 5), np.ones(10)].astype(np.float32)
    fz = np.r_[np.zeros(3), np.full(12, -2.0)].astype(np.float32)
    ids = np.r_[np.zeros(15, np.int64), np.ones(15, np.int64)]
    lab = zerotouch.labels.extract_fstar(np.r_[fz, np.zeros(15, np.float32)], np.r_[g, g], ids)
    assert isinstance(lab, zerotouch._core.FstarLabels)
    assert lab.reason == ["", "no_contact"] and lab.fstar[0] == np.float32(-2.0)
    back = pickle.loads(pickle.dumps(lab))
    for name in ("episode", "fstar", "eligible", "onset", "closure_end", "settle_start", "settle_end"):
        np.testing.assert_array_equal(getattr(back, name), getattr(lab, name))
        assert not getattr(back, name).flags.writeable
    assert back.reason == lab.reason and repr(back) == repr(lab)
    np.testing.assert_array_equal(lab.per_frame(np.array([1, 0], np.uint8)), [np.nan, -2.0])

"""Benchmark: F* extraction over 10k synthetic episodes, Rust vs numpy per episode.

Both implementations label the same episodes (and are checked to agree); each is
timed over several repeats in this one run and the medians and their ratio are
printed. Peak memory is the growth of the peak resident set while one extraction
runs, measured for each implementation in a fresh subprocess that loads the
episodes from a .npy file (so no freed generator temporaries hide new
allocations); the peak is reset through /proc/self/clear_refs, and the
numpy implementation's own allocations are also traced with tracemalloc.

    python benches/bench_labels.py [--episodes 10000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from zerotouch.labels import extract_fstar
from zerotouch.synthetic import generate_episodes

TOL = 1e-3
STABLE_FRAMES = 5
SETTLE_DELAY = 0
MIN_FRAMES = 5
THRESHOLD = 0.2


def numpy_fstar(fz, gripper, episode_index, success):
    """SPEC section 3 with numpy, one episode at a time, each step vectorized."""
    fz = np.asarray(fz, np.float32)
    gripper = np.asarray(gripper, np.float32)
    order = np.argsort(episode_index, kind="stable")
    ids_sorted = episode_index[order]
    fz_s, g_s, ok_s = fz[order], gripper[order], success[order]
    contact_s = fz_s <= -THRESHOLD
    bounds = np.flatnonzero(np.diff(ids_sorted)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(fz)]])
    n_ep = len(starts)
    fstar = np.full(n_ep, np.nan, np.float32)
    reason = [""] * n_ep
    tol = np.float32(TOL)
    for e in range(n_ep):
        a, b = starts[e], ends[e]
        if not ok_s[a]:
            reason[e] = "unsuccessful"
            continue
        c = contact_s[a:b]
        hits = np.flatnonzero(c)
        if hits.size == 0:
            reason[e] = "no_contact"
            continue
        onset = hits[0]
        g = g_s[a:b]
        n = b - a
        if n - 1 - STABLE_FRAMES < onset:
            reason[e] = "never_settled"
            continue
        w = sliding_window_view(g[onset:], STABLE_FRAMES + 1)
        stable = np.flatnonzero(np.abs(w - w[:, :1]).max(axis=1) <= tol)
        if stable.size == 0:
            reason[e] = "never_settled"
            continue
        ce = onset + stable[0]
        ss = ce + SETTLE_DELAY
        bad = np.flatnonzero((np.abs(g[ss:] - g[ce]) > tol) | ~c[ss:])
        se = ss + bad[0] if bad.size else n
        if se - ss < max(MIN_FRAMES, 1):
            reason[e] = "window_too_short"
            continue
        fstar[e] = np.median(fz_s[a + ss : a + se])
    return ids_sorted[starts], fstar, reason


def rust_fstar(fz, gripper, episode_index, success):
    lab = extract_fstar(fz, gripper, episode_index, success=success)
    return lab.episode, lab.fstar, lab.reason


IMPLS = {"rust": rust_fstar, "numpy": numpy_fstar}


def make_data(n_episodes):
    d = generate_episodes(n_episodes, seed=0, unsuccessful_fraction=0.1)
    return d.fz, d.gripper, d.episode_index, d.success


def _rss_kb(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return -1


def memory_child(impl, data_dir):
    """Run in a subprocess: peak RSS growth (kB) of one extraction."""
    args = [np.load(Path(data_dir) / f"{k}.npy") for k in ("fz", "gripper", "episode_index", "success")]
    IMPLS[impl](*(a[:5000] for a in args))  # warm up imports and thread pool
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        reset = True
    except OSError:
        reset = False
    before = _rss_kb("VmRSS")
    tracemalloc.start()
    IMPLS[impl](*args)
    traced = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    peak = _rss_kb("VmHWM")
    print(json.dumps({"peak_kb": peak - before, "traced_kb": traced / 1024, "reset": reset}))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--memory-child", choices=sorted(IMPLS), help=argparse.SUPPRESS)
    parser.add_argument("--data-dir", help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.memory_child:
        memory_child(opts.memory_child, opts.data_dir)
        return

    fz, g, ids, success = make_data(opts.episodes)
    print(f"{opts.episodes} episodes, {len(fz)} frames")

    ep_r, f_r, r_r = rust_fstar(fz, g, ids, success)
    ep_n, f_n, r_n = numpy_fstar(fz, g, ids, success)
    assert np.array_equal(ep_r, ep_n) and r_r == r_n
    np.testing.assert_array_equal(f_r, f_n)
    print(f"agree: {int(np.isfinite(f_r).sum())} eligible episodes, identical F*")

    times = {}
    for name, fn in IMPLS.items():
        repeats = opts.repeats if name == "rust" else max(3, opts.repeats // 2)
        samples = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(fz, g, ids, success)
            samples.append(time.perf_counter() - t0)
        times[name] = statistics.median(samples)

    memory = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, v in {"fz": fz, "gripper": g, "episode_index": ids, "success": success}.items():
            np.save(Path(tmp) / f"{k}.npy", v)
        for name in IMPLS:
            out = subprocess.run(
                [sys.executable, __file__, "--memory-child", name, "--data-dir", tmp],
                capture_output=True,
                text=True,
                check=True,
            )
            memory[name] = json.loads(out.stdout.strip().splitlines()[-1])

    print(f"{'impl':<8}{'median ms':>12}{'peak RSS MB':>13}{'traced MB':>11}")
    for name in IMPLS:
        m = memory[name]
        print(f"{name:<8}{times[name] * 1e3:>12.2f}{m['peak_kb'] / 1024:>13.1f}{m['traced_kb'] / 1024:>11.1f}")
    print(f"speed-up rust vs numpy: {times['numpy'] / times['rust']:.1f}x")
    if not all(m["reset"] for m in memory.values()):
        print("note: peak RSS could not be reset; peak figures include data generation")


if __name__ == "__main__":
    main()

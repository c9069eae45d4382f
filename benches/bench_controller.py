"""Benchmark the grasp-termination controller.

1. ``step`` latency from Python: zerotouch.TerminationController versus a
   pure-Python implementation of the same state machine (the test oracle in
   tests/test_controller.py), median ns per call.
2. ``step`` latency in Rust: runs ``cargo bench --bench controller_step``.
3. Replay throughput over 10k episodes: zerotouch.control.replay (Rust, rayon)
   versus the frame-by-frame Python loop over the Rust controller and over the
   pure-Python controller (measured on a subset, reported per episode).

Goals: <= 2 µs per Python ``step`` call, <= 100 ns per Rust step.
Build with ``maturin develop --release`` first.

    python benches/bench_controller.py [--episodes 10000] [--no-rust]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_controller import ReferenceController  # noqa: E402

from zerotouch import TerminationController  # noqa: E402
from zerotouch.control import replay  # noqa: E402

CONFIG: dict[str, Any] = {"step": 1e-4, "closed_position": 1.0}


def step_ns(cls: Any, calls: int, repeats: int) -> float:
    """Median ns per step() call while closing (F̂z above the target)."""
    ctl = cls(**CONFIG)
    ctl.step(0.0, -2.0, 0.0)
    ctl.start_closing()
    step = ctl.step
    nan = float("nan")
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            step(-1.0, nan, 0.25)
        times.append((time.perf_counter_ns() - t0) / calls)
    assert ctl.state == "closing"
    return statistics.median(times)


def empty_call_ns(calls: int, repeats: int) -> float:
    def f(a: float, b: float, c: float) -> float:
        return c

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            f(-1.0, 0.0, 0.25)
        times.append((time.perf_counter_ns() - t0) / calls)
    return statistics.median(times)


def rust_bench() -> dict[str, float]:
    out = subprocess.run(
        ["cargo", "bench", "--bench", "controller_step"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout
    return {k: float(v) for k, v in (line.split() for line in out.splitlines() if line.strip())}


def episodes(n_episodes: int, seed: int = 0) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(60, 140, n_episodes)
    n = int(lengths.sum())
    ep = np.repeat(np.arange(n_episodes), lengths)
    t = np.concatenate([np.arange(k) for k in lengths])
    onset = rng.integers(10, 40, n_episodes)
    contact = rng.uniform(0.2, 0.6, n_episodes)
    g = np.minimum(t * 0.01, 1.0)
    fz = -np.maximum(g - contact[ep], 0) * rng.uniform(5, 30, n_episodes)[ep]
    fz += rng.normal(0, 0.05, n)
    fs = rng.normal(-2.0, 0.3, n)
    return {"fz_hat": fz.astype(np.float32), "fstar_hat": fs.astype(np.float32),
            "gripper": g.astype(np.float32), "episode_index": ep, "closing_start": onset}


def python_loop(d: dict[str, Any], cls: Any, n_episodes: int) -> float:
    """Seconds for the frame-by-frame Python replay of the first n_episodes."""
    ep = d["episode_index"]
    bounds = np.flatnonzero(np.diff(ep)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(ep)]])
    fz, fs, g = (d[k].tolist() for k in ("fz_hat", "fstar_hat", "gripper"))
    t0 = time.perf_counter()
    for e in range(n_episodes):
        ctl = cls(**CONFIG, confirm_frames=2)
        k = int(d["closing_start"][e])
        for t, i in enumerate(range(starts[e], ends[e])):
            if t == k:
                ctl.start_closing()
            ctl.step(fz[i], fs[i], g[i])
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=10_000)
    p.add_argument("--calls", type=int, default=200_000)
    p.add_argument("--no-rust", action="store_true", help="skip the cargo bench")
    args = p.parse_args()

    print("== step latency from Python (median of 7, ns per call, closing path)")
    rust_py = step_ns(TerminationController, args.calls, 7)
    pure = step_ns(ReferenceController, args.calls // 4, 7)
    empty = empty_call_ns(args.calls, 7)
    print(f"  zerotouch.TerminationController.step  {rust_py:8.1f} ns   (goal <= 2000 ns)")
    print(f"  pure-Python state machine             {pure:8.1f} ns   "
          f"({pure / rust_py:.1f}x slower)")
    print(f"  empty Python function call (floor)    {empty:8.1f} ns")

    if not args.no_rust:
        print("== step latency in Rust (cargo bench --bench controller_step, median of 7)")
        for k, v in rust_bench().items():
            print(f"  {k:32s} {v:8.2f} ns   (goal <= 100 ns)")

    print(f"== replay throughput, {args.episodes} episodes")
    d = episodes(args.episodes)
    n = len(d["gripper"])
    cfg = {**CONFIG, "confirm_frames": 2}
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        r = replay(d["fz_hat"], d["fstar_hat"], d["gripper"], d["episode_index"],
                   d["closing_start"], **cfg)
        times.append(time.perf_counter() - t0)
    rust_s = statistics.median(times)
    subset = max(1, min(args.episodes, 500))
    loop_rust = python_loop(d, TerminationController, subset) * args.episodes / subset
    loop_pure = python_loop(d, ReferenceController, subset // 5) * args.episodes / (subset // 5)
    print(f"  frames: {n}, final states: {r.counts()}")
    print(f"  zerotouch.control.replay (Rust, rayon)   {rust_s * 1e3:9.1f} ms  "
          f"{n / rust_s / 1e6:7.1f} M frames/s")
    print(f"  Python loop over TerminationController   {loop_rust * 1e3:9.1f} ms  "
          f"({loop_rust / rust_s:.0f}x slower; extrapolated from {subset} episodes)")
    print(f"  Python loop over pure-Python controller  {loop_pure * 1e3:9.1f} ms  "
          f"({loop_pure / rust_s:.0f}x slower; extrapolated from {subset // 5} episodes)")


if __name__ == "__main__":
    main()

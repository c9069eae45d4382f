"""Benchmark: zerotouch.metrics against the fastest vectorized numpy we could write.

Workload: 200k frames in ~2000 episodes (sorted ids, the layout of a recorded
dataset and numpy's best case): wrench (N, 6), deformation (N, 18, 24, 3) with a
per-channel scale, and F* with pre-contact eligibility from fz; all float32.

Times: the implementations run interleaved, repeat by repeat, in one process on
the same data (medians of ``--repeats``). Memory: each implementation runs once in
its own subprocess that builds the same seeded data, so peak memory is measured
honestly: the peak RSS (``VmHWM``, reset once the inputs exist) minus the RSS at
that point (numpy's temporaries included). For numpy, tracemalloc's peak of one
call is printed as well.

    python benches/bench_metrics.py [--frames 200000] [--episodes 2000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc

import numpy as np

SCALE = np.array([0.5, 1.0, 2.0], np.float32)
THRESHOLD = np.float32(0.2)


def make_data(frames: int, episodes: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Seeded data, generated in blocks straight into float32 arrays."""
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(1, frames), episodes - 1, replace=False))
    ep = np.zeros(frames, np.int64)
    ep[cuts] = 1
    ep = np.cumsum(ep)
    dp = np.empty((frames, 18, 24, 3), np.float32)
    dt = np.empty((frames, 18, 24, 3), np.float32)
    block = 8192
    for lo in range(0, frames, block):
        hi = min(lo + block, frames)
        dp[lo:hi] = rng.standard_normal((hi - lo, 18, 24, 3), dtype=np.float32)
        dt[lo:hi] = rng.standard_normal((hi - lo, 18, 24, 3), dtype=np.float32)
    starts = np.r_[0, cuts]
    pos = np.arange(frames) - starts[ep]
    onset = rng.integers(0, 40, episodes)
    fz = np.where(pos >= onset[ep], -1.0 - rng.random(frames), 0.0).astype(np.float32)
    ref = np.where(rng.random(episodes) < 0.8, -rng.random(episodes) * 5, np.nan)
    return {
        "ep": ep,
        "wp": rng.standard_normal((frames, 6), dtype=np.float32),
        "wt": rng.standard_normal((frames, 6), dtype=np.float32),
        "dp": dp,
        "dt": dt,
        "fp": (rng.standard_normal(frames) - 3).astype(np.float32),
        "ref": ref[ep].astype(np.float32),
        "fz": fz,
    }


# ------------------------------------------------------------------ numpy peers
def _groups(ep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    return starts, np.diff(np.r_[starts, len(ep)])


def np_wrench(p: np.ndarray, t: np.ndarray, ep: np.ndarray) -> np.ndarray:
    starts, counts = _groups(ep)
    d = np.subtract(p, t, dtype=np.float64)
    np.abs(d, out=d)
    return (np.add.reduceat(d, starts, axis=0) / counts[:, None]).mean(axis=0)


def _frame_errors(p: np.ndarray, t: np.ndarray, scale: np.ndarray) -> np.ndarray:
    n = p.shape[0]
    d = np.subtract(p.reshape(n, -1, 3), t.reshape(n, -1, 3))
    np.abs(d, out=d)
    d /= scale
    return d.reshape(n, -1).mean(axis=1, dtype=np.float64)


def np_deformation(p: np.ndarray, t: np.ndarray, ep: np.ndarray, chunk: int | None) -> float:
    n = p.shape[0]
    if chunk is None:
        frame = _frame_errors(p, t, SCALE)
    else:
        frame = np.empty(n)
        for lo in range(0, n, chunk):
            frame[lo : lo + chunk] = _frame_errors(p[lo : lo + chunk], t[lo : lo + chunk], SCALE)
    starts, counts = _groups(ep)
    return float((np.add.reduceat(frame, starts) / counts).mean())


def np_fstar(pred: np.ndarray, ref: np.ndarray, ep: np.ndarray, fz: np.ndarray) -> tuple[float, float]:
    starts, counts = _groups(ep)
    idx = np.arange(len(ep))
    inv = np.repeat(np.arange(len(starts)), counts)
    onset = np.minimum.reduceat(np.where(fz <= -THRESHOLD, idx, len(ep)), starts)
    eligible = idx < onset[inv]
    e, v = inv[eligible], pred[eligible].astype(np.float64)
    order = np.lexsort((v, e))
    e, v = e[order], v[order]
    g = np.flatnonzero(np.r_[True, e[1:] != e[:-1]])
    c = np.diff(np.r_[g, len(e)])
    med = (v[g + (c - 1) // 2] + v[g + c // 2]) / 2
    r = ref[starts[e[g]]].astype(np.float64)  # reference is constant per episode
    err = (med - r)[~np.isnan(r)]
    return float(np.abs(err).mean()), float(err.mean())


# ------------------------------------------------------------------ runners
def make_calls(name: str, d: dict[str, np.ndarray]) -> dict[str, object]:
    """The metric calls of one implementation over the data ``d``."""
    if name == "zerotouch":
        from zerotouch import metrics as m
        from zerotouch.report import evaluate_split

        return {
            "wrench": lambda: m.wrench_mae(d["wp"], d["wt"], d["ep"]),
            "deformation": lambda: m.deformation_mae(d["dp"], d["dt"], d["ep"], scale=SCALE),
            "fstar": lambda: m.fstar_errors(d["fp"], d["ref"], d["ep"], fz=d["fz"]),
            "all (one pass)": lambda: evaluate_split(
                d["ep"],
                wrench_pred=d["wp"],
                wrench_target=d["wt"],
                deformation_pred=d["dp"],
                deformation_target=d["dt"],
                deformation_scale=SCALE,
                fstar_pred=d["fp"],
                fstar_reference=d["ref"],
                fz=d["fz"],
            ),
        }
    chunk = None if name == "numpy" else 2048
    return {
        "wrench": lambda: np_wrench(d["wp"], d["wt"], d["ep"]),
        "deformation": lambda: np_deformation(d["dp"], d["dt"], d["ep"], chunk),
        "fstar": lambda: np_fstar(d["fp"], d["ref"], d["ep"], d["fz"]),
    }


IMPLS = ("zerotouch", "numpy", "numpy-chunked")


def run_times(frames: int, episodes: int, repeats: int) -> dict[str, dict[str, object]]:
    """Median times, the implementations interleaved repeat by repeat so that
    they share the machine's (noisy) conditions; plus each one's result."""
    d = make_data(frames, episodes)
    calls = {impl: make_calls(impl, d) for impl in IMPLS}
    times: dict[str, dict[str, list[float]]] = {i: {k: [] for k in calls[i]} for i in IMPLS}
    values = {i: {k: _plain(c()) for k, c in calls[i].items()} for i in IMPLS}  # warm-up
    for _ in range(repeats):
        for impl in IMPLS:
            for key, call in calls[impl].items():
                t0 = time.perf_counter()
                call()
                times[impl][key].append(time.perf_counter() - t0)
    return {
        i: {"times": {k: float(np.median(v)) for k, v in times[i].items()}, "values": values[i]}
        for i in IMPLS
    }


def run_memory(name: str, frames: int, episodes: int) -> dict[str, float]:
    """Peak memory of one call of every metric, in a fresh process."""
    d = make_data(frames, episodes)
    calls = make_calls(name, d)
    if name == "zerotouch":
        from zerotouch import metrics as m

        m.wrench_mae(d["wp"][:10], d["wt"][:10], d["ep"][:10])  # start the thread pool
    base_kb = _reset_peak()
    for call in calls.values():
        call()
    out = {"peak_extra_mb": (_peak_kb() - base_kb) / 1024}
    if name != "zerotouch":
        tracemalloc.start()
        for call in calls.values():
            call()
        out["tracemalloc_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    return out


def _plain(value: object) -> object:
    if hasattr(value, "aggregates"):
        return value.aggregates()  # type: ignore[union-attr]
    if isinstance(value, dict):
        return {k: float(v) for k, v in value.items()}
    return np.asarray(value, dtype=float).tolist()


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise KeyError(key)


def _reset_peak() -> int:
    """Return freed heap to the OS, reset the peak RSS (Linux ``clear_refs``) and
    return the current RSS in kB, so later temporaries show up in the peak."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass
    return _status_kb("VmRSS")


def _peak_kb() -> int:
    try:
        return _status_kb("VmHWM")
    except (OSError, KeyError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200_000)
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--impl", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.impl:
        print(json.dumps(run_memory(args.impl, args.frames, args.episodes)))
        return
    res = run_times(args.frames, args.episodes, args.repeats)
    for impl in IMPLS:
        cmd = [sys.executable, __file__, "--impl", impl, "--frames", str(args.frames),
               "--episodes", str(args.episodes)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        res[impl].update(json.loads(out))
    zt, np_full, np_chunk = res["zerotouch"], res["numpy"], res["numpy-chunked"]
    print(f"{args.frames} frames, {args.episodes} episodes, median of {args.repeats} interleaved repeats\n")
    print(f"{'metric':<16}{'zerotouch [s]':>14}{'numpy [s]':>12}{'numpy chunked [s]':>19}{'speed-up':>10}")
    total_zt = total_np = 0.0
    for key in ("wrench", "deformation", "fstar"):
        z, a, b = zt["times"][key], np_full["times"][key], np_chunk["times"][key]
        best = min(a, b)
        total_zt += z
        total_np += best
        print(f"{key:<16}{z:>14.4f}{a:>12.4f}{b:>19.4f}{best / z:>9.1f}x")
    print(f"{'total':<16}{total_zt:>14.4f}{'':>12}{total_np:>19.4f}{total_np / total_zt:>9.1f}x")
    one = zt["times"]["all (one pass)"]
    print(f"{'one pass (all)':<16}{one:>14.4f}{'':>31}{total_np / one:>9.1f}x\n")
    print("peak memory above the inputs (peak RSS, own process):")
    for impl in res:
        extra = f"  (tracemalloc peak {res[impl]['tracemalloc_peak_mb']:.1f} MB)" if "tracemalloc_peak_mb" in res[impl] else ""
        print(f"  {impl:<14}{res[impl]['peak_extra_mb']:>9.1f} MB{extra}")
    # The two implementations agree.
    zv, nv = zt["values"], np_full["values"]
    dw = max(abs(zv["wrench"][c] - w) / abs(w) for c, w in zip(zv["wrench"], nv["wrench"]))
    dd = abs(zv["deformation"] - nv["deformation"])
    df = max(abs(zv["fstar"]["mae"] - nv["fstar"][0]), abs(zv["fstar"]["signed"] - nv["fstar"][1]))
    print(f"\nmax difference vs numpy: wrench {dw:.1e} (rel), deformation {dd:.1e}, F* {df:.1e}")


if __name__ == "__main__":
    main()

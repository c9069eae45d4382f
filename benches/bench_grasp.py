"""Speed of the MuJoCo grasp benchmark: per-trial cost by method, and 1 vs 2 processes.

Run: python benches/bench_grasp.py [--trials N]

Prints the median wall time per trial for each method (same trials, one
process), the reference-F* search cost, and the wall time of a reduced
benchmark with 1 and with 2 worker processes (their ratio is the speed-up).
"""

from __future__ import annotations

import argparse
import statistics
import time

from zerotouch.sim import find_reference, make_method, make_trial, run_grasp_benchmark, run_trial


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=3, help="trials per condition")
    args = ap.parse_args()
    conditions = ("unseen_object", "unseen_grasp", "content_shift")
    configs = [make_trial(c, i) for c in conditions for i in range(args.trials)]

    ref_times, refs = [], {}
    for cfg in configs:
        t0 = time.perf_counter()
        refs[cfg.key] = find_reference(cfg).fstar
        ref_times.append(time.perf_counter() - t0)
    print(f"reference search: median {statistics.median(ref_times):.3f} s per configuration")

    base = None
    for name in ("binary", "fixed_force", "oracle", "estimated"):
        times = []
        for cfg in configs:
            r = run_trial(cfg, make_method(name, fixed_force=-3.0), fstar_ref=refs[cfg.key], record=False)
            times.append(r.wall_time)
        med = statistics.median(times)
        base = base or med
        print(f"{name:12s} median {med:.3f} s per trial  ({med / base:.2f}x binary)")

    walls = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        run_grasp_benchmark(trials=args.trials, workers=workers, progress=False)
        walls[workers] = time.perf_counter() - t0
        print(f"benchmark, {args.trials} trials/condition, {workers} process(es): {walls[workers]:.1f} s")
    print(f"speed-up 2 vs 1 processes: {walls[1] / walls[2]:.2f}x")


if __name__ == "__main__":
    main()

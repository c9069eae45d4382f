"""The ``zerotouch grasp-bench`` subcommand (the MuJoCo closed-loop benchmark)."""

from __future__ import annotations

import argparse
from typing import Any

_DEFAULT_CONDITIONS = "unseen_object,unseen_grasp,content_shift"
_DEFAULT_METHODS = "binary,fixed_force,oracle,estimated"


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def add_subcommand(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``grasp-bench`` on an argparse ``subparsers`` object.

    Args:
        subparsers: the result of ``parser.add_subparsers(...)``.

    Returns:
        The subcommand's parser (its ``func`` default runs the benchmark).
    """
    p = subparsers.add_parser(
        "grasp-bench",
        help="closed-loop grasp benchmark in MuJoCo (lift 5 cm, hold 2 s)",
        description=(
            "Run every closure method on the same seeded trials of each condition in "
            "a MuJoCo scene and print a success table with Wilson 95% intervals."
        ),
    )
    p.add_argument("--trials", type=int, default=20, help="trials per condition (default 20)")
    p.add_argument("--seed", type=int, default=0, help="benchmark seed (default 0)")
    p.add_argument(
        "--conditions",
        default=_DEFAULT_CONDITIONS,
        help=f"comma-separated conditions (default {_DEFAULT_CONDITIONS}; "
        "also seen_box, seen_bottle)",
    )
    p.add_argument(
        "--methods",
        default=_DEFAULT_METHODS,
        help=f"comma-separated methods (default {_DEFAULT_METHODS})",
    )
    p.add_argument(
        "--fixed-force",
        type=float,
        default=None,
        help="target of fixed_force in N (negative); default: calibrated on the seen objects",
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default 2)")
    p.add_argument("--out", default=None, help="directory for table.md, trials.json (+ traces)")
    p.add_argument("--record", action="store_true", help="keep per-tick traces (traces.npz)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
    return p


def _run(args: argparse.Namespace) -> int:
    from zerotouch.sim.benchmark import run_grasp_benchmark

    result = run_grasp_benchmark(
        conditions=_csv(args.conditions),
        methods=_csv(args.methods),
        trials=args.trials,
        seed=args.seed,
        fixed_force=args.fixed_force,
        workers=args.workers,
        record=args.record,
        progress=not args.no_progress,
        out=args.out,
    )
    print(result.table_markdown(outcomes=True))
    print(f"{len(result.trials)} trials in {result.wall_time:.1f} s (seed {result.seed})")
    if args.out:
        print(f"wrote {args.out}")
    return 0

"""The ``zerotouch`` console command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import zerotouch
from zerotouch.datasets.cli import add_subcommands as add_dataset_commands
from zerotouch.sim.cli import add_subcommand as add_grasp_bench


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="zerotouch",
        description="ZeroTouch: force-aware grasping from vision (Rust core).",
    )
    parser.add_argument("--version", action="version", version=f"zerotouch {zerotouch.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser(
        "demo",
        help="end-to-end demo: simulate data, Rust inference, tables, replay, closed loop",
        description="Simulate a small visuo-tactile grasp dataset in MuJoCo, run the bundled "
        "decoders in Rust, and write the paper's tables, a controller replay, a short "
        "closed-loop run and figures to an output folder.",
    )
    demo.add_argument("--out", default="zerotouch-demo", help="output folder (default: %(default)s)")
    demo.add_argument("--episodes", type=int, nargs=3, default=(6, 3, 6), metavar=("TRAIN", "VAL", "TEST"),
                      help="episodes to simulate per split (default: 16 8 9)")
    demo.add_argument("--closed-loop-trials", type=int, default=3, help="closed-loop trials per condition and method")
    demo.add_argument("--seed", type=int, default=7, help="seed of the simulated dataset")
    demo.add_argument("--model", default=None, help="model folder (encoder/, decoder.safetensors, ablation/); default: the bundled one")
    demo.add_argument("--no-progress", action="store_true", help="hide progress bars")
    demo.set_defaults(func=_demo)
    add_grasp_bench(sub)
    add_dataset_commands(sub)
    return parser


def _demo(args: argparse.Namespace) -> int:
    from zerotouch.pipeline import run_pipeline_demo

    metrics = run_pipeline_demo(
        args.out,
        episodes=tuple(args.episodes),
        closed_loop_trials=args.closed_loop_trials,
        seed=args.seed,
        model_dir=args.model,
        progress=not args.no_progress,
    )
    print(metrics["tables"]["offline"])
    print()
    print(metrics["tables"]["ablation"])
    if "goals" in metrics["tables"]:
        print()
        print(metrics["tables"]["goals"])
    print(f"\nreport: {args.out}/report.md ({metrics['seconds']['total']:.0f} s)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``zerotouch`` command; returns the process exit code."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

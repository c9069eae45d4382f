"""The ``zerotouch`` console command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import zerotouch


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="zerotouch",
        description="ZeroTouch: force-aware grasping from vision (Rust core).",
    )
    parser.add_argument("--version", action="version", version=f"zerotouch {zerotouch.__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    from zerotouch.sim.cli import add_subcommand as add_grasp_bench

    add_grasp_bench(subparsers)
    return parser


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

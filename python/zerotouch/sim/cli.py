"""The ``zerotouch grasp-bench`` subcommand (the MuJoCo closed-loop benchmark)."""

from __future__ import annotations

import argparse
import sys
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
            "a MuJoCo scene (or robosuite's Lift with a robot arm, --sim robosuite) and "
            "print a success table with Wilson 95% intervals."
        ),
    )
    p.add_argument(
        "--sim",
        choices=("mujoco", "robosuite"),
        default="mujoco",
        help="simulator: zerotouch's MuJoCo scene (default) or robosuite's Lift with a robot arm "
        "(needs the robosuite extra; its conditions and methods are listed in the README)",
    )
    p.add_argument("--robot", default="Panda", help="robosuite robot (--sim robosuite; default Panda)")
    p.add_argument("--gripper", default=None, help="robosuite gripper (--sim robosuite; default the robot's)")
    p.add_argument("--trials", type=int, default=20, help="trials per condition (default 20)")
    p.add_argument("--seed", type=int, default=0, help="benchmark seed (default 0)")
    p.add_argument(
        "--conditions",
        default=None,
        help=f"comma-separated conditions (default {_DEFAULT_CONDITIONS}; "
        "also seen_box, seen_bottle; --sim robosuite: lift,heavy,large,slippery,fragile)",
    )
    p.add_argument(
        "--methods",
        default=None,
        help=f"comma-separated methods (default {_DEFAULT_METHODS}; also learned "
        "(a model folder, --model); --sim robosuite: binary,fixed_force,oracle, also estimated "
        "and learned with --model DIR)",
    )
    p.add_argument(
        "--fixed-force",
        type=float,
        default=None,
        help="target of fixed_force in N (negative); default: calibrated on the seen objects",
    )
    p.add_argument(
        "--model",
        default=None,
        help="model folder of the learned method (encoder/ + decoder.safetensors; "
        "default: the bundled model; --sim robosuite: required, no default)",
    )
    p.add_argument(
        "--fstar-scale",
        type=float,
        default=None,
        help="grip safety factor of the learned method's controller (TerminationController fstar_scale); "
        "default: the model folder's controller.json, 1 without one (--sim mujoco only)",
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default 2; --sim robosuite: 1)")
    p.add_argument("--out", default=None, help="directory for table.md, trials.json (+ traces)")
    p.add_argument("--record", action="store_true", help="keep per-tick traces (traces.npz)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
    return p


def _fail(message: str) -> int:
    print(f"zerotouch grasp-bench: error: {message}", file=sys.stderr)
    return 2


def _run(args: argparse.Namespace) -> int:
    if args.sim == "robosuite":
        from zerotouch.robosuite.benchmark import DEFAULT_CONDITIONS as rc
        from zerotouch.robosuite.benchmark import DEFAULT_METHODS as rm

        default_conditions, default_methods = ",".join(rc), ",".join(rm)
    else:
        default_conditions, default_methods = _DEFAULT_CONDITIONS, _DEFAULT_METHODS
    if args.conditions is None:
        args.conditions = default_conditions
    if args.methods is None:
        args.methods = default_methods
    conditions, methods = _csv(args.conditions), _csv(args.methods)
    if not conditions:
        return _fail(f"--conditions: expected at least one condition, found {args.conditions!r}")
    if not methods:
        return _fail(f"--methods: expected at least one method, found {args.methods!r}")
    if args.out is not None:
        from zerotouch.errors import InvalidInputError
        from zerotouch.sim.benchmark import check_output_dir

        try:  # before any trial runs
            check_output_dir(args.out)
        except InvalidInputError as e:
            return _fail(f"--out: {e}")
    if args.sim == "robosuite":
        if args.fstar_scale is not None:
            return _fail("--fstar-scale: only with --sim mujoco (the robosuite learned method uses the model "
                         "folder's controller.json)")
        return _run_robosuite(args, conditions, methods)
    from zerotouch.sim.benchmark import run_grasp_benchmark

    try:
        result = run_grasp_benchmark(
            conditions=conditions,
            methods=methods,
            trials=args.trials,
            seed=args.seed,
            fixed_force=args.fixed_force,
            workers=args.workers,
            record=args.record,
            progress=not args.no_progress,
            out=args.out,
            model=args.model,
            fstar_scale=args.fstar_scale,
        )
    except (ValueError, FileNotFoundError) as e:
        return _fail(str(e))
    print(result.table_markdown(outcomes=True))
    print(f"{len(result.trials)} trials in {result.wall_time:.1f} s (seed {result.seed})")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _run_robosuite(args: argparse.Namespace, conditions: list[str], methods: list[str]) -> int:
    from zerotouch.robosuite.benchmark import run_robosuite_benchmark

    try:
        result = run_robosuite_benchmark(
            conditions=conditions,
            methods=methods,
            trials=args.trials,
            seed=args.seed,
            fixed_force=args.fixed_force,
            robot=args.robot,
            gripper=args.gripper,
            model=args.model if "learned" in methods else None,
            record=args.record,
            progress=not args.no_progress,
            out=args.out,
        )
    except (ValueError, FileNotFoundError) as e:
        return _fail(str(e))
    print(result.table_markdown(outcomes=True))  # ends with the run's notes (e.g. the learned gap)
    print(f"{len(result.trials)} trials in {result.wall_time:.1f} s (seed {result.seed})")
    if args.out:
        print(f"wrote {args.out}")
    return 0

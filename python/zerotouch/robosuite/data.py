"""LeRobot datasets recorded in robosuite, with zerotouch's LeRobot writer.

:func:`generate_robosuite_dataset` records scripted grasps of the robosuite
benchmark's cubes (:data:`zerotouch.robosuite.benchmark.CONDITIONS`) with the
ZeroTouch rule driven by the sensor oracle (true pad ``Fz``, the reference F*),
through :class:`zerotouch.robosuite.ZeroTouchWrapper`, and writes them with
:class:`zerotouch.datasets.LeRobotWriter` in the features of
:func:`zerotouch.datasets.generator.features` -- the same layout as the MuJoCo
datasets, so :func:`zerotouch.datasets.load_lerobot` and :mod:`zerotouch.training`
read them unchanged:

- ``observation.images.wrist``: the eye-in-hand image (upright);
- ``observation.state``: ``[measured closure, gx, gy, gz]``; ``action``: ``[TCP x, y,
  z, closure command]`` (the TCP position reached, robosuite's OSC tracks the
  scripted target); ``observation.environment_state``: the pad wrench;
- gravity: the unit gravity direction in the gripper frame (the wrapper's
  ``R.T @ (0, 0, -9.81)`` divided by 9.81, as the MuJoCo datasets store it);
- the left-pad wrench in the pad frame (compression negative) and the elastic-pad
  deformation / contact maps (:func:`zerotouch.tactile.pad_maps`) of the pad contacts.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["generate_robosuite_dataset"]


def generate_robosuite_dataset(
    root: str | Path,
    episodes: dict[str, int] | None = None,
    *,
    conditions: Sequence[str] | None = None,
    seed: int = 0,
    robot: str = "Panda",
    gripper: str | None = None,
    image_size: int = 64,
    protocol: Any = None,
    progress: bool = True,
) -> Path:
    """Record robosuite grasp episodes and write them as a LeRobotDataset v3.0.

    Args:
        root: output folder (must be empty or absent).
        episodes: split -> episodes per condition (default ``{"train": 4,
            "validation": 1, "test": 1}``); splits are written in this order.
        conditions: benchmark conditions to record (default all).
        seed: seed of the trial variations (each split uses its own trials).
        robot: robosuite robot.
        gripper: gripper type (None: the robot's default).
        image_size: wrist image side, pixels.
        protocol: a :class:`zerotouch.robosuite.RobosuiteProtocol` (default: the
            benchmark's: lift 5 cm, hold 2 s).
        progress: show a progress bar.

    Returns:
        The dataset root.
    """
    from zerotouch.datasets.generator import features
    from zerotouch.datasets.generator import ENV_STATE
    from zerotouch.datasets.lerobot import ACTION, CONTACT, DEFORMATION, GRAVITY, STATE, WRENCH, WRIST, LeRobotWriter
    from zerotouch.errors import InvalidInputError
    from zerotouch.robosuite.benchmark import CONDITIONS, RobosuiteProtocol, make_robosuite_trial, make_robosuite_method, reference_fstar, run_robosuite_trial
    from zerotouch.robosuite.env import ZeroTouchWrapper, make_env
    from zerotouch.sim.benchmark import _progress
    from zerotouch.tactile import pad_maps

    plan = dict(episodes) if episodes is not None else {"train": 4, "validation": 1, "test": 1}
    for split, n in plan.items():
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 10_000:
            raise InvalidInputError(f"episodes[{split!r}]: expected an integer in [0, 10000], found {n!r}")
    conds = list(CONDITIONS) if conditions is None else list(conditions)
    if not conds:
        raise InvalidInputError("conditions: expected at least one condition, found none")
    for c in conds:
        if c not in CONDITIONS:
            raise InvalidInputError(f"conditions: expected keys of {list(CONDITIONS)}, found {c!r}")
    p = protocol if protocol is not None else RobosuiteProtocol()
    writer = LeRobotWriter(root, features(image_size), fps=20, robot_type=f"robosuite_{robot.lower()}")
    ranges: dict[str, tuple[int, int]] = {}
    bar = _progress(len(conds) * sum(plan.values()), progress)
    count = 0
    offset = 0
    for split, n in plan.items():
        start = count
        for c in conds:
            cond = CONDITIONS[c]
            env = make_env(robot, gripper=gripper, cube=cond.cube, camera=True, image_size=image_size)
            try:
                w = ZeroTouchWrapper(env)
                step = p.step_width / (w.open_width - w.closed_width)
                for i in range(n):
                    trial = make_robosuite_trial(cond, offset + i, seed)
                    frames: list[dict[str, Any]] = []
                    phases: list[str] = []

                    def record(obs: dict[str, Any], command: float, phase: str) -> None:
                        pts, normal, tangential = [], [], []
                        for r, f, _ in w.pad_contacts():
                            pts.append(r[:2])
                            normal.append(max(-float(f[2]), 0.0))
                            tangential.append(f[:2])
                        deformation, contact = pad_maps(np.reshape(pts, (-1, 2)), np.asarray(normal), np.reshape(tangential, (-1, 2)))
                        gravity = (np.asarray(obs["gravity"]) / 9.81).astype(np.float32)
                        wrench = np.asarray(obs["wrench"], np.float32)
                        frames.append({
                            WRIST: obs["image"],
                            STATE: np.concatenate([[obs["gripper"]], gravity]).astype(np.float32),
                            ENV_STATE: wrench,
                            ACTION: np.concatenate([obs["eef_pos"], [command]]).astype(np.float32),
                            GRAVITY: gravity,
                            WRENCH: wrench,
                            DEFORMATION: deformation,
                            CONTACT: contact,
                        })
                        phases.append(phase)

                    method = make_robosuite_method("oracle", fixed_force=-1.0, estimator=None, seed=seed, step=step)
                    r = run_robosuite_trial(w, trial, method, protocol=p, on_tick=record)
                    out = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
                    meta = {
                        "split": split, "condition": c, "object": c, "appearance": c,
                        "mass": trial.cube.mass, "friction": trial.cube.friction,
                        "compression_limit": trial.cube.compression_limit,
                        "required_force": -reference_fstar(trial.cube.mass, trial.cube.friction, trial.cube.compression_limit, p),
                        "closing_start": phases.index("closing"), "success": bool(r.success), "lifted": r.lift,
                        "robot": robot, "gripper": type(w.gripper).__name__,
                    }
                    writer.add_episode(out, task=f"grasp the {c} cube and lift it 5 cm", meta=meta)
                    count += 1
                    bar.update(1)
            finally:
                env.close()
        offset += n
        if count > start:
            ranges[split] = (start, count)
    bar.close()
    return Path(writer.finalize(splits=ranges))

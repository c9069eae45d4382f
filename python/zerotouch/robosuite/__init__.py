"""ZeroTouch on robosuite arms (needs the ``robosuite`` extra: robosuite 1.5.1, mujoco < 3.10).

- :mod:`zerotouch.robosuite.env` -- :func:`make_env` (robosuite's Lift with a cube
  of chosen size, mass, friction; headless, shadows off, images the right way up)
  and :class:`ZeroTouchWrapper`, which gives the ZeroTouch observation (wrist RGB,
  gripper closure and width, gravity in the gripper frame, the pad wrench in a pad
  frame with compression negative) and applies an absolute gripper command.
- :mod:`zerotouch.robosuite.benchmark` -- :func:`run_robosuite_benchmark`, the
  closed-loop benchmark behind ``zerotouch grasp-bench --sim robosuite``, and
  :class:`RobosuiteModelEstimator`, a model folder on the wrist image for its
  ``learned`` method.
- :mod:`zerotouch.robosuite.data` -- :func:`generate_robosuite_dataset`, LeRobot
  datasets written with :class:`zerotouch.datasets.LeRobotWriter`.

Importing this package imports neither robosuite nor mujoco; they are imported
(after :func:`zerotouch._rendering.ensure_gl_backend`) when an environment is made.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CUBES": "env",
    "CubeSpec": "env",
    "ZeroTouchWrapper": "env",
    "make_env": "env",
    "CONDITIONS": "benchmark",
    "DEFAULT_CONDITIONS": "benchmark",
    "DEFAULT_METHODS": "benchmark",
    "METHOD_NAMES": "benchmark",
    "RobosuiteBenchmarkResult": "benchmark",
    "RobosuiteCondition": "benchmark",
    "RobosuiteModelEstimator": "benchmark",
    "RobosuiteProtocol": "benchmark",
    "RobosuiteTrial": "benchmark",
    "make_robosuite_method": "benchmark",
    "make_robosuite_trial": "benchmark",
    "reference_fstar": "benchmark",
    "run_robosuite_benchmark": "benchmark",
    "run_robosuite_trial": "benchmark",
    "generate_robosuite_dataset": "data",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'zerotouch.robosuite' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"zerotouch.robosuite.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

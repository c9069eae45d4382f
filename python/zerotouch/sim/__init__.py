"""Closed-loop grasp benchmark in MuJoCo (needs the ``sim`` extra: ``mujoco``).

- :mod:`zerotouch.sim.objects` -- :class:`ObjectSpec` and the object catalogue
  (box, bottle, water-filled bottle, can, and the training-only objects of the
  dataset generator).
- :mod:`zerotouch.sim.scene` -- the MJCF scene and :class:`GraspEnv`: a parallel
  two-finger gripper on a movable base with compliant force-sensing pads, a wrist
  camera, gravity in the gripper frame.
- :mod:`zerotouch.sim.protocol` -- conditions, seeded trial configurations and
  the approach / close / lift 5 cm / hold 2 s protocol (:func:`run_trial`).
- :mod:`zerotouch.sim.methods` -- closure methods (binary, fixed force, the
  ZeroTouch rule with oracle, noisy or user-supplied estimates).
- :mod:`zerotouch.sim.reference` -- the reference-F* search (data collection).
- :mod:`zerotouch.sim.estimator` -- :class:`DecoderEstimator` (wrist camera ->
  frozen encoder -> Rust decoder) and the ``learned`` method's
  :class:`ModelEstimator` behind :class:`RestrictedEstimator`, which only passes a
  :class:`RobotObservation` (wrist image, gripper, gravity).
- :mod:`zerotouch.sim.benchmark` -- :func:`run_grasp_benchmark` and
  :class:`BenchmarkResult`.

Names are imported lazily, so that ``zerotouch.sim.cli`` (the ``grasp-bench``
subcommand) can be registered without MuJoCo installed.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CATALOG": "objects",
    "TRAINING_OBJECTS": "objects",
    "ObjectSpec": "objects",
    "get_object": "objects",
    "SCENE_CAMERA": "scene",
    "SIDES": "scene",
    "WRIST_CAMERA": "scene",
    "ContactPoint": "scene",
    "GraspEnv": "scene",
    "GraspPose": "scene",
    "GripperSpec": "scene",
    "build_scene": "scene",
    "scene_xml": "scene",
    "CONDITIONS": "protocol",
    "PAPER_CONDITIONS": "protocol",
    "TRAINING_CONDITIONS": "protocol",
    "CONTENT_VARIANT_CONDITIONS": "protocol",
    "training_condition_keys": "protocol",
    "Condition": "protocol",
    "ProtocolSpec": "protocol",
    "TrialConfig": "protocol",
    "TrialResult": "protocol",
    "make_trial": "protocol",
    "run_trial": "protocol",
    "METHOD_NAMES": "methods",
    "BinaryClosure": "methods",
    "ZeroTouchClosure": "methods",
    "OracleEstimator": "methods",
    "FixedForceEstimator": "methods",
    "NoisyEstimator": "methods",
    "make_method": "methods",
    "Reference": "reference",
    "ReferenceSpec": "reference",
    "find_reference": "reference",
    "replay_demo": "reference",
    "DecoderEstimator": "estimator",
    "ModelEstimator": "estimator",
    "PrivilegedFieldError": "estimator",
    "RestrictedEstimator": "estimator",
    "RobotObservation": "estimator",
    "load_model_dir": "estimator",
    "make_renderer": "scene",
    "BenchmarkResult": "benchmark",
    "calibrate_fixed_force": "benchmark",
    "run_grasp_benchmark": "benchmark",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'zerotouch.sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"zerotouch.sim.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

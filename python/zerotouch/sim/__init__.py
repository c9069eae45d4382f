"""Closed-loop grasp benchmark in MuJoCo (needs the ``sim`` extra: ``mujoco``).

- :mod:`zerotouch.sim.objects` -- :class:`ObjectSpec` and the object catalogue
  (box, bottle, water-filled bottle, can).
- :mod:`zerotouch.sim.scene` -- the MJCF scene and :class:`GraspEnv`: a parallel
  two-finger gripper on a movable base with compliant force-sensing pads, a wrist
  camera, gravity in the gripper frame.
"""

from __future__ import annotations

from zerotouch.sim.objects import CATALOG, ObjectSpec, get_object
from zerotouch.sim.scene import (
    SCENE_CAMERA,
    SIDES,
    WRIST_CAMERA,
    ContactPoint,
    GraspEnv,
    GraspPose,
    GripperSpec,
    build_scene,
    scene_xml,
)

__all__ = [
    "CATALOG",
    "ObjectSpec",
    "get_object",
    "SCENE_CAMERA",
    "SIDES",
    "WRIST_CAMERA",
    "ContactPoint",
    "GraspEnv",
    "GraspPose",
    "GripperSpec",
    "build_scene",
    "scene_xml",
]

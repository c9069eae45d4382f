"""Simulated visuo-tactile grasp episodes from the MuJoCo scene, in LeRobot v3.0 layout.

Each episode is one scripted grasp in :class:`zerotouch.sim.scene.GraspEnv`, recorded at
``fps`` frames per second (one control tick per frame):

1. **approach** -- the gripper (open to the object width plus a margin) descends from
   ``approach_height`` above the grasp pose to the grasp pose; no contact. These are
   the pre-contact frames that supervise F*.
2. **closing** -- the closure command advances by ``close_step`` per frame (a
   position-controlled squeeze) until the left pad's normal force reaches the
   episode's required grip force, then the command is held (the data-collection
   operator's choice of a closure that lifts and holds).
3. **settle** and **lift** -- the gripper is held for ``settle_frames`` frames, then
   the base lifts the object by 5 cm and holds it.

The required grip force is the friction-limited force to carry the object with both
pads, times a safety factor, raised for off-centre grasps (a lever arm about the
pinch axis), capped below the object's compression limit:
``F = min(safety * m g / (2 mu) * (1 + lever_gain * |offset|), limit_fraction * limit)`` -- it
depends on the (visible) object and grasp configuration, and on the (invisible) mass.

Per frame the dataset stores the wrist-camera RGB image (headless ``mujoco.Renderer``;
EGL or OSMesa is chosen without a display), the state vector ``[closure, gx, gy, gz]``
(``observation.state``), the wrench again as ``observation.environment_state``, the action ``[TCP target x, y, z, commanded closure]``, the
gravity direction in the gripper frame, the left-pad wrench ``Fx..Mz`` in the sensor
frame (compression negative) and the (18, 24, 3) deformation / (18, 24) contact maps
of the elastic-pad model (:mod:`zerotouch.tactile`) computed from the contacts on that
pad, stored flat (see :func:`features`).

Splits by episode, like the paper: ``train`` (seen objects ``box`` and ``bottle``,
centred grasps with seeded pose and object variation), ``validation`` (held-out
grasp configurations of the training objects, stronger object variations and a
colour/instance variation) and ``test`` (unseen object ``can``, an off-centre grasp
of the bottle near its end, and the water-filled bottle: a load shift).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zerotouch.datasets.lerobot import (
    ACTION,
    CONTACT,
    DEFORMATION,
    GRAVITY,
    GRAVITY_NAMES,
    STATE,
    WRENCH,
    WRENCH_NAMES,
    WRIST,
    LeRobotWriter,
    tactile_names,
)
from zerotouch.tactile import PadModel, pad_maps

__all__ = ["ACTION_NAMES", "ENV_STATE", "GRIPPER_ACTION_INDEX", "STATE_NAMES", "EpisodeSpec", "GeneratorConfig", "episode_specs", "generate_dataset", "record_episode", "features"]

SPLITS = ("train", "validation", "test")


@dataclass(frozen=True)
class EpisodeSpec:
    """One scripted grasp.

    Attributes:
        split: ``train``, ``validation`` or ``test``.
        condition: what the episode varies (``seen``, ``held_out_grasp``,
            ``object_variation``, ``color_variation``, ``unseen_object``,
            ``off_center``, ``load_shift``).
        object: catalogue object name (:data:`zerotouch.sim.objects.CATALOG`).
        seed: seed of the object's physical perturbation.
        variation: perturbation scale (0 = the catalogue object).
        offset: grasp offset along the object's long axis (world x), m.
        yaw: rotation of the grasp about world z, rad.
        tilt: lean about the gripper y (pinch) axis, rad (changes gravity in the gripper frame).
        roll: rotation about the gripper x axis, rad (tilts the pinch axis).
        height: grasp height offset from the object's centre, m.
        rgba: colour override, or None.
    """

    split: str
    condition: str
    object: str
    seed: int
    variation: float = 1.0
    offset: float = 0.0
    yaw: float = 0.0
    tilt: float = 0.0
    roll: float = 0.0
    height: float = 0.0
    rgba: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class GeneratorConfig:
    """Settings of the generator.

    Attributes:
        image_size: wrist image height = width, pixels.
        fps: frames per second (= control rate of the scene).
        approach_height: start height above the grasp pose, m.
        open_margin: initial pad gap minus object width, m.
        close_step: closure increment per frame while closing.
        settle_frames: frames held after closing, before the lift.
        lift: lift height, m.
        lift_hold_frames: frames held after the lift.
        safety: safety factor of the required grip force.
        lever_gain: growth of the grip force per metre of grasp offset.
        limit_fraction: the grip force never exceeds this fraction of the object's
            compression limit (the operator does not crush the object).
        max_closing_frames: closing gives up after this many frames.
        pad: the elastic-pad model.
    """

    image_size: int = 64
    fps: int = 25
    approach_height: float = 0.05
    open_margin: float = 0.02
    close_step: float = 0.01
    settle_frames: int = 10
    lift: float = 0.05
    lift_hold_frames: int = 6
    safety: float = 5.0
    lever_gain: float = 10.0
    limit_fraction: float = 0.8
    max_closing_frames: int = 60
    pad: PadModel = PadModel(height=0.030, width=0.024)


STATE_NAMES = ["gripper_closure", *GRAVITY_NAMES]
ENV_STATE = "observation.environment_state"
ACTION_NAMES = ["base_x", "base_y", "base_z", "gripper_closure_command"]
GRIPPER_ACTION_INDEX = 3


def features(image_size: int, grid: tuple[int, int] = (18, 24)) -> dict[str, dict[str, Any]]:
    """The LeRobot feature specs of a generated dataset (docs/spec-extensions.md).

    The policy-facing vectors: ``observation.state`` is ``[gripper_closure, gx, gy,
    gz]`` (4,) and ``observation.environment_state`` is the wrench ``[Fx..Mz]`` (6,),
    the two inputs that lerobot's ACT and diffusion policies read besides the
    cameras, so the force reaches a policy; ``action`` is ``[base_x, base_y, base_z, gripper_closure_command]`` (4,),
    the TCP target (m, world) and the gripper command. The wrench and the gravity are
    also their own features, and the tactile maps are flat float vectors (row-major,
    names from :func:`zerotouch.datasets.tactile_names`), which lerobot's tools
    handle (they fail on (18, 24, 3) array features).

    Args:
        image_size: wrist image side, pixels.
        grid: tactile grid (rows, cols).

    Returns:
        feature name -> ``{"dtype", "shape", "names"}``.
    """
    gh, gw = grid
    return {
        WRIST: {"dtype": "image", "shape": [image_size, image_size, 3], "names": ["height", "width", "channels"]},
        STATE: {"dtype": "float32", "shape": [len(STATE_NAMES)], "names": list(STATE_NAMES)},
        ENV_STATE: {"dtype": "float32", "shape": [6], "names": list(WRENCH_NAMES)},
        ACTION: {"dtype": "float32", "shape": [len(ACTION_NAMES)], "names": list(ACTION_NAMES)},
        GRAVITY: {"dtype": "float32", "shape": [3], "names": list(GRAVITY_NAMES)},
        WRENCH: {"dtype": "float32", "shape": [6], "names": list(WRENCH_NAMES)},
        DEFORMATION: {"dtype": "float32", "shape": [gh * gw * 3], "names": tactile_names(gh, gw, ["dz", "dx", "dy"])},
        CONTACT: {"dtype": "float32", "shape": [gh * gw], "names": tactile_names(gh, gw, None)},
    }


def episode_specs(n_train: int = 48, n_validation: int = 12, n_test: int = 12, *, seed: int = 0) -> list[EpisodeSpec]:
    """The paper-like episode plan: train, validation and test conditions.

    Args:
        n_train: training episodes (box and bottle, centred grasps, seeded variation).
        n_validation: validation episodes, split evenly over held-out grasps, object
            variations and colour variations.
        n_test: test episodes, split evenly over the unseen can, an off-centre
            bottle grasp and the filled bottle.
        seed: seed of the plan.

    Returns:
        The specs in split order (train, validation, test).
    """
    rng = np.random.default_rng(seed)
    specs: list[EpisodeSpec] = []

    def pose(offset_range: tuple[float, float], tilt: float) -> dict[str, float]:
        lo, hi = offset_range
        return {
            "offset": float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi)),
            "yaw": float(rng.uniform(-0.25, 0.25)),
            "tilt": float(rng.uniform(-tilt, tilt)),
            "roll": float(rng.uniform(-0.5 * tilt, 0.5 * tilt)),
            "height": float(rng.uniform(-0.004, 0.006)),
        }

    train_objects = ("box", "bottle")
    for i in range(n_train):
        specs.append(EpisodeSpec("train", "seen", train_objects[i % 2], seed=int(rng.integers(1 << 30)), **pose((0.0, 0.015), 0.25)))
    kinds = ("held_out_grasp", "object_variation", "color_variation")
    for i in range(n_validation):
        kind = kinds[i % 3]
        obj = train_objects[(i // 3) % 2]
        s = int(rng.integers(1 << 30))
        if kind == "held_out_grasp":
            specs.append(EpisodeSpec("validation", kind, obj, seed=s, **pose((0.015, 0.025), 0.35)))
        elif kind == "object_variation":
            specs.append(EpisodeSpec("validation", kind, obj, seed=s, variation=2.0, **pose((0.0, 0.015), 0.25)))
        else:
            tint = tuple(float(x) for x in rng.uniform(0.2, 0.9, 3)) + (1.0,)
            specs.append(EpisodeSpec("validation", kind, obj, seed=s, rgba=tint, **pose((0.0, 0.015), 0.25)))  # type: ignore[arg-type]
    tests = (("unseen_object", "can", (0.0, 0.012)), ("off_center", "bottle", (0.055, 0.065)), ("load_shift", "bottle_filled", (0.0, 0.015)))
    for i in range(n_test):
        kind, obj, rng_off = tests[i % 3]
        specs.append(EpisodeSpec("test", kind, obj, seed=int(rng.integers(1 << 30)), **pose(rng_off, 0.25)))
    return specs


def _grasp_pose(spec: EpisodeSpec, obj: Any) -> Any:
    from zerotouch.sim.scene import GraspPose

    return GraspPose(position=(spec.offset, 0.0, obj.half_height + spec.height), yaw=spec.yaw, tilt=spec.tilt, roll=spec.roll)


def required_force(obj: Any, spec: EpisodeSpec, config: GeneratorConfig) -> float:
    """The grip force (N, > 0) the scripted closure squeezes to (see module doc)."""
    force = config.safety * obj.mass * 9.81 / (2.0 * obj.friction) * (1.0 + config.lever_gain * abs(spec.offset))
    return float(min(force, config.limit_fraction * obj.compression_limit))


def _ensure_gl() -> None:
    """Pick a headless OpenGL backend right before mujoco renders (never at import)."""
    from zerotouch._rendering import ensure_gl_backend

    ensure_gl_backend()


class _Recorder:
    """Renders the wrist camera and reads the pad of one environment."""

    def __init__(self, env: Any, config: GeneratorConfig) -> None:
        _ensure_gl()
        import mujoco

        from zerotouch.sim.scene import WRIST_CAMERA

        self.env = env
        self.config = config
        self.camera = WRIST_CAMERA
        self.renderer = mujoco.Renderer(env.model, config.image_size, config.image_size)
        flags = self.renderer.scene.flags
        for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            flags[f] = 0

    def close(self) -> None:
        self.renderer.close()

    def frame(self, command: float) -> dict[str, Any]:
        env = self.env
        self.renderer.update_scene(env.data, camera=self.camera)
        image = self.renderer.render().copy()
        contacts = env.pad_contacts("left")
        wrench = np.zeros(6)
        pts, normal, tangential = [], [], []
        for c in contacts:
            wrench[:3] += c.force
            wrench[3:] += np.cross(c.position, c.force)
            pts.append(c.position[:2])
            normal.append(max(-float(c.force[2]), 0.0))
            tangential.append(c.force[:2])
        deformation, contact = pad_maps(np.reshape(pts, (-1, 2)), np.asarray(normal), np.reshape(tangential, (-1, 2)), self.config.pad)
        gravity = np.asarray(env.gravity_local(), dtype=np.float32)
        return {
            WRIST: image,
            STATE: np.concatenate([[env.closure], gravity]).astype(np.float32),
            ENV_STATE: wrench.astype(np.float32),
            ACTION: np.concatenate([env.base_target, [command]]).astype(np.float32),
            GRAVITY: gravity,
            WRENCH: wrench.astype(np.float32),
            DEFORMATION: deformation,
            CONTACT: contact,
        }


def record_episode(spec: EpisodeSpec, config: GeneratorConfig = GeneratorConfig(), *, recorder: Any = None) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """Simulate and record one episode.

    Args:
        spec: the grasp to record.
        config: generator settings.
        recorder: internal reuse hook (None: a fresh environment and renderer).

    Returns:
        ``(frames, meta)``: feature name -> (T, ...) arrays, and the episode's
        metadata (split, condition, object, success, required force, ...).
    """
    _ensure_gl()  # before the scene imports mujoco
    from zerotouch.sim.objects import get_object
    from zerotouch.sim.scene import GraspEnv

    obj = get_object(spec.object)
    if spec.variation > 0:
        obj = obj.perturbed(np.random.default_rng(spec.seed), scale=spec.variation)
    if spec.rgba is not None:
        obj = replace(obj, rgba=spec.rgba)
    env = GraspEnv(obj, control_hz=float(config.fps))
    rec = _Recorder(env, config)
    try:
        pose = _grasp_pose(spec, obj)
        gap = 2.0 * obj.half_width + config.open_margin
        start = replace(pose, position=(pose.position[0], pose.position[1], pose.position[2] + config.approach_height))
        env.reset(start, closure=env.closure_for_gap(gap))
        env.set_base_target(pose.position)
        frames: list[dict[str, Any]] = []
        command = env.closure
        target = required_force(obj, spec, config)
        # approach: until the base reaches the grasp pose (plus two still frames)
        n_approach = int(np.ceil(config.approach_height / env.gripper.base_speed * config.fps)) + 2
        for _ in range(n_approach):
            env.step(command)
            frames.append(rec.frame(command))
        # closing: advance the command until the required force is reached
        closing_start = len(frames)
        reached = False
        for _ in range(config.max_closing_frames):
            command = min(1.0, command + config.close_step)
            env.step(command)
            frames.append(rec.frame(command))
            if -float(frames[-1][WRENCH][2]) >= target:
                reached = True
                command = env.closure
                break
        for _ in range(config.settle_frames):
            env.step(command)
            frames.append(rec.frame(command))
        z0 = float(env.object_position[2])
        env.set_base_target(np.asarray(pose.position) + np.array([0.0, 0.0, config.lift]))
        n_lift = int(np.ceil(config.lift / env.gripper.base_speed * config.fps)) + config.lift_hold_frames
        for _ in range(n_lift):
            env.step(command)
            frames.append(rec.frame(command))
        lifted = float(env.object_position[2]) - z0
        success = bool(reached and lifted > 0.8 * config.lift and env.peak_compression() <= obj.compression_limit)
    finally:
        rec.close()
    out = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
    meta = {
        "split": spec.split,
        "condition": spec.condition,
        "object": spec.object,
        "appearance": obj.appearance,
        "mass": float(obj.mass),
        "friction": float(obj.friction),
        "offset": spec.offset,
        "tilt": spec.tilt,
        "roll": spec.roll,
        "yaw": spec.yaw,
        "required_force": target,
        "closing_start": closing_start,
        "success": success,
        "lifted": lifted,
    }
    return out, meta


def _progress(iterable: Iterable[Any], total: int, desc: str, enabled: bool) -> Iterable[Any]:
    if not enabled:
        return iterable
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return iterable
    return tqdm(iterable, total=total, desc=desc, leave=False)


def generate_dataset(
    root: str | Path,
    specs: list[EpisodeSpec] | None = None,
    config: GeneratorConfig = GeneratorConfig(),
    *,
    progress: bool = True,
) -> Path:
    """Generate simulated grasp episodes and write them as a LeRobotDataset v3.0.

    Needs ``mujoco`` and a headless OpenGL (EGL or OSMesa, chosen by zerotouch; picked
    right before the first render when unset).

    Args:
        root: output folder (must be empty or absent).
        specs: episodes to record (default :func:`episode_specs`); they are written
            in split order so ``info.json`` ``splits`` are contiguous ranges.
        config: generator settings.
        progress: show a progress bar.

    Returns:
        The dataset root.
    """
    specs = episode_specs() if specs is None else list(specs)
    order = sorted(range(len(specs)), key=lambda i: SPLITS.index(specs[i].split) if specs[i].split in SPLITS else len(SPLITS))
    specs = [specs[i] for i in order]
    writer = LeRobotWriter(root, features(config.image_size, (config.pad.gh, config.pad.gw)), fps=config.fps, robot_type="zerotouch_sim_parallel_gripper")
    ranges: dict[str, list[int]] = {}
    for i, spec in enumerate(_progress(specs, len(specs), "simulating episodes", progress)):
        frames, meta = record_episode(spec, config)
        meta["spec"] = repr(asdict(spec))
        writer.add_episode(frames, task=f"grasp the {meta['appearance']} and lift it 5 cm", meta=meta)
        r = ranges.setdefault(spec.split, [i, i + 1])
        r[1] = i + 1
    return writer.finalize(splits={k: (v[0], v[1]) for k, v in ranges.items()})

"""Simulated visuo-tactile grasp demonstrations from the grasp benchmark's world, in LeRobot v3.0.

One world: the dataset and the closed-loop benchmark (:mod:`zerotouch.sim`) share the
scene, the objects and their perturbations, the grasp poses
(:func:`zerotouch.sim.protocol.make_trial`) and the lift-and-hold protocol
(:func:`zerotouch.sim.protocol.run_trial`).

**An episode is a demonstration**, as in the paper's data collection: for one grasp
configuration, :func:`zerotouch.sim.reference.find_reference` tightens the closure
target step by step until the object is lifted 5 cm and held 2 s without observable
slip; the successful trial is then replayed deterministically
(:func:`zerotouch.sim.reference.replay_demo`) with a recorder that renders the wrist
camera and reads the pad (rendering only the demonstration, never the failed
attempts, is ~8x cheaper than recording every attempt). The episode holds the
approach, the closing, the settle, the lift and the 2 s hold. A configuration whose
search finds no successful closure is skipped and replaced by the next configuration
of the same condition (deterministically, and counted in ``info.json``).

**Firm episodes.** A demonstration never presses harder than the object's F*, so a
model trained on demonstrations alone has never seen a stronger force and
under-estimates ``Fz`` beyond it (a closed loop then squeezes on). With
``GeneratorConfig(firm_splits=("train", "validation"))`` (``zerotouch generate
--firm``) each train and validation configuration also gets a *firm* episode
(:func:`record_firm_episode`): the same configuration closed with the true force to
a stronger target, drawn between 1.3x the demonstration's and 0.8x the object's
compression limit. It follows its demonstration in the dataset, has ``kind ==
"firm"`` and ``demonstration == False`` in its metadata and supervises the wrench
and the tactile maps only: F* labels come from demonstrations
(:func:`zerotouch.training.fstar_targets`). Test episodes are demonstrations only.

Frames are recorded every ``record_every``-th control tick (default 2: the 50 Hz
control loop recorded at 25 fps). Per frame: the wrist-camera RGB image
(:func:`zerotouch.sim.make_renderer`, camera :data:`zerotouch.sim.WRIST_CAMERA`), the
state ``[closure, gx, gy, gz]`` (``observation.state``), the left-pad wrench ``Fx..Mz``
in the sensor frame (compression negative; also ``observation.environment_state``),
the action ``[TCP target x, y, z, commanded closure]``, the gravity direction in the
gripper frame and the (18, 24, 3) deformation / (18, 24) contact maps of the
elastic-pad model (:mod:`zerotouch.tactile`), stored flat (see :func:`features`).

Splits by episode, like the paper (:func:`episode_specs`):

- ``train`` -- seen objects with seen grasps: the conditions of
  :data:`zerotouch.sim.protocol.TRAINING_CONDITIONS` (the benchmark's seen box and
  centred bottle plus boxes, cylinders and a cup of several sizes, masses, frictions
  and colours, centred and off-centre grasps);
- ``validation`` -- held-out grasp configurations of the same objects (the same
  conditions drawn from a separate seed stream: configurations never in train);
- ``test`` -- the benchmark's three :data:`zerotouch.sim.protocol.PAPER_CONDITIONS`
  (unseen can, off-centre bottle, filled bottle), from their own seed stream;
  ``condition`` is the benchmark key. None of them appears in train or validation.

Seeds: split ``s`` of a dataset with seed ``seed`` draws its configurations with
``make_trial(condition, index, seed=split_seed(seed, s))`` -- a 32-bit stream seed,
never one of the small seeds a benchmark table is run with.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import math
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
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

__all__ = [
    "ACTION_NAMES",
    "ENV_STATE",
    "GRIPPER_ACTION_INDEX",
    "SPLITS",
    "STATE_NAMES",
    "EpisodeSpec",
    "GeneratorConfig",
    "NoDemonstrationError",
    "episode_specs",
    "features",
    "generate_dataset",
    "record_episode",
    "split_seed",
]

SPLITS = ("train", "validation", "test")
PAPER_COUNTS = (187, 31, 46)
"""The paper's episode counts (train, validation, test): the defaults."""

GENERATOR_RECORD = "zerotouch_generator.json"
"""File in ``meta/`` with the generator's counts, skipped configurations and wall time."""

_STREAM = 0x5EED_DA7A  # seed-stream tag of the dataset (distinct from the benchmark's)
_MAX_CANDIDATES = 1000  # configurations tried per (split, condition) before giving up


class NoDemonstrationError(LookupError):
    """The reference search found no closure that lifts and holds a configuration."""


@dataclass(frozen=True)
class EpisodeSpec:
    """One planned demonstration.

    Attributes:
        split: ``train``, ``validation`` or ``test``.
        condition: condition key (:data:`zerotouch.sim.protocol.TRAINING_CONDITIONS`
            for train/validation, :data:`zerotouch.sim.protocol.PAPER_CONDITIONS`
            for test).
        index: trial index within the condition's stream.
        seed: the stream seed passed to :func:`zerotouch.sim.protocol.make_trial`.
    """

    split: str
    condition: str
    index: int
    seed: int

    @property
    def object(self) -> str:
        """The condition's catalogue object name."""
        from zerotouch.sim.protocol import _condition

        return _condition(self.condition).object

    def trial(self) -> Any:
        """The :class:`zerotouch.sim.protocol.TrialConfig` of this episode."""
        from zerotouch.sim.protocol import make_trial

        return make_trial(self.condition, self.index, seed=self.seed)


def _default_protocol() -> Any:
    from zerotouch.sim.protocol import ProtocolSpec

    return ProtocolSpec()


def _default_search() -> Any:
    from zerotouch.sim.reference import ReferenceSpec

    return ReferenceSpec()


@dataclass(frozen=True)
class GeneratorConfig:
    """Settings of the generator.

    Attributes:
        image_size: wrist image height = width, pixels.
        record_every: record every k-th control tick (``fps = control_hz / k``).
        protocol: the trial protocol (the benchmark's by default).
        search: the reference-F* search (the benchmark's by default).
        pad: the elastic-pad model of the tactile maps.
        firm_splits: splits whose configurations also get a *firm* episode (see
            :func:`record_firm_episode`): the same configuration closed to a
            stronger force, so that the wrench and the tactile maps are supervised
            beyond the just-holding force of the demonstration. Firm episodes
            carry no F* label (``demonstration`` is false). Default: none (the
            paper's data: demonstrations only); e.g. ``("train", "validation")``.
        firm_range: ``(a, b)``: a firm episode's closing target is drawn uniformly
            between ``a`` times the demonstration's target and ``b`` times the
            object's compression limit.
        colour_splits: splits whose objects get a random colour per configuration
            (:func:`episode_colour`), so that a model trained on them cannot tell
            the objects apart by colour and has to read the force, and the grasp,
            from geometry. Physics and labels do not change. Default: none (each
            object in its catalogue colour); e.g. ``("train", "validation")``.
            The test split's shifts are defined by their look: keep it out.
        settle_frames: ignored (kept for old call sites: the protocol fixes the timing).
        lift_hold_frames: ignored (as ``settle_frames``).
    """

    image_size: int = 64
    record_every: int = 2
    protocol: Any = field(default_factory=_default_protocol)
    search: Any = field(default_factory=_default_search)
    pad: PadModel = PadModel(height=0.030, width=0.024)
    firm_splits: tuple[str, ...] = ()
    firm_range: tuple[float, float] = (1.3, 0.8)
    colour_splits: tuple[str, ...] = ()
    settle_frames: int | None = None
    lift_hold_frames: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.image_size, bool) or not isinstance(self.image_size, int) or not 8 <= self.image_size <= 1024:
            raise ValueError(f"image_size: expected an integer in [8, 1024], found {self.image_size!r}")
        if isinstance(self.record_every, bool) or not isinstance(self.record_every, int) or not 1 <= self.record_every <= 100:
            raise ValueError(f"record_every: expected an integer in [1, 100], found {self.record_every!r}")
        if any(s not in SPLITS for s in self.firm_splits):
            raise ValueError(f"firm_splits: expected splits from {list(SPLITS)}, found {self.firm_splits!r}")
        if isinstance(self.colour_splits, str) or any(s not in SPLITS for s in self.colour_splits):
            raise ValueError(f"colour_splits: expected a tuple of splits from {list(SPLITS)}, found {self.colour_splits!r}")
        a, b = self.firm_range
        if not (1.0 <= a <= 10.0 and 0.0 < b <= 1.0):
            raise ValueError(f"firm_range: expected (a, b) with 1 <= a <= 10 and 0 < b <= 1, found {self.firm_range!r}")
        hz = float(self.protocol.control_hz) / self.record_every
        if abs(hz - round(hz)) > 1e-9:
            raise ValueError(f"record_every: expected a divisor of the control rate {self.protocol.control_hz} Hz, found {self.record_every}")

    @property
    def fps(self) -> int:
        """Recorded frames per second."""
        return int(round(float(self.protocol.control_hz) / self.record_every))

    @property
    def close_step(self) -> float:
        """Closure advance of a demonstration per recorded frame while closing
        (the search's per-tick step times ``record_every``)."""
        return float(self.search.step) * self.record_every

    @property
    def open_margin(self) -> float:
        """Pre-grasp pad gap beyond the object's width, m (the protocol's)."""
        return float(self.protocol.preopen_margin)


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


def split_seed(seed: int, split: str) -> int:
    """The 32-bit seed-stream of ``split`` in a dataset with seed ``seed``."""
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {list(SPLITS)}, found {split!r}")
    return int(np.random.SeedSequence([int(seed), _STREAM, SPLITS.index(split)]).generate_state(1)[0])


def _count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) <= 100_000:
        raise ValueError(f"{name}: expected an integer in [0, 100000], found {value!r}")
    return int(value)


def episode_specs(
    n_train: int = PAPER_COUNTS[0],
    n_validation: int = PAPER_COUNTS[1],
    n_test: int = PAPER_COUNTS[2],
    *,
    seed: int = 0,
    train_conditions: Sequence[str] | None = None,
) -> list[EpisodeSpec]:
    """The paper-like episode plan (defaults: the paper's 187 / 31 / 46 episodes).

    Train and validation episodes go round-robin over ``train_conditions``; test
    episodes round-robin over the three paper conditions. Slot ``k`` of a condition
    in a split is its trial index ``k`` in that split's seed stream
    (:func:`split_seed`).

    Args:
        n_train: training episodes.
        n_validation: validation episodes (held-out configurations of the training
            conditions).
        n_test: test episodes (unseen can, off-centre bottle, filled bottle).
        seed: dataset seed.
        train_conditions: keys of :data:`zerotouch.sim.protocol.TRAINING_CONDITIONS`
            or :data:`zerotouch.sim.protocol.CONTENT_VARIANT_CONDITIONS` (default all of
            ``TRAINING_CONDITIONS``).

    Returns:
        The specs in split order (train, validation, test).
    """
    from zerotouch.sim.protocol import CONTENT_VARIANT_CONDITIONS, PAPER_CONDITIONS, TRAINING_CONDITIONS

    counts = (_count("n_train", n_train), _count("n_validation", n_validation), _count("n_test", n_test))
    conds = list(TRAINING_CONDITIONS) if train_conditions is None else list(train_conditions)
    if not conds:
        raise ValueError("train_conditions: expected at least one condition, found none")
    allowed = {**TRAINING_CONDITIONS, **CONTENT_VARIANT_CONDITIONS}
    for c in conds:
        if c not in allowed:
            raise ValueError(f"train_conditions: expected keys of {sorted(allowed)}, found {c!r}")
    specs: list[EpisodeSpec] = []
    for split, n in zip(SPLITS, counts):
        pool = list(PAPER_CONDITIONS) if split == "test" else conds
        s = split_seed(seed, split)
        specs += [EpisodeSpec(split, pool[i % len(pool)], i // len(pool), s) for i in range(n)]
    return specs


class _Recorder:
    """Renders the wrist camera and reads the pad of one environment."""

    def __init__(self, env: Any, config: GeneratorConfig) -> None:
        from zerotouch.sim.scene import WRIST_CAMERA, make_renderer

        self.env = env
        self.config = config
        self.camera = WRIST_CAMERA
        self.renderer = make_renderer(env.model, config.image_size)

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


class _TickRecorder:
    """``run_trial``'s ``on_tick`` hook: records every k-th tick of one trial."""

    def __init__(self, config: GeneratorConfig) -> None:
        self.config = config
        self.rec: _Recorder | None = None
        self.frames: list[dict[str, Any]] = []
        self.phases: list[str] = []
        self.ticks = 0

    def __call__(self, env: Any, obs: dict[str, Any], command: float, phase: str) -> None:
        if self.rec is None:
            self.rec = _Recorder(env, self.config)
        if self.ticks % self.config.record_every == 0:
            self.frames.append(self.rec.frame(command))
            self.phases.append(phase)
        self.ticks += 1

    def close(self) -> None:
        if self.rec is not None:
            self.rec.close()
            self.rec = None


COLOUR_RANGE = (0.08, 0.92)
"""Range of each RGB channel of :func:`episode_colour`."""


def episode_colour(trial_seed: int) -> tuple[float, float, float, float]:
    """The random object colour of a configuration (``GeneratorConfig.colour_splits``).

    Each RGB channel is uniform in :data:`COLOUR_RANGE`, from
    ``numpy.random.default_rng([trial_seed, 0xC0105])``: a configuration's
    demonstration and firm episode share it, and it does not depend on the order
    or the number of workers.

    Args:
        trial_seed: the configuration's ``TrialConfig.seed``.

    Returns:
        ``(r, g, b, 1.0)``.
    """
    rgb = np.random.default_rng([int(trial_seed), 0xC0105]).uniform(*COLOUR_RANGE, 3)
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)


def _trial(spec: EpisodeSpec, config: GeneratorConfig) -> Any:
    """``spec``'s configuration, in its random colour when its split asks for one."""
    base = spec.trial()
    if spec.split not in config.colour_splits:
        return base
    return replace(base, obj=replace(base.obj, rgba=episode_colour(base.seed)))


def record_episode(spec: EpisodeSpec, config: GeneratorConfig | None = None) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """Search the reference F* of ``spec``'s configuration and record its demonstration.

    Args:
        spec: the planned episode.
        config: generator settings (default :class:`GeneratorConfig`).

    Returns:
        ``(frames, meta)``: feature name -> (T, ...) arrays, and the episode's
        metadata (the ``zerotouch.episode`` JSON): ``split``, ``condition``,
        ``object``, ``appearance``, ``colour_r/g/b`` (the object's rendered colour), ``trial_index``, ``trial_seed``, ``stream_seed``,
        ``fstar_ref`` (the search's F* label, N), ``demo_target`` (the
        demonstration's closing target, N), ``required_force`` (``-demo_target``),
        ``search_trials``, ``closing_start`` (first closing frame) and
        ``start_<phase>`` (first frame of each phase), ``success``, ``lifted``, ``peak_compression``, the
        object's ``mass``/``friction``/``compression_limit`` and the pose
        (``offset``, ``yaw``, ``tilt``, ``roll``, ``position_x/y/z``), ``record_every``.

    Raises:
        NoDemonstrationError: the search found no successful closure.
    """
    from zerotouch.sim.reference import find_reference, replay_demo

    config = config or GeneratorConfig()
    trial = _trial(spec, config)
    ref = find_reference(trial, spec=config.protocol, search=config.search)
    if ref.demo is None or not math.isfinite(ref.fstar):
        raise NoDemonstrationError(f"{spec.split}/{spec.condition}/{spec.index}: {ref.reason or 'no label'}")
    rec = _TickRecorder(config)
    try:
        demo = replay_demo(trial, ref, rec, spec=config.protocol, search=config.search)
    finally:
        rec.close()
    meta = {
        "fstar_ref": float(ref.fstar),
        "demo_target": float(ref.demo_target),
        "required_force": -float(ref.demo_target),
        "search_trials": len(ref.trials),
    }
    return _episode(spec, trial, rec, demo, config, kind="demonstration", extra=meta)


def record_firm_episode(
    spec: EpisodeSpec, demo_meta: dict[str, Any], config: GeneratorConfig | None = None
) -> tuple[dict[str, NDArray[Any]], dict[str, Any]] | None:
    """Record the *firm* episode of ``spec``'s configuration (after its demonstration).

    The same configuration, closed with the true force to a stronger target than
    the demonstration's: uniform (seeded by the trial seed) between
    ``config.firm_range[0]`` times the demonstration's target and
    ``config.firm_range[1]`` times the object's compression limit. It supervises
    the wrench and the tactile maps beyond the just-holding force (a model that
    only ever sees demonstrations never sees a force stronger than the object's
    F*). Its metadata keeps the configuration's ``fstar_ref`` and
    ``demo_target`` and has ``kind == "firm"``, ``demonstration == False`` and
    ``firm_target``; ``success`` is the firm trial's own outcome.

    Args:
        spec: the planned episode.
        demo_meta: the demonstration's metadata (:func:`record_episode`).
        config: generator settings.

    Returns:
        ``(frames, meta)``, or ``None`` when the object's limit leaves no room
        above the demonstration.
    """
    from zerotouch.sim.reference import demo_trial

    config = config or GeneratorConfig()
    trial = _trial(spec, config)
    lo = config.firm_range[0] * abs(float(demo_meta["demo_target"]))
    hi = config.firm_range[1] * float(trial.obj.compression_limit)
    if not hi > lo:
        return None
    u = float(np.random.default_rng([int(trial.seed), 0xF12A]).uniform())
    target = -(lo + u * (hi - lo))
    rec = _TickRecorder(config)
    try:
        result = demo_trial(trial, target, config.protocol, config.search, rec)
    finally:
        rec.close()
    extra = {k: demo_meta[k] for k in ("fstar_ref", "demo_target", "required_force", "search_trials")}
    return _episode(spec, trial, rec, result, config, kind="firm", extra={**extra, "firm_target": target})


def _episode(
    spec: EpisodeSpec, trial: Any, rec: _TickRecorder, result: Any, config: GeneratorConfig, *, kind: str, extra: dict[str, Any]
) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """The frames and the ``zerotouch.episode`` metadata of one recorded trial."""
    from zerotouch.sim.protocol import PHASES

    frames = {k: np.stack([f[k] for f in rec.frames]) for k in rec.frames[0]}
    starts = {p: rec.phases.index(p) for p in PHASES if p in rec.phases}
    obj = trial.obj
    meta = {
        "split": spec.split,
        "condition": spec.condition,
        "object": obj.name,
        "appearance": obj.appearance,
        **{f"colour_{c}": float(x) for c, x in zip("rgb", obj.rgba[:3])},
        "kind": kind,
        "demonstration": kind == "demonstration",
        "trial_index": spec.index,
        "trial_seed": int(trial.seed),
        "stream_seed": int(spec.seed),
        **extra,
        "closing_start": int(starts.get("closing", 0)),
        **{f"start_{p}": int(i) for p, i in starts.items()},
        "success": bool(result.success),
        "lifted": float(result.lift),
        "peak_compression": float(result.peak_compression),
        "mass": float(obj.mass),
        "friction": float(obj.friction),
        "compression_limit": float(obj.compression_limit),
        "half_width": float(obj.half_width),
        "offset": float(trial.offset),
        **{f"position_{a}": float(x) for a, x in zip("xyz", trial.pose.position)},
        "yaw": float(trial.pose.yaw),
        "tilt": float(trial.pose.tilt),
        "roll": float(trial.pose.roll),
        "record_every": int(config.record_every),
    }
    return frames, meta


# ------------------------------------------------------------------ the generator


def _shard_name(spec: EpisodeSpec) -> str:
    return f"{spec.split}-{spec.condition}-{spec.seed}-{spec.index:05d}"


def _job(args: tuple[EpisodeSpec, GeneratorConfig, str]) -> tuple[EpisodeSpec, bool, float]:
    """Record one candidate into ``work/<name>.npz`` (or mark it failed)."""
    spec, config, work = args
    t0 = time.perf_counter()
    base = Path(work) / _shard_name(spec)
    try:
        frames, meta = record_episode(spec, config)
    except NoDemonstrationError as e:
        tmp = base.with_suffix(".fail.tmp")
        tmp.write_text(json.dumps({"reason": str(e)}))
        os.replace(tmp, base.with_suffix(".fail"))
        return spec, False, time.perf_counter() - t0
    tmp = base.with_suffix(".tmp.npz")
    arrays: dict[str, Any] = {"__meta__": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **frames}
    firm = record_firm_episode(spec, meta, config) if spec.split in config.firm_splits else None
    if firm is not None:
        arrays["__firm_meta__"] = np.frombuffer(json.dumps(firm[1]).encode(), dtype=np.uint8)
        arrays.update({_FIRM + k: v for k, v in firm[0].items()})
    np.savez(tmp, **arrays)
    os.replace(tmp, base.with_suffix(".npz"))
    return spec, True, time.perf_counter() - t0


_FIRM = "firm:"  # shard key prefix of a configuration's firm episode


def _status(work: Path, spec: EpisodeSpec) -> bool | None:
    base = work / _shard_name(spec)
    if base.with_suffix(".npz").exists():
        return True
    if base.with_suffix(".fail").exists():
        return False
    return None


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc="demonstrations", unit="episode")


def _plan_digest(specs: list[EpisodeSpec], config: GeneratorConfig) -> str:
    text = json.dumps([asdict(s) for s in specs]) + repr(config)
    return hashlib.sha256(text.encode()).hexdigest()


def generate_dataset(
    root: str | Path,
    specs: list[EpisodeSpec] | None = None,
    config: GeneratorConfig | None = None,
    *,
    workers: int = 2,
    progress: bool = True,
    keep_work: bool = False,
) -> Path:
    """Record the demonstrations of ``specs`` and write them as a LeRobotDataset v3.0.

    Each planned episode is one ``(split, condition)`` slot: the slots of a
    ``(split, condition, stream)`` group get the group's first successful
    configurations in index order (planned indices first, then the following
    ones), so a configuration without a successful closure is replaced by the next
    one -- the same episodes whatever the number of workers.

    Resumable: every episode is first stored as a shard in ``<root>.partial/``; a
    killed run started again with the same arguments keeps the shards it has and
    records only the missing ones. The LeRobot folder is written at the end (into
    the work folder, then renamed to ``root``) and the work folder removed.

    Args:
        root: output folder (must be empty or absent).
        specs: the plan (default :func:`episode_specs`: 187 / 31 / 46 episodes,
            seed 0); written in split order, so ``info.json`` ``splits`` are
            contiguous ranges.
        config: generator settings.
        workers: processes (1 = in this process; bounded by 64).
        progress: show a tqdm progress bar.
        keep_work: keep the shards after writing.

    Returns:
        The dataset root. ``meta/zerotouch_generator.json`` records the counts,
        the skipped configurations and the wall time of the (last) run.

    Raises:
        ValueError: bad arguments, a non-empty ``root``, or a work folder of a
            different plan.
        NoDemonstrationError: a condition found no successful closure in
            1000 configurations.
    """
    t0 = time.perf_counter()
    config = config or GeneratorConfig()
    specs = episode_specs() if specs is None else list(specs)
    if not specs:
        raise ValueError("specs: expected at least one episode, found none")
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 64:
        raise ValueError(f"workers: expected an integer in [1, 64], found {workers!r}")
    for s in specs:
        if s.split not in SPLITS:
            raise ValueError(f"specs: expected splits from {list(SPLITS)}, found {s.split!r}")
    specs = sorted(specs, key=lambda s: SPLITS.index(s.split))  # stable
    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise ValueError(f"root: expected an empty or missing folder, found {root} with files")
    work = root.parent / (root.name + ".partial")
    work.mkdir(parents=True, exist_ok=True)
    digest = _plan_digest(specs, config)
    plan_file = work / "plan.sha256"
    if plan_file.exists() and plan_file.read_text().strip() != digest:
        raise ValueError(f"root: {work} holds the shards of a different plan; remove it or use the same arguments")
    plan_file.write_text(digest)

    groups: dict[tuple[str, str, int], list[int]] = {}
    for s in specs:
        groups.setdefault((s.split, s.condition, s.seed), []).append(s.index)
    candidates = {g: sorted(set(ix)) for g, ix in groups.items()}

    def chosen(g: tuple[str, str, int]) -> tuple[list[int], int, int]:
        """(first successful indices, failures among them, next index to try) of a group."""
        need = len(groups[g])
        ok: list[int] = []
        fails = 0
        for i in candidates[g]:
            st = _status(work, EpisodeSpec(*g[:2], i, g[2]))
            if st is None:
                return ok, fails, -1  # not all known yet
            if st:
                ok.append(i)
                if len(ok) == need:
                    return ok, fails, -2
            else:
                fails += 1
        return ok, fails, max(candidates[g]) + 1

    bar = _progress(len(specs), progress)
    done = 0
    skipped = 0
    pool: cf.Executor | None = None
    if workers > 1:
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
    try:
        while True:
            todo = [EpisodeSpec(*g[:2], i, g[2]) for g in groups for i in candidates[g] if _status(work, EpisodeSpec(*g[:2], i, g[2])) is None]
            if bar is not None:
                have = sum(min(len(groups[g]), sum(_status(work, EpisodeSpec(*g[:2], i, g[2])) is True for i in candidates[g])) for g in groups)
                bar.update(have - done)
                done = have
            if todo:
                jobs = [(s, config, str(work)) for s in todo]
                results: Iterable[tuple[EpisodeSpec, bool, float]] = pool.map(_job, jobs) if pool is not None else map(_job, jobs)
                for _, recorded, _ in results:
                    if bar is not None:
                        if recorded:
                            bar.update(1)
                            done += 1
                        else:
                            skipped += 1
                            bar.set_postfix(skipped=skipped)
                continue
            short = False
            for g in groups:
                good, _, nxt = chosen(g)
                if nxt >= 0 and len(good) < len(groups[g]):
                    short = True
                    if len(candidates[g]) >= _MAX_CANDIDATES:
                        raise NoDemonstrationError(f"{g[0]}/{g[1]}: no successful closure in {len(candidates[g])} configurations")
                    missing = len(groups[g]) - len(good)
                    candidates[g] += list(range(nxt, nxt + missing))
            if not short:
                break
    finally:
        if pool is not None:
            pool.shutdown()
        if bar is not None:
            bar.close()

    # assemble in plan order: slot j of a group gets the group's j-th successful configuration
    selected = {g: chosen(g) for g in groups}
    slot: dict[tuple[str, str, int], int] = {}
    out_dir = work / "lerobot"
    if out_dir.exists():
        shutil.rmtree(out_dir)
    writer = LeRobotWriter(out_dir, features(config.image_size, (config.pad.gh, config.pad.gw)), fps=config.fps, robot_type="zerotouch_sim_parallel_gripper")
    ranges: dict[str, list[int]] = {}
    for s in specs:
        g = (s.split, s.condition, s.seed)
        j = slot.get(g, 0)
        slot[g] = j + 1
        index = selected[g][0][j]
        with np.load(work / (_shard_name(EpisodeSpec(s.split, s.condition, index, s.seed)) + ".npz")) as z:
            episodes = [("__meta__", "")] + ([("__firm_meta__", _FIRM)] if "__firm_meta__" in z.files else [])
            for meta_key, prefix in episodes:
                meta = json.loads(bytes(z[meta_key]).decode())
                frames = {name[len(prefix):]: z[name] for name in z.files if not name.startswith("__") and name.startswith(_FIRM) == bool(prefix)}
                e = writer.add_episode(frames, task=f"grasp the {meta['appearance']} and lift it 5 cm", meta=meta)
                r = ranges.setdefault(s.split, [e, e + 1])
                r[1] = e + 1
    writer.finalize(splits={name: (v[0], v[1]) for name, v in ranges.items()})
    skipped_total = {f"{g[0]}/{g[1]}": sel[1] for g, sel in selected.items() if sel[1]}
    record = {
        "episodes": {name: v[1] - v[0] for name, v in ranges.items()},
        "demonstrations": {name: sum(1 for s in specs if s.split == name) for name in ranges},
        "skipped_configurations": skipped_total,
        "record_every": config.record_every,
        "control_hz": float(config.protocol.control_hz),
        "image_size": config.image_size,
        "workers": workers,
        "wall_time_s": round(time.perf_counter() - t0, 1),
    }
    (out_dir / "meta" / GENERATOR_RECORD).write_text(json.dumps(record, indent=1))
    if root.exists():
        root.rmdir()
    root.parent.mkdir(parents=True, exist_ok=True)
    os.replace(out_dir, root)
    if not keep_work:
        shutil.rmtree(work)
    return root

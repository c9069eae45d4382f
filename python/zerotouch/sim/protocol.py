"""The trial protocol: approach, closure by the method under test, lift, hold.

One trial (:func:`run_trial`):

1. **approach** -- the gripper starts ``approach_height`` above the grasp pose
   (along the gripper's -z), opened to the object's width plus ``preopen_margin``,
   and the scripted upstream policy moves it down to the grasp pose; then it
   waits ``approach_settle`` s. The method sees every tick (a force-target
   method collects its ``F̂*`` predictions here).
2. **closing** -- the method under test closes the gripper, one command per
   control tick, until it says it is done (or ``closing_timeout`` s).
3. **settle** -- ``post_close_settle`` s with the gripper held.
4. **lift** -- the base rises ``lift_height`` (5 cm) at ``GripperSpec.base_speed``.
5. **hold** -- ``hold_time`` (2 s) at the top.

Outcome: ``damaged`` when the peak pad compression (any physics step) exceeded
the object's ``compression_limit``; else ``dropped`` when the object fell out of
the gripper; else ``slipped`` when it moved more than ``slip_tolerance`` relative
to the gripper between the start of the lift and the end of the hold; else
``not_lifted`` when it rose less than ``lift_height - slip_tolerance``; else
``success``. A trial ends early as soon as its outcome is a failure.

Conditions (:data:`CONDITIONS`) mirror the paper's physical tests: an unseen
object (a can), a seen object with an unseen off-centre grasp (the bottle,
gripped 4-6.5 cm from its centre: a lever arm), and a content/load shift (the
bottle filled with water: same look, +0.44 kg). Each trial draws a seeded
variation of the object's physical parameters and of the grasp pose.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from zerotouch.sim.methods import ClosureMethod
from zerotouch.sim.objects import ObjectSpec, get_object
from zerotouch.sim.scene import GraspEnv, GraspPose, GripperSpec

PHASES = ("approach", "closing", "settle", "lift", "hold")
"""Trial phases, in order; traces store the index into this tuple."""

OUTCOMES = ("success", "damaged", "dropped", "slipped", "not_lifted")
"""Possible trial outcomes."""


@dataclass(frozen=True)
class ProtocolSpec:
    """Timing and tolerances of the trial protocol.

    Attributes:
        timestep: physics timestep, s.
        control_hz: control rate, Hz (one closure command per tick).
        approach_height: start height above the grasp pose, m.
        preopen_margin: pre-grasp pad gap beyond the object's width, m.
        approach_settle: wait at the grasp pose before closing, s.
        closing_timeout: maximal closing duration, s.
        post_close_settle: wait after closing, before the lift, s.
        lift_height: lift distance, m.
        hold_time: hold duration at the top, s.
        slip_tolerance: allowed object motion relative to the gripper during lift
            and hold, m.
        drop_distance: relative motion beyond which the object counts as dropped, m.
        gripper: gripper parameters.
    """

    timestep: float = 0.002
    control_hz: float = 50.0
    approach_height: float = 0.04
    preopen_margin: float = 0.012
    approach_settle: float = 0.1
    closing_timeout: float = 5.0
    post_close_settle: float = 0.2
    lift_height: float = 0.05
    hold_time: float = 2.0
    slip_tolerance: float = 0.01
    drop_distance: float = 0.03
    gripper: GripperSpec = field(default_factory=GripperSpec)


@dataclass(frozen=True)
class Condition:
    """A benchmark condition: which object, which grasp, how much variation.

    Attributes:
        name: condition key.
        label: column label in tables.
        object: catalogue object name.
        offset_range: grasp offset along the object's x axis from its centre, m
            (drawn uniformly in the range, with a random sign).
        position_jitter: uniform jitter of the grasp position per axis, m.
        yaw_range: uniform yaw jitter, rad. Zero except for the (round) can: the
            upstream policy aligns the pads with flat faces and with a lying
            bottle's axis (a yawed rigid box pad touches them at a point or an
            edge, where a real gel pad would conform).
        tilt_range: uniform tilt jitter about the gripper y axis, rad.
        object_variation: scale of :meth:`ObjectSpec.perturbed`'s variation.
    """

    name: str
    label: str
    object: str
    offset_range: tuple[float, float] = (0.0, 0.0)
    position_jitter: float = 0.003
    yaw_range: float = 0.0
    tilt_range: float = math.radians(6.0)
    object_variation: float = 1.0


CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition("unseen_object", "Unseen object (can)", "can", yaw_range=math.radians(15.0)),
        Condition(
            "unseen_grasp",
            "Unseen grasp (bottle, off-centre)",
            "bottle",
            offset_range=(0.04, 0.065),
            yaw_range=0.0,
        ),
        Condition(
            "content_shift",
            "Content shift (filled bottle)",
            "bottle_filled",
            offset_range=(0.0, 0.01),
            yaw_range=0.0,
        ),
        Condition("seen_box", "Seen object (box)", "box"),
        Condition(
            "seen_bottle",
            "Seen object (bottle, centred)",
            "bottle",
            offset_range=(0.0, 0.01),
            yaw_range=0.0,
        ),
    )
}
"""All conditions by key; the paper's three are :data:`PAPER_CONDITIONS`."""

PAPER_CONDITIONS = ("unseen_object", "unseen_grasp", "content_shift")
"""The three conditions of the paper's physical evaluation (Table III)."""

SEEN_CONDITIONS = ("seen_box", "seen_bottle")
"""Conditions on the objects the force methods were calibrated on."""

_ROUND = math.radians(15.0)  # yaw jitter of standing (round) cylinders, as for the can

TRAINING_CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        CONDITIONS["seen_box"],
        CONDITIONS["seen_bottle"],
        Condition("seen_box_small", "Seen object (small box)", "box_small"),
        Condition("seen_box_heavy", "Seen object (heavy box)", "box_heavy"),
        Condition(
            "seen_box_heavy_offcentre",
            "Seen object (heavy box, off-centre)",
            "box_heavy",
            offset_range=(0.012, 0.026),
        ),
        Condition("seen_carton", "Seen object (carton)", "carton"),
        Condition("seen_soap", "Seen object (soap)", "soap"),
        Condition("seen_jar", "Seen object (jar)", "jar", yaw_range=_ROUND),
        Condition("seen_cup", "Seen object (cup)", "cup", yaw_range=_ROUND),
        Condition("seen_tube", "Seen object (tube, centred)", "tube", offset_range=(0.0, 0.01)),
        Condition(
            "seen_tube_offcentre", "Seen object (tube, off-centre)", "tube", offset_range=(0.025, 0.055)
        ),
        Condition("seen_flask", "Seen object (flask, centred)", "flask", offset_range=(0.0, 0.01)),
        Condition(
            "seen_flask_offcentre",
            "Seen object (flask, off-centre)",
            "flask",
            offset_range=(0.03, 0.06),
        ),
    )
}
"""Conditions of the training data (:mod:`zerotouch.datasets.generator`): the two
seen benchmark conditions plus the training-only objects
(:data:`zerotouch.sim.objects.TRAINING_OBJECTS`), with centred and off-centre
grasps. None uses the can, the filled bottle or an off-centre bottle grasp. Their
keys are accepted by :func:`make_trial`."""

CONTENT_VARIANT_CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition("seen_cup_filled", "Seen object (cup, filled)", "cup_filled", yaw_range=_ROUND),
        Condition("seen_jar_filled", "Seen object (jar, filled)", "jar_filled", yaw_range=_ROUND),
        Condition(
            "seen_tube_filled", "Seen object (tube, filled)", "tube_filled", offset_range=(0.0, 0.01)
        ),
    )
}
"""Opt-in training conditions (``zerotouch generate --content-variants``): the
hidden-content variants of the cup, the jar and the tube, which look exactly like
them and weigh more (:data:`zerotouch.sim.objects.TRAINING_OBJECTS`). Not in the
default plan; their keys are accepted by :func:`make_trial` and as
``train_conditions``."""


def training_condition_keys(*, content_variants: bool = False) -> list[str]:
    """The training plan's condition keys, in round-robin order.

    Args:
        content_variants: append :data:`CONTENT_VARIANT_CONDITIONS` after
            :data:`TRAINING_CONDITIONS`.

    Returns:
        The keys (``episode_specs(train_conditions=...)``).
    """
    return [*TRAINING_CONDITIONS, *(CONTENT_VARIANT_CONDITIONS if content_variants else ())]


@dataclass(frozen=True)
class TrialConfig:
    """Everything that defines one trial (shared by every method for pairing).

    Attributes:
        condition: condition key.
        index: trial index within the condition.
        seed: the trial's seed (drives the variation and estimator noise).
        obj: the (perturbed) object.
        pose: the grasp pose.
        offset: grasp offset along the object's x axis, m.
    """

    condition: str
    index: int
    seed: int
    obj: ObjectSpec
    pose: GraspPose
    offset: float

    @property
    def key(self) -> tuple[Any, ...]:
        """A hashable key of the physical configuration (reference-F* cache key)."""
        return (self.obj, self.pose)


def grasp_height(obj: ObjectSpec) -> float:
    """TCP height of a centred top-down grasp: the axis of a lying cylinder, else
    3.5 cm below the top."""
    if obj.shape == "cylinder" and obj.lying:
        return obj.size[0]
    return 2.0 * obj.half_height - 0.035


def make_trial(condition: str | Condition, index: int, *, seed: int = 0) -> TrialConfig:
    """The seeded configuration of trial ``index`` of ``condition``.

    Args:
        condition: a :data:`CONDITIONS` key or a :class:`Condition`.
        index: trial index (0-based).
        seed: benchmark seed.

    Returns:
        The :class:`TrialConfig`; equal arguments give an equal configuration.
    """
    cond = _condition(condition)
    cid = zlib.crc32(cond.name.encode())
    trial_seed = int(np.random.SeedSequence([seed, cid, index]).generate_state(1)[0])
    rng = np.random.default_rng(trial_seed)
    obj = get_object(cond.object).perturbed(rng, scale=cond.object_variation)
    lo, hi = cond.offset_range
    offset = float(rng.uniform(lo, hi)) * (1.0 if rng.random() < 0.5 else -1.0)
    offset = float(np.clip(offset, -0.8 * obj.half_length, 0.8 * obj.half_length))
    j = cond.position_jitter
    pos = (
        offset + float(rng.uniform(-j, j)),
        float(rng.uniform(-j, j)),
        grasp_height(obj) + float(rng.uniform(-j, j)),
    )
    pose = GraspPose(
        position=pos,
        yaw=float(rng.uniform(-cond.yaw_range, cond.yaw_range)),
        tilt=float(rng.uniform(-cond.tilt_range, cond.tilt_range)),
    )
    return TrialConfig(cond.name, index, trial_seed, obj, pose, offset)


_ALL_CONDITIONS: dict[str, Condition] = {**CONDITIONS, **TRAINING_CONDITIONS, **CONTENT_VARIANT_CONDITIONS}


def _condition(condition: str | Condition) -> Condition:
    if isinstance(condition, Condition):
        return condition
    try:
        return _ALL_CONDITIONS[condition]
    except KeyError:
        raise ValueError(f"condition: expected one of {sorted(_ALL_CONDITIONS)}, found {condition!r}") from None


@dataclass
class TrialResult:
    """The outcome and log of one trial.

    Attributes:
        condition: condition key.
        method: method key.
        index: trial index.
        seed: trial seed.
        object: object name.
        outcome: one of :data:`OUTCOMES`.
        stop_reason: why closing ended (controller ``reason``, ``"stalled"``, ...).
        target: the method's latched force target, N (NaN if none).
        fstar_ref: the configuration's reference F*, N (NaN if none was used).
        peak_compression: largest pad normal force, N.
        compression_limit: the object's limit, N.
        hold_fz: median true Fz during the hold, N (NaN if not reached).
        slip: object motion relative to the gripper during lift and hold, m.
        lift: object rise, m.
        ticks: control ticks simulated.
        wall_time: seconds of computation.
        trace: per-tick arrays (``time``, ``phase`` (index into :data:`PHASES`),
            ``gripper``, ``command``, ``fz``, ``fz_hat``, ``fstar_hat``,
            ``object_z``, ``slip``), or ``None`` when not recorded.
    """

    condition: str
    method: str
    index: int
    seed: int
    object: str
    outcome: str
    stop_reason: str
    target: float
    fstar_ref: float
    peak_compression: float
    compression_limit: float
    hold_fz: float
    slip: float
    lift: float
    ticks: int
    wall_time: float
    trace: dict[str, np.ndarray] | None = None

    @property
    def success(self) -> bool:
        """Whether the trial succeeded (lifted and held without slip or damage)."""
        return self.outcome == "success"

    def summary(self) -> dict[str, Any]:
        """The scalar fields as a dict (no trace)."""
        out = {k: v for k, v in self.__dict__.items() if k != "trace"}
        out["success"] = self.success
        return out


def run_trial(
    trial: TrialConfig,
    method: ClosureMethod,
    *,
    spec: ProtocolSpec | None = None,
    fstar_ref: float = math.nan,
    record: bool = True,
    early_stop: bool = True,
    strict_slip: float | None = None,
    on_tick: Callable[[GraspEnv, dict[str, Any], float, str], None] | None = None,
) -> TrialResult:
    """Run one trial of ``method`` on ``trial``.

    Args:
        trial: the configuration (:func:`make_trial`).
        method: the closure method (fresh or reused; :meth:`begin` resets it).
        spec: protocol parameters (default :class:`ProtocolSpec`).
        fstar_ref: the configuration's reference F*, N, passed to estimators as
            ``obs["fstar_ref"]``.
        record: keep the per-tick trace.
        early_stop: end the trial as soon as it has failed (damage, drop, slip).
        strict_slip: a slip tolerance replacing ``spec.slip_tolerance`` (used by
            the reference search's "no observable slip" criterion).
        on_tick: ``on_tick(env, obs, command, phase)``, called after every
            control tick with the environment, the observation after the tick,
            the command that was applied and the tick's phase (a recorder: the
            dataset generator renders and stores demonstrations with it). It must
            not change the simulation.

    Returns:
        The :class:`TrialResult`.
    """
    spec = spec or ProtocolSpec()
    t0 = time.perf_counter()
    obj = trial.obj
    env = GraspEnv(obj, gripper=spec.gripper, timestep=spec.timestep, control_hz=spec.control_hz)
    rot = trial.pose.rotation()
    grasp_pos = np.asarray(trial.pose.position, dtype=float)
    start_pos = grasp_pos - spec.approach_height * rot[:, 2]
    open_closure = env.closure_for_gap(2.0 * obj.half_width + spec.preopen_margin)
    start_pose = GraspPose(
        position=tuple(start_pos), yaw=trial.pose.yaw, tilt=trial.pose.tilt, roll=trial.pose.roll
    )
    env.reset(start_pose, closure=open_closure)
    env.set_base_target(grasp_pos)
    method.begin(trial, open_closure=open_closure)
    slip_tol = spec.slip_tolerance if strict_slip is None else strict_slip

    dt = 1.0 / spec.control_hz
    cols: dict[str, list[float]] = {
        k: []
        for k in ("time", "phase", "gripper", "command", "fz", "fz_hat", "fstar_hat", "object_z", "slip")
    }
    obs = env.observation()
    tick = 0
    outcome = ""
    z0 = float(env.object_position[2])
    rel0: np.ndarray | None = None
    slip = 0.0
    hold_fz: list[float] = []

    def advance(phase: str) -> None:
        nonlocal obs, tick, slip
        obs.update(
            tick=tick,
            phase=phase,
            appearance=obj.appearance,
            condition=trial.condition,
            fstar_ref=float(fstar_ref),
            env=env,
        )
        cmd = method.command(obs)
        fz_hat, fstar_hat = method.last_estimates()
        obs = env.step(cmd)
        tick += 1
        if on_tick is not None:
            on_tick(env, obs, cmd, phase)
        if rel0 is not None:
            slip = float(np.linalg.norm(env.object_in_gripper() - rel0))
        if record:
            for k, v in (
                ("time", obs["time"]),
                ("phase", PHASES.index(phase)),
                ("gripper", obs["gripper"]),
                ("command", cmd),
                ("fz", obs["fz"]),
                ("fz_hat", fz_hat),
                ("fstar_hat", fstar_hat),
                ("object_z", obs["object_position"][2]),
                ("slip", slip),
            ):
                cols[k].append(float(v))

    def failed_now() -> str:
        if env.peak_compression() > obj.compression_limit:
            return "damaged"
        if rel0 is not None and slip > spec.drop_distance:
            return "dropped"
        if rel0 is not None and slip > slip_tol:
            return "slipped"
        return ""

    n_approach = int(math.ceil(spec.approach_height / spec.gripper.base_speed / dt)) + int(
        round(spec.approach_settle / dt)
    )
    for _ in range(n_approach):
        advance("approach")
    method.start_closing()
    for _ in range(int(round(spec.closing_timeout / dt))):
        advance("closing")
        if early_stop and (outcome := failed_now()):
            break
        if method.closing_done(obs):
            break
    if not outcome:
        for _ in range(int(round(spec.post_close_settle / dt))):
            advance("settle")
            if early_stop and (outcome := failed_now()):
                break
    if not outcome:
        rel0 = env.object_in_gripper()
        env.set_base_target(env.base_target + np.array([0.0, 0.0, spec.lift_height]))
        n_lift = int(math.ceil(spec.lift_height / spec.gripper.base_speed / dt)) + 2
        for phase, n in (("lift", n_lift), ("hold", int(round(spec.hold_time / dt)))):
            for _ in range(n):
                advance(phase)
                if phase == "hold":
                    hold_fz.append(float(obs["fz"]))
                if early_stop and (outcome := failed_now()):
                    break
            if outcome:
                break
    lift = float(env.object_position[2]) - z0
    if not outcome:
        outcome = failed_now()
    if not outcome:
        outcome = "not_lifted" if lift < spec.lift_height - slip_tol else "success"
    trace = {k: np.asarray(v, dtype=np.float32) for k, v in cols.items()} if record else None
    return TrialResult(
        condition=trial.condition,
        method=method.name,
        index=trial.index,
        seed=trial.seed,
        object=obj.name,
        outcome=outcome,
        stop_reason=method.stop_reason,
        target=method.target,
        fstar_ref=float(fstar_ref),
        peak_compression=env.peak_compression(),
        compression_limit=obj.compression_limit,
        hold_fz=float(np.median(hold_fz)) if hold_fz else math.nan,
        slip=slip,
        lift=lift,
        ticks=tick,
        wall_time=time.perf_counter() - t0,
        trace=trace,
    )

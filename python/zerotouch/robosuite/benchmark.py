"""The closed-loop grasp benchmark on a robosuite arm (``zerotouch grasp-bench --sim robosuite``).

Every method runs on the same seeded trials of every condition (paired design):
robosuite's ``Lift`` with the cube of the condition (:data:`zerotouch.robosuite.env.CUBES`:
mass, size, friction and a fragility limit vary), its mass and friction varied by
the trial seed and its position jittered.

Protocol (:class:`RobosuiteProtocol`): open to the pre-grasp opening (cube width
plus a margin), move above the cube and descend to the grasp height, close with
the method, settle, **lift 5 cm, hold 2 s**. Outcomes as in the MuJoCo benchmark:
``damaged`` (the pad normal force exceeded the cube's fragility limit at some
tick), ``not_lifted``, ``dropped``, ``slipped`` (the cube moved more than 1 cm
relative to the gripper) or ``success``.

Methods: ``binary`` (closed at once, done when the closure stops moving),
``fixed_force`` (the ZeroTouch rule with the true pad ``Fz`` and one target for every
object), ``oracle`` (true ``Fz`` and the configuration's reference F*, the sensor
oracle), ``estimated`` (paper-level estimate errors on the oracle), ``estimator``
(a given ``estimator(obs) -> (fz_hat, fstar_hat)``, e.g. a decoder fed by the wrist
camera) and ``learned`` (a model folder, ``encoder/`` + ``decoder.safetensors``,
run in Rust by :class:`RobosuiteModelEstimator` on what a robot has: the wrist
image, the gripper closure and gravity). **No decoder trained on robosuite data
ships with the package** (the bundled model is trained in zerotouch's MuJoCo
scene), so ``learned`` needs a model folder; the result's ``notes`` say so.

The reference F* of a configuration is the friction-limited grip force that
carries the cube with both pads, with a safety factor, capped below its fragility
limit: ``F* = -min(max(safety m g / (2 mu), f_min), limit_fraction * limit)``
(:func:`reference_fstar`).

Position-servo grippers (the Panda's fingers: kp = 1000 N/m, rigid pads) stall when
the closing command steps from the *measured* position, so the force-based methods
step from the previous *command* here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from zerotouch.robosuite.env import CUBES, GRAVITY, TABLE_TOP, CubeSpec, ZeroTouchWrapper, make_env
from zerotouch.sim.benchmark import BenchmarkResult, TrialLog, check_output_dir
from zerotouch.sim.methods import BinaryClosure, Estimator, FixedForceEstimator, NoisyEstimator, OracleEstimator, ZeroTouchClosure
from zerotouch.sim.protocol import TrialResult

__all__ = [
    "CONDITIONS",
    "DEFAULT_CONDITIONS",
    "DEFAULT_METHODS",
    "METHOD_NAMES",
    "RobosuiteBenchmarkResult",
    "RobosuiteModelEstimator",
    "RobosuiteCondition",
    "RobosuiteProtocol",
    "RobosuiteTrial",
    "make_robosuite_method",
    "make_robosuite_trial",
    "reference_fstar",
    "run_robosuite_benchmark",
    "run_robosuite_trial",
]


@dataclass(frozen=True)
class RobosuiteCondition:
    """A benchmark condition: a cube and how trials vary it.

    Attributes:
        name: condition key.
        label: table column label.
        cube: the nominal cube.
        mass_range: relative mass variation (uniform, +-).
        friction_range: relative friction variation (uniform, +-).
        position_jitter: cube position jitter on the table (uniform, +-), m.
    """

    name: str
    label: str
    cube: CubeSpec
    mass_range: float = 0.2
    friction_range: float = 0.15
    position_jitter: float = 0.01


CONDITIONS = {
    "lift": RobosuiteCondition("lift", "Lift cube", CUBES["lift"]),
    "heavy": RobosuiteCondition("heavy", "Heavy", CUBES["heavy"]),
    "large": RobosuiteCondition("large", "Large", CUBES["large"]),
    "slippery": RobosuiteCondition("slippery", "Slippery", CUBES["slippery"]),
    "fragile": RobosuiteCondition("fragile", "Fragile", CUBES["fragile"]),
}
"""Conditions of the robosuite benchmark."""

DEFAULT_CONDITIONS = tuple(CONDITIONS)
METHOD_NAMES = ("binary", "fixed_force", "oracle", "estimated", "estimator", "learned")
DEFAULT_METHODS = ("binary", "fixed_force", "oracle")
"""Methods of a default run (``estimator`` joins when one is given)."""

LEARNED_GAP = (
    "learned: no decoder trained on robosuite data ships with the package (the bundled model "
    "is trained in zerotouch's MuJoCo scene); generate data with "
    "zerotouch.robosuite.generate_robosuite_dataset, train with zerotouch.training and pass "
    "the model folder (encoder/ + decoder.safetensors) as --model DIR "
    "(run_robosuite_benchmark(model=...)), or an estimator to run_robosuite_benchmark(estimator=...)"
)


class RobosuiteModelEstimator:
    """A model folder's encoder and decoder on robosuite's wrist image, reading only
    what a robot has.

    Each call builds a :class:`zerotouch.sim.estimator.RobotObservation` from the
    wrapper's observation: the closure (``gripper``), gravity in the gripper frame
    as a unit vector (the wrapper's m/s^2 divided by 9.81, as the datasets store
    it), ``time``, ``tick``, ``phase`` and the wrist image; any other key (``fz``,
    ``wrench``, ``fstar_ref``, ``object_position``, ...) raises
    :class:`zerotouch.sim.estimator.PrivilegedFieldError`.

    Args:
        inner: ``inner(view) -> (fz_hat, fstar_hat)``, e.g. the
            :class:`zerotouch.sim.estimator.ModelEstimator` of
            :func:`zerotouch.sim.estimator.load_model_dir`.
        image_size: the wrist image side the model reads, pixels.
    """

    def __init__(self, inner: Any, image_size: int) -> None:
        self.inner = inner
        self.image_size = int(image_size)

    @classmethod
    def load(cls, path: str | Path, *, num_threads: int | None = None) -> RobosuiteModelEstimator:
        """Load a model folder (see :func:`zerotouch.sim.estimator.load_model_dir`)."""
        from zerotouch.sim.estimator import load_model_dir

        inner = load_model_dir(path, num_threads=num_threads)
        return cls(inner, inner.image_size)

    def reset(self, trial: Any = None) -> None:
        """Start a trial (the trial, which holds the cube's hidden mass, is not passed on)."""
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset()

    def view(self, obs: dict[str, Any]) -> Any:
        """The restricted view of one wrapper observation."""
        from zerotouch.errors import InvalidInputError
        from zerotouch.sim.estimator import RobotObservation

        image = obs.get("image")
        if image is None or tuple(np.shape(image)) != (self.image_size, self.image_size, 3):
            found = None if image is None else tuple(np.shape(image))
            raise InvalidInputError(
                f"image: expected a ({self.image_size}, {self.image_size}, 3) wrist image (the model's size), found {found}"
            )
        frame = np.array(image, dtype=np.uint8)
        return RobotObservation.of(obs, lambda: frame, gravity_scale=GRAVITY)

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """``inner(view(obs))``: ``(fz_hat, fstar_hat)`` in N."""
        fz_hat, fstar_hat = self.inner(self.view(obs))
        return float(fz_hat), float(fstar_hat)


@dataclass(frozen=True)
class RobosuiteProtocol:
    """Protocol parameters.

    Attributes:
        lift_height: m.
        hold_time: s.
        open_margin: pre-grasp opening minus cube width, m.
        step_width: closing increment of the force-based methods per tick, as pad
            width, m (1 mm: about 1 N per tick on the Panda's 1000 N/m servo).
        approach_ticks: ticks to reach the pose above the cube and descend.
        max_closing_ticks: closing ticks before a method is stopped.
        settle_ticks: ticks held after closing, before the lift.
        lift_ticks: ticks of the lift.
        safety: safety factor of the reference F*.
        min_force: smallest reference |F*|, N.
        limit_fraction: the reference never exceeds this fraction of the fragility limit.
        slip_limit: relative cube motion counted as slip, m.
    """

    lift_height: float = 0.05
    hold_time: float = 2.0
    open_margin: float = 0.02
    step_width: float = 0.001
    approach_ticks: int = 40
    max_closing_ticks: int = 80
    settle_ticks: int = 4
    lift_ticks: int = 25
    safety: float = 2.0
    min_force: float = 1.5
    limit_fraction: float = 0.6
    slip_limit: float = 0.01


def reference_fstar(mass: float, friction: float, limit: float, protocol: RobosuiteProtocol = RobosuiteProtocol()) -> float:
    """The reference F* of a cube, N (negative): see the module docstring."""
    need = protocol.safety * mass * 9.81 / (2.0 * friction)
    return -min(max(need, protocol.min_force), protocol.limit_fraction * limit)


@dataclass(frozen=True)
class RobosuiteTrial:
    """One seeded trial: condition, index, seed, the varied cube and its table position (m)."""

    condition: str
    index: int
    seed: int
    cube: CubeSpec
    xy: tuple[float, float]


def make_robosuite_trial(cond: RobosuiteCondition, index: int, seed: int) -> RobosuiteTrial:
    """The ``index``-th trial of ``cond`` for ``seed`` (mass, friction and position varied)."""
    rng = np.random.default_rng([seed, index, sorted(CONDITIONS).index(cond.name)])
    m = cond.cube.mass * (1.0 + rng.uniform(-cond.mass_range, cond.mass_range))
    mu = cond.cube.friction * (1.0 + rng.uniform(-cond.friction_range, cond.friction_range))
    xy = tuple(float(v) for v in rng.uniform(-cond.position_jitter, cond.position_jitter, 2))
    return RobosuiteTrial(cond.name, index, seed, replace(cond.cube, mass=float(m), friction=float(mu)), (xy[0], xy[1]))


class _Binary(BinaryClosure):
    """Binary closure; stalled once the closure moved less than ``tol`` in ``still_ticks``."""

    tol: float = 2e-3

    def closing_done(self, obs: dict[str, Any]) -> bool:
        g = float(obs["gripper"])
        self._history.append(g)
        if g >= 1.0 - 1e-3:
            self._reason = "fully_closed"
            return True
        tail = self._history[-(self.still_ticks + 1) :]
        if len(tail) > self.still_ticks and max(tail) - min(tail) < self.tol:
            self._reason = "stalled"
            return True
        return False


def make_robosuite_method(name: str, *, fixed_force: float, estimator: Estimator | None, seed: int, step: float) -> Any:
    """A fresh closure method of :data:`METHOD_NAMES` (force methods step from the command).

    Args:
        name: method key.
        fixed_force: target of ``fixed_force``, N.
        estimator: the callable of ``estimator`` and ``learned``.
        seed: noise seed of ``estimated``.
        step: closing increment per tick, closure units.
    """
    if name == "binary":
        return _Binary(name="binary")
    est: Any
    if name == "fixed_force":
        est = FixedForceEstimator(fixed_force)
    elif name == "oracle":
        est = OracleEstimator()
    elif name == "estimated":
        est = NoisyEstimator(seed=seed)
    elif name in ("estimator", "learned"):
        if estimator is None:
            raise ValueError(LEARNED_GAP)
        est = estimator
    else:
        raise ValueError(f"methods: expected names from {list(METHOD_NAMES)}, found {name!r}")
    # A model is not run once the controller holds: without a slip margin its
    # estimates are unused there.
    return ZeroTouchClosure(est, name=name, step=step, timeout_steps=250, closing="command",
                            fstar_scale=float(getattr(est, "fstar_scale", 1.0)),
                            estimate_while_holding=name != "learned")


def _toward(target: np.ndarray, pos: np.ndarray, gain: float = 12.0) -> np.ndarray:
    return np.clip(gain * (target - pos), -1.0, 1.0)


def run_robosuite_trial(
    wrapper: ZeroTouchWrapper,
    trial: RobosuiteTrial,
    method: Any,
    *,
    protocol: RobosuiteProtocol = RobosuiteProtocol(),
    estimator_obs: dict[str, Any] | None = None,
    record: bool = False,
    on_tick: Callable[[dict[str, Any], float, str], None] | None = None,
) -> TrialResult:
    """Run one trial of the protocol (see the module docstring).

    Args:
        wrapper: the wrapped environment (its cube is the trial's condition's).
        trial: the trial configuration.
        method: the closure method.
        protocol: protocol parameters.
        estimator_obs: extra keys for the estimator's observation.
        record: keep per-tick traces.
        on_tick: ``on_tick(obs, command, phase)`` after every control tick (the
            observation after the tick, the command applied in it).

    Returns:
        The :class:`zerotouch.sim.TrialResult`.
    """
    t0 = time.perf_counter()
    p = protocol
    cube = trial.cube
    fref = reference_fstar(cube.mass, cube.friction, cube.compression_limit, p)
    open_c = wrapper.closure_for_width(2.0 * cube.half_size + p.open_margin)
    obs = wrapper.reset(cube_xy=trial.xy, mass=cube.mass, friction=cube.friction, closure=open_c)
    method.begin(trial, open_closure=open_c)
    hz = float(wrapper.env.control_freq)
    extra = dict(estimator_obs or {})
    ticks = 0
    trace: dict[str, list[float]] = {k: [] for k in ("time", "gripper", "command", "fz", "object_z")}

    def full(o: dict[str, Any], phase: str) -> dict[str, Any]:
        o = dict(o)
        o.update(extra)
        o.update({"phase": phase, "tick": ticks, "fstar_ref": fref, "condition": trial.condition, "appearance": trial.condition, "wrapper": wrapper})
        return o

    def tick(delta: Any, command: float, phase: str) -> dict[str, Any]:
        nonlocal ticks
        o = wrapper.step(delta, command)
        ticks += 1
        if on_tick is not None:
            on_tick(o, command, phase)
        if record:
            for k, v in (("time", o["time"]), ("gripper", o["gripper"]), ("command", command), ("fz", o["fz"]), ("object_z", o["object_position"][2])):
                trace[k].append(float(v))
        return o

    cube0 = np.asarray(obs["object_position"], np.float64)
    grasp = cube0.copy()
    above = grasp + np.array([0.0, 0.0, 0.06])
    # approach: above the cube, then down; the method sees every tick (F* window)
    for i in range(p.approach_ticks):
        target = above if i < p.approach_ticks // 2 else grasp
        obs = tick(_toward(target, obs["eef_pos"]), method.command(full(obs, "approach")), "approach")
    method.start_closing()
    closing_ticks = 0
    hold_pos = obs["eef_pos"].copy()
    while closing_ticks < p.max_closing_ticks:
        cmd = method.command(full(obs, "closing"))
        obs = tick(_toward(hold_pos, obs["eef_pos"]), cmd, "closing")
        closing_ticks += 1
        if method.closing_done(full(obs, "closing")):
            break
    cmd = float(obs["gripper_command"])
    for _ in range(p.settle_ticks):
        obs = tick(_toward(hold_pos, obs["eef_pos"]), cmd, "settle")
    rel0 = np.asarray(obs["object_position"]) - np.asarray(obs["eef_pos"])
    z0 = float(obs["object_position"][2])
    lifted = hold_pos + np.array([0.0, 0.0, p.lift_height])
    for i in range(p.lift_ticks):
        goal = hold_pos + (lifted - hold_pos) * min(1.0, (i + 1) / (0.8 * p.lift_ticks))
        obs = tick(_toward(goal, obs["eef_pos"]), cmd, "lift")
    fz_hold = []
    slip = 0.0
    for _ in range(int(round(p.hold_time * hz))):
        obs = tick(_toward(lifted, obs["eef_pos"]), cmd, "hold")
        fz_hold.append(obs["fz"])
        rel = np.asarray(obs["object_position"]) - np.asarray(obs["eef_pos"])
        slip = max(slip, float(np.linalg.norm(rel - rel0)))
    rise = float(obs["object_position"][2]) - z0
    on_table = float(obs["object_position"][2]) < TABLE_TOP + cube.half_size + 0.01
    if wrapper.peak_compression > cube.compression_limit:
        outcome = "damaged"
    elif rise < 0.2 * p.lift_height and on_table and slip < p.slip_limit:
        outcome = "not_lifted"
    elif on_table:
        outcome = "dropped"
    elif slip > p.slip_limit:
        outcome = "slipped"
    else:
        outcome = "success"
    return TrialResult(
        condition=trial.condition, method=method.name, index=trial.index, seed=trial.seed, object=trial.condition,
        outcome=outcome, stop_reason=str(method.stop_reason), target=float(method.target), fstar_ref=fref,
        peak_compression=float(wrapper.peak_compression), compression_limit=float(cube.compression_limit),
        hold_fz=float(np.median(fz_hold)) if fz_hold else math.nan, slip=slip, lift=rise, ticks=ticks,
        wall_time=time.perf_counter() - t0,
        trace={k: np.asarray(v) for k, v in trace.items()} if record else None,
    )


@dataclass
class RobosuiteBenchmarkResult(BenchmarkResult):
    """A :class:`zerotouch.sim.BenchmarkResult` of the robosuite benchmark.

    Attributes:
        robot: robosuite robot.
        gripper: gripper model class name.
        notes: what the run could not do (e.g. the learned method's gap).
    """

    robot: str = "Panda"
    gripper: str = ""
    notes: list[str] = field(default_factory=list)

    def table_markdown(self, *, outcomes: bool = False) -> str:
        """The success table (Wilson 95 % intervals), with the conditions' labels and notes."""
        text = super().table_markdown(outcomes=outcomes)
        for c in self.conditions:
            if c in CONDITIONS:
                text = text.replace(f"| {c} |", f"| {CONDITIONS[c].label} |").replace(f" {c} |", f" {CONDITIONS[c].label} |")
        head = f"robosuite Lift, {self.robot} + {self.gripper}: lift 5 cm, hold 2 s, {self.n_trials} trials per condition\n\n"
        tail = "".join(f"\nNote: {n}\n" for n in self.notes)
        return head + text + tail

    def save(self, out: Any) -> Path:
        d = super().save(out)
        if self.notes:
            (d / "notes.txt").write_text("\n".join(self.notes) + "\n")
        return d


def run_robosuite_benchmark(
    *,
    conditions: Sequence[str] = DEFAULT_CONDITIONS,
    methods: Sequence[str] | None = None,
    trials: int = 20,
    seed: int = 0,
    robot: str = "Panda",
    gripper: str | None = None,
    estimator: Estimator | None = None,
    model: str | Path | None = None,
    num_threads: int | None = None,
    fixed_force: float | None = None,
    camera: bool | None = None,
    image_size: int | None = None,
    protocol: RobosuiteProtocol | None = None,
    record: bool = False,
    progress: bool = True,
    out: str | Path | None = None,
) -> RobosuiteBenchmarkResult:
    """Run the robosuite closed-loop benchmark.

    Args:
        conditions: keys of :data:`CONDITIONS`.
        methods: keys of :data:`METHOD_NAMES`; default :data:`DEFAULT_METHODS`
            (+ ``estimator`` when one is given, + ``learned`` when a model is).
        trials: trials per condition (1 to 10000).
        seed: benchmark seed.
        robot: robosuite robot.
        gripper: gripper type (None: the robot's default).
        estimator: ``estimator(obs) -> (fz_hat, fstar_hat)`` for ``estimator``; the
            observation is the wrapper's (``image`` is the wrist image).
        model: the model folder of ``learned`` (``encoder/`` + ``decoder.safetensors``,
            see :class:`RobosuiteModelEstimator`); required by ``learned``.
        num_threads: Rust threads of that model (default: its own).
        fixed_force: target of ``fixed_force``, N; None: the reference F* of
            robosuite's own Lift cube (what one would fix after trying the task's
            object).
        camera: render the wrist camera (default: only for ``estimator`` and ``learned``).
        image_size: wrist image side, pixels (default: the model's for ``learned``, else 64;
            ``learned`` needs the model's).
        protocol: protocol parameters.
        record: keep per-tick traces.
        progress: progress bar.
        out: directory for ``table.md``, ``trials.json``, ``trials.jsonl`` (checked
            before the first trial; one line per trial as it finishes).

    Returns:
        The :class:`RobosuiteBenchmarkResult`.
    """
    from zerotouch.sim.benchmark import _progress

    t0 = time.perf_counter()
    p = protocol or RobosuiteProtocol()
    if isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= 10_000:
        raise ValueError(f"trials: expected an integer in [1, 10000], found {trials!r}")
    conditions = list(conditions)
    if not conditions:
        raise ValueError(f"conditions: expected at least one of {list(CONDITIONS)}, found none")
    for c in conditions:
        if c not in CONDITIONS:
            raise ValueError(f"conditions: expected keys of {list(CONDITIONS)}, found {c!r}")
    if methods is None:
        methods = list(DEFAULT_METHODS) + (["estimator"] if estimator is not None else []) + (["learned"] if model is not None else [])
    methods = list(methods)
    if not methods:
        raise ValueError(f"methods: expected at least one of {list(METHOD_NAMES)}, found none")
    for m in methods:
        if m not in METHOD_NAMES:
            raise ValueError(f"methods: expected names from {list(METHOD_NAMES)}, found {m!r}")
    notes = []
    if "estimator" in methods and estimator is None:
        raise ValueError(LEARNED_GAP)
    learned = None
    if "learned" in methods:
        if model is None:
            raise ValueError(LEARNED_GAP)
        learned = RobosuiteModelEstimator.load(model, num_threads=num_threads)
        if image_size is not None and image_size != learned.image_size:
            raise ValueError(f"image_size: expected the model's wrist image size {learned.image_size}, found {image_size!r}")
        image_size = learned.image_size
    if image_size is None:
        image_size = 64
    if estimator is None and learned is None:
        notes.append(LEARNED_GAP)
    log = TrialLog(out) if out is not None else None
    if fixed_force is None:
        lift = CUBES["lift"]
        fixed_force = reference_fstar(lift.mass, lift.friction, lift.compression_limit, p)
    if camera is None:
        camera = "estimator" in methods or "learned" in methods
    step = 0.0
    all_trials: list[TrialResult] = []
    refs: dict[tuple[str, int], float] = {}
    gripper_name = ""
    bar = _progress(len(conditions) * trials * len(methods), progress)
    for c in conditions:
        cond = CONDITIONS[c]
        env = make_env(robot, gripper=gripper, cube=cond.cube, camera=camera, image_size=image_size)
        try:
            w = ZeroTouchWrapper(env)
            gripper_name = type(w.gripper).__name__
            step = p.step_width / (w.open_width - w.closed_width)
            for i in range(trials):
                trial = make_robosuite_trial(cond, i, seed)
                refs[(c, i)] = reference_fstar(trial.cube.mass, trial.cube.friction, trial.cube.compression_limit, p)
                done = []
                for name in methods:
                    est = learned if name == "learned" else estimator
                    method = make_robosuite_method(name, fixed_force=float(fixed_force), estimator=est, seed=seed + i, step=step)
                    done.append(run_robosuite_trial(w, trial, method, protocol=p, record=record))
                    bar.update(1)
                all_trials += done
                if log is not None:
                    log.append(done)
        finally:
            env.close()
    bar.close()
    result = RobosuiteBenchmarkResult(
        conditions=conditions, methods=methods, trials=all_trials, references=refs, fixed_force=float(fixed_force),
        seed=seed, n_trials=trials, wall_time=time.perf_counter() - t0, robot=robot, gripper=gripper_name, notes=notes,
    )
    if out is not None:
        check_output_dir(out)
        result.save(out)
    return result

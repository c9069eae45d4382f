"""Gripper-closure methods compared by the grasp benchmark.

Every method sees the same trial (same object, pose and seed) and differs only in
how it closes the gripper (the paper's protocol: the upstream policy supplies the
approach and the grasp pose).

- :class:`BinaryClosure` -- the VLA-style open/closed command: "closed" is sent at
  once and the gripper closes at full speed until its stall force.
- :class:`ZeroTouchClosure` -- the ZeroTouch rule through
  :class:`zerotouch.TerminationController`: close in small increments while
  ``F̂z > F̂*``, stop and hold once ``F̂z <= F̂*``. What differs between the
  force-based methods is only the *estimator* that supplies ``(F̂z, F̂*)``:

  * :class:`FixedForceEstimator` -- the true ``Fz`` and one fixed target for every
    object (closure to a fixed force);
  * :class:`OracleEstimator` -- the true ``Fz`` and the reference ``F*`` of the
    trial's configuration (sensor oracle);
  * :class:`NoisyEstimator` -- true values plus errors at the paper's held-out
    level (Table II, test: ``Fz`` MAE 0.828 N; ``F*`` MAE 0.679 N, signed -0.490 N);
  * any callable ``estimator(obs) -> (fz_hat, fstar_hat)``, e.g. a
    :class:`zerotouch.ContactDecoder` fed by the wrist camera.

Observation dict passed to estimators
-------------------------------------
``time`` (s), ``tick`` (control tick index), ``phase`` (``"approach"``,
``"closing"``, ``"settle"``, ``"lift"``, ``"hold"``), ``gripper`` (measured closure
in [0, 1]; 0 open, 1 closed), ``gripper_command``, ``gravity`` ((3,) unit gravity
direction in the gripper frame), ``base_position`` ((3,) m), ``base_quat``,
``appearance`` (what the object looks like: ``"bottle"`` for both the empty and
the filled bottle), ``condition``, ``env`` (the :class:`~zerotouch.sim.GraspEnv`;
render the wrist camera with ``zerotouch.sim.make_renderer(env.model, size)`` and
``renderer.update_scene(env.data, camera=zerotouch.sim.WRIST_CAMERA)``).
Privileged ground truth, for oracles and noise models only -- an honest
estimator must not read them: ``fz`` (true left-pad Fz, N, compression
negative), ``wrench`` ((6,) true left-pad wrench, sensor frame),
``fstar_ref`` (the configuration's reference F*, N; NaN when there is none),
``object_position`` ((3,) m).

An estimator object may also define ``reset(trial)`` (called with the
:class:`~zerotouch.sim.protocol.TrialConfig` before each trial) to reset internal
state or reseed its noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

import zerotouch

Estimator = Callable[[dict[str, Any]], tuple[float, float]]
"""``estimator(obs) -> (fz_hat, fstar_hat)``, both in N (compression negative)."""

PAPER_FZ_MAE = 0.828
"""Held-out (test) normal-force MAE of the paper's final model, N."""
PAPER_FSTAR_MAE = 0.679
"""Held-out (test) episode-level F* MAE, N."""
PAPER_FSTAR_SIGNED = -0.490
"""Held-out (test) F* signed error (negative: asks for stronger compression), N."""


class ClosureMethod(Protocol):
    """What the trial protocol needs from a closure method."""

    name: str

    def begin(self, trial: Any, *, open_closure: float) -> None:
        """Prepare for a new trial; ``open_closure`` is the pre-grasp opening."""

    def command(self, obs: dict[str, Any]) -> float:
        """The gripper command (closure in [0, 1]) for this control tick."""

    def start_closing(self) -> None:
        """The approach is over: closing starts with the next :meth:`command`."""

    def closing_done(self, obs: dict[str, Any]) -> bool:
        """Whether the method has finished closing (the protocol then lifts)."""

    @property
    def stop_reason(self) -> str:
        """Why closing ended (``"target_reached"``, ``"stalled"``, ...)."""

    @property
    def target(self) -> float:
        """The latched force target, N (NaN for methods without one)."""

    def last_estimates(self) -> tuple[float, float]:
        """The last ``(fz_hat, fstar_hat)`` used (NaN where not applicable)."""


@dataclass
class BinaryClosure:
    """Open/closed command: the way VLA policies drive a gripper.

    During the approach the gripper stays at the pre-grasp opening; from the start
    of closing the command is ``closed`` (1.0). Closing is done once the measured
    closure has not changed for ``still_ticks`` ticks (stalled on the object) or the
    gripper is fully closed.

    Attributes:
        name: method name in tables.
        still_ticks: ticks without motion that count as stalled.
    """

    name: str = "binary"
    still_ticks: int = 3
    _open: float = field(default=0.0, init=False, repr=False)
    _closing: bool = field(default=False, init=False, repr=False)
    _history: list[float] = field(default_factory=list, init=False, repr=False)
    _reason: str = field(default="", init=False, repr=False)

    def begin(self, trial: Any, *, open_closure: float) -> None:
        """See :class:`ClosureMethod`."""
        self._open = open_closure
        self._closing = False
        self._history = []
        self._reason = ""

    def command(self, obs: dict[str, Any]) -> float:
        """See :class:`ClosureMethod`."""
        return 1.0 if self._closing else self._open

    def start_closing(self) -> None:
        """See :class:`ClosureMethod`."""
        self._closing = True

    def closing_done(self, obs: dict[str, Any]) -> bool:
        """See :class:`ClosureMethod`."""
        g = float(obs["gripper"])
        self._history.append(g)
        if g >= 1.0 - 1e-9:
            self._reason = "fully_closed"
            return True
        tail = self._history[-(self.still_ticks + 1) :]
        if len(tail) > self.still_ticks and max(tail) - min(tail) < 1e-6:
            self._reason = "stalled"
            return True
        return False

    @property
    def stop_reason(self) -> str:
        """See :class:`ClosureMethod`."""
        return self._reason

    @property
    def target(self) -> float:
        """See :class:`ClosureMethod`."""
        return math.nan

    def last_estimates(self) -> tuple[float, float]:
        """See :class:`ClosureMethod`."""
        return (math.nan, math.nan)


@dataclass
class ZeroTouchClosure:
    """The ZeroTouch rule: :class:`zerotouch.TerminationController` does the closing.

    During the approach the controller collects ``F̂*`` predictions (the gripper
    is held at the pre-grasp opening); :meth:`start_closing` latches the target;
    from then on each tick's command is ``controller.step(F̂z, F̂*, gripper)``.

    Attributes:
        estimator: ``estimator(obs) -> (fz_hat, fstar_hat)``.
        name: method name in tables.
        step: closing increment per control tick, closure units.
        fstar_window: predictions the controller's median uses.
        fstar_scale: the controller's grip safety factor on the latched median
            (1: SPEC's rule; the ``learned`` method takes its model folder's,
            :func:`zerotouch.control.folder_fstar_scale`).
        confirm_frames: consecutive ``F̂z <= F̂*`` frames needed to stop.
        timeout_steps: closing ticks before the controller gives up.
        closing: the controller's ``closing`` mode: ``"measured"`` steps from
            the measured position, ``"command"`` from the previous command
            (position-servo grippers; holds the last command on a stop).
        estimate_while_holding: call the estimator after the controller has
            stopped (holding or fault). ``False`` reuses the last estimates
            there: without a slip margin the controller does not use them, so
            the commands are the same and a costly model is not run.
    """

    estimator: Estimator
    name: str = "zerotouch"
    step: float = 0.004
    fstar_window: int = 5
    fstar_scale: float = 1.0
    confirm_frames: int = 1
    timeout_steps: int | None = 250
    closing: str = "measured"
    estimate_while_holding: bool = True
    _ctrl: Any = field(default=None, init=False, repr=False)
    _open: float = field(default=0.0, init=False, repr=False)
    _last: tuple[float, float] = field(default=(math.nan, math.nan), init=False, repr=False)

    def begin(self, trial: Any, *, open_closure: float) -> None:
        """See :class:`ClosureMethod`; also calls ``estimator.reset(trial)`` if defined."""
        self._ctrl = zerotouch.TerminationController(
            step=self.step,
            closed_position=1.0,
            open_position=0.0,
            fstar_window=self.fstar_window,
            fstar_scale=self.fstar_scale,
            confirm_frames=self.confirm_frames,
            timeout_steps=self.timeout_steps,
            closing=self.closing,
        )
        self._open = open_closure
        self._last = (math.nan, math.nan)
        reset = getattr(self.estimator, "reset", None)
        if callable(reset):
            reset(trial)

    def command(self, obs: dict[str, Any]) -> float:
        """See :class:`ClosureMethod`."""
        if self.estimate_while_holding or self._ctrl.state not in ("holding", "fault"):
            fz_hat, fstar_hat = self.estimator(obs)
            self._last = (float(fz_hat), float(fstar_hat))
        cmd = float(self._ctrl.step(self._last[0], self._last[1], float(obs["gripper"])))
        if self._ctrl.state == "approach" or not math.isfinite(cmd):
            return self._open if self._ctrl.state == "approach" else float(obs["gripper"])
        return cmd

    def start_closing(self) -> None:
        """See :class:`ClosureMethod`."""
        self._ctrl.start_closing()

    def closing_done(self, obs: dict[str, Any]) -> bool:
        """See :class:`ClosureMethod`."""
        return bool(self._ctrl.state in ("holding", "fault"))

    @property
    def stop_reason(self) -> str:
        """See :class:`ClosureMethod`: the controller's ``reason``."""
        return str(self._ctrl.reason) if self._ctrl is not None else ""

    @property
    def target(self) -> float:
        """See :class:`ClosureMethod`: the controller's latched ``target``."""
        t = self._ctrl.target if self._ctrl is not None else None
        return math.nan if t is None else float(t)

    def last_estimates(self) -> tuple[float, float]:
        """See :class:`ClosureMethod`."""
        return self._last


@dataclass
class OracleEstimator:
    """The sensor oracle: true ``Fz`` and the configuration's reference ``F*``."""

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """Return ``(obs["fz"], obs["fstar_ref"])``."""
        return float(obs["fz"]), float(obs["fstar_ref"])


@dataclass
class FixedForceEstimator:
    """True ``Fz`` and one fixed target ``force`` (N, negative) for every object."""

    force: float

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """Return ``(obs["fz"], force)``."""
        return float(obs["fz"]), float(self.force)


def _normal_sigma_for_mae(mae: float, mean: float = 0.0) -> float:
    """The sigma of N(mean, sigma) whose mean absolute value is ``mae``."""
    if abs(mean) >= mae:
        raise ValueError(f"mae: expected > |mean| = {abs(mean)}, found {mae}")

    def abs_mean(sigma: float) -> float:
        z = mean / sigma
        phi = math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
        return sigma * 2.0 * phi + mean * math.erf(z / math.sqrt(2.0))

    lo, hi = 1e-9, 10.0 * mae
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if abs_mean(mid) < mae:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass
class NoisyEstimator:
    """Ground truth corrupted at the paper's held-out error level (seeded).

    ``F̂z(t) = Fz(t) + b + e(t)``: a per-trial offset ``b ~ N(0, σ_b)`` plus a
    smooth per-frame error ``e``, an AR(1) process with correlation time
    ``fz_corr_time`` s (vision-model errors are correlated over consecutive
    frames), with ``σ_b² + σ_e² = σ²`` and ``σ`` set so that ``E|F̂z - Fz| =
    fz_mae``; ``fz_bias_share`` is the share of the variance in the offset.
    ``F̂* = F*_ref + d`` with one ``d ~ N(fstar_signed, σ_*)`` per trial, ``σ_*``
    set so that ``E|d| = fstar_mae``.

    Attributes:
        fz_mae: target Fz mean absolute error, N.
        fstar_mae: target F* mean absolute error, N.
        fstar_signed: target F* mean signed error, N.
        fz_bias_share: share of the Fz error variance that is a per-trial offset.
        fz_corr_time: correlation time of the per-frame Fz error, s.
        seed: base seed; each trial reseeds from ``(seed, trial.seed)``.
    """

    fz_mae: float = PAPER_FZ_MAE
    fstar_mae: float = PAPER_FSTAR_MAE
    fstar_signed: float = PAPER_FSTAR_SIGNED
    fz_bias_share: float = 0.5
    fz_corr_time: float = 0.2
    seed: int = 0
    _rng: np.random.Generator = field(
        default_factory=lambda: np.random.default_rng(0), init=False, repr=False
    )
    _b: float = field(default=0.0, init=False, repr=False)
    _d: float = field(default=0.0, init=False, repr=False)
    _e: float = field(default=0.0, init=False, repr=False)
    _sb: float = field(default=0.0, init=False, repr=False)
    _se: float = field(default=0.0, init=False, repr=False)
    _t: float = field(default=math.nan, init=False, repr=False)

    @property
    def fz_sigma(self) -> float:
        """Total standard deviation of the Fz error, N."""
        return _normal_sigma_for_mae(self.fz_mae)

    @property
    def fstar_sigma(self) -> float:
        """Standard deviation of the F* error, N."""
        return _normal_sigma_for_mae(self.fstar_mae, self.fstar_signed)

    def reset(self, trial: Any) -> None:
        """Draw the trial's errors from a generator seeded by ``(seed, trial.seed)``."""
        self._rng = np.random.default_rng([self.seed, int(getattr(trial, "seed", 0)), 7])
        s = self.fz_sigma
        self._sb = math.sqrt(self.fz_bias_share) * s
        self._se = math.sqrt(1.0 - self.fz_bias_share) * s
        self._b = float(self._rng.normal(0.0, self._sb))
        self._e = float(self._rng.normal(0.0, self._se))
        self._d = float(self._rng.normal(self.fstar_signed, self.fstar_sigma))
        self._t = math.nan

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """Return ``(Fz + b + e(t), F*_ref + d)`` for this observation."""
        t = float(obs["time"])
        if math.isfinite(self._t) and t > self._t:
            rho = math.exp(-(t - self._t) / self.fz_corr_time)
            self._e = rho * self._e + math.sqrt(1.0 - rho * rho) * float(
                self._rng.normal(0.0, self._se)
            )
        self._t = t
        return float(obs["fz"]) + self._b + self._e, float(obs["fstar_ref"]) + self._d


METHOD_NAMES = ("binary", "fixed_force", "oracle", "estimated", "estimator", "learned")
"""Method keys: binary closure, fixed force, sensor oracle, paper-level estimates,
a user-supplied estimator (only when one is given) and a learned model folder
(``learned``: encoder + decoder in Rust on the wrist image, gripper and gravity
only; see :mod:`zerotouch.sim.estimator`)."""

METHOD_LABELS = {
    "binary": "Binary closure (VLA-style open/closed)",
    "fixed_force": "Fixed force",
    "oracle": "ZeroTouch rule, sensor oracle (true Fz, reference F*)",
    "estimated": "ZeroTouch rule, paper-level estimate errors",
    "estimator": "ZeroTouch rule, given estimator",
    "learned": "ZeroTouch rule, learned model (wrist RGB + gripper + gravity)",
}
"""Row labels of the result table."""


def make_method(
    name: str,
    *,
    fixed_force: float = -4.0,
    estimator: Estimator | None = None,
    seed: int = 0,
    step: float = 0.004,
    model: Any = None,
    fstar_scale: float | None = None,
) -> ClosureMethod:
    """Build the closure method called ``name`` (one of :data:`METHOD_NAMES`).

    Args:
        name: method key.
        fixed_force: the target of ``fixed_force``, N (negative).
        estimator: the callable for ``estimator`` (required for that method).
        seed: noise seed of ``estimated``.
        step: closing increment per tick of the force-based methods, closure units.
        model: for ``learned``: a :class:`zerotouch.sim.estimator.ModelEstimator`,
            or a model folder path (loaded once per process), or None for the
            bundled model folder.
        fstar_scale: for ``learned``: the controller's grip safety factor; None:
            the model's own (its folder's ``controller.json``, else 1).

    Returns:
        A fresh :class:`ClosureMethod`.

    Raises:
        ValueError: unknown name, or ``estimator`` without an estimator.
    """
    if name == "binary":
        return BinaryClosure(name=name)
    if name == "fixed_force":
        if not (math.isfinite(fixed_force) and fixed_force < 0.0):
            raise ValueError(f"fixed_force: expected a negative force in N, found {fixed_force!r}")
        return ZeroTouchClosure(FixedForceEstimator(fixed_force), name=name, step=step)
    if name == "oracle":
        return ZeroTouchClosure(OracleEstimator(), name=name, step=step)
    if name == "estimated":
        return ZeroTouchClosure(NoisyEstimator(seed=seed), name=name, step=step)
    if name == "estimator":
        if estimator is None:
            raise ValueError("estimator: expected a callable for method 'estimator', found None")
        return ZeroTouchClosure(estimator, name=name, step=step)
    if name == "learned":
        from zerotouch.sim.estimator import ModelEstimator, RestrictedEstimator

        learned = model if isinstance(model, ModelEstimator) else _learned_model(model)
        # one restricted view (and renderer) per model and process, reused by every trial
        if id(learned) not in _RESTRICTED or _RESTRICTED[id(learned)].inner is not learned:
            _RESTRICTED[id(learned)] = RestrictedEstimator(learned, learned.image_size)
        return ZeroTouchClosure(
            _RESTRICTED[id(learned)],
            name=name,
            step=step,
            fstar_scale=learned.fstar_scale if fstar_scale is None else float(fstar_scale),
            estimate_while_holding=False,
        )
    raise ValueError(f"method: expected one of {list(METHOD_NAMES)}, found {name!r}")


_LEARNED: dict[str, Any] = {}
_RESTRICTED: dict[int, Any] = {}


def _learned_model(path: Any) -> Any:
    """The model folder at ``path`` (None: the bundled one), loaded once per process."""
    from zerotouch.sim.estimator import default_model_dir, load_model_dir

    key = str(default_model_dir() if path is None else path)
    if key not in _LEARNED:
        _LEARNED[key] = load_model_dir(key, num_threads=1)
    return _LEARNED[key]

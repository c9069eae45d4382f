"""Reference F*: the paper's data-collection procedure, in simulation.

For one grasp configuration, the closure is adjusted until the object can be
lifted 5 cm and held 2 s *without observable slip*; the successful trial's force
trace is then labelled with :func:`zerotouch.labels.extract_fstar` (median of the
settled post-closure force). The closure is adjusted by closing with the true
sensor force to a trial target: a ladder of increasingly strong targets
(``start``, ``start * ratio``, ...) up to the object's compression limit -- the
way an operator tightens a grasp step by step -- optionally followed by
``refine`` bisection steps between the last failing and the first succeeding
target (0 by default: a minimal, just-holding demonstration leaves no margin for
the force relaxation after closure). "Without observable slip" uses the stricter
``demo_slip`` tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from zerotouch.sim.methods import ZeroTouchClosure, FixedForceEstimator
from zerotouch.sim.protocol import ProtocolSpec, TrialConfig, TrialResult, run_trial
from zerotouch.sim.scene import GraspEnv


@dataclass(frozen=True)
class ReferenceSpec:
    """Parameters of the reference-F* search.

    Attributes:
        start: first (weakest) trial target, N (negative).
        ratio: factor between ladder targets (> 1).
        refine: bisection steps after the ladder.
        demo_slip: "no observable slip" tolerance of a demonstration, m.
        step: closing increment per tick, closure units.
    """

    start: float = -1.0
    ratio: float = 1.3
    refine: int = 0
    demo_slip: float = 0.005
    step: float = 0.004


@dataclass
class Reference:
    """The result of a reference search for one configuration.

    Attributes:
        fstar: the labelled F*, N (NaN when no target lifted and held, or the
            demonstration was ineligible).
        reason: ``""`` when labelled, else why not (``"no_successful_closure"`` or
            the label extractor's reason).
        demo_target: the closing target of the successful demonstration, N.
        trials: targets tried and their outcomes, in order.
        demo: the demonstration's :class:`TrialResult` (with trace), if any.
    """

    fstar: float
    reason: str
    demo_target: float
    trials: list[tuple[float, str]]
    demo: TrialResult | None


def label_demo(result: TrialResult) -> tuple[float, str]:
    """Label a demonstration's trace with :func:`zerotouch.labels.extract_fstar`.

    Args:
        result: a trial run with ``record=True``.

    Returns:
        ``(fstar, reason)``: F* in N (NaN when ineligible) and the label reason.
    """
    from zerotouch.labels import extract_fstar

    assert result.trace is not None
    fz = result.trace["fz"]
    gripper = result.trace["gripper"]
    episode = np.zeros(fz.shape[0], dtype=np.int64)
    labels = extract_fstar(fz, gripper, episode, success=np.full(fz.shape[0], result.success))
    fstar = float(np.asarray(labels.fstar)[0])
    eligible = bool(np.asarray(labels.eligible)[0])
    return (fstar if eligible else math.nan), str(labels.reason[0])


def find_reference(
    trial: TrialConfig,
    *,
    spec: ProtocolSpec | None = None,
    search: ReferenceSpec | None = None,
) -> Reference:
    """Search the closure target that lifts and holds ``trial``'s configuration.

    Args:
        trial: the configuration.
        spec: protocol parameters.
        search: search parameters (default :class:`ReferenceSpec`).

    Returns:
        The :class:`Reference`.
    """
    spec = spec or ProtocolSpec()
    search = search or ReferenceSpec()
    tried: list[tuple[float, str]] = []
    results: dict[float, TrialResult] = {}

    def attempt(target: float) -> TrialResult:
        r = demo_trial(trial, target, spec, search)
        tried.append((target, r.outcome))
        results[target] = r
        return r

    weakest_fail: float | None = None
    success: float | None = None
    target = search.start
    limit = trial.obj.compression_limit
    while -target < limit:
        r = attempt(target)
        if r.success:
            success = target
            break
        if r.outcome == "damaged":
            break
        weakest_fail = target
        target *= search.ratio
    if success is None:
        return Reference(math.nan, "no_successful_closure", math.nan, tried, None)
    if weakest_fail is not None:
        lo, hi = weakest_fail, success  # lo fails (too weak), hi succeeds
        for _ in range(search.refine):
            mid = 0.5 * (lo + hi)
            if attempt(mid).success:
                hi = mid
            else:
                lo = mid
        success = hi
    demo = results[success]
    fstar, reason = label_demo(demo)
    return Reference(fstar, reason, success, tried, demo)


def demo_trial(
    trial: TrialConfig,
    target: float,
    spec: ProtocolSpec,
    search: ReferenceSpec,
    on_tick: Callable[[GraspEnv, dict[str, Any], float, str], None] | None = None,
) -> TrialResult:
    """One attempt of the reference search: close with the true force to ``target``.

    The closure is the ZeroTouch rule on the true ``Fz`` with the fixed target
    ``target`` (N, negative), in the search's increments, judged with the search's
    "no observable slip" tolerance. The search's attempts, its replayed
    demonstration and the dataset generator's firm episodes are all this trial.

    Args:
        trial: the configuration.
        target: the closure's force target, N (compression negative).
        spec: the protocol parameters.
        search: the search parameters (closing step, slip tolerance).
        on_tick: ``on_tick(env, obs, command, phase)`` after every control tick
            (see :func:`zerotouch.sim.protocol.run_trial`).

    Returns:
        The :class:`TrialResult` (with trace).
    """
    method = ZeroTouchClosure(FixedForceEstimator(target), name="reference", step=search.step)
    return run_trial(trial, method, spec=spec, strict_slip=search.demo_slip, on_tick=on_tick)


def replay_demo(
    trial: TrialConfig,
    reference: Reference,
    on_tick: Callable[[GraspEnv, dict[str, Any], float, str], None],
    *,
    spec: ProtocolSpec | None = None,
    search: ReferenceSpec | None = None,
) -> TrialResult:
    """Re-run the successful demonstration of ``reference`` with a per-tick hook.

    The simulation is deterministic, so the replay is the demonstration itself
    (checked: same outcome and the same force trace, tick for tick). The dataset
    generator renders the wrist camera only here, not in the search's attempts.

    Args:
        trial: the configuration ``reference`` was searched for.
        reference: the result of :func:`find_reference` (with a demonstration).
        on_tick: ``on_tick(env, obs, command, phase)`` (see
            :func:`zerotouch.sim.protocol.run_trial`).
        spec: the protocol parameters of the search.
        search: the search parameters of the search.

    Returns:
        The replayed :class:`TrialResult` (with trace).

    Raises:
        ValueError: ``reference`` has no demonstration.
        RuntimeError: the replay differs from the demonstration.
    """
    spec = spec or ProtocolSpec()
    search = search or ReferenceSpec()
    if reference.demo is None or not math.isfinite(reference.demo_target):
        raise ValueError(f"reference: expected a successful demonstration, found {reference.reason!r}")
    r = demo_trial(trial, reference.demo_target, spec, search, on_tick)
    assert r.trace is not None and reference.demo.trace is not None
    if r.outcome != reference.demo.outcome or not np.array_equal(r.trace["fz"], reference.demo.trace["fz"]):
        raise RuntimeError(
            f"replay of {trial.condition}/{trial.index}: expected the demonstration "
            f"({reference.demo.outcome}, {reference.demo.ticks} ticks), "
            f"found {r.outcome} after {r.ticks} ticks"
        )
    return r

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
from dataclasses import dataclass

import numpy as np

from zerotouch.sim.methods import ZeroTouchClosure, FixedForceEstimator
from zerotouch.sim.protocol import ProtocolSpec, TrialConfig, TrialResult, run_trial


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
        method = ZeroTouchClosure(FixedForceEstimator(target), name="reference", step=search.step)
        r = run_trial(trial, method, spec=spec, strict_slip=search.demo_slip)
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

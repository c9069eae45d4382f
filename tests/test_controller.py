"""TerminationController: SPEC section 5 scenarios, an independent reference state
machine and hypothesis properties."""

from __future__ import annotations

import math
import random
import statistics
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import zerotouch
from zerotouch import InvalidInputError, TerminationController

NAN = float("nan")
INF = float("inf")


class ReferenceController:
    """A plain-Python transcription of the documented state machine (the test
    oracle, also the pure-Python peer in benches/bench_controller.py)."""

    def __init__(
        self,
        *,
        step: float,
        closed_position: float,
        open_position: float = 0.0,
        fstar_window: int = 5,
        fstar_bounds: tuple[float, float] = (-40.0, -0.05),
        fstar_scale: float = 1.0,
        confirm_frames: int = 1,
        slip_margin: float | None = None,
        timeout_steps: int | None = None,
    ) -> None:
        self.inc = step
        self.closed = closed_position
        self.open = open_position
        self.window = fstar_window
        self.bounds = fstar_bounds
        self.scale = fstar_scale
        self.confirm_frames = confirm_frames
        self.slip_margin = slip_margin
        self.timeout_steps = timeout_steps
        self.sign = 1.0 if closed_position > open_position else -1.0
        self.lo = min(open_position, closed_position)
        self.hi = max(open_position, closed_position)
        self.reset()

    def reset(self) -> None:
        self.state = "approach"
        self.reason = ""
        self.target: float | None = None
        self.held: float | None = None
        self.last: float | None = None
        self.preds: list[float] = []
        self.run = 0
        self.closing_calls = 0
        self.calls = 0
        self.events: list[tuple[int, str, str, str]] = []

    def _clamp(self, x: float) -> float:
        return min(max(x, self.lo), self.hi)

    def _go(self, index: int, to: str, reason: str) -> None:
        self.events.append((index, self.state, to, reason))
        self.state, self.reason = to, reason

    def _safe(self, g: float) -> float:
        if self.held is not None:
            return self.held
        if math.isfinite(g):
            return self._clamp(g)
        return self.last if self.last is not None else NAN

    def start_closing(self) -> None:
        if self.state != "approach":
            return
        if not self.preds:
            self.held = self.last
            self._go(self.calls, "fault", "no_target")
            return
        m = self.scale * statistics.median(self.preds)
        self.target = min(max(m, self.bounds[0]), self.bounds[1])
        self.run = 0
        self.closing_calls = 0
        self._go(self.calls, "closing", "start_closing")

    def _closing(self, i: int, fz: float, g: float) -> float:
        self.closing_calls += 1
        timeout = self.timeout_steps is not None and self.closing_calls >= self.timeout_steps
        if not (math.isfinite(fz) and math.isfinite(g)):
            self.run = 0
            out = self._safe(g)
            if timeout:
                self.held = out if math.isfinite(out) else None
                self._go(i, "fault", "timeout")
            return out
        here = self._clamp(g)
        assert self.target is not None
        below = fz <= self.target
        self.run = self.run + 1 if below else 0
        if below and self.run >= self.confirm_frames:
            self.held = here
            self._go(i, "holding", "target_reached")
            return here
        if not below and self.sign * (self.closed - g) <= 0:
            self.held = here
            self._go(i, "fault", "closed_without_target")
            return here
        if timeout:
            self.held = here
            self._go(i, "fault", "timeout")
            return here
        out = self._clamp(g + self.sign * self.inc)
        if abs(here - g) > self.inc:  # outside the range by more than a step: stay
            return self.last if self.last is not None else here
        return out

    def step(self, fz: float, fs: float, g: float) -> float:
        i = self.calls
        self.calls += 1
        if self.state == "approach":
            if math.isfinite(fs):
                self.preds = (self.preds + [fs])[-self.window :]
            out = self._safe(g)
        elif self.state == "closing":
            out = self._closing(i, fz, g)
        elif self.state == "holding":
            assert self.target is not None
            if (
                math.isfinite(fz)
                and math.isfinite(g)
                and self.slip_margin is not None
                and fz > self.target + self.slip_margin
            ):
                self.held = None
                self.run = 0
                self.closing_calls = 0
                self._go(i, "closing", "slip")
                out = self._closing(i, fz, g)
            else:
                out = self._safe(g)
        else:
            if self.held is None and math.isfinite(g):
                self.held = self._clamp(g)
            out = self._safe(g)
        if math.isfinite(out):
            self.last = out
        return out


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


# ---------------------------------------------------------------- scenarios


@pytest.mark.parametrize("closed,open_", [(0.08, 0.0), (0.0, 0.08), (-1.0, 2.0)])
def test_both_directions_close_then_hold(closed: float, open_: float) -> None:
    ctl = TerminationController(step=0.01, closed_position=closed, open_position=open_)
    sign = 1.0 if closed > open_ else -1.0
    assert ctl.direction == sign
    assert ctl.step(0.0, -2.0, open_) == open_  # approach: not moved
    assert ctl.state == "approach"
    ctl.start_closing()
    assert (ctl.state, ctl.target, ctl.reason) == ("closing", -2.0, "start_closing")
    g = open_
    for fz in [-0.5, -1.0, -1.5]:
        cmd = ctl.step(fz, NAN, g)
        assert cmd == pytest.approx(g + sign * 0.01, abs=1e-15)
        g = cmd
    assert ctl.step(-2.0, NAN, g) == g  # F̂z <= F̂*: stop at the measured position
    assert (ctl.state, ctl.reason, ctl.held_position) == ("holding", "target_reached", g)
    for fz, meas in [(0.0, open_), (-10.0, closed), (NAN, NAN)]:
        assert ctl.step(fz, -1.0, meas) == g  # holding never moves


def test_approach_returns_the_measured_position_clamped() -> None:
    ctl = TerminationController(step=0.1, closed_position=1.0)
    assert ctl.step(NAN, -1.0, 0.3) == 0.3
    assert ctl.step(NAN, -1.0, 1.2) == 1.0
    assert ctl.step(NAN, -1.0, -0.5) == 0.0
    assert ctl.step(NAN, -1.0, NAN) == 0.0  # previous command
    assert ctl.state == "approach"


def test_target_is_window_median_clamped_to_bounds() -> None:
    ctl = TerminationController(
        step=0.1, closed_position=1.0, fstar_window=4, fstar_bounds=(-10.0, -1.0)
    )
    for v in [-99.0, -2.0, NAN, -4.0, INF, -3.0, -8.0]:
        ctl.step(0.0, v, 0.0)
    assert ctl.window_len == 4
    ctl.start_closing()
    assert ctl.target == statistics.median([-2.0, -4.0, -3.0, -8.0]) == -3.5
    for values, expected in [([-0.3, -0.2], -1.0), ([-60.0], -10.0), ([-5.0], -5.0)]:
        ctl.reset()
        for v in values:
            ctl.step(0.0, v, 0.0)
        ctl.start_closing()
        assert ctl.target == expected


def test_no_finite_prediction_faults_no_target() -> None:
    ctl = TerminationController(step=0.1, closed_position=1.0)
    for v in [NAN, INF, -INF]:
        ctl.step(0.0, v, 0.25)
    ctl.start_closing()
    assert (ctl.state, ctl.reason, ctl.target) == ("fault", "no_target", None)
    assert ctl.step(-5.0, -1.0, 0.9) == 0.25  # fault: no motion
    assert ctl.events == [(3, "approach", "fault", "no_target")]
    # start_closing before any step: the first measured position is held.
    ctl.reset()
    ctl.start_closing()
    assert ctl.state == "fault"
    assert ctl.step(0.0, 0.0, 0.4) == 0.4
    assert ctl.step(0.0, 0.0, 0.6) == 0.4


@pytest.mark.parametrize("closed,open_", [(1.0, 0.0), (0.0, 1.0)])
def test_closed_without_target_faults(closed: float, open_: float) -> None:
    ctl = TerminationController(step=0.3, closed_position=closed, open_position=open_)
    ctl.step(0.0, -5.0, open_)
    ctl.start_closing()
    g = open_
    commands = []
    while ctl.state == "closing":
        g = ctl.step(-1.0, NAN, g)  # never reaches -5
        commands.append(g)
    assert (ctl.state, ctl.reason) == ("fault", "closed_without_target")
    # Increments of 0.3 clamped at closed; the fault comes on the frame measured at closed.
    assert commands[-2:] == [closed, closed]
    assert ctl.step(-1.0, NAN, closed) == closed


def test_at_closed_but_target_reached_holds() -> None:
    ctl = TerminationController(step=0.5, closed_position=1.0)
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    assert ctl.step(-1.0, NAN, 1.0) == 1.0
    assert ctl.state == "holding"


def test_timeout() -> None:
    ctl = TerminationController(step=0.01, closed_position=1.0, timeout_steps=3)
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    assert ctl.step(0.0, NAN, 0.0) == 0.01
    assert ctl.step(0.0, NAN, 0.01) == 0.02
    assert ctl.step(0.0, NAN, 0.02) == 0.02  # third closing call: fault, no motion
    assert (ctl.state, ctl.reason) == ("fault", "timeout")
    # Non-finite input also counts toward the timeout (persistent bad input ends).
    ctl.reset()
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    for _ in range(3):
        assert ctl.step(NAN, NAN, 0.0) == 0.0
    assert (ctl.state, ctl.reason) == ("fault", "timeout")


def test_confirm_frames_needs_consecutive_frames() -> None:
    ctl = TerminationController(step=0.1, closed_position=1.0, confirm_frames=3)
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    # Until a stop is confirmed the rule has not said stop: keep closing.
    assert ctl.step(-1.0, NAN, 0.2) == pytest.approx(0.3)  # 1/3
    assert ctl.step(-1.5, NAN, 0.2) == pytest.approx(0.3)  # 2/3
    assert ctl.step(-0.9, NAN, 0.2) == pytest.approx(0.3)  # run broken
    assert ctl.step(-1.0, NAN, 0.3) == pytest.approx(0.4)  # 1/3
    assert ctl.step(NAN, NAN, 0.3) == 0.3  # non-finite: no motion, breaks the run
    assert ctl.step(-1.0, NAN, 0.3) == pytest.approx(0.4)  # 1/3
    assert ctl.step(-1.0, NAN, 0.3) == pytest.approx(0.4)  # 2/3
    assert ctl.state == "closing"
    assert ctl.step(-1.0, NAN, 0.35) == 0.35  # 3/3: hold the measured position
    assert ctl.state == "holding"
    assert ctl.step(-1.0, NAN, 0.34) == 0.35


def test_slip_resumes_closing_and_is_logged() -> None:
    ctl = TerminationController(step=0.1, closed_position=1.0, slip_margin=0.25)
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    ctl.step(-0.5, NAN, 0.4)
    assert ctl.step(-1.0, NAN, 0.5) == 0.5
    assert ctl.step(-0.8, NAN, 0.5) == 0.5  # within the margin: hold
    assert ctl.step(NAN, NAN, 0.5) == 0.5
    assert ctl.step(-0.7, NAN, 0.5) == pytest.approx(0.6)  # -0.7 > -1 + 0.25: regrasp
    assert (ctl.state, ctl.reason) == ("closing", "slip")
    assert ctl.step(-1.2, NAN, 0.6) == 0.6
    assert ctl.events == [
        (1, "approach", "closing", "start_closing"),
        (2, "closing", "holding", "target_reached"),
        (5, "holding", "closing", "slip"),
        (6, "closing", "holding", "target_reached"),
    ]
    # Without slip_margin, holding is final.
    ctl = TerminationController(step=0.1, closed_position=1.0)
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    ctl.step(-1.0, NAN, 0.2)
    assert ctl.step(100.0, NAN, 0.0) == 0.2 and ctl.state == "holding"


def test_non_finite_input_never_moves() -> None:
    ctl = TerminationController(step=0.1, closed_position=1.0)
    assert math.isnan(ctl.step(0.0, -1.0, NAN))  # no position ever seen
    ctl.step(0.0, -1.0, 0.2)
    ctl.start_closing()
    assert ctl.step(NAN, NAN, 0.3) == 0.3
    assert ctl.step(-INF, NAN, 0.3) == 0.3
    assert ctl.step(INF, NAN, 0.3) == 0.3
    assert ctl.step(-1.0, NAN, NAN) == 0.3  # repeats the last command
    assert ctl.step(-1.0, NAN, INF) == 0.3
    assert ctl.state == "closing"
    assert ctl.non_finite_steps == 6


def test_reset_clears_everything() -> None:
    ctl = TerminationController(step=0.1, closed_position=1.0)
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    ctl.step(-2.0, NAN, 0.3)
    ctl.reset()
    assert (ctl.state, ctl.target, ctl.reason, ctl.events) == ("approach", None, "", [])
    assert (ctl.step_count, ctl.window_len, ctl.held_position) == (0, 0, None)
    ctl.start_closing()
    assert ctl.reason == "no_target"  # the old window is gone


def test_start_closing_outside_approach_is_a_no_op() -> None:
    ctl = TerminationController(step=0.1, closed_position=1.0)
    ctl.step(0.0, -1.0, 0.0)
    ctl.start_closing()
    ctl.step(0.0, -9.0, 0.0)
    ctl.start_closing()
    assert ctl.target == -1.0 and len(ctl.events) == 1


def test_config_getters_and_replay_config() -> None:
    ctl = TerminationController(
        step=0.02, closed_position=0.0, open_position=0.08, fstar_window=3,
        fstar_bounds=(-20.0, -0.1), confirm_frames=2, slip_margin=0.3, timeout_steps=50,
    )
    assert ctl.config == {
        "step": 0.02, "closed_position": 0.0, "open_position": 0.08, "fstar_window": 3,
        "fstar_bounds": (-20.0, -0.1), "fstar_scale": 1.0, "confirm_frames": 2, "slip_margin": 0.3,
        "timeout_steps": 50, "closing": "measured",
    }
    assert (ctl.step_size, ctl.closed_position, ctl.open_position) == (0.02, 0.0, 0.08)
    assert (ctl.fstar_window, ctl.fstar_bounds, ctl.confirm_frames) == (3, (-20.0, -0.1), 2)
    assert (ctl.slip_margin, ctl.timeout_steps, ctl.direction) == (0.3, 50, -1.0)
    assert TerminationController(**ctl.config).config == ctl.config
    assert "approach" in repr(ctl)
    assert zerotouch.control.TerminationController is TerminationController


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"step": 0.0}, "step"),
        ({"step": -0.1}, "step"),
        ({"step": NAN}, "step"),
        ({"step": INF}, "step"),
        ({"closed_position": 0.0}, "closed_position"),
        ({"closed_position": NAN}, "closed_position"),
        ({"open_position": INF}, "open_position"),
        ({"fstar_bounds": (-1.0, -2.0)}, "fstar_bounds"),
        ({"fstar_bounds": (NAN, -2.0)}, "fstar_bounds"),
        ({"fstar_scale": 0.0}, "fstar_scale"),
        ({"fstar_scale": -1.5}, "fstar_scale"),
        ({"fstar_scale": 10.5}, "fstar_scale"),
        ({"fstar_scale": NAN}, "fstar_scale"),
        ({"fstar_window": 0}, "fstar_window"),
        ({"fstar_window": -2}, "fstar_window"),
        ({"confirm_frames": 0}, "confirm_frames"),
        ({"slip_margin": -0.1}, "slip_margin"),
        ({"timeout_steps": 0}, "timeout_steps"),
    ],
)
def test_bad_configuration_names_the_parameter(kwargs: dict[str, Any], name: str) -> None:
    base: dict[str, Any] = {"step": 0.01, "closed_position": 1.0}
    with pytest.raises(InvalidInputError, match=rf"^{name}: expected .*, found "):
        TerminationController(**{**base, **kwargs})
    with pytest.raises(ValueError):
        TerminationController(**{**base, **kwargs})


def test_fstar_scale_multiplies_the_median_before_the_clamp() -> None:
    """Hand-computed: median(-2, -4, -6, -8) = -5; x1.5 = -7.5; clamped to -7 by (-7, -0.05)."""
    for scale, bounds, expected in [(1.5, (-40.0, -0.05), -7.5), (1.5, (-7.0, -0.05), -7.0),
                                    (0.5, (-40.0, -0.05), -2.5), (1.0, (-40.0, -0.05), -5.0)]:
        ctl = TerminationController(step=0.1, closed_position=1.0, fstar_window=4,
                                    fstar_scale=scale, fstar_bounds=bounds)
        for f in (-2.0, -4.0, NAN, -6.0, -8.0):
            ctl.step(0.0, f, 0.0)
        ctl.start_closing()
        assert ctl.target == expected and ctl.fstar_scale == scale
        # it closes while F̂z is above the scaled target and stops once it reaches it
        assert ctl.step(expected + 0.5, 0.0, 0.0) == pytest.approx(0.1) and ctl.state == "closing"
        ctl.step(expected, 0.0, 0.1)
        assert ctl.state == "holding"
    assert TerminationController(step=0.1, closed_position=1.0).fstar_scale == 1.0
    assert zerotouch.control.MAX_FSTAR_SCALE == 10.0


def test_keywords_are_required() -> None:
    with pytest.raises(TypeError):
        TerminationController(0.1, 1.0)  # type: ignore[misc]


# ---------------------------------------------------- reference comparisons

CONFIGS = [
    {"step": 0.05, "closed_position": 1.0},
    {"step": 0.07, "closed_position": 0.0, "open_position": 1.0, "fstar_window": 2},
    {"step": 0.1, "closed_position": 1.0, "confirm_frames": 2, "slip_margin": 0.2},
    {"step": 0.05, "closed_position": 1.0, "fstar_scale": 1.7, "fstar_bounds": (-4.0, -0.2)},
    {"step": 0.05, "closed_position": 1.0, "fstar_scale": 0.6, "fstar_window": 3},
    {"step": 0.03, "closed_position": 0.5, "open_position": -0.5, "timeout_steps": 7,
     "fstar_bounds": (-1.5, -0.3), "confirm_frames": 3, "slip_margin": 0.0},
]


def random_inputs(rng: random.Random, n: int) -> list[tuple[float, float, float]]:
    def value(lo: float, hi: float) -> float:
        r = rng.random()
        if r < 0.05:
            return NAN
        if r < 0.08:
            return rng.choice([INF, -INF])
        return rng.uniform(lo, hi)

    return [(value(-3.0, 1.0), value(-3.0, 0.5), value(-1.2, 1.2)) for _ in range(n)]


@pytest.mark.parametrize("config", CONFIGS)
def test_matches_reference_on_random_sequences(config: dict[str, Any]) -> None:
    rng = random.Random(1234)
    for trial in range(150):
        ctl, ref = TerminationController(**config), ReferenceController(**config)
        frames = random_inputs(rng, rng.randint(1, 80))
        start = rng.randint(0, 12)
        for t, (fz, fs, g) in enumerate(frames):
            if t == start:
                ctl.start_closing()
                ref.start_closing()
            assert same(ctl.step(fz, fs, g), ref.step(fz, fs, g)), (trial, t)
            assert (ctl.state, ctl.reason) == (ref.state, ref.reason), (trial, t)
            assert ctl.target == ref.target
        assert ctl.events == ref.events
        if trial % 10 == 0:
            ctl.reset()
            ref.reset()


# ---------------------------------------------------------------- properties

finite = st.floats(-3.0, 3.0, allow_nan=False)
anyval = st.one_of(finite, finite, finite, st.sampled_from([NAN, INF, -INF]))


@settings(max_examples=200, deadline=None)
@given(
    closed_up=st.booleans(),
    step=st.floats(0.001, 0.6),
    confirm=st.integers(1, 3),
    slip=st.one_of(st.none(), st.floats(0.0, 1.0)),
    timeout=st.one_of(st.none(), st.integers(1, 30)),
    start=st.integers(0, 8),
    frames=st.lists(st.tuples(anyval, anyval, anyval), min_size=1, max_size=60),
)
def test_properties(
    closed_up: bool,
    step: float,
    confirm: int,
    slip: float | None,
    timeout: int | None,
    start: int,
    frames: list[tuple[float, float, float]],
) -> None:
    closed, open_ = (0.8, -0.2) if closed_up else (-0.2, 0.8)
    ctl = TerminationController(
        step=step, closed_position=closed, open_position=open_, fstar_window=3,
        confirm_frames=confirm, slip_margin=slip, timeout_steps=timeout,
    )
    lo, hi = -0.2, 0.8
    previous: float | None = None
    for t, (fz, fs, g) in enumerate(frames):
        if t == start:
            ctl.start_closing()
        before, held = ctl.state, ctl.held_position
        cmd = ctl.step(fz, fs, g)
        if math.isnan(cmd):  # only before any finite position was seen
            assert previous is None
            continue
        # Never outside [open, closed].
        assert lo <= cmd <= hi
        # Holding never moves.
        if before == "holding" and ctl.state == "holding":
            assert cmd == held
        # At most one step of motion relative to the measured position (clamped);
        # while closing, a command that moves is at most one step from the
        # measured position itself (a reading far outside the range: no motion).
        if math.isfinite(g) and cmd != ctl.held_position:
            assert abs(cmd - min(max(g, lo), hi)) <= step * (1 + 1e-12) or cmd == previous
            if before == ctl.state == "closing" and cmd != previous and math.isfinite(fz):
                clamped = min(max(g, lo), hi)
                if previous is None and abs(clamped - g) > step:
                    # No command yet and the reading far outside: the nearest valid position.
                    assert cmd == clamped
                else:
                    assert abs(cmd - g) <= step * (1 + 1e-12)
        # Non-finite decision input never moves: held, measured, or the last command.
        if before != "approach" and not (math.isfinite(fz) and math.isfinite(g)):
            expected = held if held is not None else (
                min(max(g, lo), hi) if math.isfinite(g) else previous
            )
            assert cmd == expected
        previous = cmd


def test_step_accepts_ints_and_numpy_scalars() -> None:
    import numpy as np

    ctl = TerminationController(step=0.25, closed_position=1)
    assert ctl.step(0, np.float32(-1.0), np.float64(0.0)) == 0.0
    ctl.start_closing()
    assert ctl.step(np.float32(0.0), 0, 0) == 0.25
    # None (and any non-number) is a non-finite reading: no motion, no exception.
    assert ctl.step(None, 0.0, 0.25) == 0.25  # type: ignore[arg-type]
    assert TerminationController.__doc__ and "closed_position" in TerminationController.__doc__


def test_a_reading_far_outside_the_range_does_not_jump() -> None:
    # open 0, closed 1, step 0.25: a glitch reads -0.5 while closing from 0.5. No
    # position in [0, 1] is one step from -0.5: the command stays (it used to jump
    # to 0.0, 0.5 away from the reading).
    for closed, open_, g0, glitch in [(1.0, 0.0, 0.5, -0.5), (0.0, 1.0, 0.5, 1.5)]:
        ctl = TerminationController(step=0.25, closed_position=closed, open_position=open_,
                                    confirm_frames=3)
        assert ctl.step(0.0, -2.0, g0) == g0
        ctl.start_closing()
        assert ctl.step(0.0, 0.0, glitch) == g0
        # Beyond closed while a stop awaits confirmation: also no jump.
        beyond = closed + (closed - open_) * 0.5
        assert ctl.step(-5.0, 0.0, beyond) == g0
        assert ctl.state == "closing"


def test_closing_steps_from_the_measured_position_even_outside_the_range() -> None:
    # SPEC 5: one `step` from the *measured* position toward closed (then clamped),
    # not from the measured position clamped first.
    ctl = TerminationController(step=0.25, closed_position=1.0, open_position=0.0)
    ctl.step(0.0, -2.0, 0.0)
    ctl.start_closing()
    assert ctl.step(0.0, 0.0, -0.1) == pytest.approx(0.15)
    rev = TerminationController(step=0.25, closed_position=0.0, open_position=1.0)
    rev.step(0.0, -2.0, 1.0)
    rev.start_closing()
    assert rev.step(0.0, 0.0, 1.1) == pytest.approx(0.85)


# ------------------------------------------------- grip safety calibration


def test_calibrate_fstar_scale_hand_computed() -> None:
    from zerotouch.control import calibrate_fstar_scale

    pred, ref = [-2.0, -4.0, -5.0, -10.0], [-3.0, -4.0, -4.0, -12.0]  # ratios 1.5, 1.0, 0.8, 1.2
    assert calibrate_fstar_scale(pred, ref, coverage=0.75) == 1.5  # rank ceil(5 * 0.75) = 4 of 4
    assert calibrate_fstar_scale(pred, ref, coverage=0.6) == 1.2  # rank 3
    assert calibrate_fstar_scale(pred, ref, coverage=0.2) == 0.8  # rank 1: below 1 scales down
    # a prediction asking for no compression is never covered
    assert calibrate_fstar_scale([0.5, -4.0, -5.0, -10.0], ref, coverage=0.6) == 1.2
    with pytest.raises(ValueError, match="fstar_scale"):
        calibrate_fstar_scale([0.5, -4.0, -5.0, -10.0], ref, coverage=0.75)


@pytest.mark.parametrize(
    "pred,ref,coverage,name",
    [
        ([-1.0, -2.0], [-1.0], 0.5, "fstar_pred"),
        ([], [], 0.5, "fstar_pred"),
        ([-1.0, -2.0], [-1.0, 0.5], 0.5, "fstar_reference"),
        ([-1.0, -2.0], [-1.0, NAN], 0.5, "fstar_reference"),
        ([-1.0, -2.0], [-1.0, -2.0], 1.0, "coverage"),
        ([-1.0, -2.0], [-1.0, -2.0], True, "coverage"),
        ([-1.0, -2.0], [-1.0, -2.0], 0.9, "fstar_pred: expected at least 9 episodes"),
        ([-0.1, -0.1], [-5.0, -5.0], 0.3, "fstar_scale"),
    ],
)
def test_calibrate_fstar_scale_bad_input(pred: list[float], ref: list[float], coverage: Any, name: str) -> None:
    from zerotouch.control import calibrate_fstar_scale

    with pytest.raises(ValueError, match=name):
        calibrate_fstar_scale(pred, ref, coverage=coverage)


@settings(max_examples=100, deadline=None)
@given(
    pairs=st.lists(st.tuples(st.floats(-20.0, -0.1), st.floats(-20.0, -0.5)), min_size=10, max_size=60),
    coverage=st.floats(0.05, 0.9),
)
def test_calibrated_scale_covers_the_rank(pairs: list[tuple[float, float]], coverage: float) -> None:
    """The factor makes ``scale * F̂*`` ask for at least the label on ceil((n+1)c) episodes, and no smaller factor does."""
    import numpy as np

    from zerotouch.control import calibrate_fstar_scale

    pred, ref = np.array([p for p, _ in pairs]), np.array([r for _, r in pairs])
    rank = math.ceil((len(pairs) + 1) * coverage)
    if rank > len(pairs):
        return
    ratio = ref / pred
    if np.sort(ratio)[rank - 1] > 10.0:
        return
    s = calibrate_fstar_scale(pred, ref, coverage=coverage)
    assert np.sum(s * pred <= ref * (1 - 1e-12)) >= rank
    assert np.sum((s * (1 - 1e-9)) * pred <= ref) < rank


def test_folder_fstar_scale(tmp_path: Any) -> None:
    import json

    from zerotouch.control import CONTROLLER_FILE, folder_fstar_scale

    assert folder_fstar_scale(tmp_path) == 1.0  # no controller.json: SPEC's rule
    (tmp_path / CONTROLLER_FILE).write_text(json.dumps({"fstar_scale": 1.8, "coverage": 0.95}))
    assert folder_fstar_scale(tmp_path) == 1.8
    (tmp_path / CONTROLLER_FILE).write_text(json.dumps({"coverage": 0.95}))
    assert folder_fstar_scale(tmp_path) == 1.0
    for bad, match in [({"fstar_scale": 0}, "fstar_scale: expected"), ({"fstar_scale": "2"}, "fstar_scale: expected"),
                       ([1.8], "expected a JSON object"), ("{not json", "expected a JSON object")]:
        (tmp_path / CONTROLLER_FILE).write_text(bad if isinstance(bad, str) else json.dumps(bad))
        with pytest.raises(ValueError, match=match):
            folder_fstar_scale(tmp_path)

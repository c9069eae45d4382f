"""The controller's Python boundary: bounded parameters, clean errors, typed
results, exported names, and replay == the controller stepped in float64."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from zerotouch import InvalidInputError, TerminationController, _core
from zerotouch.control import CrossingAnalysis, ReplayResult, crossing_analysis, replay

BASE: dict[str, Any] = {"step": 0.1, "closed_position": 1.0}


def _named(exc: pytest.ExceptionInfo[BaseException], name: str) -> None:
    assert str(exc.value).startswith(f"{name}: expected"), str(exc.value)


# ------------------------------------------------------------- size-like bounds


@pytest.mark.parametrize("name,value", [
    ("fstar_window", 2**40), ("fstar_window", 2**62), ("fstar_window", 2**100),
    ("fstar_window", 10_001), ("fstar_window", 0), ("fstar_window", -1),
    ("confirm_frames", 2**40), ("confirm_frames", 0),
    ("timeout_steps", 2**62), ("timeout_steps", 0),
])
def test_size_parameters_are_bounded(name: str, value: int) -> None:
    with pytest.raises(InvalidInputError) as exc:
        TerminationController(**BASE, **{name: value})
    _named(exc, name)
    with pytest.raises(InvalidInputError) as exc:
        replay([0.0], [0.0], [0.0], [0], [-1], **BASE, **{name: value})
    _named(exc, name)
    assert "found" in str(exc.value)


def test_largest_sizes_are_accepted() -> None:
    ctl = TerminationController(**BASE, fstar_window=10_000, confirm_frames=1_000_000,
                                timeout_steps=10**9)
    assert ctl.fstar_window == 10_000
    r = crossing_analysis([0.0, -1.0], [0.0, -1.0], [-1.0, 0.0], None, [0, 0],
                          fstar_reference=[-0.5], closing_start=[1], fstar_window=10_000,
                          n_resamples=0)
    assert r.predicted_frame[0] == 1
    with pytest.raises(InvalidInputError) as exc:
        crossing_analysis([0.0], [0.0], [0.0], None, [0], fstar_reference=[-0.5],
                          closing_start=[0], fstar_window=2**40, n_resamples=0)
    _named(exc, "fstar_window")


# ------------------------------------------------------------- conversions


def test_fstar_bounds_accepts_any_sequence_of_two_numbers() -> None:
    for bounds in ([-5, -1], (-5.0, -1.0), np.array([-5.0, -1.0])):
        ctl = TerminationController(**BASE, fstar_bounds=bounds)
        assert ctl.fstar_bounds == (-5.0, -1.0)
        assert replay([0.0], [-3.0], [0.0], [0], [-1], **BASE, fstar_bounds=bounds).state == [
            "approach"]


@pytest.mark.parametrize("name,value", [
    ("fstar_bounds", "ab"), ("fstar_bounds", [1.0]), ("fstar_bounds", [1, 2, 3]),
    ("fstar_bounds", ["a", "b"]), ("fstar_bounds", None), ("fstar_bounds", 3.0),
    ("step", "x"), ("step", None), ("closed_position", [1.0]), ("open_position", "0"),
    ("fstar_window", 2.5), ("fstar_window", "5"), ("fstar_window", True),
    ("confirm_frames", 1.0), ("slip_margin", "x"), ("timeout_steps", 3.5),
])
def test_bad_types_name_the_argument(name: str, value: Any) -> None:
    kwargs = {**BASE, name: value}
    with pytest.raises(InvalidInputError) as exc:
        TerminationController(**kwargs)
    _named(exc, name)


def test_numpy_integers_and_floats_are_accepted() -> None:
    ctl = TerminationController(step=np.float32(0.5), closed_position=np.int64(1),
                                fstar_window=np.int32(3), timeout_steps=np.uint8(9))
    assert (ctl.step_size, ctl.fstar_window, ctl.timeout_steps) == (0.5, 3, 9)


def test_unknown_and_missing_keywords_are_type_errors() -> None:
    with pytest.raises(TypeError, match="fstar_windw"):
        TerminationController(**BASE, fstar_windw=3)
    with pytest.raises(TypeError, match="closed_position"):
        TerminationController(step=0.1)
    with pytest.raises(TypeError, match="step"):
        replay([0.0], [0.0], [0.0], [0], [-1], closed_position=1.0)


# ------------------------------------------------------------- None input


@pytest.mark.parametrize("bad", [None, "x", [1.0, 2.0], object()])
def test_non_number_input_is_a_non_finite_tick_and_reaches_timeout(bad: Any) -> None:
    ctl = TerminationController(**BASE, timeout_steps=3)
    assert ctl.step(0.0, -1.0, 0.2) == 0.2
    ctl.start_closing()
    for args in [(bad, 0.0, 0.2), (0.0, 0.0, bad), (bad, bad, bad)]:
        assert ctl.step(*args) == 0.2  # never moves
    assert (ctl.state, ctl.reason, ctl.non_finite_steps) == ("fault", "timeout", 3)
    # In approach a None prediction is not collected.
    ctl = TerminationController(**BASE)
    ctl.step(0.0, bad, 0.0)
    assert ctl.window_len == 0


# ------------------------------------------------------------- replay == step (float64)


@settings(max_examples=60, deadline=None)
@given(
    target=st.floats(-5.0, -0.1),
    deltas=st.lists(st.sampled_from([-1e-12, -1e-9, 0.0, 1e-12, 1e-9, 1e-7, 0.5]),
                    min_size=1, max_size=12),
    positions=st.lists(st.floats(0.0, 1.0), min_size=13, max_size=13),
)
def test_replay_equals_stepping_on_close_calls(target: float, deltas: list[float],
                                               positions: list[float]) -> None:
    # Approach: one prediction (the target, exactly); then F̂z within 1e-12 of it.
    fz = [0.0] + [target + d for d in deltas]
    fs = [target] + [math.nan] * len(deltas)
    g = positions[: len(fz)]
    cfg = {"step": 0.01, "closed_position": 1.0, "fstar_window": 1}
    r = replay(fz, fs, g, [7] * len(fz), [1], return_commands=True, **cfg)
    ctl = TerminationController(**cfg)
    stop, commands = -1, []
    for t, (a, b, c) in enumerate(zip(fz, fs, g)):
        if t == 1:
            ctl.start_closing()
        before = ctl.state
        commands.append(ctl.step(a, b, c))
        if before != ctl.state == "holding" and stop < 0:
            stop = t
    assert r.target[0] == ctl.target == target
    assert r.stop_frame[0] == stop
    assert r.state == [ctl.state]
    assert r.commands is not None
    np.testing.assert_array_equal(r.commands, commands)


def test_replay_is_float64_on_a_close_call() -> None:
    # -1 - 1e-9 is -1 in float32: a float32 replay would stop on frame 1.
    r = replay([0.0, -1.0 + 1e-9, -1.0 - 1e-9], [-1.0, math.nan, math.nan], [0.0, 0.1, 0.2],
               [0, 0, 0], [1], step=0.1, closed_position=1.0, fstar_window=1)
    assert r.stop_frame[0] == 2


# ------------------------------------------------------------- crossing input checks


def _crossing(**kw: Any) -> CrossingAnalysis:
    args: dict[str, Any] = {
        "fz": [0.0, -1.0, -2.0, 0.0, -1.0, -2.0], "fz_hat": [0.0, -1.5, -2.0, 0.0, -0.5, -2.0],
        "fstar_hat": [-1.0] * 6, "gripper": None, "episode_index": [1, 1, 1, 2, 2, 2],
        "fstar_reference": [-1.0, -1.0], "closing_start": [1, 1], "n_resamples": 0,
    }
    args.update(kw)
    return crossing_analysis(**args)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_crossing_rejects_non_finite_sensor_force(bad: float) -> None:
    with pytest.raises(InvalidInputError) as exc:
        _crossing(fz=[0.0, bad, -2.0, 0.0, -1.0, -2.0])
    _named(exc, "fz")


def test_crossing_rejects_unsorted_or_bad_timestamps() -> None:
    # Episode 1's clock runs backwards: its seconds would disagree with its frames.
    with pytest.raises(InvalidInputError) as exc:
        _crossing(timestamp=[0.0, 0.5, 0.07, 0.0, 0.1, 0.2])
    _named(exc, "timestamp")
    with pytest.raises(InvalidInputError) as exc:
        _crossing(timestamp=[0.0, 0.1, math.nan, 0.0, 0.1, 0.2])
    _named(exc, "timestamp")
    with pytest.raises(InvalidInputError) as exc:
        _crossing(timestamp=[0.0, 0.1, 0.2])
    _named(exc, "timestamp")
    with pytest.raises(InvalidInputError) as exc:
        _crossing(sample_rate=-3.0)
    _named(exc, "sample_rate")
    with pytest.raises(InvalidInputError) as exc:
        _crossing(sample_rate=10.0, timestamp=[0.0] * 6)
    _named(exc, "timestamp")
    # Each episode may start its own clock; seconds agree with frames in sign.
    r = _crossing(timestamp=[5.0, 5.1, 5.2, 0.0, 0.1, 0.3])
    assert r.error_frames[1] == 1.0 and r.error_seconds[1] == pytest.approx(0.2)
    assert r.error_frames[0] == 0.0 and r.error_seconds[0] == 0.0


def test_crossing_episode_index_none_is_an_invalid_input() -> None:
    with pytest.raises(InvalidInputError) as exc:
        _crossing(episode_index=None)
    _named(exc, "episode_index")
    with pytest.raises(InvalidInputError) as exc:
        crossing_analysis([0.0], [0.0], [0.0], [0.0], None, n_resamples=0)
    assert "episode_index" in str(exc.value)


# ------------------------------------------------------------- names and results


def test_exported_names() -> None:
    assert _core.CONTROLLER_STATES == ("approach", "closing", "holding", "fault")
    assert _core.STOP_REASONS == ("", "start_closing", "target_reached", "no_target",
                                  "closed_without_target", "timeout", "slip")
    assert _core.DEFAULT_FSTAR_BOUNDS == (-40.0, -0.05)
    assert TerminationController(**BASE).fstar_bounds == _core.DEFAULT_FSTAR_BOUNDS


def test_results_are_typed_frozen_and_documented() -> None:
    r = replay([0.0, -2.0], [-1.0, 0.0], [0.0, 0.1], [3, 3], [1], **BASE)
    assert isinstance(r, ReplayResult) and type(r).__module__ == "zerotouch._core"
    with pytest.raises(AttributeError):
        r.stop_frame = np.array([0])  # type: ignore[misc]
    assert r.row(3) == {"episode": 3, "closing_start": 1, "stop_frame": 1, "fault_frame": -1,
                        "state": "holding", "reason": "target_reached", "target": -1.0,
                        "hold_position": 0.1, "n_events": 2}
    assert len(r) == 1 and r.counts()["holding"] == 1 and r.commands is None
    c = _crossing()
    assert isinstance(c, CrossingAnalysis)
    with pytest.raises(AttributeError):
        c.summary = {}  # type: ignore[misc]
    assert set(c.to_pandas().columns) == set(c.row(1)) - {"summary"}
    for cls in (ReplayResult, CrossingAnalysis):
        for name in ("episode", "closing_start"):
            doc = getattr(cls, name).__doc__
            assert doc and "(E,)" in doc, (cls, name)


# ------------------------------------------------------------- closing="command"


def test_command_mode_closes_a_stalled_servo_to_the_target() -> None:
    # A position servo with stiffness k stalls at contact (0.3): the force is
    # -k * (command - 0.3). Measured mode never builds force; command mode does.
    k, target = 10.0, -2.0
    outcome = {}
    for mode in ("measured", "command"):
        ctl = TerminationController(step=0.05, closed_position=1.0, closing=mode,
                                    timeout_steps=50)
        assert ctl.closing == mode and ctl.config["closing"] == mode
        ctl.step(0.0, target, 0.3)
        ctl.start_closing()
        cmd = 0.3
        for _ in range(60):
            fz = -k * max(cmd - 0.3, 0.0)
            cmd = ctl.step(fz, math.nan, 0.3)
        outcome[mode] = (ctl.state, ctl.reason, ctl.held_position)
    assert outcome["measured"][:2] == ("fault", "timeout")
    assert outcome["command"][:2] == ("holding", "target_reached")
    # Held: the command that built the target force (not the stalled 0.3).
    assert outcome["command"][2] == pytest.approx(0.3 + 2.0 / k, abs=0.05 + 1e-9)
    assert _core.CLOSING_MODES == ("measured", "command")
    with pytest.raises(InvalidInputError) as exc:
        TerminationController(**BASE, closing="cmd")
    _named(exc, "closing")


anyval = st.one_of(st.floats(-3, 3), st.just(math.nan), st.just(math.inf), st.none())


@settings(max_examples=150, deadline=None)
@example(  # a fault on a closed reading, then a NaN reading: the fault holds
    mode="command", closed_up=False, step=0.5, confirm=1, slip=None, timeout=None, start=1,
    frames=[(math.nan, 0.0, math.nan), (0.0, math.nan, 1.0), (0.0, math.nan, 0.0),
            (math.inf, math.inf, math.nan)],
)
@given(
    mode=st.sampled_from(["measured", "command"]),
    closed_up=st.booleans(),
    step=st.floats(0.01, 0.5),
    confirm=st.integers(1, 3),
    slip=st.one_of(st.none(), st.floats(0.0, 1.0)),
    timeout=st.one_of(st.none(), st.integers(1, 30)),
    start=st.integers(0, 6),
    frames=st.lists(st.tuples(anyval, anyval, anyval), min_size=1, max_size=50),
)
def test_safety_properties_in_both_modes(mode: str, closed_up: bool, step: float,
                                         confirm: int, slip: float | None,
                                         timeout: int | None, start: int,
                                         frames: list[tuple[Any, Any, Any]]) -> None:
    closed, open_ = (1.0, 0.0) if closed_up else (0.0, 1.0)
    sign = 1.0 if closed_up else -1.0
    ctl = TerminationController(step=step, closed_position=closed, open_position=open_,
                                fstar_window=3, confirm_frames=confirm, slip_margin=slip,
                                timeout_steps=timeout, closing=mode)
    previous: float | None = None
    closing_ticks = 0
    for t, (fz, fs, g) in enumerate(frames):
        if t == start:
            ctl.start_closing()
        before, held = ctl.state, ctl.held_position
        cmd = ctl.step(fz, fs, g)
        ok = all(isinstance(v, float) and math.isfinite(v) for v in (fz, g))
        if before == "closing":
            closing_ticks += 1
            # The timeout fires on the timeout-th closing tick at the latest.
            assert timeout is None or closing_ticks <= timeout
        if math.isnan(cmd):
            assert previous is None  # only before any finite position was seen
            continue
        assert 0.0 <= cmd <= 1.0  # never beyond open/closed
        if before == "holding" and ctl.state == "holding":
            assert cmd == held  # hold position
        if before in ("holding", "fault") and not ok:
            assert cmd == held or held is None  # non-finite never moves
        if mode == "command" and before == "closing" and t != start and previous is not None:
            assert sign * (cmd - previous) >= -1e-12  # monotone toward closed
            assert abs(cmd - previous) <= step * (1 + 1e-12)  # one step per tick
            if not ok:
                assert cmd == previous  # non-finite never moves
        if mode == "measured" and before == ctl.state == "closing" and ok and cmd != previous:
            clamped = min(max(g, 0.0), 1.0)
            if previous is None and abs(clamped - g) > step:
                assert cmd == clamped  # no command yet, reading far outside: nearest valid position
            else:
                assert abs(cmd - g) <= step * (1 + 1e-12)  # one step from the gripper
        if before == "fault" and held is not None:
            assert ctl.held_position == held  # once known, a fault's held position never moves
        if before != "fault" and ctl.state == "fault" and ctl.reason == "closed_without_target":
            # On the tick of the fault: the command reached closed, or the measured
            # position did (this tick's reading; later readings may be anything): the
            # measured mode holds that position, the command mode its last command.
            assert ctl.held_position == closed or (
                g is not None and sign * (g - closed) >= 0
                and (mode == "measured" or ctl.held_position == cmd == previous))
        previous = cmd
    if ctl.state == "holding":
        assert ctl.reason in ("target_reached",)

"""zerotouch.control.replay against the controller run frame by frame in Python."""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from test_controller import ReferenceController

from zerotouch import InvalidInputError, TerminationController
from zerotouch.control import ReplayResult, replay

CONFIG: dict[str, Any] = {"step": 0.05, "closed_position": 1.0, "confirm_frames": 2,
                          "slip_margin": 0.3, "timeout_steps": 40}


def make_episodes(seed: int, n_episodes: int = 12, interleave: bool = True) -> dict[str, Any]:
    """Synthetic grasps: F̂z falls once the gripper passes a contact position."""
    rng = np.random.default_rng(seed)
    ids, fz, fs, g, starts = [], [], [], [], {}
    for e in rng.permutation(n_episodes) * 3 + 1:
        n = int(rng.integers(5, 60))
        contact = rng.uniform(0.2, 0.9)
        pos = np.clip(np.cumsum(rng.uniform(0, 0.06, n)), 0, 1)
        force = np.where(pos > contact, -(pos - contact) * rng.uniform(5, 40), 0.0)
        force += rng.normal(0, 0.1, n)
        pred = rng.normal(rng.uniform(-3, -0.5), 0.3, n)
        bad = rng.random(n) < 0.05
        force[bad] = np.nan
        pred[rng.random(n) < 0.1] = np.nan
        ids += [e] * n
        fz += list(force)
        fs += list(pred)
        g += list(pos)
        starts[int(e)] = int(rng.integers(-1, n))
    ids_arr = np.array(ids)
    order = np.arange(len(ids))
    if interleave:
        # A random slot per frame, sorted within each episode: episodes are
        # interleaved and each keeps its time order. order[slot] = frame.
        slots = rng.permutation(len(ids))
        for i in np.unique(ids_arr):
            where = np.flatnonzero(ids_arr == i)
            slots[where] = np.sort(slots[where])
        order = np.empty_like(slots)
        order[slots] = np.arange(len(ids))
    return {
        "episode_index": np.array(ids, dtype=np.int64)[order],
        "fz_hat": np.array(fz, dtype=np.float32)[order],
        "fstar_hat": np.array(fs, dtype=np.float32)[order],
        "gripper": np.array(g, dtype=np.float32)[order],
        "starts": starts,
    }


def frame_by_frame(d: dict[str, Any], starts: dict[int, int], config: dict[str, Any],
                   cls: Any = TerminationController) -> dict[int, dict[str, Any]]:
    out = {}
    for e in np.unique(d["episode_index"]):
        rows = np.flatnonzero(d["episode_index"] == e)
        ctl = cls(**config)
        stop, fault, cmds = -1, -1, []
        for t, i in enumerate(rows):
            if t == starts[int(e)]:
                ctl.start_closing()
                if ctl.state == "fault":
                    fault = t
            before = ctl.state
            cmds.append(ctl.step(float(d["fz_hat"][i]), float(d["fstar_hat"][i]),
                                 float(d["gripper"][i])))
            if ctl.state != before and ctl.state == "holding" and stop < 0:
                stop = t
            if ctl.state != before and ctl.state == "fault":
                fault = t
        out[int(e)] = {"stop": stop, "fault": fault, "state": ctl.state,
                       "reason": ctl.reason, "target": ctl.target, "rows": rows,
                       "commands": cmds, "n_events": len(ctl.events)}
    return out


def check(result: ReplayResult, expected: dict[int, dict[str, Any]], n: int) -> None:
    assert result.episode.tolist() == sorted(expected)
    assert result.commands is not None and result.commands.shape == (n,)
    for k, e in enumerate(result.episode.tolist()):
        x = expected[e]
        assert result.stop_frame[k] == x["stop"]
        assert result.fault_frame[k] == x["fault"]
        assert (result.state[k], result.reason[k]) == (x["state"], x["reason"])
        assert result.n_events[k] == x["n_events"]
        if x["target"] is None:
            assert math.isnan(result.target[k])
        else:
            assert result.target[k] == x["target"]
        np.testing.assert_array_equal(result.commands[x["rows"]], np.array(x["commands"]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_replay_equals_frame_by_frame_controller(seed: int) -> None:
    d = make_episodes(seed)
    ids = np.unique(d["episode_index"])
    starts = np.array([d["starts"][int(e)] for e in ids])
    r = replay(d["fz_hat"], d["fstar_hat"], d["gripper"], d["episode_index"], starts,
               return_commands=True, **CONFIG)
    check(r, frame_by_frame(d, d["starts"], CONFIG), len(d["gripper"]))
    # The same against the independent reference state machine.
    check(r, frame_by_frame(d, d["starts"], CONFIG, ReferenceController), len(d["gripper"]))
    assert sum(r.counts().values()) == len(ids)


def test_closing_start_forms_agree() -> None:
    d = make_episodes(5)
    ids = np.unique(d["episode_index"])
    starts = np.array([d["starts"][int(e)] for e in ids])
    mask = np.zeros(len(d["gripper"]), dtype=bool)
    for e, k in d["starts"].items():
        if k >= 0:
            mask[np.flatnonzero(d["episode_index"] == e)[k:]] = True  # first True counts
    labels = SimpleNamespace(episode=ids, onset=starts)
    args = (d["fz_hat"], d["fstar_hat"], d["gripper"], d["episode_index"])
    results = [replay(*args, s, **CONFIG) for s in [starts, mask, d["starts"], labels,
                                                     starts.tolist()]]
    for r in results[1:]:
        np.testing.assert_array_equal(r.stop_frame, results[0].stop_frame)
        np.testing.assert_array_equal(r.closing_start, starts)
        assert r.state == results[0].state
    assert results[0].commands is None


def test_strided_and_fortran_input_give_the_same_answer() -> None:
    d = make_episodes(7, interleave=False)
    ids = np.unique(d["episode_index"])
    starts = np.array([d["starts"][int(e)] for e in ids])
    base = replay(d["fz_hat"], d["fstar_hat"], d["gripper"], d["episode_index"], starts,
                  return_commands=True, **CONFIG)
    wide = np.stack([d["fz_hat"], d["fstar_hat"], d["gripper"]], axis=1)  # columns strided
    wide_f = np.asfortranarray(wide)
    for w in (wide, wide_f):
        r = replay(w[:, 0], w[:, 1], w[:, 2], d["episode_index"], starts,
                   return_commands=True, **CONFIG)
        np.testing.assert_array_equal(r.stop_frame, base.stop_frame)
        np.testing.assert_array_equal(r.commands, base.commands)


def test_replay_hand_computed() -> None:
    # One episode: approach frames 0-1 (F̂* -1, -3 -> median -2), closing from 2.
    fz = [0.0, 0.0, -1.0, -1.5, -2.5, -3.0]
    fs = [-1.0, -3.0, 9.0, 9.0, 9.0, 9.0]
    g = [0.0, 0.0, 0.0, 0.1, 0.2, 0.2]
    r = replay(fz, fs, g, [4] * 6, [2], step=0.1, closed_position=1.0, return_commands=True)
    assert (r.stop_frame[0], r.state, r.reason, r.target[0]) == (4, ["holding"],
                                                                   ["target_reached"], -2.0)
    assert r.hold_position[0] == 0.2  # float64, as the controller steps
    assert r.commands is not None
    np.testing.assert_allclose(r.commands, [0, 0, 0.1, 0.2, 0.2, 0.2], atol=1e-7)
    df = r.to_pandas()
    assert list(df["stop_frame"]) == [4]


def test_bad_input_names_the_argument() -> None:
    z = np.zeros(4, dtype=np.float32)
    e = np.array([0, 0, 1, 1])
    with pytest.raises(InvalidInputError, match="^closing_start"):
        replay(z, z, z, e, [0, 2], step=0.1, closed_position=1.0)
    with pytest.raises(InvalidInputError, match="^closing_start"):
        replay(z, z, z, e, [0], step=0.1, closed_position=1.0)
    with pytest.raises(InvalidInputError, match="^closing_start"):
        replay(z, z, z, e, np.zeros(3, dtype=bool), step=0.1, closed_position=1.0)
    with pytest.raises(InvalidInputError, match="^gripper"):
        replay(z, z, z[:3], e, [0, 0], step=0.1, closed_position=1.0)
    with pytest.raises(InvalidInputError, match="^episode_index"):
        replay(z, z, z, e[:3], [0, 0], step=0.1, closed_position=1.0)
    with pytest.raises(InvalidInputError, match="^step"):
        replay(z, z, z, e, [0, 0], step=-0.1, closed_position=1.0)
    with pytest.raises(InvalidInputError, match="^episode_index"):
        replay(z, z, z, e.astype(float), [0, 0], step=0.1, closed_position=1.0)


def test_replay_runs_in_threads() -> None:
    d = make_episodes(3, n_episodes=40)
    starts = d["starts"]
    args = (d["fz_hat"], d["fstar_hat"], d["gripper"], d["episode_index"], starts)
    expected = replay(*args, **CONFIG).stop_frame
    results: list[Any] = []

    def work() -> None:
        for _ in range(5):
            results.append(replay(*args, **CONFIG).stop_frame)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 20
    for r in results:
        np.testing.assert_array_equal(r, expected)


def test_fixture_is_interleaved() -> None:
    d = make_episodes(0)
    assert np.any(np.diff(d["episode_index"]) < 0)

"""``zerotouch grasp-bench``: bad output folders and empty selections fail fast and clearly;
results are written as the trials finish."""

from __future__ import annotations

import json

import pytest

import zerotouch
from zerotouch.cli import main
from zerotouch.sim import benchmark


@pytest.fixture
def no_simulation(monkeypatch):
    """Any simulation is a test failure (the error must come before it)."""

    def boom(*args, **kwargs):
        raise AssertionError("a trial ran before the error")

    monkeypatch.setattr(benchmark, "_run_job", boom)
    monkeypatch.setattr(benchmark, "calibrate_fixed_force", boom)
    monkeypatch.setattr(benchmark, "find_reference", boom)


def _unwritable(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    return blocker / "out"  # cannot be created: its parent is a file (root ignores chmod)


@pytest.mark.parametrize("sim", ["mujoco", "robosuite"])
def test_unwritable_out_fails_before_any_trial(tmp_path, capsys, no_simulation, sim) -> None:
    out = _unwritable(tmp_path)
    assert main(["grasp-bench", "--sim", sim, "--trials", "1", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and str(out) in err and "writable" in err


def test_library_checks_out_before_any_trial(tmp_path, no_simulation) -> None:
    with pytest.raises(zerotouch.InvalidInputError, match="out: expected a writable directory"):
        benchmark.run_grasp_benchmark(trials=1, out=_unwritable(tmp_path), progress=False)


@pytest.mark.parametrize("sim", ["mujoco", "robosuite"])
@pytest.mark.parametrize("flag", ["--conditions", "--methods"])
@pytest.mark.parametrize("value", ["", " , "])
def test_empty_selection_is_an_error(capsys, no_simulation, flag, value, sim) -> None:
    assert main(["grasp-bench", "--sim", sim, flag, value, "--trials", "1", "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert flag in captured.err and "at least one" in captured.err
    assert "|" not in captured.out  # no (empty) table


def test_fstar_scale_is_mujoco_only_and_checked_before_any_trial(capsys, no_simulation) -> None:
    assert main(["grasp-bench", "--sim", "robosuite", "--fstar-scale", "1.5", "--trials", "1", "--no-progress"]) == 2
    assert "--fstar-scale: only with --sim mujoco" in capsys.readouterr().err
    with pytest.raises(zerotouch.InvalidInputError, match="fstar_scale: expected"):
        benchmark.run_grasp_benchmark(methods=["learned"], trials=1, fstar_scale=0.0, progress=False)


def test_library_rejects_empty_selections(no_simulation) -> None:
    with pytest.raises(ValueError, match="conditions: expected at least one"):
        benchmark.run_grasp_benchmark(conditions=[], trials=1, progress=False)
    with pytest.raises(ValueError, match="methods: expected at least one"):
        benchmark.run_grasp_benchmark(methods=[], trials=1, progress=False)


def test_trials_are_written_as_they_finish(tmp_path, monkeypatch) -> None:
    real = benchmark._run_job
    calls = []

    def second_fails(job):
        calls.append(job)
        if len(calls) == 2:
            lines = (tmp_path / "out" / benchmark.TRIALS_LOG).read_text().splitlines()
            assert len(lines) == 1  # the first trial is already on disk
            raise RuntimeError("worker lost")
        return real(job)

    monkeypatch.setattr(benchmark, "_run_job", second_fails)
    with pytest.raises(RuntimeError, match="worker lost"):
        benchmark.run_grasp_benchmark(
            conditions=["seen_box"], methods=["binary"], trials=2, fixed_force=-4.0, workers=1,
            progress=False, out=tmp_path / "out",
        )
    (line,) = (tmp_path / "out" / benchmark.TRIALS_LOG).read_text().splitlines()
    row = json.loads(line)
    assert (row["condition"], row["method"], row["index"]) == ("seen_box", "binary", 0)
    assert isinstance(row["success"], bool)


def test_complete_run_log_matches_trials_json(tmp_path) -> None:
    out = tmp_path / "out"
    r = benchmark.run_grasp_benchmark(
        conditions=["seen_box"], methods=["binary"], trials=1, fixed_force=-4.0, workers=1, progress=False, out=out
    )
    logged = [json.loads(x) for x in (out / benchmark.TRIALS_LOG).read_text().splitlines()]
    assert logged == json.loads((out / "trials.json").read_text())["trials"]
    assert len(logged) == len(r.trials) == 1

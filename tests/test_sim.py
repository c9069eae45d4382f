"""Closed-loop grasp benchmark: protocol, methods, reference F*, tables, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import integrate, stats

from zerotouch.sim import (
    CONDITIONS,
    NoisyEstimator,
    find_reference,
    make_method,
    make_trial,
    run_grasp_benchmark,
    run_trial,
)
from zerotouch.sim.methods import PAPER_FSTAR_MAE, PAPER_FSTAR_SIGNED, PAPER_FZ_MAE
from zerotouch.sim.protocol import PHASES


@pytest.fixture(scope="module")
def bottle_trial() -> Any:
    return make_trial("seen_bottle", 0, seed=3)


@pytest.fixture(scope="module")
def bottle_reference(bottle_trial: Any) -> Any:
    return find_reference(bottle_trial)


def test_trials_are_seeded_and_paired() -> None:
    a = make_trial("unseen_grasp", 4, seed=1)
    assert a == make_trial("unseen_grasp", 4, seed=1)
    assert a != make_trial("unseen_grasp", 5, seed=1)
    assert a != make_trial("unseen_grasp", 4, seed=2)
    assert 0.04 * 0.97 <= abs(a.offset) <= 0.065
    assert make_trial("content_shift", 0).obj.appearance == make_trial("seen_bottle", 0).obj.appearance
    assert make_trial("content_shift", 0).obj.mass > 2.5 * make_trial("seen_bottle", 0).obj.mass
    with pytest.raises(ValueError, match="condition"):
        make_trial("unknown", 0)


def test_binary_closure_damages_the_fragile_bottle_where_the_oracle_holds_it(
    bottle_trial: Any, bottle_reference: Any
) -> None:
    binary = run_trial(bottle_trial, make_method("binary"))
    assert binary.outcome == "damaged"
    assert binary.peak_compression > bottle_trial.obj.compression_limit
    assert math.isfinite(bottle_reference.fstar) and bottle_reference.fstar < -0.5
    oracle = run_trial(bottle_trial, make_method("oracle"), fstar_ref=bottle_reference.fstar)
    assert oracle.outcome == "success", oracle.summary()
    assert oracle.stop_reason == "target_reached"
    assert oracle.target == pytest.approx(bottle_reference.fstar, abs=1e-5)
    assert oracle.peak_compression < bottle_trial.obj.compression_limit
    assert oracle.lift > 0.045
    # compression is negative Fz throughout the hold
    tr = oracle.trace
    assert tr is not None
    hold = tr["phase"] == PHASES.index("hold")
    assert hold.sum() >= 90 and np.all(tr["fz"][hold] < 0.0)


def test_too_weak_fixed_force_drops_the_filled_bottle_but_holds_the_empty_one() -> None:
    weak = -4.0
    empty = run_trial(make_trial("seen_bottle", 1), make_method("fixed_force", fixed_force=weak))
    filled = run_trial(make_trial("content_shift", 1), make_method("fixed_force", fixed_force=weak))
    assert empty.outcome == "success", empty.summary()
    assert filled.outcome in ("dropped", "slipped"), filled.summary()
    # both stopped at the same force: it is the hidden mass that differs
    assert empty.stop_reason == filled.stop_reason == "target_reached"


def test_reference_fstar_is_the_settled_median_of_a_successful_demo(
    bottle_reference: Any,
) -> None:
    demo = bottle_reference.demo
    assert demo is not None and demo.success and demo.slip <= 0.005
    tr = demo.trace
    # independent settled window: from the first frame after contact where the
    # gripper stays constant, to the end of the episode (the gripper never moves again)
    fz, g = tr["fz"].astype(np.float64), tr["gripper"].astype(np.float64)
    onset = int(np.argmax(fz <= -0.2))
    start = next(
        t for t in range(onset, len(g) - 5) if np.max(np.abs(g[t : t + 6] - g[t])) <= 1e-3
    )
    end = len(g)
    for u in range(start, len(g)):
        if abs(g[u] - g[start]) > 1e-3 or fz[u] > -0.2:
            end = u
            break
    assert bottle_reference.fstar == pytest.approx(float(np.median(fz[start:end])), abs=1e-4)
    # the ladder tried weaker targets first, and every one of them failed
    targets = [t for t, _ in bottle_reference.trials]
    assert targets == sorted(targets, reverse=True)
    assert all(o != "success" for _, o in bottle_reference.trials[:-1])


def test_off_centre_grasp_needs_more_force(bottle_reference: Any) -> None:
    off = find_reference(make_trial("unseen_grasp", 0, seed=3))
    assert math.isfinite(off.fstar)
    assert off.fstar < bottle_reference.fstar - 1.0


def test_normal_sigma_matches_numerical_mae() -> None:
    est = NoisyEstimator()
    s = est.fstar_sigma
    mae = integrate.quad(lambda x: abs(x) * stats.norm.pdf(x, PAPER_FSTAR_SIGNED, s), -20, 20)[0]
    assert mae == pytest.approx(PAPER_FSTAR_MAE, rel=1e-6)
    assert est.fz_sigma == pytest.approx(PAPER_FZ_MAE * math.sqrt(math.pi / 2.0), rel=1e-6)


def test_noisy_estimator_reproduces_the_paper_error_level() -> None:
    est = NoisyEstimator(seed=11)
    fz_err, fstar_err = [], []
    for seed in range(400):
        est.reset(type("T", (), {"seed": seed})())
        for k in range(25):
            fz_hat, fstar_hat = est({"time": 0.02 * k, "fz": -3.0, "fstar_ref": -5.0})
            fz_err.append(fz_hat + 3.0)
        fstar_err.append(fstar_hat + 5.0)
    fz_err_a, fstar_err_a = np.array(fz_err), np.array(fstar_err)
    assert np.mean(np.abs(fz_err_a)) == pytest.approx(PAPER_FZ_MAE, rel=0.1)
    assert np.mean(np.abs(fstar_err_a)) == pytest.approx(PAPER_FSTAR_MAE, rel=0.1)
    assert np.mean(fstar_err_a) == pytest.approx(PAPER_FSTAR_SIGNED, abs=0.08)
    # the same seed gives the same errors
    est.reset(type("T", (), {"seed": 5})())
    a = est({"time": 0.0, "fz": 0.0, "fstar_ref": 0.0})
    est.reset(type("T", (), {"seed": 5})())
    assert est({"time": 0.0, "fz": 0.0, "fstar_ref": 0.0}) == a


def test_custom_estimator_sees_the_documented_observation() -> None:
    seen: list[dict[str, Any]] = []

    class Recorder:
        resets = 0

        def reset(self, trial: Any) -> None:
            Recorder.resets += 1

        def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
            seen.append({k: obs[k] for k in ("phase", "gripper", "gravity", "appearance")})
            assert obs["env"].model is not None
            return float(obs["wrench"][2]), -4.0

    result = run_grasp_benchmark(
        conditions=["seen_box"],
        methods=["estimator"],
        trials=1,
        estimator=Recorder(),
        progress=False,
    )
    assert Recorder.resets == 1
    assert seen[0]["phase"] == "approach"
    assert {"approach", "closing", "hold"} <= {s["phase"] for s in seen}
    assert all(np.linalg.norm(s["gravity"]) == pytest.approx(1.0) for s in seen)
    assert seen[0]["appearance"] == "box"
    t = result.trials[0]
    assert t.method == "estimator" and t.target == pytest.approx(-4.0)
    assert t.outcome == "success", t.summary()


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def test_reduced_benchmark_table_and_logs(tmp_path: Path) -> None:
    result = run_grasp_benchmark(
        conditions=["seen_bottle", "content_shift"],
        methods=["binary", "fixed_force", "oracle"],
        trials=2,
        seed=0,
        fixed_force=-4.0,
        workers=1,
        record=True,
        progress=False,
        out=tmp_path,
    )
    counts = result.counts()
    assert counts[("binary", "seen_bottle")] == (0, 2)
    assert counts[("oracle", "seen_bottle")][0] > counts[("binary", "seen_bottle")][0]
    assert counts[("fixed_force", "content_shift")] == (0, 2)
    for row in result.table():
        lo, hi = _wilson(row["k"], row["n"])
        assert row["low"] == pytest.approx(lo, abs=1e-9) and row["high"] == pytest.approx(hi, abs=1e-9)
    md = result.table_markdown()
    k, n = counts[("oracle", "seen_bottle")]
    lo, hi = _wilson(k, n)
    assert f"{k}/{n} ({100 * k / n:.0f}%) [{100 * lo:.0f}, {100 * hi:.0f}]" in md
    assert CONDITIONS["content_shift"].label in md
    assert (tmp_path / "table.md").read_text().startswith("| Method |")
    meta = json.loads((tmp_path / "trials.json").read_text())
    assert len(meta["trials"]) == 12 and meta["fixed_force"] == -4.0
    traces = np.load(tmp_path / "traces.npz")
    assert "seen_bottle/oracle/0/fz" in traces.files
    df = result.to_dataframe()
    assert set(df["outcome"]) <= {"success", "damaged", "dropped", "slipped", "not_lifted"}


def test_benchmark_argument_errors() -> None:
    with pytest.raises(ValueError, match="conditions"):
        run_grasp_benchmark(conditions=["moon"], trials=1, progress=False)
    with pytest.raises(ValueError, match="methods"):
        run_grasp_benchmark(methods=["telekinesis"], trials=1, progress=False)
    with pytest.raises(ValueError, match="estimator"):
        run_grasp_benchmark(methods=["estimator"], trials=1, progress=False)
    with pytest.raises(ValueError, match="trials"):
        run_grasp_benchmark(trials=0, progress=False)
    with pytest.raises(ValueError, match="fixed_force"):
        make_method("fixed_force", fixed_force=3.0)


def test_cli_grasp_bench(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from zerotouch.cli import main

    code = main(
        [
            "grasp-bench",
            "--trials", "1",
            "--conditions", "seen_box",
            "--methods", "binary,fixed_force",
            "--fixed-force", "-4",
            "--workers", "1",
            "--no-progress",
            "--out", str(tmp_path),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "| Binary closure" in out and "Seen object (box)" in out
    assert (tmp_path / "trials.json").exists()

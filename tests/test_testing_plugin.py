"""The zerotouch pytest plugin, tested with pytester (in-process pytest runs)."""

from __future__ import annotations

import json

import pytest

pytest_plugins = ["pytester"]

HEADER = """
import numpy as np
import pytest
from zerotouch.synthetic import generate_episodes, simulate_predictions
from zerotouch.testing import assert_metric, assert_no_regression, assert_success_rate

DATA = generate_episodes(30, seed=5, splits={"val": 1.0})
CALLS = []

def model(level="val", seed=1):
    def predict(d):
        CALLS.append((level, seed))
        return simulate_predictions(d, level, seed=seed)
    predict.__name__ = f"sim_{level}_{seed}"
    return predict

MODELS = {}
def cached_model(level="val", seed=1):
    return MODELS.setdefault((level, seed), model(level, seed))
"""

ARGS = ("-p", "no:cacheprovider")


def _run(pytester: pytest.Pytester, body: str, *args: str) -> pytest.RunResult:
    pytester.makepyfile(test_quality=HEADER + body)
    return pytester.runpytest(*ARGS, *args)


def _call_outcomes(result: pytest.RunResult) -> dict[str, str]:
    reports = result.reprec.getreports("pytest_runtest_logreport")  # type: ignore[attr-defined]
    return {r.nodeid.split("::")[-1]: r.outcome for r in reports if r.when == "call"}


def test_passing_and_failing_checks_and_the_summary_table(pytester: pytest.Pytester) -> None:
    result = _run(
        pytester,
        """
def test_good(zerotouch_evaluate):
    ev = zerotouch_evaluate(cached_model(), DATA, split="val")
    assert_metric(ev, "Fz", below=5.0)
    assert_success_rate(18, 20, above=0.5, split="can")

def test_bad(zerotouch_evaluate):
    ev = zerotouch_evaluate(cached_model(), DATA, split="val")
    assert_metric(ev, "Fz", below=0.1)
""",
    )
    result.assert_outcomes(passed=1, failed=1)
    out = result.stdout.str()
    result.stdout.fnmatch_lines([
        "*zerotouch: Fz on split 'val' fails < 0.1 (confidence mode)*",
        "*value *, 95% bootstrap interval [[]*, *[]] over 30 episodes*",
        "*the upper bound * is not below 0.1*",
        "*worst episodes (5 of 30):*",
    ])
    assert out.count("    episode ") >= 5
    # the traceback points at the test, not into zerotouch.testing
    assert "_assertions.py" not in out
    result.stdout.fnmatch_lines([
        "*= zerotouch metric checks =*",
        "result*split*metric*value*interval*threshold*mode*n*test*",
        "pass*val*Fz*95% [[]*[]]*< 5*confidence*30*test_quality.py::test_good",
        "pass*can*success*0.9*95% [[]*[]]*> 0.5*confidence*20*test_quality.py::test_good",
        "FAIL*val*Fz*95% [[]*[]]*< 0.1*confidence*30*test_quality.py::test_bad",
    ])


def test_threshold_inside_the_interval_fails_in_confidence_mode_and_passes_in_point_mode(
    pytester: pytest.Pytester,
) -> None:
    result = _run(
        pytester,
        """
@pytest.mark.parametrize("mode", ["confidence", "point"])
def test_mode(zerotouch_evaluate, mode):
    ev = zerotouch_evaluate(cached_model(), DATA, split="val")
    c = assert_metric(ev, "Fz", below=1e9)
    threshold = 0.5 * (c.value + c.high)
    assert c.value < threshold < c.high
    assert_metric(ev, "Fz", below=threshold, mode=mode)
""",
    )
    assert _call_outcomes(result) == {"test_mode[confidence]": "failed", "test_mode[point]": "passed"}


def test_flaky_on_purpose_point_checks_flip_confidence_checks_do_not(pytester: pytest.Pytester) -> None:
    # Models of equal quality (the paper's validation error levels; only the noise
    # seed differs) on a 30-episode split: an ad-hoc `mae < paper value` flips from
    # seed to seed, a point-mode regression check fails about every other seed;
    # confidence-mode checks hold, and a real regression (test-split error levels)
    # fails for every seed.
    result = _run(
        pytester,
        """
SEEDS = range(2, 14)

@pytest.fixture(scope="module")
def base(zerotouch_evaluate):
    return zerotouch_evaluate(cached_model("val", 1), DATA, split="val")

@pytest.mark.parametrize("seed", SEEDS)
def test_adhoc(zerotouch_evaluate, seed):
    ev = zerotouch_evaluate(cached_model("val", seed), DATA, split="val")
    assert ev.result.wrench_mae["Fz"] < 0.531

@pytest.mark.parametrize("seed", SEEDS)
def test_point(zerotouch_evaluate, base, seed):
    ev = zerotouch_evaluate(cached_model("val", seed), DATA, split="val")
    assert_no_regression(ev, base, metrics=["Fz"], mode="point")

@pytest.mark.parametrize("seed", SEEDS)
def test_confidence(zerotouch_evaluate, base, seed):
    ev = zerotouch_evaluate(cached_model("val", seed), DATA, split="val")
    assert_no_regression(ev, base, metrics=["Fz"], margin=0.05)
    assert_metric(ev, "Fz", below=0.9)

@pytest.mark.parametrize("seed", SEEDS)
def test_real_regression(zerotouch_evaluate, base, seed):
    ev = zerotouch_evaluate(cached_model("test", seed), DATA, split="val")
    assert_no_regression(ev, base, metrics=["Fz"], margin=0.05)
""",
    )
    outcomes = _call_outcomes(result)

    def failures(prefix: str) -> int:
        return sum(1 for k, v in outcomes.items() if k.startswith(prefix + "[") and v == "failed")

    assert 2 <= failures("test_adhoc") <= 10, outcomes
    assert 2 <= failures("test_point") <= 10, outcomes
    assert failures("test_confidence") == 0, outcomes
    assert failures("test_real_regression") == 12, outcomes
    result.stdout.fnmatch_lines(["*Fz regressed on split 'val' (confidence mode)*", "*episodes that got most worse*"])


def test_no_output_and_no_change_when_no_zerotouch_check_ran(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_plain="def test_a():\n    assert 1 + 1 == 2\n")
    result = pytester.runpytest(*ARGS)
    result.assert_outcomes(passed=1)
    body = [ln for ln in result.outlines if not ln.startswith(("plugins:", "rootdir:"))]
    assert not [ln for ln in body if "zerotouch" in ln], body


def test_evaluations_are_cached_per_session(pytester: pytest.Pytester) -> None:
    result = _run(
        pytester,
        """
def test_a(zerotouch_evaluate):
    assert_metric(zerotouch_evaluate(cached_model(), DATA, split="val"), "Fz", below=5.0)

def test_b(zerotouch_evaluate):
    assert_metric(zerotouch_evaluate(cached_model(), DATA, split="val"), "Mz", below=5.0)

def test_c(zerotouch_evaluate):
    zerotouch_evaluate(cached_model(), DATA, split="val")
    assert CALLS == [("val", 1)]
    assert zerotouch_evaluate.misses == 1 and zerotouch_evaluate.hits == 2 and len(zerotouch_evaluate) == 1
    zerotouch_evaluate(cached_model(), DATA, split=None)
    assert len(CALLS) == 2
""",
    )
    result.assert_outcomes(passed=3)


def test_baseline_files_missing_update_compare_and_regress(pytester: pytest.Pytester) -> None:
    body = """
def test_b(zerotouch_evaluate, zerotouch_baseline):
    ev = zerotouch_evaluate(cached_model(), DATA, split="val")
    zerotouch_baseline.check(ev, metrics=["Fz", "fstar_mae"], margin=0.02)
"""
    result = _run(pytester, body)
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*no baseline file *test_b.json; run pytest --zerotouch-update-baselines*"])
    path = pytester.path / "baselines" / "test_quality" / "test_b.json"
    assert not path.exists()

    result = pytester.runpytest(*ARGS, "--zerotouch-update-baselines")
    result.assert_outcomes(passed=1)
    result.stdout.fnmatch_lines(["zerotouch: wrote baseline *test_b.json"])
    doc = json.loads(path.read_text())
    assert doc["split"] == "val" and sorted(doc["metrics"]) == ["Fz", "fstar_mae"]
    assert len(doc["metrics"]["Fz"]["episode"]) == 30

    result = pytester.runpytest(*ARGS)
    result.assert_outcomes(passed=1)
    result.stdout.fnmatch_lines(["pass*val*Δ Fz*0*margin 0.02*", "pass*val*Δ fstar_mae*0*margin 0.02*"])

    # a better model is now the baseline: the same model regressed
    doc["metrics"]["Fz"]["values"] = [0.5 * v for v in doc["metrics"]["Fz"]["values"]]
    path.write_text(json.dumps(doc))
    result = pytester.runpytest(*ARGS)
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*Fz regressed on split 'val'*", "*episodes that got most worse (5 of 30)*"])
    assert "fstar_mae regressed" not in result.stdout.str()


def test_slow_marker_is_registered_and_plugin_can_be_disabled(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_marks="""
import pytest

@pytest.mark.zerotouch_slow
def test_slow(zerotouch_evaluate):
    pass

def test_fast():
    pass
"""
    )
    result = pytester.runpytest(*ARGS, "--strict-markers")
    result.assert_outcomes(passed=2)
    result = pytester.runpytest(*ARGS, "--strict-markers", "-m", "not zerotouch_slow")
    result.assert_outcomes(passed=1, deselected=1)
    result = pytester.runpytest(*ARGS, "-p", "no:zerotouch")
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*fixture 'zerotouch_evaluate' not found*"])

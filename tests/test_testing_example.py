"""The README's example model-quality test (examples/test_model_quality.py) runs and passes."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "test_model_quality.py"


def test_example_model_quality_checks_pass(pytester: pytest.Pytester) -> None:
    baselines = sorted((EXAMPLE.parent / "baselines").rglob("*.json"))
    assert baselines, "the example's baseline snapshot is missing"
    before = {p: p.read_bytes() for p in baselines}
    # in a subprocess: an in-process run would drop the modules it imported (such as
    # concurrent.futures.process) from sys.modules, breaking later process pools
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", str(EXAMPLE))
    result.assert_outcomes(passed=2)
    result.stdout.fnmatch_lines([
        "*= zerotouch metric checks =*",
        "pass*validation*Fz*95% [[]*[]]*< 2.5*confidence*test_bundled_model_fz_and_fstar",
        "pass*validation*fstar_mae*95% [[]*[]]*< 3*confidence*test_bundled_model_fz_and_fstar",
        "pass*validation*Δ Fz*margin 0.05*test_bundled_model_fz_and_fstar",
        "pass*validation*Δ Fz*margin 0*test_full_model_no_worse_than_state_only",
    ])
    # running the checks never rewrites the stored snapshots
    assert {p: p.read_bytes() for p in baselines} == before

"""zerotouch.testing: assertions against independent references (numpy bootstrap, Wilson by hand, scipy)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.stats

from zerotouch.errors import InvalidInputError
from zerotouch.report import evaluate_split
from zerotouch.synthetic import generate_episodes, simulate_predictions
from zerotouch.testing import (
    Baseline,
    Evaluation,
    MetricAssertionError,
    assert_metric,
    assert_no_regression,
    assert_success_no_regression,
    assert_success_rate,
    evaluate,
    newcombe_interval,
)

COMPONENTS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


@pytest.fixture(autouse=True)
def _private_checks():
    """Keep this module's (partly failing on purpose) checks out of the run's summary table."""
    from zerotouch.testing import _assertions

    sink: list = []
    _assertions._SINKS.append(sink)
    yield sink
    _assertions._SINKS.remove(sink)


@pytest.fixture(scope="module")
def data():
    return generate_episodes(40, seed=5, unsuccessful_fraction=0.1, splits={"train": 0.5, "val": 0.5})


def _mask_eval(data, levels, seed, split="val"):
    pred = simulate_predictions(data, levels, seed=seed)
    m = data.split_mask(split)
    res = evaluate_split(data.episode_index[m], wrench_pred=pred.wrench[m], wrench_target=data.wrench[m])
    return Evaluation(res, split), pred, m


def _episode_mae_ref(pred, target, episode_index):
    """SPEC section 4 in numpy: frame |error| averaged within each episode (ids ascending)."""
    ids = np.unique(episode_index)
    return ids, np.array([np.abs(pred[episode_index == e] - target[episode_index == e]).mean() for e in ids])


def _bootstrap_ref(values, n_resamples=2000, confidence=0.95, seed=0):
    """Episode-level percentile bootstrap of the mean, written from its definition."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(n_resamples, v.size))
    means = v[idx].mean(axis=1)
    a = (1 - confidence) / 2
    return float(np.quantile(means, a)), float(np.quantile(means, 1 - a))


def _wilson_ref(k, n, confidence=0.95):
    z = scipy.stats.norm.ppf(0.5 + confidence / 2)
    p = k / n
    c = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    h = z / (1 + z**2 / n) * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    return max(0.0, c - h), min(1.0, c + h)


def test_assert_metric_value_interval_and_worst_match_references(data) -> None:
    ev, pred, m = _mask_eval(data, "val", 1)
    ids, per_ep = _episode_mae_ref(pred.wrench[m, 2].astype(np.float64), data.wrench[m, 2].astype(np.float64), data.episode_index[m])
    check = assert_metric(ev, "Fz", below=10.0)
    assert check.passed and check.split == "val" and check.n == ids.size
    assert check.value == pytest.approx(per_ep.mean(), rel=1e-6)
    lo, hi = _bootstrap_ref(per_ep)
    assert (check.low, check.high) == pytest.approx((lo, hi), rel=1e-6)
    order = np.argsort(-per_ep)[:5]
    assert [w.episode for w in check.worst] == ids[order].tolist()
    assert [w.value for w in check.worst] == pytest.approx(per_ep[order].tolist(), rel=1e-6)


def test_threshold_inside_the_interval_fails_in_confidence_mode_passes_in_point_mode(data) -> None:
    ev, _, _ = _mask_eval(data, "val", 1)
    c = assert_metric(ev, "Fz", below=100.0)
    threshold = 0.5 * (c.value + c.high)  # above the value, below the upper bound
    assert c.value < threshold < c.high
    assert assert_metric(ev, "Fz", below=threshold, mode="point").passed
    with pytest.raises(MetricAssertionError) as exc:
        assert_metric(ev, "Fz", below=threshold, mode="confidence")
    assert exc.value.checks[0].passed is False
    # and the mirror image with `above`
    low_t = 0.5 * (c.low + c.value)
    assert assert_metric(ev, "Fz", above=low_t, mode="point").passed
    with pytest.raises(MetricAssertionError):
        assert_metric(ev, "Fz", above=low_t)


def test_failure_message_names_metric_value_interval_threshold_split_and_worst_episodes(data) -> None:
    ev, pred, m = _mask_eval(data, "val", 1)
    ids, per_ep = _episode_mae_ref(pred.wrench[m, 2].astype(np.float64), data.wrench[m, 2].astype(np.float64), data.episode_index[m])
    with pytest.raises(MetricAssertionError) as exc:
        assert_metric(ev, "Fz", below=0.1)
    msg = str(exc.value)
    lo, hi = _bootstrap_ref(per_ep)
    assert "Fz" in msg and "split 'val'" in msg and "< 0.1" in msg
    assert f"{per_ep.mean():.4g}" in msg and f"[{lo:.4g}, {hi:.4g}]" in msg
    worst = ids[np.argsort(-per_ep)[:5]]
    lines = [ln for ln in msg.splitlines() if ln.strip().startswith("episode")]
    assert [int(ln.split()[1]) for ln in lines] == worst.tolist()
    assert isinstance(exc.value, AssertionError)


def test_fstar_metrics_use_the_fstar_table(data) -> None:
    ev = evaluate(lambda d: simulate_predictions(d, "val", seed=3), data, "val")
    table = ev.result.fstar
    abs_err = np.asarray(table.values["abs_error"])
    signed = np.asarray(table.values["signed_error"])
    c = assert_metric(ev, "fstar", below=100.0)
    assert c.metric == "fstar_mae" and c.n == int(np.isfinite(abs_err).sum())
    assert c.value == pytest.approx(np.nanmean(abs_err), rel=1e-6)
    assert (c.low, c.high) == pytest.approx(_bootstrap_ref(abs_err), rel=1e-6)
    s = assert_metric(ev, "fstar_signed", above=-100.0, below=100.0)
    assert s.value == pytest.approx(np.nanmean(signed), rel=1e-6)
    with pytest.raises(MetricAssertionError, match="predicted F\\*"):
        assert_metric(ev, "fstar_mae", below=0.0)


def test_evaluate_selects_the_split_episodes(data) -> None:
    pred = simulate_predictions(data, "val", seed=3)
    ev = evaluate(lambda d: simulate_predictions(d, "val", seed=3), data, "train")
    m = data.split_mask("train")
    assert ev.split == "train"
    assert ev.result.wrench.episode.tolist() == np.unique(data.episode_index[m]).tolist()
    # simulate_predictions on the subset draws other noise; the target side must be the split's
    ids, ref = _episode_mae_ref(np.zeros(m.sum()), data.wrench[m, 2].astype(np.float64), data.episode_index[m])
    zero = evaluate(lambda d: {"wrench": np.zeros_like(d.wrench)}, data, "train")
    assert zero.result.wrench_mae["Fz"] == pytest.approx(ref.mean(), rel=1e-6)
    assert pred.wrench.shape[0] == len(data)
    with pytest.raises(InvalidInputError, match="split"):
        evaluate(lambda d: {"wrench": d.wrench}, data, "nope")


def test_no_regression_paired_bootstrap_matches_reference(data) -> None:
    base, pb, m = _mask_eval(data, "val", 1)
    new, pn, _ = _mask_eval(data, "test", 2)  # test-level errors: a real regression
    e = data.episode_index[m]
    ids, b = _episode_mae_ref(pb.wrench[m, 2].astype(np.float64), data.wrench[m, 2].astype(np.float64), e)
    _, n = _episode_mae_ref(pn.wrench[m, 2].astype(np.float64), data.wrench[m, 2].astype(np.float64), e)
    d = n - b
    with pytest.raises(MetricAssertionError) as exc:
        assert_no_regression(new, base, metrics=["Fz"], margin=0.05)
    (c,) = exc.value.checks
    assert c.kind == "regression" and c.n == ids.size
    assert c.value == pytest.approx(d.mean(), rel=1e-6)
    assert (c.low, c.high) == pytest.approx(_bootstrap_ref(d), rel=1e-6)
    order = np.argsort(-d)[:5]
    assert [w.episode for w in c.worst] == ids[order].tolist()
    msg = str(exc.value)
    assert "paired bootstrap" in msg and "margin 0.05" in msg and f"{ids[order[0]]}" in msg
    # the improvement direction passes, and a margin above the change passes too
    assert assert_no_regression(base, new, metrics=["Fz"])[0].passed
    assert assert_no_regression(new, base, metrics="Fz", margin=float(d.max()) + 1)[0].passed


def test_no_regression_ignores_noise_between_equal_models(data) -> None:
    # Evaluations of models of the same quality (other noise seeds): confidence mode
    # rarely raises a false alarm (2.5 % one-sided per comparison), point mode with
    # margin 0 fails about every other time; a real regression fails every time.
    base, _, _ = _mask_eval(data, "val", 1)
    conf_failures = point_failures = 0
    for seed in range(2, 22):
        new, _, _ = _mask_eval(data, "val", seed)
        try:
            assert_no_regression(new, base, metrics=["Fz"])
        except MetricAssertionError:
            conf_failures += 1
        try:
            assert_no_regression(new, base, metrics=["Fz"], mode="point")
        except MetricAssertionError:
            point_failures += 1
        worse, _, _ = _mask_eval(data, "test", seed)
        with pytest.raises(MetricAssertionError):
            assert_no_regression(worse, base, metrics=["Fz"])
    assert conf_failures <= 2
    assert point_failures >= 5


def test_no_regression_only_uses_shared_episodes(data) -> None:
    base, pb, m = _mask_eval(data, "val", 1)
    keep = m & (data.episode_index % 2 == 0)
    sub = Evaluation(evaluate_split(data.episode_index[keep], wrench_pred=pb.wrench[keep], wrench_target=data.wrench[keep]), "val")
    (c,) = assert_no_regression(sub, base, metrics=["Fz"])
    assert c.n == np.unique(data.episode_index[keep]).size and c.value == 0.0
    other = Evaluation(evaluate_split(np.arange(5).repeat(3) + 10_000, wrench_pred=np.zeros((15, 6)), wrench_target=np.ones((15, 6))))
    with pytest.raises(MetricAssertionError, match="no episode is shared"):
        assert_no_regression(other, base, metrics=["Fz"])
    with pytest.raises(InvalidInputError, match="fstar_signed"):
        assert_no_regression(base, base, metrics=["fstar_signed"])


def test_baseline_json_roundtrip_and_regression_against_the_file(data, tmp_path) -> None:
    ev = evaluate(lambda d: simulate_predictions(d, "val", seed=3), data, "val")
    path = Baseline.from_result(ev, ["Fz", "fstar_mae"]).save(tmp_path / "b" / "base.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "zerotouch-baseline" and doc["version"] == 1 and doc["split"] == "val"
    abs_err = np.asarray(ev.result.fstar.values["abs_error"])
    assert [None if v is None else v for v in doc["metrics"]["fstar_mae"]["values"]].count(None) == int(np.isnan(abs_err).sum())
    assert doc["metrics"]["Fz"]["value"] == pytest.approx(ev.result.wrench_mae["Fz"])
    base = Baseline.load(path)
    assert [c.value for c in assert_no_regression(ev, base, ["Fz", "fstar_mae"])] == [0.0, 0.0]
    worse = evaluate(lambda d: simulate_predictions(d, "test", seed=3), data, "val")
    with pytest.raises(MetricAssertionError, match="Fz regressed"):
        assert_no_regression(worse, base, ["Fz"])
    with pytest.raises(InvalidInputError, match="no 'Mz'"):
        assert_no_regression(ev, base, ["Mz"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(InvalidInputError, match="format"):
        Baseline.load(bad)
    doc["metrics"]["Fz"]["values"] = doc["metrics"]["Fz"]["values"][:-1]
    bad.write_text(json.dumps(doc))
    with pytest.raises(InvalidInputError, match="as many values"):
        Baseline.load(bad)


@pytest.mark.parametrize(("k", "n"), [(19, 20), (0, 12), (12, 12), (7, 30), (1, 1)])
def test_success_rate_uses_wilson_bounds(k, n) -> None:
    lo, hi = _wilson_ref(k, n)
    ci = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert (lo, hi) == pytest.approx((ci.low, ci.high), abs=1e-12)
    c = assert_success_rate(k, n, above=-1.0)
    assert (c.low, c.high) == pytest.approx((lo, hi), abs=1e-12) and c.value == k / n


def test_success_rate_confidence_vs_point_and_failed_trials() -> None:
    outcomes = np.array([True] * 17 + [False] * 3)  # 0.85, Wilson (0.640, 0.948)
    lo, _ = _wilson_ref(17, 20)
    assert assert_success_rate(outcomes, above=0.8, mode="point").passed
    with pytest.raises(MetricAssertionError) as exc:
        assert_success_rate(outcomes, above=0.8, split="can", trials=np.arange(100, 120))
    msg = str(exc.value)
    assert "17/20" in msg and f"{lo:.4g}" in msg and "split 'can'" in msg
    assert "trial 117, trial 118, trial 119" in msg
    assert assert_success_rate(outcomes, above=lo - 1e-9).passed


def test_success_no_regression_newcombe_interval() -> None:
    k1, n1, k0, n0 = 12, 20, 18, 20
    l1, u1 = _wilson_ref(k1, n1)
    l0, u0 = _wilson_ref(k0, n0)
    p1, p0 = k1 / n1, k0 / n0
    ref = (p1 - p0 - math.hypot(p1 - l1, u0 - p0), p1 - p0 + math.hypot(u1 - p1, p0 - l0))
    assert newcombe_interval(k1, n1, k0, n0) == pytest.approx(ref, abs=1e-12)
    assert ref[1] < 0  # a clear drop
    with pytest.raises(MetricAssertionError, match="Newcombe"):
        assert_success_no_regression(k1, k0, n=n1, baseline_n=n0)
    assert assert_success_no_regression(k1, k0, n=n1, baseline_n=n0, margin=-ref[1] + 1e-9).passed
    # one fewer success out of 20 is noise
    assert assert_success_no_regression(17, 18, n=20, baseline_n=20).passed
    with pytest.raises(MetricAssertionError):
        assert_success_no_regression(17, 18, n=20, baseline_n=20, mode="point")


def test_invalid_arguments_name_the_argument(data) -> None:
    ev, _, _ = _mask_eval(data, "val", 1)
    for kwargs, arg in [
        ({"name": "Fq", "below": 1.0}, "name"),
        ({"name": "Fz"}, "below, above"),
        ({"name": "Fz", "below": 1.0, "mode": "strict"}, "mode"),
        ({"name": "Fz", "below": 1.0, "confidence": 1.0}, "confidence"),
        ({"name": "Fz", "below": math.nan}, "below"),
        ({"name": "Fz", "below": 1.0, "n_resamples": 10**7}, "n_resamples"),
        ({"name": "deformation", "below": 1.0}, "name"),
    ]:
        name = kwargs.pop("name")
        with pytest.raises(InvalidInputError, match=arg):
            assert_metric(ev, name, **kwargs)
    with pytest.raises(InvalidInputError, match="n: expected"):
        assert_success_rate(3, above=0.5)
    with pytest.raises(InvalidInputError, match="successes"):
        assert_success_rate(np.array([0.5, 1.0]), above=0.5)


def test_checks_are_recorded_for_the_summary(data, _private_checks) -> None:
    from zerotouch.testing import recorded_checks

    ev, _, _ = _mask_eval(data, "val", 1)
    c = assert_metric(ev, "Fz", below=10.0)
    with pytest.raises(MetricAssertionError):
        assert_metric(ev, "Mz", below=0.0)
    assert [x.metric for x in _private_checks] == ["Fz", "Mz"]
    assert [x.passed for x in _private_checks] == [True, False]
    assert recorded_checks()[-2] == c


def test_import_zerotouch_does_not_import_testing_and_plugin_is_light() -> None:
    code = (
        "import sys, zerotouch\n"
        "assert 'zerotouch.testing' not in sys.modules\n"
        "import zerotouch.testing.plugin\n"
        "heavy = [m for m in ('torch', 'mujoco', 'pandas', 'pyarrow', 'matplotlib', 'scipy') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)

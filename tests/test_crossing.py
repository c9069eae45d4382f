"""zerotouch.control.crossing_analysis against a numpy reference."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from zerotouch import InvalidInputError
from zerotouch.control import crossing_analysis


def reference(fz: Any, fz_hat: Any, fstar_hat: Any, ep: Any, starts: dict[int, int],
              fstar: dict[int, float], window: int = 5,
              bounds: tuple[float, float] = (-40.0, -0.05)) -> dict[int, dict[str, Any]]:
    out = {}
    for e in np.unique(ep):
        rows = np.flatnonzero(ep == e)
        k = starts[int(e)]
        res: dict[str, Any] = {"pred": -1, "ref": -1, "fhat": math.nan, "fz_pred": math.nan}
        if k >= 0:
            before = fstar_hat[rows[:k]].astype(np.float64)
            before = before[np.isfinite(before)][-window:]
            if before.size:
                res["fhat"] = float(np.clip(np.median(before), *bounds))
            hit = np.flatnonzero(fz_hat[rows[k:]].astype(np.float64) <= res["fhat"])
            if hit.size:
                res["pred"] = int(hit[0]) + k
                res["fz_pred"] = float(fz[rows[res["pred"]]])
            hit = np.flatnonzero(fz[rows[k:]].astype(np.float64) <= np.float32(fstar[int(e)]))
            if hit.size:
                res["ref"] = int(hit[0]) + k
        res["rows"] = rows
        out[int(e)] = res
    return out


def make(seed: int, n_episodes: int = 15) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    ep, fz, fz_hat, fs, t = [], [], [], [], []
    starts, fstar = {}, {}
    clock = 100.0
    for e in rng.permutation(n_episodes) + 10:
        n = int(rng.integers(8, 50))
        onset = int(rng.integers(1, n // 2))
        ramp = np.maximum(np.arange(n) - onset, 0) * rng.uniform(0.1, 0.6)
        f = -ramp + rng.normal(0, 0.05, n)
        ep += [e] * n
        fz += list(f)
        fz_hat += list(f * rng.uniform(0.7, 1.3) + rng.normal(0, 0.2, n))
        pred = rng.normal(-2.0, 0.5, n)
        pred[rng.random(n) < 0.2] = np.nan
        fs += list(pred)
        t += list(clock + np.cumsum(rng.uniform(0.02, 0.05, n)))
        clock = t[-1] + 1.0
        starts[int(e)] = onset if rng.random() > 0.1 else -1
        fstar[int(e)] = float(rng.uniform(-4, -1)) if rng.random() > 0.15 else math.nan
    return {"episode_index": np.array(ep), "fz": np.array(fz, np.float32),
            "fz_hat": np.array(fz_hat, np.float32), "fstar_hat": np.array(fs, np.float32),
            "timestamp": np.array(t), "starts": starts, "fstar": fstar}


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_matches_numpy_reference(seed: int) -> None:
    d = make(seed)
    ids = np.unique(d["episode_index"])
    starts = np.array([d["starts"][int(e)] for e in ids])
    fstar = np.array([d["fstar"][int(e)] for e in ids])
    r = crossing_analysis(d["fz"], d["fz_hat"], d["fstar_hat"], None, d["episode_index"],
                          fstar_reference=fstar, closing_start=starts,
                          timestamp=d["timestamp"], fstar_window=3, n_resamples=0)
    x = reference(d["fz"], d["fz_hat"], d["fstar_hat"], d["episode_index"], d["starts"],
                  d["fstar"], window=3)
    assert r.episode.tolist() == ids.tolist()
    errs, secs, forces = [], [], []
    for k, e in enumerate(ids.tolist()):
        xe = x[e]
        assert r.predicted_frame[k] == xe["pred"], e
        assert r.reference_frame[k] == xe["ref"], e
        np.testing.assert_equal(r.fstar_hat[k], xe["fhat"])
        np.testing.assert_equal(r.fz_at_predicted[k], xe["fz_pred"])
        if xe["pred"] >= 0 and xe["ref"] >= 0:
            errs.append(xe["pred"] - xe["ref"])
            ts = d["timestamp"][xe["rows"]]
            secs.append(ts[xe["pred"]] - ts[xe["ref"]])
            forces.append(xe["fz_pred"] - np.float32(d["fstar"][e]))
            assert r.error_frames[k] == errs[-1]
            assert r.error_seconds[k] == pytest.approx(secs[-1], abs=1e-9)
        else:
            assert math.isnan(r.error_frames[k]) and math.isnan(r.error_seconds[k])
    s = r.summary
    assert s["episodes"] == len(ids)
    assert s["both"] == len(errs) > 0
    assert s["no_predicted"] == sum(x[e]["pred"] < 0 for e in x)
    assert s["no_reference"] == sum(x[e]["ref"] < 0 for e in x)
    assert s["error_frames"] == pytest.approx(np.mean(errs))
    assert s["abs_error_frames"] == pytest.approx(np.mean(np.abs(errs)))
    assert s["error_seconds"] == pytest.approx(np.mean(secs))
    assert s["abs_error_seconds"] == pytest.approx(np.mean(np.abs(secs)))
    assert s["force_error"] == pytest.approx(np.mean(forces), rel=1e-6)
    assert s["abs_force_error"] == pytest.approx(np.mean(np.abs(forces)), rel=1e-6)
    assert "error_frames_ci" not in s
    assert len(r.to_pandas()) == len(ids)


def test_hand_computed_and_sample_rate() -> None:
    fz = [0.0, -0.1, -0.5, -1.0, -2.0, -3.0]
    fz_hat = [0.0, 0.0, -1.0, -2.0, -2.0, -2.5]
    fs = [-1.0, -3.0, 0.0, 0.0, 0.0, 0.0]
    r = crossing_analysis(fz, fz_hat, fs, None, [0] * 6, fstar_reference=[-2.0],
                          closing_start=[2], sample_rate=30.0, n_resamples=0)
    # F̂* = median(-1, -3) = -2 -> F̂z crosses at frame 3; Fz crosses -2 at frame 4.
    row = r.row(0)
    assert (row["fstar_hat"], row["predicted_frame"], row["reference_frame"]) == (-2.0, 3, 4)
    assert row["error_frames"] == -1.0
    assert row["error_seconds"] == pytest.approx(-1 / 30)
    assert row["fz_at_predicted"] == -1.0 and row["force_error"] == 1.0
    with pytest.raises(KeyError):
        r.row(99)


def test_reference_forms_agree() -> None:
    d = make(4)
    ids = np.unique(d["episode_index"])
    starts = np.array([d["starts"][int(e)] for e in ids])
    fstar = np.array([d["fstar"][int(e)] for e in ids])
    labels = SimpleNamespace(episode=ids, fstar=np.nan_to_num(fstar, nan=-1.0),
                             eligible=np.isfinite(fstar), onset=starts)
    args = (d["fz"], d["fz_hat"], d["fstar_hat"], None, d["episode_index"])
    a = crossing_analysis(*args, fstar_reference=fstar, closing_start=starts, n_resamples=0)
    b = crossing_analysis(*args, fstar_reference=labels, n_resamples=0)  # onset from labels
    c = crossing_analysis(*args, fstar_reference=d["fstar"], closing_start=d["starts"],
                          n_resamples=0)
    for other in (b, c):
        np.testing.assert_array_equal(other.predicted_frame, a.predicted_frame)
        np.testing.assert_array_equal(other.reference_frame, a.reference_frame)
        np.testing.assert_array_equal(other.fstar, a.fstar)
    assert math.isnan(a.summary["error_seconds"])


def test_bad_input() -> None:
    z = np.zeros(4, np.float32)
    e = [0, 0, 1, 1]
    kw: dict[str, Any] = {"fstar_reference": [-1.0, -1.0], "closing_start": [0, 0],
                          "n_resamples": 0}
    with pytest.raises(InvalidInputError, match="^fstar_reference"):
        crossing_analysis(z, z, z, None, e, **{**kw, "fstar_reference": [-1.0]})
    with pytest.raises(InvalidInputError, match="^closing_start"):
        crossing_analysis(z, z, z, None, e, **{**kw, "closing_start": [0, 5]})
    with pytest.raises(InvalidInputError, match="^fz_hat"):
        crossing_analysis(z, z[:3], z, None, e, **kw)
    with pytest.raises(InvalidInputError, match="^fstar_window"):
        crossing_analysis(z, z, z, None, e, fstar_window=0, **kw)
    with pytest.raises(InvalidInputError, match="^fstar_bounds"):
        crossing_analysis(z, z, z, None, e, fstar_bounds=(0.0, -1.0), **kw)
    with pytest.raises(InvalidInputError, match="^sample_rate"):
        crossing_analysis(z, z, z, None, e, sample_rate=0.0, **kw)
    with pytest.raises(InvalidInputError, match="^timestamp"):
        crossing_analysis(z, z, z, None, e, sample_rate=1.0, timestamp=z, **kw)
    with pytest.raises(InvalidInputError, match="^timestamp"):
        crossing_analysis(z, z, z, None, e, timestamp=z[:2], **kw)


def test_bootstrap_intervals_come_from_metrics() -> None:
    from zerotouch.metrics import bootstrap_ci

    d = make(8, n_episodes=30)
    ids = np.unique(d["episode_index"])
    starts = np.array([d["starts"][int(e)] for e in ids])
    fstar = np.array([d["fstar"][int(e)] for e in ids])
    r = crossing_analysis(d["fz"], d["fz_hat"], d["fstar_hat"], None, d["episode_index"],
                          fstar_reference=fstar, closing_start=starts, sample_rate=30.0,
                          n_resamples=500, confidence=0.9, seed=3)
    both = np.isfinite(r.error_frames)
    s = r.summary
    for name, values in [("error_frames", r.error_frames),
                         ("abs_error_seconds", np.abs(r.error_seconds)),
                         ("force_error", r.force_error)]:
        lo, hi = bootstrap_ci(values[both], n_resamples=500, confidence=0.9, seed=3)
        assert s[f"{name}_ci"] == (lo, hi)
        assert lo <= s[name] <= hi
    # No episode with both crossings: NaN means and NaN intervals.
    z = np.zeros(6, np.float32)
    r = crossing_analysis(z, z, z, None, [0] * 6, fstar_reference=[np.nan],
                          closing_start=[0])
    assert r.summary["both"] == 0 and math.isnan(r.summary["error_frames"])
    assert all(math.isnan(v) for v in r.summary["error_frames_ci"])




def test_default_reference_and_start_come_from_labels() -> None:
    # Two hand-made grasps: free closing, contact ramp, then a settled hold.
    def grasp(onset: int, hold: float) -> tuple[list[float], list[float]]:
        fz = [0.0] * onset + [hold * (k + 1) / 5 for k in range(5)] + [hold] * 15
        g = [0.01 * k for k in range(onset + 5)] + [0.01 * (onset + 4)] * 15
        return fz, g

    fz_a, g_a = grasp(6, -2.5)
    fz_b, g_b = grasp(9, -4.0)
    fz = np.array(fz_a + fz_b, np.float32)
    gripper = np.array(g_a + g_b, np.float32)
    ep = np.array([0] * len(fz_a) + [1] * len(fz_b))
    fz_hat = fz * 1.1
    fstar_hat = np.where(ep == 0, -2.0, -3.0).astype(np.float32)
    r = crossing_analysis(fz, fz_hat, fstar_hat, gripper, ep, sample_rate=10.0)
    # F* = the settled force; the closing start is the first contact frame
    # (first fz <= -0.2): frame 6 (-0.5) and frame 9 (-0.8).
    np.testing.assert_allclose(r.fstar, [-2.5, -4.0])
    assert r.closing_start.tolist() == [6, 9]
    # F̂z = 1.1 fz reaches -2.0 at the 4th ramp frame (-2.2) and -3.0 at the 4th (-3.52);
    # Fz reaches F* at the 5th ramp frame.
    assert r.predicted_frame.tolist() == [9, 12]
    assert r.reference_frame.tolist() == [10, 13]
    assert r.summary["error_frames"] == -1.0
    assert r.summary["error_seconds"] == pytest.approx(-0.1)

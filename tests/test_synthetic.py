"""The synthetic grasp-episode generator: structure, phases, labels, predictions."""

from __future__ import annotations

import numpy as np
import pytest

import zerotouch
from zerotouch.labels import extract_fstar, precontact_mask
from zerotouch.synthetic import (
    PAPER_LEVELS,
    PredictionLevels,
    generate_episodes,
    simulate_predictions,
)


@pytest.fixture(scope="module")
def data():
    return generate_episodes(300, seed=5, unsuccessful_fraction=0.2)


def test_seeded_and_deterministic():
    a = generate_episodes(20, seed=3)
    b = generate_episodes(20, seed=3)
    c = generate_episodes(20, seed=4)
    np.testing.assert_array_equal(a.fz, b.fz)
    np.testing.assert_array_equal(a.wrench, b.wrench)
    assert a.episodes.object_name == b.episodes.object_name
    assert len(a) != len(c) or not np.array_equal(a.fz, c.fz)


def test_layout_and_dtypes(data):
    n = len(data)
    ep = data.episodes
    assert data.fz.dtype == np.float32 and data.fz.shape == (n,)
    assert data.gripper.dtype == np.float32 and data.gripper.shape == (n,)
    assert data.episode_index.dtype == np.int64
    assert data.wrench is not None and data.wrench.shape == (n, 6) and data.wrench.dtype == np.float32
    assert data.deformation is None
    assert data.gravity.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(data.gravity, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(data.wrench[:, 2], data.fz)
    # Episodes contiguous, ascending, with the designed lengths.
    assert ep.episode.tolist() == list(range(300))
    np.testing.assert_array_equal(np.repeat(ep.episode, ep.n_frames), data.episode_index)
    starts = np.cumsum(ep.n_frames) - ep.n_frames
    np.testing.assert_array_equal(data.frame_index, np.arange(n) - np.repeat(starts, ep.n_frames))
    np.testing.assert_allclose(data.timestamp, data.frame_index / np.repeat(ep.sample_rate, ep.n_frames))
    assert set(ep.sample_rate.tolist()) == {10.0, 15.0, 30.0}
    np.testing.assert_array_equal(data.success, np.repeat(ep.success, ep.n_frames))
    assert (~ep.success).sum() == 60
    assert set(ep.split) == {"train", "val", "test"}
    assert data.split_mask("val").sum() == ep.n_frames[np.array(ep.split) == "val"].sum()
    assert len(set(ep.object_name)) > 3
    assert np.all(ep.steady_force < -0.9) and np.all(ep.peak_force < ep.steady_force)


def test_phases(data):
    ep = data.episodes
    for i in range(0, 300, 7):
        sl = data.episode_index == ep.episode[i]
        t, fz, g = data.timestamp[sl], data.fz[sl], data.gripper[sl]
        before = t < ep.contact_time[i]
        # Approach and free closing: no contact, fz is offset plus noise.
        assert np.all(np.abs(fz[before]) < 0.2)
        # Closing: the gripper moves monotonically to the closed position and stays.
        holding = (t >= ep.closed_time[i]) & (t < ep.release_time[i])
        assert holding.sum() >= 15
        assert np.all(np.abs(g[holding] - ep.closed_position[i]) < 1e-3)
        closing = (t >= ep.contact_time[i]) & (t < ep.closed_time[i])
        assert np.all(np.diff(g[closing]) > 1e-3)
        # The transient peak is at closure, the hold settles toward the steady force.
        hold_fz = fz[holding]
        assert hold_fz[0] < ep.steady_force[i] - 0.1
        if ep.success[i]:
            np.testing.assert_allclose(np.median(hold_fz[len(hold_fz) // 2 :]), ep.steady_force[i], atol=0.05)
        # Release: the gripper opens and contact ends.
        assert g[-1] < ep.closed_position[i] - 0.1
        assert fz[-1] > -0.2 or g[-1] > ep.contact_position[i]


def test_default_labels_recover_the_designed_steady_force(data):
    lab = extract_fstar(data.fz, data.gripper, data.episode_index, success=data.success)
    np.testing.assert_array_equal(lab.eligible, data.episodes.success)
    ok = lab.eligible
    err = lab.fstar[ok] - data.episodes.steady_force[ok]
    assert np.all(np.abs(err) < 0.1)
    assert np.mean(np.abs(err)) < 0.03
    # Onset falls just after the designed contact time.
    onset_t = (lab.onset / data.episodes.sample_rate)[ok]
    assert np.all(onset_t >= data.episodes.contact_time[ok] - 1e-9)
    assert np.all(onset_t < data.episodes.contact_time[ok] + 0.5)
    # The transient peak is excluded from the median: F* is far from the peak.
    assert np.all(lab.fstar[ok] > data.episodes.peak_force[ok] + 0.1)
    all_trials = extract_fstar(data.fz, data.gripper, data.episode_index)
    assert all_trials.eligible.all()
    assert precontact_mask(data.fz, data.episode_index).sum() == all_trials.onset.sum()


def test_optional_outputs():
    small = generate_episodes(4, seed=0, wrench=False, deformation=True, sample_rates=[20.0])
    assert small.wrench is None
    assert small.deformation is not None and small.deformation.shape == (len(small), 18, 24, 3)
    assert set(small.episodes.sample_rate.tolist()) == {20.0}
    # The contact patch deepens with compression.
    depth = small.deformation[..., 0].max(axis=(1, 2))
    assert np.corrcoef(depth, -small.fz)[0, 1] > 0.95


def test_invalid_parameters():
    with pytest.raises(zerotouch.InvalidInputError, match="n_episodes"):
        generate_episodes(0)
    with pytest.raises(zerotouch.InvalidInputError, match="unsuccessful_fraction"):
        generate_episodes(3, unsuccessful_fraction=1.5)
    with pytest.raises(zerotouch.InvalidInputError, match="sample_rates"):
        generate_episodes(3, sample_rates=[])
    with pytest.raises(zerotouch.InvalidInputError, match="noise"):
        generate_episodes(3, noise=-1.0)
    with pytest.raises(zerotouch.InvalidInputError, match="levels"):
        simulate_predictions(generate_episodes(3), "nope")
    with pytest.raises(zerotouch.InvalidInputError, match="fstar_mae"):
        simulate_predictions(generate_episodes(3), PredictionLevels((0.1,) * 6, 0.1, 0.1, -0.2))


def episode_mae(err, episode_index):
    """Episode-averaged MAE (numpy reference of the paper's protocol)."""
    ids = np.unique(episode_index)
    return float(np.mean([np.abs(err[episode_index == i]).mean() for i in ids]))


def test_simulated_predictions_hit_the_requested_levels():
    data = generate_episodes(1500, seed=2, sample_rates=[10.0])
    levels = PAPER_LEVELS["val"]
    pred = simulate_predictions(data, "val", seed=9)
    assert pred.wrench.shape == data.wrench.shape and pred.wrench.dtype == np.float32
    for q in range(6):
        got = episode_mae(pred.wrench[:, q] - data.wrench[:, q], data.episode_index)
        assert got == pytest.approx(levels.wrench_mae[q], rel=0.08), q
    lab = extract_fstar(data.fz, data.gripper, data.episode_index)
    pre = precontact_mask(data.fz, data.episode_index)
    e = np.searchsorted(lab.episode, data.episode_index)
    med = np.array([np.median(pred.fstar[pre & (e == i)]) for i in range(len(lab))])
    err = med - lab.fstar
    assert np.mean(err) == pytest.approx(levels.fstar_signed, abs=0.04)
    assert np.mean(np.abs(err)) == pytest.approx(levels.fstar_mae, abs=0.04)


def test_simulated_predictions_centre_on_given_reference():
    data = generate_episodes(50, seed=1, deformation=True)
    ref = np.full(50, -3.0)
    ref[0] = np.nan
    levels = PredictionLevels((0.1,) * 6, 0.2, 1e-3, 0.0)
    pred = simulate_predictions(data, levels, reference_fstar=ref, fstar_frame_noise=0.0)
    per_ep = pred.fstar[np.searchsorted(data.episode_index, data.episodes.episode)]
    np.testing.assert_allclose(per_ep[1:], -3.0, atol=0.01)
    assert per_ep[0] == pytest.approx(data.episodes.steady_force[0], abs=0.01)
    assert pred.deformation is not None
    norm = np.abs(pred.deformation - data.deformation) / data.deform_scale
    assert norm.mean() == pytest.approx(0.2, rel=0.15)

"""A generated dataset goes through lerobot's own tools and trainers unchanged.

Runs lerobot 0.4.4's command-line entry points in-process (``lerobot-edit-dataset``,
``lerobot-dataset-viz``, ``lerobot-train``) on a small simulated dataset, CPU only,
and checks the results against numpy on the frames this package wrote.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import lerobot.datasets.dataset_tools as dataset_tools  # noqa: E402
import lerobot.datasets.lerobot_dataset as lerobot_dataset  # noqa: E402
import lerobot.scripts.lerobot_edit_dataset as edit  # noqa: E402

from zerotouch.datasets import load_lerobot  # noqa: E402

META_COLUMNS = ["split", "condition", "object", "success", "required_force", "closing_start"]


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    """A lerobot home (``HF_LEROBOT_HOME``) holding ``local/sim``, a generated dataset."""
    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

    home = tmp_path_factory.mktemp("lerobot_home")
    generate_dataset(home / "local" / "sim", episode_specs(2, 1, 1, seed=5),
                     GeneratorConfig(image_size=16, settle_frames=4, lift_hold_frames=1), progress=False)
    return home


@pytest.fixture
def lerobot_home(home, monkeypatch):
    for mod in (dataset_tools, lerobot_dataset, edit):
        monkeypatch.setattr(mod, "HF_LEROBOT_HOME", home)
    return home


def _run(monkeypatch, fn, prog, *args):
    monkeypatch.setattr(sys, "argv", [prog, *args])
    return fn()


def _edit(monkeypatch, *args):
    _run(monkeypatch, edit.edit_dataset, "lerobot-edit-dataset", *args)


def _check_stats(root: Path, ours) -> None:
    """stats.json (aggregated by lerobot from our per-episode stats) equals numpy."""
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert set(stats) >= {"observation.state", "action", "observation.environment_state", "observation.wrench"}
    w = ours.wrench.astype(np.float64)
    np.testing.assert_allclose(stats["observation.wrench"]["mean"], w.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["observation.wrench"]["std"], w.std(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(stats["observation.wrench"]["min"], w.min(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.wrench"]["max"], w.max(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["mean"], ours.state.astype(np.float64).mean(0), rtol=1e-5, atol=1e-6)
    assert stats["observation.wrench"]["count"] == [len(ours)]


def _meta(ds):
    return ds.episodes[["length", *META_COLUMNS]].reset_index(drop=True)


def test_delete_episodes_keeps_metadata_and_stats(lerobot_home, monkeypatch) -> None:
    src = load_lerobot(lerobot_home / "local" / "sim")
    _edit(monkeypatch, "--repo_id", "local/sim", "--new_repo_id", "local/sim_del",
          "--operation.type", "delete_episodes", "--operation.episode_indices", "[1]")
    out = load_lerobot(lerobot_home / "local" / "sim_del")
    kept = src.episodes["episode_index"] != 1
    assert _meta(out).equals(_meta(src)[kept.to_numpy()].reset_index(drop=True))
    assert out.episodes["split"].tolist() == ["train", "validation", "test"]
    mask = src.episode_index != 1
    np.testing.assert_array_equal(out.wrench, src.wrench[mask])
    np.testing.assert_array_equal(out.deformation, src.deformation[mask])
    np.testing.assert_array_equal(out.images([0, len(out) - 1]), src.select(mask).images([0, len(out) - 1]))
    _check_stats(out.root, out)
    assert out.split("test").episodes["object"].tolist() == ["can"]


def test_split_and_merge_keep_metadata(lerobot_home, monkeypatch) -> None:
    src = load_lerobot(lerobot_home / "local" / "sim")
    _edit(monkeypatch, "--repo_id", "local/sim", "--operation.type", "split",
          "--operation.splits", '{"first": [0, 1], "last": [2, 3]}')
    first = load_lerobot(lerobot_home / "local" / "sim_first")
    last = load_lerobot(lerobot_home / "local" / "sim_last")
    assert _meta(first).equals(_meta(src)[:2].reset_index(drop=True))
    assert _meta(last).equals(_meta(src)[2:].reset_index(drop=True))
    _check_stats(last.root, last)
    # merge in the other order: episodes renumbered, metadata and frames intact
    _edit(monkeypatch, "--repo_id", "local/sim_merged", "--operation.type", "merge",
          "--operation.repo_ids", '["local/sim_last", "local/sim_first"]')
    merged = load_lerobot(lerobot_home / "local" / "sim_merged")
    expect = _meta(src).iloc[[2, 3, 0, 1]].reset_index(drop=True)
    assert _meta(merged).equals(expect)
    assert merged.split("train").episodes["object"].tolist() == ["box", "bottle"]
    order = np.r_[np.flatnonzero(src.episode_index >= 2), np.flatnonzero(src.episode_index < 2)]
    np.testing.assert_array_equal(merged.wrench, src.wrench[order])
    _check_stats(merged.root, merged)


def test_remove_feature_then_train_act_and_diffusion(lerobot_home, monkeypatch, tmp_path) -> None:
    """remove_feature keeps the metadata; ACT and diffusion train on the result.

    The camera is removed so the two trainings stay within a few seconds on a CPU;
    both policies then read ``observation.state`` (closure, gravity) and
    ``observation.environment_state`` (the wrench).
    """
    import lerobot.scripts.lerobot_train as lerobot_train

    src = load_lerobot(lerobot_home / "local" / "sim")
    _edit(monkeypatch, "--repo_id", "local/sim", "--new_repo_id", "local/sim_nocam", "--operation.type",
          "remove_feature", "--operation.feature_names", '["observation.images.wrist", "observation.tactile.contact"]')
    root = lerobot_home / "local" / "sim_nocam"
    out = load_lerobot(root)
    assert not out.has_images and out.contact is None
    assert _meta(out).equals(_meta(src))
    np.testing.assert_array_equal(out.deformation, src.deformation)
    common = ["--dataset.repo_id=local/sim_nocam", f"--dataset.root={root}", "--steps=10", "--batch_size=2",
              "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
              "--log_freq=5", "--save_freq=10", "--eval_freq=0", "--seed=0"]
    _run(monkeypatch, lerobot_train.train, "lerobot-train", "--policy.type=act", f"--output_dir={tmp_path / 'act'}",
         "--policy.dim_model=16", "--policy.n_heads=2", "--policy.dim_feedforward=32", "--policy.n_encoder_layers=1",
         "--policy.n_decoder_layers=1", "--policy.latent_dim=4", "--policy.chunk_size=2", "--policy.n_action_steps=2", *common)
    _run(monkeypatch, lerobot_train.train, "lerobot-train", "--policy.type=diffusion", f"--output_dir={tmp_path / 'diffusion'}",
         "--policy.n_obs_steps=2", "--policy.horizon=4", "--policy.n_action_steps=2", "--policy.down_dims=[16,32]",
         "--policy.kernel_size=3", "--policy.n_groups=4", "--policy.diffusion_step_embed_dim=16",
         "--policy.num_train_timesteps=10", *common)
    for name in ("act", "diffusion"):
        ckpt = tmp_path / name / "checkpoints" / "last" / "pretrained_model"
        assert (ckpt / "model.safetensors").is_file() and (ckpt / "config.json").is_file()
        cfg = json.loads((ckpt / "config.json").read_text())
        assert cfg["input_features"]["observation.state"]["shape"] == [4]
        assert cfg["input_features"]["observation.environment_state"]["shape"] == [6]
        assert cfg["output_features"]["action"]["shape"] == [4]


def test_dataset_viz_saves_a_recording(lerobot_home, monkeypatch, tmp_path) -> None:
    from lerobot.scripts.lerobot_dataset_viz import visualize_dataset

    ds = lerobot_dataset.LeRobotDataset("local/sim", root=lerobot_home / "local" / "sim")
    path = visualize_dataset(ds, episode_index=0, save=True, output_dir=tmp_path, mode="local")
    assert path is not None and Path(path).is_file() and Path(path).stat().st_size > 1000


def test_convert_to_video_and_read_it_back(lerobot_home, monkeypatch) -> None:
    src = load_lerobot(lerobot_home / "local" / "sim")
    out_dir = lerobot_home / "local" / "sim_video"
    _edit(monkeypatch, "--repo_id", "local/sim", "--operation.type", "convert_image_to_video",
          f"--operation.output_dir={out_dir}", "--operation.vcodec=h264", "--operation.num_workers=1")
    info = json.loads((out_dir / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.wrist"]["dtype"] == "video"
    vid = load_lerobot(out_dir)
    assert vid.has_images
    assert _meta(vid).equals(_meta(src))
    np.testing.assert_array_equal(vid.wrench, src.wrench)
    pick = [0, 5, len(src) // 2, len(src) - 1]
    decoded = vid.images(pick).astype(np.float64)
    original = src.images(pick).astype(np.float64)
    assert decoded.shape == original.shape
    # lossy codec: close on average, and each frame matches its own original best
    assert np.abs(decoded - original).mean() < 12.0
    errs = np.abs(decoded[:, None] - original[None]).mean(axis=(2, 3, 4))
    assert (errs.argmin(axis=1) == np.arange(len(pick))).all()

"""The generated dataset loads with the real ``lerobot`` package (offline)."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from lerobot.datasets import lerobot_dataset  # noqa: E402  (the test extra pins lerobot)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

    root = tmp_path_factory.mktemp("lerobot") / "sim"
    specs = episode_specs(2, 1, 1, seed=5)
    generate_dataset(root, specs, GeneratorConfig(image_size=32, settle_frames=6, lift_hold_frames=2), progress=False)
    return root


def test_lerobot_reads_frames_and_features(generated) -> None:
    from zerotouch.datasets import load_lerobot

    ours = load_lerobot(generated)
    ds = lerobot_dataset.LeRobotDataset("local/zerotouch-sim", root=generated)
    assert ds.num_episodes == 4
    assert ds.num_frames == len(ours)
    assert ds.fps == ours.fps
    for key in ("observation.images.wrist", "observation.tactile.deformation", "observation.tactile.contact",
                "observation.wrench", "observation.gravity", "observation.state", "action"):
        assert key in ds.features
    assert ds.meta.camera_keys == ["observation.images.wrist"]
    for i in (0, len(ours) // 2, len(ours) - 1):
        item = ds[i]
        assert int(item["episode_index"]) == ours.episode_index[i]
        assert int(item["frame_index"]) == ours.frame_index[i]
        assert int(item["index"]) == i
        np.testing.assert_allclose(item["observation.wrench"].numpy(), ours.wrench[i])
        np.testing.assert_allclose(item["observation.gravity"].numpy(), ours.gravity[i])
        # vector state and action (never 0-d), flat tactile maps (row-major)
        assert item["observation.state"].shape == (4,) and item["action"].shape == (4,)
        np.testing.assert_allclose(item["observation.state"].numpy(), ours.state[i])
        np.testing.assert_allclose(float(item["observation.state"][0]), ours.gripper[i])
        np.testing.assert_allclose(item["observation.environment_state"].numpy(), ours.wrench[i])
        np.testing.assert_allclose(float(item["action"][-1]), ours.action[i])
        np.testing.assert_allclose(item["observation.tactile.deformation"].numpy(), ours.deformation[i].reshape(-1))
        np.testing.assert_allclose(item["observation.tactile.contact"].numpy(), ours.contact[i].reshape(-1))
        img = item["observation.images.wrist"].numpy()  # (3, H, W) float in [0, 1]
        np.testing.assert_allclose(img, ours.images([i])[0].transpose(2, 0, 1) / 255.0, atol=1e-6)
        assert item["task"].startswith("grasp the ")
    assert set(ds.meta.stats) >= {"observation.wrench", "observation.images.wrist"}
    ep = ds.meta.episodes
    assert [int(x) for x in ep["length"]] == ours.episodes["length"].tolist()

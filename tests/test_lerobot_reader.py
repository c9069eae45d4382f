"""load_lerobot on datasets that lerobot's own ``LeRobotDataset.create`` wrote.

Several chunks and data files, a video camera (AV1 from lerobot's default encoder,
decoded with pyav), vector state and action, and feature-name mapping; lerobot's
``LeRobotDataset.__getitem__`` is the reference.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from zerotouch import InvalidInputError  # noqa: E402
from zerotouch.datasets import load_lerobot  # noqa: E402

WRENCH = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"]


def _create(root, features, lengths, frame_fn, *, use_videos):
    ds = LeRobotDataset.create("local/recorded", fps=10, features=features, root=root, use_videos=use_videos)
    # tiny files: every episode starts a new data (and video) file, two files per chunk
    ds.meta.info["data_files_size_in_mb"] = 0
    ds.meta.info["video_files_size_in_mb"] = 0
    ds.meta.info["chunks_size"] = 2
    for e, n in enumerate(lengths):
        for t in range(n):
            ds.add_frame({**frame_fn(e, t), "task": f"task {e % 2}"})
        ds.save_episode()
    ds.finalize()
    return root


def _frame(e, t):
    rng = np.random.default_rng(100 * e + t)
    img = np.zeros((64, 64, 3), np.uint8)
    img[:, :, 0] = 40 * e + 3 * t  # flat colours survive the lossy codec
    img[:, :, 1] = 200 - 5 * t
    img[16:48, 16:48, 2] = 255
    return {
        "observation.state": np.array([0.1 * t, -0.5 + e], np.float32),
        "action": np.array([0.2 * t, 1.0 + e], np.float32),
        "observation.wrench": rng.standard_normal(6).astype(np.float32),
        "observation.gravity": np.array([0.0, 0.0, 1.0], np.float32),
        "observation.images.front": img,
    }


FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (2,), "names": ["gripper", "wrist"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["wrist", "gripper"]},
    "observation.wrench": {"dtype": "float32", "shape": (6,), "names": WRENCH},
    "observation.gravity": {"dtype": "float32", "shape": (3,), "names": ["gx", "gy", "gz"]},
    "observation.images.front": {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("recorded") / "ds"
    return _create(root, FEATURES, [5, 4, 6], _frame, use_videos=True)


def test_reads_several_files_and_a_video_camera(recorded) -> None:
    assert len(list((recorded / "data").glob("*/*.parquet"))) == 3
    assert len(list((recorded / "data").glob("*"))) == 2  # two chunks
    assert len(list((recorded / "videos").glob("**/*.mp4"))) == 3
    # lerobot decodes with torchcodec by default, which needs system FFmpeg libraries;
    # its pyav backend uses the FFmpeg that the av wheel bundles
    ref = LeRobotDataset("local/recorded", root=recorded, video_backend="pyav")
    ours = load_lerobot(recorded, image_key="observation.images.front", action_gripper_index=1)
    assert len(ours) == ref.num_frames == 15
    assert ours.has_images and ours.image_key == "observation.images.front"
    assert ours.episodes["task"].tolist() == ["task 0", "task 1", "task 0"]
    assert ours.episodes["split"].tolist() == ["train"] * 3
    frames = list(range(len(ours)))
    images = ours.images(frames[::-1])[::-1]
    for i in frames:
        item = ref[i]
        assert int(item["index"]) == i and int(item["episode_index"]) == ours.episode_index[i]
        # vector state and action kept whole
        np.testing.assert_array_equal(ours.state[i], item["observation.state"].numpy())
        np.testing.assert_array_equal(ours.actions[i], item["action"].numpy())
        assert ours.gripper[i] == item["observation.state"][0] and ours.action[i] == item["action"][1]
        np.testing.assert_array_equal(ours.wrench[i], item["observation.wrench"].numpy())
        np.testing.assert_array_equal(ours.gravity[i], item["observation.gravity"].numpy())
        theirs = (item["observation.images.front"].numpy().transpose(1, 2, 0) * 255.0)
        assert np.abs(images[i].astype(np.float64) - theirs).mean() < 2.0
        src = _frame(int(ours.episode_index[i]), int(ours.frame_index[i]))["observation.images.front"]
        assert np.abs(images[i].astype(np.float64) - src).mean() < 6.0


def test_feature_name_mapping(tmp_path) -> None:
    """Wrench and gravity as named entries of the state; other keys for the camera."""
    names = ["gripper", *WRENCH, "gx", "gy", "gz"]
    features = {
        "observation.state": {"dtype": "float32", "shape": (10,), "names": names},
        "action": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "gripper"]},
        "observation.images.top": {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]},
    }

    def frame(e, t):
        state = np.arange(10, dtype=np.float32) + 10 * t + 100 * e
        return {"observation.state": state, "action": np.array([t, e, 0.5], np.float32),
                "observation.images.top": np.full((8, 8, 3), 10 * t, np.uint8)}

    root = _create(tmp_path / "m", features, [3, 2], frame, use_videos=False)
    ds = load_lerobot(root, image_key="observation.images.top")
    state = np.stack([frame(e, t)["observation.state"] for e, n in enumerate([3, 2]) for t in range(n)])
    np.testing.assert_array_equal(ds.state, state)
    np.testing.assert_array_equal(ds.wrench, state[:, 1:7])
    np.testing.assert_array_equal(ds.gravity, state[:, 7:10])
    np.testing.assert_array_equal(ds.gripper, state[:, 0])
    np.testing.assert_array_equal(ds.action, np.full(5, 0.5, np.float32))
    np.testing.assert_array_equal(ds.images([4])[0], np.full((8, 8, 3), 10, np.uint8))
    # explicit keys win; a wrong key or shape is named
    with pytest.raises(InvalidInputError, match=r"features\.observation\.nope"):
        load_lerobot(root, state_key="observation.nope")
    with pytest.raises(InvalidInputError, match="gripper_index"):
        load_lerobot(root, gripper_index=10)


def test_wrench_of_the_wrong_shape_is_rejected(tmp_path) -> None:
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["gripper", "w"]},
        "observation.wrench": {"dtype": "float32", "shape": (3,), "names": ["Fx", "Fy", "Fz"]},
        "observation.gravity": {"dtype": "float32", "shape": (3,), "names": ["gx", "gy", "gz"]},
    }
    root = _create(tmp_path / "w", features, [2], lambda e, t: {
        "observation.state": np.zeros(2, np.float32), "observation.wrench": np.zeros(3, np.float32),
        "observation.gravity": np.zeros(3, np.float32)}, use_videos=False)
    with pytest.raises(InvalidInputError, match=r"features\.observation\.wrench\.shape': expected \[6\], found \[3\]"):
        load_lerobot(root)

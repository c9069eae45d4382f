"""``zerotouch train`` / ``zerotouch evaluate`` on a generated dataset and on one lerobot wrote."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from zerotouch.cli import main  # noqa: E402
from zerotouch.datasets import load_lerobot  # noqa: E402

TINY = ["--epochs", "1", "--batch-size", "32", "--no-progress"]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

    root = tmp_path_factory.mktemp("train_eval") / "sim"
    generate_dataset(root, episode_specs(2, 1, 1, seed=5), GeneratorConfig(image_size=16, settle_frames=4, lift_hold_frames=1), progress=False)
    return root


def _episode_mae(pred, target, episode):
    ids = np.unique(episode)
    return float(np.mean([np.abs(pred[episode == e] - target[episode == e]).mean() for e in ids]))


def test_train_then_evaluate_generated_dataset(sim, tmp_path, capsys) -> None:
    import zerotouch
    from zerotouch.encoders import PatchEncoder

    out = tmp_path / "run"
    assert main(["train", "--dataset", str(sim), "--out", str(out), "--variant", "full", *TINY]) == 0
    record = json.loads((out / "training.json").read_text())
    ds = load_lerobot(sim)
    split = dict(zip(ds.episodes["episode_index"], ds.episodes["split"]))
    assert all(split[e] == "train" for e in record["train_episodes"])
    assert [split[e] for e in record["val_episodes"]] == ["validation"]
    ckpt = out / "decoder.safetensors"
    dec = zerotouch.ContactDecoder.load(str(ckpt))
    assert dec.variant == "full"
    assert main(["evaluate", "--dataset", str(sim), "--model", str(ckpt), "--out", str(out), "--resamples", "200"]) == 0
    md = (out / "offline.md").read_text()
    assert "Train" in md and "Val" in md and "Test" in md and "[" in md  # intervals
    metrics = json.loads((out / "metrics.json").read_text())
    # reference: numpy over the decoder's own predictions on the test frames
    test = ds.split("test")
    tokens = PatchEncoder(patch=16)(test.images())
    pred = dec.predict(tokens, test.gripper, test.gravity)
    fz_mae = _episode_mae(np.asarray(pred.wrench)[:, 2].astype(np.float64), test.fz.astype(np.float64), test.episode_index)
    np.testing.assert_allclose(metrics["splits"]["Test"]["Fz"], fz_mae, rtol=1e-5)
    assert "Fz" in capsys.readouterr().out


def test_train_and_evaluate_a_dataset_lerobot_wrote(tmp_path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["gripper", "wrist"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["wrist", "gripper"]},
        "observation.wrench": {"dtype": "float32", "shape": (6,), "names": ["Fx", "Fy", "Fz", "Mx", "My", "Mz"]},
        "observation.gravity": {"dtype": "float32", "shape": (3,), "names": ["gx", "gy", "gz"]},
        "observation.images.wrist": {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
    }
    root = tmp_path / "rec"
    rec = LeRobotDataset.create("local/rec", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for e in range(4):
        for t in range(30):
            closing = min(1.0, max(0.0, (t - 6) / 8))  # approach, squeeze, hold
            fz = -8.0 * closing * (1 + 0.2 * e)
            rec.add_frame({
                "observation.state": np.array([closing, 0.0], np.float32),
                "action": np.array([0.0, closing], np.float32),
                "observation.wrench": np.array([0, 0, fz, 0, 0, 0], np.float32) + rng.normal(0, 0.01, 6).astype(np.float32),
                "observation.gravity": np.array([0, 0, 1], np.float32),
                "observation.images.wrist": np.full((32, 32, 3), 20 * e + 5 * t, np.uint8),
                "task": "grasp",
            })
        rec.save_episode()
    rec.finalize()
    out = tmp_path / "run"
    # no validation split: the last training episode validates; no tactile maps: attention_film
    assert main(["train", "--dataset", str(root), "--out", str(out), *TINY]) == 0
    record = json.loads((out / "training.json").read_text())
    assert record["config"]["variant"] == "attention_film"
    assert record["train_episodes"] == [0, 1, 2] and record["val_episodes"] == [3]
    assert main(["evaluate", "--dataset", str(root), "--model", str(out / "decoder.safetensors"), "--out", str(out), "--resamples", "100"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["splits"]) == {"Train"} and np.isfinite(metrics["splits"]["Train"]["Fz"])

"""LeRobot v3.0 writer/reader round trips and the simulated-episode generator."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from zerotouch.datasets import load_lerobot, write_lerobot
from zerotouch.datasets.lerobot import WRENCH_NAMES

FEATURES = {
    "observation.images.wrist": {"dtype": "image", "shape": [16, 16, 3], "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": [1], "names": ["gripper"]},
    "observation.gravity": {"dtype": "float32", "shape": [3], "names": ["gx", "gy", "gz"]},
    "observation.wrench": {"dtype": "float32", "shape": [6], "names": WRENCH_NAMES},
    "observation.tactile.deformation": {"dtype": "float32", "shape": [18, 24, 3], "names": ["rows", "cols", "c"]},
    "observation.tactile.contact": {"dtype": "float32", "shape": [18, 24], "names": ["rows", "cols"]},
    "action": {"dtype": "float32", "shape": [1], "names": ["gripper"]},
}


def _episodes(lengths, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for t in lengths:
        out.append({
            "observation.images.wrist": rng.integers(0, 256, (t, 16, 16, 3), dtype=np.uint8),
            "observation.state": rng.random((t, 1), dtype=np.float32),
            "observation.gravity": rng.standard_normal((t, 3)).astype(np.float32),
            "observation.wrench": rng.standard_normal((t, 6)).astype(np.float32),
            "observation.tactile.deformation": rng.standard_normal((t, 18, 24, 3)).astype(np.float32),
            "observation.tactile.contact": rng.random((t, 18, 24), dtype=np.float32),
            "action": rng.random(t, dtype=np.float32),
        })
    return out


@pytest.fixture
def written(tmp_path):
    eps = _episodes([4, 6, 3])
    meta = [{"split": "train", "success": True}, {"split": "validation", "success": False}, {"split": "test", "success": True}]
    root = write_lerobot(tmp_path / "ds", eps, FEATURES, fps=20, tasks=["a", "b", "a"], meta=meta,
                         splits={"train": (0, 1), "validation": (1, 2), "test": (2, 3)})
    return root, eps


def test_layout_and_info(written) -> None:
    root, eps = written
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 20 and info["total_episodes"] == 3 and info["total_frames"] == 13 and info["total_tasks"] == 2
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["splits"] == {"train": "0:1", "validation": "1:2", "test": "2:3"}
    for k in ("index", "episode_index", "frame_index", "timestamp", "task_index", *FEATURES):
        assert k in info["features"]
    assert info["features"]["observation.tactile.deformation"]["shape"] == [18, 24, 3]
    data = pq.read_table(root / "data/chunk-000/file-000.parquet").to_pandas()
    assert data["index"].tolist() == list(range(13))
    assert data["episode_index"].tolist() == [0] * 4 + [1] * 6 + [2] * 3
    assert data["frame_index"].tolist() == [*range(4), *range(6), *range(3)]
    np.testing.assert_allclose(data["timestamp"], np.r_[np.arange(4), np.arange(6), np.arange(3)] / 20, rtol=1e-6)
    assert data["task_index"].tolist() == [0] * 4 + [1] * 6 + [0] * 3
    ep = pd.read_parquet(root / "meta/episodes/chunk-000/file-000.parquet")
    assert ep["length"].tolist() == [4, 6, 3]
    assert ep["dataset_from_index"].tolist() == [0, 4, 10] and ep["dataset_to_index"].tolist() == [4, 10, 13]
    assert [list(t) for t in ep["tasks"]] == [["a"], ["b"], ["a"]]
    tasks = pd.read_parquet(root / "meta/tasks.parquet")
    assert tasks.loc["b", "task_index"] == 1


def test_stats_match_numpy(written) -> None:
    root, eps = written
    stats = json.loads((root / "meta" / "stats.json").read_text())
    w = np.concatenate([e["observation.wrench"] for e in eps]).astype(np.float64)
    np.testing.assert_allclose(stats["observation.wrench"]["mean"], w.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.wrench"]["std"], w.std(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.wrench"]["min"], w.min(0))
    assert stats["observation.wrench"]["count"] == [13]
    img = np.concatenate([e["observation.images.wrist"] for e in eps]) / 255.0
    np.testing.assert_allclose(np.array(stats["observation.images.wrist"]["mean"]).reshape(3), img.mean((0, 1, 2)), rtol=1e-6)
    assert np.array(stats["observation.tactile.deformation"]["mean"]).shape == (18, 24, 3)


def test_reader_round_trip(written) -> None:
    root, eps = written
    ds = load_lerobot(root)
    cat = lambda k: np.concatenate([e[k] for e in eps])  # noqa: E731
    assert len(ds) == 13 and ds.fps == 20
    np.testing.assert_array_equal(ds.gripper, cat("observation.state")[:, 0])
    np.testing.assert_array_equal(ds.gravity, cat("observation.gravity"))
    np.testing.assert_array_equal(ds.wrench, cat("observation.wrench"))
    np.testing.assert_array_equal(ds.fz, cat("observation.wrench")[:, 2])
    np.testing.assert_array_equal(ds.deformation, cat("observation.tactile.deformation"))
    np.testing.assert_array_equal(ds.contact, cat("observation.tactile.contact"))
    np.testing.assert_array_equal(ds.action, cat("action"))
    np.testing.assert_array_equal(ds.images([0, 5, 12]), cat("observation.images.wrist")[[0, 5, 12]])
    assert ds.episodes["split"].tolist() == ["train", "validation", "test"]
    assert ds.episode_values("success").tolist() == [True] * 4 + [False] * 6 + [True] * 3


def test_reader_splits(written) -> None:
    root, eps = written
    val = load_lerobot(root, split="validation")
    assert len(val) == 6 and set(val.episode_index) == {1}
    np.testing.assert_array_equal(val.wrench, eps[1]["observation.wrench"])
    np.testing.assert_array_equal(val.images([2]), eps[1]["observation.images.wrist"][[2]])
    with pytest.raises(ValueError, match="split"):
        load_lerobot(root, split="nope")


def test_reader_uses_info_splits_without_episode_column(tmp_path) -> None:
    eps = _episodes([2, 3, 2])
    root = write_lerobot(tmp_path / "d", eps, FEATURES, fps=10, tasks=["t"] * 3, splits={"train": (0, 2), "test": (2, 3)})
    ds = load_lerobot(root)
    assert ds.episodes["split"].tolist() == ["train", "train", "test"]


def test_writer_and_reader_reject_bad_input(tmp_path) -> None:
    bad = _episodes([3])
    bad[0]["observation.wrench"] = bad[0]["observation.wrench"][:, :5]
    with pytest.raises(ValueError, match="observation.wrench"):
        write_lerobot(tmp_path / "x", bad, FEATURES, fps=10, tasks=["t"])
    with pytest.raises(FileNotFoundError, match="info.json"):
        load_lerobot(tmp_path / "missing")


def _split_data_file(root, at):
    """Rewrite data/chunk-000/file-000.parquet as two files (the second in chunk-001)."""
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    path.unlink()
    pq.write_table(table.slice(0, at), root / "data/chunk-000/file-000.parquet")
    (root / "data/chunk-001").mkdir()
    pq.write_table(table.slice(at), root / "data/chunk-001/file-000.parquet")


def test_reader_reads_several_data_files(written) -> None:
    root, eps = written
    _split_data_file(root, 10)
    ds = load_lerobot(root)
    cat = lambda k: np.concatenate([e[k] for e in eps])  # noqa: E731
    assert len(ds) == 13
    np.testing.assert_array_equal(ds.wrench, cat("observation.wrench"))
    np.testing.assert_array_equal(ds.episode_index, [0] * 4 + [1] * 6 + [2] * 3)
    # images come from both files, in any order of request
    np.testing.assert_array_equal(ds.images([12, 0, 10, 9]), cat("observation.images.wrist")[[12, 0, 10, 9]])
    np.testing.assert_array_equal(ds.split("test").images(), eps[2]["observation.images.wrist"])


def _edit_info(root, fn):
    path = root / "meta/info.json"
    info = json.loads(path.read_text())
    out = fn(info)
    path.write_text(out[1] if isinstance(out, tuple) else json.dumps(info))


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda i: ("raw", "{not json"), r"info\.json.*JSON"),
        (lambda i: ("raw", "[1, 2]"), r"info\.json.*JSON object"),
        (lambda i: i.pop("features"), r"info\.json: key 'features'"),
        (lambda i: i.__setitem__("features", [1, 2]), r"info\.json: key 'features'"),
        (lambda i: i["features"].__setitem__("observation.wrench", 3), r"info\.json: key 'features\.observation\.wrench'"),
        (lambda i: i["features"]["observation.wrench"].pop("shape"), r"info\.json: key 'features\.observation\.wrench'"),
        (lambda i: i.pop("fps"), r"info\.json: key 'fps'"),
        (lambda i: i.pop("codebase_version"), r"info\.json: key 'codebase_version'"),
        (lambda i: i["features"].pop("observation.gravity"), r"info\.json: key 'features\.observation\.gravity'"),
        (lambda i: [i["features"].pop("zerotouch.episode"), i.__setitem__("splits", {"train": "zero:2"})], r"info\.json: key 'splits\.train'"),
    ],
)
def test_reader_malformed_info_is_a_clear_error(tmp_path, edit, match) -> None:
    from zerotouch import InvalidInputError

    eps = _episodes([2, 2])
    feats = {k: v for k, v in FEATURES.items()}
    root = write_lerobot(tmp_path / "d", eps, feats, fps=10, tasks=["t"] * 2)
    _edit_info(root, edit)
    with pytest.raises(InvalidInputError, match=match):
        ds = load_lerobot(root)
        ds.episodes.drop(columns=["split"])  # pragma: no cover
        raise AssertionError("accepted")  # pragma: no cover


def test_reader_missing_episodes_is_a_clear_error(written) -> None:
    import shutil

    from zerotouch import InvalidInputError

    root, _ = written
    shutil.rmtree(root / "meta/episodes")
    with pytest.raises(InvalidInputError, match=r"meta/episodes"):
        load_lerobot(root)


def test_reader_missing_data_is_a_clear_error(written) -> None:
    import shutil

    from zerotouch import InvalidInputError

    root, _ = written
    shutil.rmtree(root / "data")
    with pytest.raises(InvalidInputError, match=r"data"):
        load_lerobot(root)


@pytest.mark.parametrize(("key", "shape"), [("observation.wrench", [3]), ("observation.wrench", [2, 3]), ("observation.gravity", [2]), ("observation.gravity", [1, 3])])
def test_reader_rejects_wrench_and_gravity_of_the_wrong_shape(tmp_path, key, shape) -> None:
    from zerotouch import InvalidInputError

    eps = _episodes([3])
    n = int(np.prod(shape))
    eps[0][key] = eps[0][key][:, :n].reshape(3, *shape)
    feats = dict(FEATURES)
    feats[key] = {"dtype": "float32", "shape": shape, "names": None}
    root = write_lerobot(tmp_path / "d", eps, feats, fps=10, tasks=["t"])
    with pytest.raises(InvalidInputError, match=rf"info\.json: key 'features\.{key}\.shape': expected \[{6 if 'wrench' in key else 3}\]"):
        load_lerobot(root)

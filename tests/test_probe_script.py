"""scripts/probe_force_reading.py: the swap test against ZeroTouch.predict, and the probe's table."""

from __future__ import annotations

import importlib.util
import json
import pathlib

import numpy as np
import pytest

# the test extra installs them: a missing one is a failure, not a skip
import mujoco  # noqa: E402, F401
import torch  # noqa: E402, F401
import transformers  # noqa: E402, F401

import zerotouch  # noqa: E402
from zerotouch.datasets import load_lerobot  # noqa: E402
from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset  # noqa: E402

from _model_folder import make_model_folder  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
IMAGE = 16


def _script():
    spec = importlib.util.spec_from_file_location("probe_force_reading", ROOT / "scripts" / "probe_force_reading.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> tuple[pathlib.Path, pathlib.Path]:
    root = tmp_path_factory.mktemp("probe")
    data = root / "data"
    generate_dataset(data, episode_specs(2, 1, 1, seed=5), GeneratorConfig(image_size=IMAGE), progress=False)
    return data, make_model_folder(root / "model", IMAGE)


def _rows(table: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()[2:]]


def test_swap_test_matches_zerotouch_predict(world: tuple[pathlib.Path, pathlib.Path]) -> None:
    data, model_dir = world
    ds = load_lerobot(data)
    table = _script().swap_table(model_dir, ds, ("train", "validation", "test"))
    model = zerotouch.ZeroTouch.load(model_dir / "encoder", model_dir / "decoder.safetensors",
                                     shortest_edge=IMAGE, crop_size=IMAGE)
    eps = ds.episodes
    checked = 0
    for split, cond, n, true_fz, fz_hat, img_first, grip_first, fz_first in _rows(table):
        sel = eps[(eps["split"] == split) & (eps["condition"] == cond) & (eps["kind"] == "demonstration")]
        if int(n) != 1 or len(sel) != 1:
            continue
        idx = np.flatnonzero(ds.episode_index == sel["episode_index"].iloc[0])
        contact = idx[ds.fz[idx] < -0.5]
        first, strong = contact[0], contact[np.argmin(ds.fz[contact])]
        images = ds.images(np.array([strong, first, strong]))
        gripper = ds.gripper[[strong, strong, first]]
        gravity = ds.gravity[[strong, strong, strong]]
        want = np.asarray(model.predict(images, gripper, gravity).wrench)[:, 2]
        np.testing.assert_allclose([float(fz_hat), float(img_first), float(grip_first)], want, atol=0.006)
        assert float(true_fz) == pytest.approx(ds.fz[strong], abs=0.006)
        assert float(fz_first) == pytest.approx(ds.fz[first], abs=0.006)
        checked += 1
    assert checked >= 3


@pytest.mark.parametrize("kind", ["cnn", "vit", "tokens", "tokens-attention"])
def test_probe_table_lists_every_condition_with_its_contact_frames(world: tuple[pathlib.Path, pathlib.Path], kind: str) -> None:
    data, model_dir = world
    ds = load_lerobot(data)
    table = _script().probe_table(ds, minutes=0.01, seed=0, threads=1, kind=kind, hidden=16, layers=1, model=model_dir)
    rows = {(r[0], r[1]): r for r in _rows("\n".join(table.splitlines()[2:]))}
    split, cond = ds.episode_values("split"), ds.episode_values("condition")
    for s, c in set(zip(split, cond)):
        m = (split == s) & (cond == c) & (ds.fz < -0.5)
        if not m.any():
            continue
        row = rows[(s, c)]
        assert int(row[2]) == int(m.sum())
        assert float(row[3]) == pytest.approx(float(np.abs(ds.fz[m]).mean()), abs=0.006)
        assert float(row[4]) >= 0.0


def test_cli_bounds_the_probe_time(world: tuple[pathlib.Path, pathlib.Path], capsys: pytest.CaptureFixture[str]) -> None:
    data, model_dir = world
    with pytest.raises(SystemExit) as exc:
        _script().main(["--dataset", str(data), "--model", str(model_dir), "--probe-minutes", "-1"])
    assert exc.value.code == 2
    assert "--probe-minutes: expected 0 to 600, found -1" in capsys.readouterr().err


def test_token_probe_fits_the_training_frames(world: tuple[pathlib.Path, pathlib.Path]) -> None:
    """Trained a few seconds on two episodes' frozen tokens, the MLP probe beats the mean of Fz there."""
    data, model_dir = world
    ds = load_lerobot(data)
    table = _script().probe_table(ds, minutes=0.1, seed=0, threads=1, kind="tokens", model=model_dir)
    assert table.startswith(f"Frozen-token MLP ({model_dir}/encoder")
    split, cond = ds.episode_values("split"), ds.episode_values("condition")
    rows = {(r[0], r[1]): r for r in _rows("\n".join(table.splitlines()[2:]))}
    for (s, c), row in rows.items():
        if s != "train":
            continue
        m = (split == s) & (cond == c) & (ds.fz < -0.5)
        constant = float(np.abs(ds.fz[split == "train"].mean() - ds.fz[m]).mean())
        assert float(row[4]) < 0.5 * constant, (c, row, constant)


def test_cli_token_probe_reads_the_model_folder(world: tuple[pathlib.Path, pathlib.Path], capsys: pytest.CaptureFixture[str]) -> None:
    data, model_dir = world
    assert _script().main(["--dataset", str(data), "--model", str(model_dir), "--probe", "tokens-attention",
                           "--probe-minutes", "0.01", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert f"Frozen-token attention ({model_dir}/encoder, one query, FiLM by the closure) probe:" in out


def test_attention_probe_takes_the_folders_training_offsets(tmp_path: pathlib.Path) -> None:
    """The folder's stage-1 TrainConfig, else the bundled model's; TrainConfig's width rule per frame."""
    from zerotouch.data import bundled_model_dir
    from zerotouch.training import CONTACT_THRESHOLD, closure_offset_width

    config = _script()._training_config
    shipped = json.loads((bundled_model_dir() / "training.json").read_text())["stage1"]["config"]
    fallback = config(tmp_path)  # no training.json: the bundled model's record
    assert (fallback.gripper_jitter, fallback.contact_jitter) == (shipped["gripper_jitter"], shipped["contact_jitter"])
    fz = np.array([0.0, -0.1, -CONTACT_THRESHOLD, -0.21, -5.0, 3.0], np.float32)
    (tmp_path / "training.json").write_text('{"stage1": {"config": {"gripper_jitter": 0.1, "contact_jitter": 0.0, "unknown": 1}}}')
    np.testing.assert_array_equal(closure_offset_width(fz, config(tmp_path)), np.full(6, 0.1, np.float32))
    (tmp_path / "training.json").write_text('{"stage1": {"config": {"gripper_jitter": 0.05, "contact_jitter": 0.3}}}')
    np.testing.assert_array_equal(closure_offset_width(fz, config(tmp_path)),
                                  np.array([0.05, 0.05, 0.05, 0.3, 0.3, 0.3], np.float32))

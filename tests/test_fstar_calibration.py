"""A model folder's grip safety factor, calibrated on held-out episodes, against numpy."""

from __future__ import annotations

import json
import math
import pathlib
import shutil

import numpy as np
import pytest

import zerotouch
from zerotouch import labels as zl
from zerotouch.control import CONTROLLER_FILE, folder_fstar_scale
from zerotouch.data import bundled_model_dir
from zerotouch.datasets import load_lerobot
from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

IMAGE = 64


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> tuple[pathlib.Path, pathlib.Path]:
    root = tmp_path_factory.mktemp("calibration")
    data = root / "data"
    generate_dataset(data, episode_specs(3, 1, 2, seed=11), GeneratorConfig(image_size=IMAGE), progress=False)
    model = root / "model"
    shutil.copytree(bundled_model_dir() / "encoder", model / "encoder")
    shutil.copyfile(bundled_model_dir() / "decoder.safetensors", model / "decoder.safetensors")
    return data, model


def test_calibrated_factor_matches_numpy(world: tuple[pathlib.Path, pathlib.Path]) -> None:
    from zerotouch.training import calibrate_folder_fstar_scale

    data, model = world
    ds = load_lerobot(data)
    rec = calibrate_folder_fstar_scale(model, ds, coverage=0.5, split_name="all")
    # numpy: SPEC's labels, the pre-contact frames, each episode's median F̂*, the conformal rank
    lab = zl.extract_fstar(ds.fz, ds.gripper, ds.episode_index, success=ds.fstar_success())
    pre = np.asarray(zl.precontact_mask(ds.fz, ds.episode_index), dtype=bool)
    zt = zerotouch.ZeroTouch.load(model / "encoder", model / "decoder.safetensors", shortest_edge=IMAGE, crop_size=IMAGE)
    fstar_hat = np.asarray(zt.predict(ds.images(), ds.gripper, ds.gravity).fstar, dtype=np.float64)
    ratios = []
    for e, f, ok in zip(lab.episode, lab.fstar, lab.eligible):
        m = (ds.episode_index == e) & pre
        if ok and m.any():
            ratios.append(f / np.median(fstar_hat[m]))
    n = len(ratios)
    assert n == rec["calibration"]["episodes"] and n >= 3
    rank = math.ceil((n + 1) * 0.5)
    assert rec["calibration"]["rank"] == rank
    assert rec["fstar_scale"] == pytest.approx(sorted(ratios)[rank - 1], abs=1e-4)
    # written where the benchmark's learned method reads it
    on_disk = json.loads((model / CONTROLLER_FILE).read_text())
    assert on_disk == rec and folder_fstar_scale(model) == rec["fstar_scale"]
    with pytest.raises(ValueError, match="episodes for coverage"):
        calibrate_folder_fstar_scale(model, ds, coverage=0.99, write=False)

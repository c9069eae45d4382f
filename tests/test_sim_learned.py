"""The ``learned`` grasp-bench method: a model folder in Rust, reading only what a robot has."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

import torch  # noqa: E402
import transformers  # noqa: E402

import zerotouch  # noqa: E402
from zerotouch.sim import make_method, make_trial, run_trial  # noqa: E402
from zerotouch.sim.estimator import (  # noqa: E402
    ROBOT_FIELDS,
    ModelEstimator,
    PrivilegedFieldError,
    RestrictedEstimator,
    RobotObservation,
    load_model_dir,
)

PRIVILEGED = ("fz", "wrench", "fstar_ref", "object_position", "env", "appearance", "condition")
IMAGE = 64


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    """A model folder as the bundled one is laid out: random DINOv2 + a zerotouch.nn decoder."""
    from _model_folder import make_model_folder

    return make_model_folder(tmp_path_factory.mktemp("model"), IMAGE)


class _Spy:
    """Wraps a ModelEstimator and records every observation key it reads."""

    def __init__(self, inner: ModelEstimator) -> None:
        self.inner = inner
        self.image_size = inner.image_size
        self.keys: set[str] = set()
        self.images = 0
        self.phases: list[str] = []

    def __call__(self, obs: RobotObservation) -> tuple[float, float]:
        assert isinstance(obs, RobotObservation)
        spy = self
        self.phases.append(obs["phase"])

        class Recording:
            def __getitem__(self, key: str) -> object:
                spy.keys.add(key)
                return obs[key]

            def wrist_rgb(self) -> np.ndarray:
                spy.images += 1
                return obs.wrist_rgb()

        return self.inner(Recording())  # type: ignore[arg-type]


def test_restricted_observation_refuses_privileged_fields() -> None:
    full = {"time": 0.1, "tick": 3, "phase": "approach", "gripper": 0.4, "gravity": np.array([0.0, 0.0, 1.0]),
            "fz": -3.0, "wrench": np.ones(6), "fstar_ref": -5.0, "object_position": np.zeros(3), "env": object(),
            "appearance": "bottle", "condition": "content_shift", "base_position": np.zeros(3)}
    view = RestrictedEstimator(lambda o: (0.0, 0.0), IMAGE).view(full)
    assert view["gripper"] == pytest.approx(0.4) and view["phase"] == "approach"
    np.testing.assert_array_equal(view["gravity"], [0.0, 0.0, 1.0])
    for key in (*PRIVILEGED, "base_position"):
        with pytest.raises(PrivilegedFieldError, match=key):
            view[key]
        with pytest.raises(PrivilegedFieldError):
            view.get(key, None)
        assert key not in view
    assert set(view.keys()) == set(ROBOT_FIELDS)
    with pytest.raises(AttributeError):
        view.fz = 1.0  # type: ignore[attr-defined]
    assert not any(isinstance(v, dict) for v in view._values.values())  # no reference to the full obs


def test_learned_runs_end_to_end_without_privileged_fields(model_dir: pathlib.Path) -> None:
    est = load_model_dir(model_dir, num_threads=1)
    assert est.image_size == IMAGE
    spy = _Spy(est)
    method = make_method("learned", model=est)
    method.estimator.inner = spy  # observe what the model reads through the restricted view
    trial = make_trial("seen_box", 0, seed=987654)
    result = run_trial(trial, method, fstar_ref=-5.0)
    assert result.method == "learned" and result.ticks > 20
    assert spy.keys <= set(ROBOT_FIELDS) and {"gripper", "gravity"} <= spy.keys
    assert spy.images > 0
    # the model runs on every tick until the controller stops, then no more
    assert spy.images == len(spy.phases) and spy.phases[0] == "approach"
    assert result.stop_reason in ("target_reached", "timeout", "no_target", "fully_closed") or result.stop_reason
    assert not {"settle", "lift", "hold"} & set(spy.phases)
    assert len(spy.phases) < result.ticks
    # the estimates are the Rust model's on the wrist image, gripper and gravity
    from zerotouch.sim.scene import GraspEnv, WRIST_CAMERA, make_renderer

    env = GraspEnv(trial.obj)
    env.reset(trial.pose, closure=0.2)
    r = make_renderer(env.model, IMAGE)
    r.update_scene(env.data, camera=WRIST_CAMERA)
    img = r.render()
    r.close()
    direct = zerotouch.ZeroTouch.load(model_dir / "encoder", model_dir / "decoder.safetensors", shortest_edge=IMAGE,
                                      crop_size=IMAGE).predict(img[None], np.array([[0.2]], np.float32),
                                                               env.gravity_local()[None].astype(np.float32))
    view = RobotObservation({"time": 0.0, "tick": 0, "phase": "approach", "gripper": 0.2,
                             "gravity": env.gravity_local().astype(np.float32)}, lambda: img)
    fz, fstar = est(view)
    assert fz == pytest.approx(float(direct.wrench[0, 2]), rel=1e-5, abs=1e-6)
    assert fstar == pytest.approx(float(direct.fstar[0]), rel=1e-5, abs=1e-6)


def test_an_estimator_reading_the_force_fails_the_trial(model_dir: pathlib.Path) -> None:
    method = make_method("learned", model=load_model_dir(model_dir, num_threads=1))

    def cheat(obs: RobotObservation) -> tuple[float, float]:
        return float(obs["fz"]), -5.0

    cheat.image_size = IMAGE  # type: ignore[attr-defined]
    method.estimator.inner = cheat
    with pytest.raises(PrivilegedFieldError, match="fz"):
        run_trial(make_trial("seen_box", 1, seed=987654), method)


def test_grasp_bench_learned_cli(model_dir: pathlib.Path, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    from zerotouch.cli import main

    rc = main(["grasp-bench", "--methods", "binary,learned", "--conditions", "seen_box", "--trials", "1",
               "--seed", "424242", "--model", str(model_dir), "--workers", "1", "--no-progress", "--out", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "learned model" in out
    trials = json.loads((tmp_path / "trials.json").read_text())["trials"]
    assert {t["method"] for t in trials} == {"binary", "learned"}
    # a missing model folder is a clear error before any trial
    rc = main(["grasp-bench", "--methods", "learned", "--trials", "1", "--model", str(tmp_path / "none"), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "model:" in err and "config.json" in err


def test_the_folder_grip_safety_factor_reaches_the_controller(tmp_path: pathlib.Path) -> None:
    """controller.json's fstar_scale: read by load_model_dir, applied by the learned method's controller."""
    import shutil

    from zerotouch.control import CONTROLLER_FILE
    from zerotouch.data import bundled_model_dir

    # the bundled weights (a trained F̂*, away from the clamp), without and with a factor
    model_dir, scaled = tmp_path / "plain", tmp_path / "scaled"
    for d in (model_dir, scaled):
        shutil.copytree(bundled_model_dir() / "encoder", d / "encoder")
        shutil.copyfile(bundled_model_dir() / "decoder.safetensors", d / "decoder.safetensors")
    (scaled / CONTROLLER_FILE).write_text(json.dumps({"fstar_scale": 1.75}))
    assert load_model_dir(model_dir, num_threads=1).fstar_scale == 1.0
    est = load_model_dir(scaled, num_threads=1)
    assert est.fstar_scale == 1.75
    trial = make_trial("unseen_object", 2, seed=987654)
    plain = run_trial(trial, make_method("learned", model=load_model_dir(model_dir, num_threads=1)), fstar_ref=-5.0)
    method = make_method("learned", model=est)
    result = run_trial(trial, method, fstar_ref=-5.0)
    assert method._ctrl.fstar_scale == 1.75
    # the same approach predictions, so the latched median is the same; the target is 1.75 times it
    lo, hi = zerotouch.control.DEFAULT_FSTAR_BOUNDS
    assert plain.target is not None and lo < plain.target < hi
    assert result.target == pytest.approx(min(max(1.75 * plain.target, lo), hi), rel=1e-9)
    # an explicit factor overrides the folder's
    over = make_method("learned", model=est, fstar_scale=0.5)
    assert run_trial(trial, over, fstar_ref=-5.0).target == pytest.approx(min(max(0.5 * plain.target, lo), hi), rel=1e-9)
    assert over._ctrl.fstar_scale == 0.5


def test_grasp_bench_fstar_scale_option(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--fstar-scale: the learned targets are that factor times the unscaled ones; a bad value stops before any trial."""
    import shutil

    from zerotouch.cli import main
    from zerotouch.data import bundled_model_dir

    folder = tmp_path / "model"
    shutil.copytree(bundled_model_dir() / "encoder", folder / "encoder")
    shutil.copyfile(bundled_model_dir() / "decoder.safetensors", folder / "decoder.safetensors")
    targets = {}
    for scale in ("1", "1.5"):
        out = tmp_path / f"run{scale}"
        rc = main(["grasp-bench", "--methods", "learned", "--conditions", "unseen_object", "--trials", "1",
                   "--seed", "31337", "--model", str(folder), "--fstar-scale", scale, "--workers", "1",
                   "--no-progress", "--out", str(out)])
        assert rc == 0
        targets[scale] = json.loads((out / "trials.json").read_text())["trials"][0]["target"]
    assert targets["1"] < -0.05 and targets["1.5"] == pytest.approx(1.5 * targets["1"], rel=1e-9)
    capsys.readouterr()
    for bad in ("0", "-1", "nan", "11"):
        rc = main(["grasp-bench", "--methods", "learned", "--trials", "1", "--model", str(folder),
                   "--fstar-scale", bad, "--no-progress", "--out", str(tmp_path / "bad")])
        assert rc == 2
        assert "fstar_scale: expected a finite value in (0, 10]" in capsys.readouterr().err
    assert not (tmp_path / "bad" / "trials.jsonl").exists()

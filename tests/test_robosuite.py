"""zerotouch.robosuite on robosuite 1.5: observation conventions, a reduced closed-loop
benchmark through the CLI, and a LeRobot dataset recorded with the Robotiq85 gripper."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation


@pytest.fixture(scope="module")
def panda():
    from zerotouch.robosuite import ZeroTouchWrapper, make_env
    from zerotouch.robosuite.env import CUBES

    env = make_env("Panda", cube=CUBES["lift"], camera=True, image_size=32)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the Panda's pads settle: no calibration warning
        w = ZeroTouchWrapper(env)
    yield w
    env.close()


def _independent_pad_normals(w):
    """Sum of contact normal forces per pad, straight from mj_contactForce."""
    import mujoco

    m, d = w.env.sim.model._model, w.env.sim.data._data
    out = {}
    for side, ids in w._pad_geoms.items():
        total, buf = 0.0, np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            if (c.geom1 in ids) != (c.geom2 in ids):
                mujoco.mj_contactForce(m, d, i, buf)
                total += buf[0]
        out[side] = total
    return out


def test_observation_conventions_and_pad_wrench(panda) -> None:
    from robosuite import macros

    w = panda
    obs = w.reset(closure=w.closure_for_width(0.042 + 0.02))
    assert macros.IMAGE_CONVENTION == "opencv"
    assert obs["image"].shape == (32, 32, 3) and obs["image"].dtype == np.uint8
    # upright: matches MuJoCo's own Renderer (which returns rows top first), not its flip
    import mujoco

    r = mujoco.Renderer(w.env.sim.model._model, 32, 32)
    r.update_scene(w.env.sim.data._data, camera="robot0_eye_in_hand")
    ref_img = r.render().astype(np.float64)
    r.close()
    img = obs["image"].astype(np.float64)

    def corr(a, b):
        return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])

    assert corr(img, ref_img) > 0.9 and corr(img, ref_img) > corr(img[::-1], ref_img) + 0.1
    # gravity: R.T @ (0, 0, -9.81), R from robot0_eef_quat_site (xyzw) -- via scipy
    q = obs["robosuite"]["robot0_eef_quat_site"]
    ref = Rotation.from_quat(q).as_matrix().T @ np.array([0.0, 0.0, -9.81])
    np.testing.assert_allclose(obs["gravity"], ref, atol=1e-6)
    assert obs["gravity"][2] > 9.0  # top-down grasp: gravity along the approach axis
    # free air: no pad force; closure calibrated to [0, 1]
    assert np.allclose(obs["wrench"], 0.0) and w.open_width > w.closed_width > 0.0
    # a grasp with the ZeroTouch rule (sensor oracle), checked at every tick
    from zerotouch.robosuite.benchmark import CONDITIONS, make_robosuite_trial, make_robosuite_method, run_robosuite_trial

    seen = []

    def check(o, command, phase):
        normals = _independent_pad_normals(w)
        o_, rot = w.pad_frame()
        other = w._pad_center("right")
        seen.append((phase, o["fz"], normals["left"], normals["right"], rot, (other - o_) / np.linalg.norm(other - o_), o["gripper"]))

    step = 0.001 / (w.open_width - w.closed_width)
    r = run_robosuite_trial(w, make_robosuite_trial(CONDITIONS["lift"], 0, 0), make_robosuite_method("oracle", fixed_force=-1.0, estimator=None, seed=0, step=step), on_tick=check)
    assert r.outcome == "success"
    hold = [x for x in seen if x[0] == "hold"]
    assert len(hold) == 40  # 2 s at 20 Hz
    for phase, fz, left, right, rot, towards, closure in hold:
        # compression is negative Fz in the pad frame, equal to the pad's normal force
        assert fz < -1.0 and left > 1.0 and right > 1.0
        np.testing.assert_allclose(-fz, left, rtol=0.05)
        # the pad frame's z points from this pad towards the other pad (the object)
        np.testing.assert_allclose(rot[:, 2], towards, atol=1e-9)
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
        assert 0.0 < closure < 1.0
    assert all(x[1] == 0.0 for x in seen if x[0] == "approach")


def test_absolute_command_goes_through_current_action(panda) -> None:
    w = panda
    w.reset(closure=0.0)
    np.testing.assert_allclose(w.gripper.current_action, w._open_action)
    w.step(None, 1.0)
    np.testing.assert_allclose(w.gripper.current_action, w._closed_action)
    w.step(None, 0.25)
    np.testing.assert_allclose(w.gripper.current_action, 0.75 * w._open_action + 0.25 * w._closed_action)
    # Panda: closed moves finger 1 to 0 and finger 2 to 0 (format_action's [-1, +1])
    np.testing.assert_allclose(w._closed_action, [-1.0, 1.0])


def test_reduced_benchmark_cli(tmp_path, capsys) -> None:
    from zerotouch.cli import main

    out = tmp_path / "rs"
    code = main(["grasp-bench", "--sim", "robosuite", "--trials", "1", "--conditions", "fragile",
                 "--methods", "binary,oracle", "--out", str(out), "--no-progress"])
    assert code == 0
    text = capsys.readouterr().out
    assert "Wilson" in text or "[" in text
    assert "no decoder trained on robosuite data" in text
    rows = {r["method"]: r for r in json.loads((out / "trials.json").read_text())["trials"]}
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 2
    # the fragile cube: binary closure crushes it, the oracle stops near F* and lifts it
    assert rows["binary"]["outcome"] == "damaged"
    assert rows["oracle"]["outcome"] == "success"
    assert rows["oracle"]["peak_compression"] <= rows["oracle"]["compression_limit"]
    assert abs(rows["oracle"]["hold_fz"] - rows["oracle"]["fstar_ref"]) < 1.5
    assert rows["oracle"]["lift"] > 0.04
    table = json.loads((out / "trials.json").read_text())["table"]
    for r in table:  # Wilson interval of 1/1 and 0/1
        from zerotouch.metrics import wilson_interval

        assert (r["low"], r["high"]) == pytest.approx(wilson_interval(r["k"], r["n"]))


def test_lerobot_dataset_with_robotiq85(tmp_path) -> None:
    from zerotouch.datasets import load_lerobot
    from zerotouch.robosuite import RobosuiteProtocol, generate_robosuite_dataset

    # Shorter approach and hold, the protocol's own lift (25 ticks): a 15-tick lift
    # jerks the cube 1.0-1.2 cm in the Robotiq's soft (kp 20) fingers on some CPUs,
    # just past the 1 cm slip limit, while 25 ticks keep it at 0.3-0.8 cm.
    short = RobosuiteProtocol(hold_time=0.5, approach_ticks=30)
    # robosuite's Robotiq85 creeps while held closed: the wrapper says its closure
    # scale is unreliable (README's known gap).
    with pytest.warns(RuntimeWarning, match=r"Robotiq85Gripper: the pads moved .* closure scale is unreliable"):
        root = generate_robosuite_dataset(tmp_path / "ds", {"train": 1}, conditions=["lift"], gripper="Robotiq85Gripper",
                                          image_size=32, protocol=short, progress=False)
    ds = load_lerobot(root)
    assert len(ds.episodes["episode_index"]) == 1
    n = len(ds)
    assert ds.wrench.shape == (n, 6) and ds.gravity.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(ds.gravity, axis=1), 1.0, atol=1e-4)
    assert ds.fz.min() < -1.0  # the pad was squeezed (compression negative)
    assert ds.fz[: int(ds.episodes["closing_start"][0])].max() <= 1e-6  # no force before closing
    images = ds.images()
    assert images.shape[1:] == (32, 32, 3) and images.dtype == np.uint8 and images.std() > 1.0
    assert ds.episode_values("gripper")[0] == "Robotiq85Gripper"
    assert bool(ds.episode_values("success")[0])
    assert ds.episode_values("lifted")[0] > 0.6 * short.lift_height  # off the table, not dragged


@pytest.fixture(scope="module")
def model32(tmp_path_factory):
    from _model_folder import make_model_folder

    return make_model_folder(tmp_path_factory.mktemp("model32"), 32)


def test_learned_reads_only_what_a_robot_has(model32) -> None:
    import zerotouch
    from zerotouch.errors import InvalidInputError
    from zerotouch.robosuite import RobosuiteModelEstimator
    from zerotouch.sim.estimator import PrivilegedFieldError

    est = RobosuiteModelEstimator.load(model32, num_threads=1)
    assert est.image_size == 32
    image = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    obs = {"time": 1.0, "tick": 3, "phase": "closing", "gripper": 0.4, "gravity": np.array([0.0, 0.0, 9.81]),
           "image": image, "fz": -3.0, "wrench": np.zeros(6), "fstar_ref": -1.5, "object_position": np.zeros(3)}
    view = est.view(obs)
    for key in ("fz", "wrench", "fstar_ref", "object_position", "image"):
        with pytest.raises(PrivilegedFieldError):
            view[key]
    np.testing.assert_allclose(view["gravity"], [0.0, 0.0, 1.0], rtol=1e-6)  # m/s^2 -> unit vector
    assert view["gripper"] == 0.4 and np.array_equal(view.wrist_rgb(), image)
    # the same numbers as the ZeroTouch API on the robot's inputs
    direct = zerotouch.ZeroTouch.load(model32 / "encoder", model32 / "decoder.safetensors", num_threads=1,
                                      shortest_edge=32, crop_size=32)
    p = direct.predict(image[None], np.array([[0.4]], np.float32), np.array([[0.0, 0.0, 1.0]], np.float32))
    fz_hat, fstar_hat = est(obs)
    assert fz_hat == pytest.approx(float(p.wrench[0, 2]), abs=1e-5)
    assert fstar_hat == pytest.approx(float(p.fstar[0]), abs=1e-5)
    with pytest.raises(InvalidInputError, match=r"image: expected a \(32, 32, 3\)"):
        est({**obs, "image": np.zeros((64, 64, 3), np.uint8)})


def test_learned_cli_runs_a_model_folder(model32, tmp_path, capsys) -> None:
    from zerotouch.cli import main

    out = tmp_path / "rs"
    code = main(["grasp-bench", "--sim", "robosuite", "--trials", "1", "--conditions", "lift",
                 "--methods", "learned", "--model", str(model32), "--out", str(out), "--no-progress"])
    assert code == 0
    text = capsys.readouterr().out
    assert "learned model (wrist RGB + gripper + gravity)" in text
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert [r["method"] for r in rows] == ["learned"] and rows[0]["fstar_ref"] < 0
    # learned needs a model folder on robosuite (the bundled one is MuJoCo's)
    assert main(["grasp-bench", "--sim", "robosuite", "--trials", "1", "--methods", "learned", "--no-progress"]) == 2
    assert "--model DIR" in capsys.readouterr().err


def test_an_estimator_reading_the_force_fails_the_robosuite_trial(panda, model32) -> None:
    from zerotouch.robosuite import RobosuiteModelEstimator, make_robosuite_method, make_robosuite_trial, run_robosuite_trial
    from zerotouch.robosuite.benchmark import CONDITIONS
    from zerotouch.sim.estimator import PrivilegedFieldError

    def cheat(view):
        return view["fz"], -1.5

    est = RobosuiteModelEstimator(cheat, 32)
    method = make_robosuite_method("learned", fixed_force=-1.5, estimator=est, seed=0, step=0.01)
    with pytest.raises(PrivilegedFieldError):
        run_robosuite_trial(panda, make_robosuite_trial(CONDITIONS["lift"], 0, 0), method)

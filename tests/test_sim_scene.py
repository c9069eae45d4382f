"""The MuJoCo grasp scene: sign conventions, frames and the physics of a grasp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from zerotouch._rendering import ensure_gl_backend
from zerotouch.sim import SIDES, WRIST_CAMERA, GraspEnv, GraspPose, ObjectSpec, get_object

ensure_gl_backend()  # this module renders with mujoco.Renderer directly
import mujoco  # noqa: E402


def _grasped(name: str, *, squeeze: float, lift: float = 0.0) -> GraspEnv:
    """Close on a catalogue object (centred top-down grasp) until a pad pushes
    with ``squeeze`` N, then optionally lift by ``lift`` m and settle."""
    obj = get_object(name)
    env = GraspEnv(obj)
    z = obj.half_height if obj.lying else 2.0 * obj.half_height - 0.03
    s = env.closure_for_gap(2.0 * obj.half_width + 0.01)
    env.reset(GraspPose(position=(0.0, 0.0, z)), closure=s)
    for _ in range(200):
        if env.pad_spring_force("left") >= squeeze:
            break
        s += 0.004
        env.step(s)
    for _ in range(10):
        env.step(s)
    if lift:
        env.set_base_target(env.base_position + [0.0, 0.0, lift])
        for _ in range(60):
            env.step(s)
    return env


def test_compression_is_negative_fz_and_matches_the_pad_spring() -> None:
    env = _grasped("box", squeeze=8.0)
    w = env.pad_wrench("left")
    assert w[2] < -5.0
    # at rest, the contact force balances the pad's spring: k * deflection
    q = env.data.qpos[env.model.jnt_qposadr[env.model.joint("left_pad_joint").id]]
    spring = env.gripper.pad_stiffness * q
    assert abs(-w[2] - spring) < 0.05 * spring
    assert env.fz == pytest.approx(w[2])
    for side in SIDES:
        assert env.pad_normal_force(side) == pytest.approx(-env.pad_wrench(side)[2], rel=1e-6)
        for c in env.pad_contacts(side):
            assert c.force[2] <= 0.0
            assert c.geom == env.object_geom_id


def test_no_contact_no_force() -> None:
    env = GraspEnv(get_object("can"))
    env.reset(GraspPose(position=(0.0, 0.0, 0.09)), closure=0.0)
    env.step(0.0)
    assert np.all(env.pad_wrench("left") == 0.0)
    assert env.pad_contacts("right") == []


def test_lifted_object_weight_is_carried_by_pad_friction() -> None:
    env = _grasped("can", squeeze=12.0, lift=0.05)
    obj = env.obj
    assert env.object_position[2] > obj.half_height + 0.045
    total = np.zeros(3)
    for side in SIDES:
        origin, rot = env.sensor_frame(side)
        total += rot @ env.pad_wrench(side)[:3]
    # the object pushes the pads down with its weight (pad forces are those the
    # object exerts on the pads); normal forces cancel
    assert total[2] == pytest.approx(-obj.mass * 9.81, rel=0.05)
    assert abs(total[1]) < 0.05 * obj.mass * 9.81


@pytest.mark.parametrize(
    ("yaw", "tilt", "roll"), [(0.0, 0.0, 0.0), (0.4, 0.3, 0.0), (-1.1, -0.2, 0.25)]
)
def test_gravity_in_gripper_frame(yaw: float, tilt: float, roll: float) -> None:
    env = GraspEnv(get_object("box"))
    pose = GraspPose(position=(0.0, 0.0, 0.2), yaw=yaw, tilt=tilt, roll=roll)
    env.reset(pose, closure=0.0)
    # independent construction: gripper axes in world from scipy
    r = (
        Rotation.from_euler("z", yaw)
        * Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
        * Rotation.from_euler("y", tilt)
        * Rotation.from_euler("x", roll)
    )
    expected = r.inv().apply([0.0, 0.0, -1.0])
    np.testing.assert_allclose(env.gravity_local(), expected, atol=1e-4)
    np.testing.assert_allclose(pose.gravity_local(), expected, atol=1e-9)
    assert np.linalg.norm(env.gravity_local()) == pytest.approx(1.0)
    if yaw == tilt == roll == 0.0:
        np.testing.assert_allclose(env.gravity_local(), [0.0, 0.0, 1.0], atol=1e-6)


def test_tilted_gravity_has_the_expected_components() -> None:
    # tilt by +30 deg about gripper y: gripper z leans, gravity gains an x part
    pose = GraspPose(tilt=math.radians(30.0))
    g = pose.gravity_local()
    np.testing.assert_allclose(np.abs(g), [0.5, 0.0, math.sqrt(3) / 2], atol=1e-9)


def _pixel(env: GraspEnv, point: np.ndarray, size: int = 64) -> np.ndarray:
    """Pinhole projection of a world point into the wrist image (column, row)."""
    cam = env.model.camera(WRIST_CAMERA)
    rot = env.data.cam_xmat[cam.id].reshape(3, 3)
    q = rot.T @ (point - env.data.cam_xpos[cam.id])
    f = 0.5 * size / math.tan(math.radians(0.5 * float(env.model.cam_fovy[cam.id])))
    return np.array([0.5 * size + f * q[0] / -q[2], 0.5 * size - f * q[1] / -q[2]])


@pytest.mark.parametrize("name", ["box", "can", "bottle", "cup", "tube"])
def test_wrist_camera_sees_both_gauges_slide_apart_by_the_pad_compression(name: str) -> None:
    env = _grasped(name, squeeze=0.0)
    ids = {n: mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, n)
           for n in ("left_pad_gauge", "left_finger_gauge", "right_pad_gauge", "right_finger_gauge")}
    assert min(ids.values()) >= 0
    # visual only: no contacts, no mass
    for i in ids.values():
        assert env.model.geom_contype[i] == env.model.geom_conaffinity[i] == 0
        assert env.model.geom_size[i].min() > 0
    cam = env.model.camera(WRIST_CAMERA)
    view_dir = -env.data.cam_xmat[cam.id].reshape(3, 3)[:, 2]
    assert view_dir @ env.base_rotation()[:, 0] > 0.9  # looks across the fingers, along gripper +x

    def offsets() -> tuple[float, float]:
        px = {n: _pixel(env, env.data.geom_xpos[i]) for n, i in ids.items()}
        for p in px.values():
            assert 0 <= p[0] < 64 and 0 <= p[1] < 64
        return (px["left_pad_gauge"][0] - px["left_finger_gauge"][0],
                px["right_pad_gauge"][0] - px["right_finger_gauge"][0])

    rest = offsets()
    for _ in range(40):
        env.step(1.0)
    squeezed = offsets()
    d = env.pad_spring_force("left") / env.gripper.pad_stiffness
    assert d > 0.005
    # image right is gripper -y, so the left finger is on the image's left. Closing moves each
    # tab inwards while its stem stays on the object: stem minus tab falls on the left and
    # grows on the right, by the compression in pixels (at least 0.3 px per N here)
    shift = (rest[0] - squeezed[0], squeezed[1] - rest[1])
    for s in shift:
        assert s > 0.3 * env.pad_spring_force("left")


def test_stall_force_limits_full_closure() -> None:
    env = _grasped("can", squeeze=1.0)
    for _ in range(80):
        env.step(1.0)
    g = env.gripper
    assert env.pad_spring_force("left") == pytest.approx(g.stall_force, rel=0.1)
    assert env.closure < 1.0


def test_object_spec_validation() -> None:
    with pytest.raises(ValueError, match="mass"):
        ObjectSpec(name="x", shape="box", size=(0.1, 0.1, 0.1), mass=-1.0, friction=0.5)
    with pytest.raises(ValueError, match="size"):
        ObjectSpec(name="x", shape="cylinder", size=(0.1, 0.1, 0.1), mass=1.0, friction=0.5)
    with pytest.raises(ValueError, match="object"):
        get_object("teapot")
    with pytest.raises(ValueError, match="side"):
        GraspEnv(get_object("box")).pad_wrench("middle")

"""The MuJoCo grasp scene: a parallel two-finger gripper on a movable base.

Geometry and frames
-------------------
The **gripper frame** (TCP) is the frame of the body ``gripper``: its origin
is the point midway between the two finger pads, ``+z`` is the approach direction
(from the palm towards the fingertips), ``+y`` points from the centre towards the
*left* finger and ``x = y × z``. A top-down grasp has gripper ``z`` = world ``-z``,
so the gravity direction in the gripper frame is ``(0, 0, +1)``.

The gripper body is welded to a mocap target (the arm); each finger is a slide
joint held by a stiff position servo (a joint equality constraint) with a speed
limit and a stall force, like a parallel-jaw gripper's motor. On its inner
face sits a compliant **pad**: a small body on a slide joint along the pinch axis
with a spring (the tactile gel). The pad contact force is the force/tactile
reference. Each pad carries a sensor site (``left_pad_sensor``,
``right_pad_sensor``) whose ``+z`` axis points out of the pad surface towards the
object, so the object's push on the pad is along ``-z``: **compression is negative
Fz**, the sensor convention of SPEC.md. Moments are taken about the site.

The gripper position is the normalised **closure** ``s`` in ``[0, 1]``: ``0`` is
fully open (pad gap ``GripperSpec.max_gap``), ``1`` is fully closed (gap 0).

A camera ``wrist_cam`` on a bracket of the palm (:data:`WRIST_CAMERA_POS`) looks
across the fingers along gripper ``+x`` (the wrist camera); image right is gripper
``-y`` and image up is gripper ``+z``. Each finger carries a visual-only deflection
gauge (:func:`_gauge_xml`): a stem on the pad and a tab on the finger that slide
apart by the pad's compression, as a camera sees a gel or a finger deflect. A free
camera ``scene_cam`` looks at the table.

API
---
:func:`scene_xml` / :func:`build_scene` make the MJCF / ``mujoco.MjModel`` for one
object. :class:`GraspEnv` wraps model and data with ``reset`` / ``step`` at the
control rate, base motion, and read-outs (pad wrench, Fz, gravity in the gripper
frame, object pose, pad contacts). Everything is headless and CPU-only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from zerotouch.sim.objects import ObjectSpec

if TYPE_CHECKING:
    import mujoco

_MUJOCO: ModuleType | None = None


def _mujoco() -> ModuleType:
    """``mujoco``, imported on first use after the headless backend is chosen.

    MuJoCo fixes its OpenGL backend when it is first imported, so the choice of
    :func:`zerotouch._rendering.ensure_gl_backend` is made before that import
    (and never when this module is merely imported).
    """
    global _MUJOCO
    if _MUJOCO is None:
        from zerotouch._rendering import ensure_gl_backend

        ensure_gl_backend()
        import mujoco

        _MUJOCO = mujoco
    return _MUJOCO


def make_renderer(model: Any, size: int) -> Any:
    """A headless ``mujoco.Renderer`` of ``size`` x ``size`` pixels for ``model``.

    Shadows, reflections and the skybox are off (the wrist-camera images of the
    datasets and of the closed loop are rendered this way).

    Args:
        model: the ``mujoco.MjModel``.
        size: image side, pixels.

    Returns:
        The renderer (call ``close()`` when done).
    """
    mj = _mujoco()
    renderer = mj.Renderer(model, int(size), int(size))
    for f in (mj.mjtRndFlag.mjRND_SHADOW, mj.mjtRndFlag.mjRND_REFLECTION, mj.mjtRndFlag.mjRND_SKYBOX):
        renderer.scene.flags[f] = 0
    return renderer

SIDES = ("left", "right")
"""Finger names; ``left`` is the finger on gripper ``+y`` and carries the force
reference (``GraspEnv.fz``)."""

WRIST_CAMERA = "wrist_cam"
"""Name of the wrist camera in the MJCF (sees both fingers and their gauges)."""

SCENE_CAMERA = "scene_cam"
"""Name of a fixed overview camera."""


@dataclass(frozen=True)
class GripperSpec:
    """Mechanical parameters of the parallel gripper.

    Attributes:
        max_gap: pad-to-pad gap when fully open (closure 0), m.
        pad_half: pad box half-extents (x, thickness, z), m.
        pad_stiffness: pad (gel) spring stiffness along the pinch axis, N/m.
        pad_damping: pad damping, N s/m.
        pad_mass: pad mass, kg.
        pad_travel: maximal pad compression before it bottoms out, m.
        pad_friction: pad surface friction coefficient (objects' own friction
            takes precedence in their contacts).
        finger_speed: maximal speed of each finger, m/s.
        stall_force: the finger servo stops advancing while its pad pushes with at
            least this force, N (motor current limit).
        finger_length: palm-to-pad-centre distance along gripper z, m.
        base_speed: maximal speed of the base (mocap) when moving to a target, m/s.
        finger_mass: mass of each finger link, kg.
        base_mass: mass of the palm, kg (the gripper is gravity-compensated).
    """

    max_gap: float = 0.11
    pad_half: tuple[float, float, float] = (0.012, 0.004, 0.015)
    pad_stiffness: float = 1000.0
    pad_damping: float = 12.0
    pad_mass: float = 0.02
    pad_travel: float = 0.035
    pad_friction: float = 1.0
    finger_speed: float = 0.06
    stall_force: float = 30.0
    finger_length: float = 0.065
    base_speed: float = 0.10
    finger_mass: float = 0.10
    base_mass: float = 0.8


@dataclass(frozen=True)
class GraspPose:
    """A gripper (TCP) pose in the world.

    The orientation is a top-down approach (gripper z = world -z, gripper x =
    world x) rotated by ``yaw`` about world z, then by ``tilt`` about the gripper y
    axis (the pinch axis stays horizontal; the approach leans in the gripper x-z
    plane) and by ``roll`` about the gripper x axis (the pinch axis tilts):
    ``R = Rz(yaw) @ R_top_down @ Ry(tilt) @ Rx(roll)``.

    Attributes:
        position: TCP position in world, m.
        yaw: rotation about world z, rad.
        tilt: rotation about gripper y, rad.
        roll: rotation about gripper x, rad.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.1)
    yaw: float = 0.0
    tilt: float = 0.0
    roll: float = 0.0

    def rotation(self) -> np.ndarray:
        """The 3x3 rotation matrix gripper -> world (columns: gripper axes in world)."""
        top_down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        return _rot_z(self.yaw) @ top_down @ _rot_y(self.tilt) @ _rot_x(self.roll)

    def quat(self) -> np.ndarray:
        """The orientation as a MuJoCo quaternion (w, x, y, z)."""
        q = np.zeros(4)
        _mujoco().mju_mat2Quat(q, self.rotation().reshape(-1))
        return q

    def gravity_local(self) -> np.ndarray:
        """Unit gravity direction (3,) in this pose's gripper frame: ``R^T (0, 0, -1)``."""
        return self.rotation().T @ np.array([0.0, 0.0, -1.0])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _fmt(values: Any) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def _object_xml(obj: ObjectSpec) -> str:
    if obj.shape == "box":
        geom_type, size, euler = "box", obj.size, (0.0, 0.0, 0.0)
    else:
        geom_type, size = "cylinder", obj.size
        euler = (0.0, 90.0, 0.0) if obj.lying else (0.0, 0.0, 0.0)
    z = obj.half_height
    return f"""
    <body name="object" pos="0 0 {z:.6g}">
      <freejoint name="object_free"/>
      <geom name="object_geom" type="{geom_type}" size="{_fmt(size)}" euler="{_fmt(euler)}"
            mass="{obj.mass:.6g}" rgba="{_fmt(obj.rgba)}" priority="1" condim="4"
            friction="{obj.friction:.6g} {obj.torsional_friction:.6g} 0.0001"
            solref="{_fmt(obj.solref)}" solimp="{_fmt(obj.solimp)}"/>
    </body>"""


WRIST_CAMERA_POS = (-0.10, 0.0, -0.045)
"""Position of the wrist camera in the gripper frame, m: on a bracket 10 cm out along
gripper ``-x``, level with the deflection gauges (above any object's top), so that it
sees both fingers, their gauges and the object between them."""

WRIST_CAMERA_TARGET = (0.0, 0.0, -0.03)
"""The point of the gripper frame the wrist camera looks at, m."""

WRIST_FOVY = 62.0
"""Field of view of the wrist camera, degrees (square images)."""

GAUGE_HEIGHT = 0.035
"""Height of a finger's deflection gauge above the pad (towards the palm), m."""


def _wrist_camera_pose() -> tuple[str, str]:
    """MJCF ``pos`` and ``xyaxes`` of the wrist camera: image right is gripper ``-y``."""
    pos = np.asarray(WRIST_CAMERA_POS)
    forward = np.asarray(WRIST_CAMERA_TARGET) - pos
    forward /= np.linalg.norm(forward)
    right = np.array([0.0, -1.0, 0.0])
    up = np.cross(-forward, right)
    return _fmt(pos), _fmt(np.concatenate([right, up]))


def _gauge_xml(side: str, g: GripperSpec) -> tuple[str, str]:
    """The visual-only deflection gauge of one finger: ``(pad stem, finger tab)``.

    A white stem rises from the back of the pad towards the palm, above any object's
    top; a red tab on the finger sits just above the stem's top, aligned with it at rest. The
    two carry no contacts and no mass. When the pad spring compresses by ``d``
    (``|Fz| / pad_stiffness``), the stem moves ``d`` outwards relative to the tab, so
    the wrist camera sees the pad's deflection, as a camera sees a real gel or
    finger deflect.
    """
    sign = 1.0 if side == "left" else -1.0
    hx, pt, hz = g.pad_half
    y = sign * (2.0 * pt + 0.003)
    stem_half = (hx, 0.003, 0.5 * GAUGE_HEIGHT)
    tab_half = (hx, 0.003, 0.004)
    common = 'contype="0" conaffinity="0" mass="0" group="1"'
    stem = (f'\n          <geom name="{side}_pad_gauge" type="box" size="{_fmt(stem_half)}" '
            f'pos="0 {y:.6g} {-hz - stem_half[2]:.6g}" rgba="0.95 0.95 0.95 1" {common}/>')
    tab = (f'\n        <geom name="{side}_finger_gauge" type="box" size="{_fmt(tab_half)}" '
           f'pos="0 {y:.6g} {-hz - GAUGE_HEIGHT - tab_half[2]:.6g}" rgba="0.9 0.15 0.1 1" {common}/>')
    return stem, tab


def _finger_xml(side: str, g: GripperSpec) -> str:
    sign = 1.0 if side == "left" else -1.0
    pt = g.pad_half[1]
    link_half = (0.010, 0.005, g.finger_length / 2.0)
    # In the finger frame (aligned with the gripper frame), the undeflected pad
    # surface is at y = 0 and the pad extends outwards (sign * y). The finger
    # slides inwards (-sign * y) from the fully open position.
    pad_y = sign * pt
    link_y = sign * (2.0 * pt + g.pad_travel + link_half[1])
    link_z = -g.finger_length / 2.0 + g.pad_half[2]
    open_y = sign * g.max_gap / 2.0
    # The sensor site's +z points out of the pad surface towards the object (-sign y).
    sensor_xyaxes = "1 0 0 0 0 1" if side == "left" else "-1 0 0 0 0 1"
    pad_gauge, finger_gauge = _gauge_xml(side, g)
    return f"""
      <body name="{side}_finger" pos="0 {open_y:.6g} 0" gravcomp="1">
        <joint name="{side}_finger_joint" type="slide" axis="0 {-sign:.0f} 0"
               range="-0.001 {g.max_gap / 2.0 + 0.001:.6g}" damping="1"/>
        <geom name="{side}_link" type="box" size="{_fmt(link_half)}" mass="{g.finger_mass:.6g}"
              pos="0 {link_y:.6g} {link_z:.6g}" rgba="0.3 0.3 0.35 1" contype="2" conaffinity="1"/>
        <body name="{side}_pad" gravcomp="1">
          <joint name="{side}_pad_joint" type="slide" axis="0 {sign:.0f} 0"
                 range="-0.001 {g.pad_travel:.6g}" stiffness="{g.pad_stiffness:.6g}"
                 damping="{g.pad_damping:.6g}" springref="0"/>
          <geom name="{side}_pad_geom" type="box" size="{_fmt(g.pad_half)}" pos="0 {pad_y:.6g} 0"
                mass="{g.pad_mass:.6g}" rgba="0.15 0.15 0.15 1" condim="4"
                friction="{g.pad_friction:.6g} 0.004 0.0001" contype="2" conaffinity="1"/>
          <site name="{side}_pad_sensor" pos="0 0 0" xyaxes="{sensor_xyaxes}" size="0.003"/>{pad_gauge}
        </body>{finger_gauge}
      </body>"""


_SERVO_SOLREF = "0.004 1"
_SERVO_SOLIMP = "0.99 0.999 0.0005 0.5 2"


def scene_xml(
    obj: ObjectSpec,
    *,
    gripper: GripperSpec | None = None,
    timestep: float = 0.002,
) -> str:
    """The MJCF text of the grasp scene with ``obj`` on the table.

    The gripper is a dynamic body welded to the mocap body ``gripper_target``
    (so that its motion has real velocities and friction can carry the object);
    each finger is a slide joint held at its servo set-point by a joint equality
    constraint whose set-point :class:`GraspEnv` updates every physics step.

    Args:
        obj: the object to place at the world origin, resting on the table.
        gripper: gripper parameters (default :class:`GripperSpec`).
        timestep: physics timestep, s.

    Returns:
        The MJCF document as a string.
    """
    g = gripper or GripperSpec()
    palm_half = (0.025, g.max_gap / 2.0 + 0.03, 0.010)
    cam_pos, cam_axes = _wrist_camera_pose()
    return f"""<mujoco model="zerotouch_grasp">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{timestep:.6g}" integrator="implicitfast" cone="elliptic" impratio="10" noslip_iterations="4"
          gravity="0 0 -9.81"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <camera name="{SCENE_CAMERA}" pos="0.45 -0.45 0.35" xyaxes="0.707 0.707 0 -0.3 0.3 0.9"/>
    <geom name="table" type="plane" size="0.5 0.5 0.02" rgba="0.85 0.85 0.8 1"
          friction="0.5 0.005 0.0001" contype="1" conaffinity="3"/>
    <body name="gripper_target" mocap="true"/>
    <body name="gripper" gravcomp="1">
      <freejoint name="gripper_free"/>
      <site name="tcp" size="0.004" rgba="1 0 0 1"/>
      <geom name="palm" type="box" size="{_fmt(palm_half)}" mass="{g.base_mass:.6g}"
            pos="0 0 {-g.finger_length - palm_half[2]:.6g}" rgba="0.25 0.25 0.3 1"
            contype="2" conaffinity="1"/>
      <camera name="{WRIST_CAMERA}" pos="{cam_pos}" xyaxes="{cam_axes}" fovy="{WRIST_FOVY:.6g}"/>
      <site name="{WRIST_CAMERA}" pos="{cam_pos}" size="0.003"/>{_finger_xml("left", g)}{_finger_xml("right", g)}
    </body>{_object_xml(obj)}
  </worldbody>
  <equality>
    <weld name="base_servo" body1="gripper" body2="gripper_target" relpose="0 0 0 1 0 0 0"
          solref="{_SERVO_SOLREF}" solimp="{_SERVO_SOLIMP}"/>
    <joint name="left_servo" joint1="left_finger_joint" polycoef="0 0 0 0 0"
           solref="{_SERVO_SOLREF}" solimp="{_SERVO_SOLIMP}"/>
    <joint name="right_servo" joint1="right_finger_joint" polycoef="0 0 0 0 0"
           solref="{_SERVO_SOLREF}" solimp="{_SERVO_SOLIMP}"/>
  </equality>
</mujoco>
"""


def build_scene(
    obj: ObjectSpec,
    *,
    gripper: GripperSpec | None = None,
    timestep: float = 0.002,
) -> mujoco.MjModel:
    """Compile the grasp scene for ``obj`` (see :func:`scene_xml`).

    Args:
        obj: the object on the table.
        gripper: gripper parameters (default :class:`GripperSpec`).
        timestep: physics timestep, s.

    Returns:
        The compiled ``mujoco.MjModel``.
    """
    return _mujoco().MjModel.from_xml_string(scene_xml(obj, gripper=gripper, timestep=timestep))


@dataclass
class ContactPoint:
    """One contact on a finger pad, expressed in that pad's sensor frame.

    Attributes:
        position: contact point (3,), m, in the sensor frame (z along the outward
            pad normal; the pad surface is at z = 0).
        force: force (3,) the object exerts on the pad, N, sensor frame
            (compression: negative z).
        geom: the MuJoCo geom id of the other body's geom (the object, usually).
    """

    position: np.ndarray
    force: np.ndarray
    geom: int


@dataclass
class _Ids:
    target_mocap: int
    base_body: int
    base_qpos: int
    finger_qpos: dict[str, int]
    servo_eq: dict[str, int]
    pad_geom: dict[str, int]
    pad_qpos: dict[str, int]
    sensor_site: dict[str, int]
    object_body: int
    object_geom: int
    object_qpos: int


@dataclass
class GraspEnv:
    """A headless grasp environment: one object, one gripper, control-rate steps.

    Typical use::

        env = GraspEnv(get_object("can"))
        env.reset(GraspPose(position=(0, 0, 0.1)), closure=0.2)
        env.set_base_target(env.base_position - [0, 0, 0.05])
        for _ in range(50):
            obs = env.step(0.2)          # gripper command (closure in [0, 1])
        print(env.fz, env.gravity_local())

    Each :meth:`step` runs ``substeps`` physics steps (``timestep`` s each) with the
    command held, the base set-point moving towards its target at
    ``GripperSpec.base_speed`` and the finger set-point towards the command at
    ``GripperSpec.finger_speed`` (it stops advancing while a pad pushes with
    ``stall_force``: the motor's current limit).

    Attributes:
        obj: the object in the scene.
        gripper: gripper parameters.
        timestep: physics timestep, s.
        control_hz: control rate, Hz (``substeps = round(1 / (timestep * control_hz))``).
        model: the ``mujoco.MjModel`` (for rendering pass it to :func:`make_renderer`
            and render camera :data:`WRIST_CAMERA`).
        data: the ``mujoco.MjData``.
    """

    obj: ObjectSpec
    gripper: GripperSpec = field(default_factory=GripperSpec)
    timestep: float = 0.002
    control_hz: float = 50.0
    model: mujoco.MjModel = field(init=False, repr=False)
    data: mujoco.MjData = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (0.0 < self.timestep <= 0.01):
            raise ValueError(f"timestep: expected in (0, 0.01] s, found {self.timestep!r}")
        if not (1.0 <= self.control_hz <= 1.0 / self.timestep):
            raise ValueError(
                f"control_hz: expected in [1, {1.0 / self.timestep:g}] Hz, "
                f"found {self.control_hz!r}"
            )
        self.model = build_scene(self.obj, gripper=self.gripper, timestep=self.timestep)
        self.data = _mujoco().MjData(self.model)
        m = self.model

        def oid(kind: mujoco.mjtObj, name: str) -> int:
            i = int(_mujoco().mj_name2id(m, kind, name))
            if i < 0:  # pragma: no cover - the MJCF is generated above
                raise RuntimeError(f"scene is missing {name}")
            return i

        body, geom, site, joint, eq = (
            _mujoco().mjtObj.mjOBJ_BODY,
            _mujoco().mjtObj.mjOBJ_GEOM,
            _mujoco().mjtObj.mjOBJ_SITE,
            _mujoco().mjtObj.mjOBJ_JOINT,
            _mujoco().mjtObj.mjOBJ_EQUALITY,
        )
        self._ids = _Ids(
            target_mocap=int(m.body_mocapid[oid(body, "gripper_target")]),
            base_body=oid(body, "gripper"),
            base_qpos=int(m.jnt_qposadr[oid(joint, "gripper_free")]),
            finger_qpos={s: int(m.jnt_qposadr[oid(joint, f"{s}_finger_joint")]) for s in SIDES},
            servo_eq={s: oid(eq, f"{s}_servo") for s in SIDES},
            pad_geom={s: oid(geom, f"{s}_pad_geom") for s in SIDES},
            pad_qpos={s: int(m.jnt_qposadr[oid(joint, f"{s}_pad_joint")]) for s in SIDES},
            sensor_site={s: oid(site, f"{s}_pad_sensor") for s in SIDES},
            object_body=oid(body, "object"),
            object_geom=oid(geom, "object_geom"),
            object_qpos=int(m.jnt_qposadr[oid(joint, "object_free")]),
        )
        self._pad_geoms = np.array([self._ids.pad_geom[s] for s in SIDES])
        self.substeps = max(1, int(round(1.0 / (self.timestep * self.control_hz))))
        self._closure = 0.0
        self._command = 0.0
        self._target_pos = np.zeros(3)
        self._target_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._peak = np.zeros(2)
        self._force_buf = np.zeros(6)
        self.reset(GraspPose())

    # ------------------------------------------------------------------ control

    def reset(
        self, pose: GraspPose, *, closure: float = 0.0, settle: float = 0.05
    ) -> dict[str, Any]:
        """Put the object at rest on the table and the gripper at ``pose``.

        Args:
            pose: initial TCP pose (also the base target until changed).
            closure: initial gripper closure in [0, 1] (0 = open).
            settle: seconds of physics run with the gripper still, so that the
                object rests on the table.

        Returns:
            The observation dict (see :meth:`observation`).
        """
        m, d = self.model, self.data
        _mujoco().mj_resetData(m, d)
        self._closure = self._command = float(np.clip(closure, 0.0, 1.0))
        self._target_pos = np.asarray(pose.position, dtype=float).reshape(3).copy()
        self._target_quat = pose.quat()
        d.mocap_pos[self._ids.target_mocap] = self._target_pos
        d.mocap_quat[self._ids.target_mocap] = self._target_quat
        a = self._ids.base_qpos
        d.qpos[a : a + 3] = self._target_pos
        d.qpos[a + 3 : a + 7] = self._target_quat
        self._set_finger_setpoint()
        for s in SIDES:
            d.qpos[self._ids.finger_qpos[s]] = self._finger_travel()
        _mujoco().mj_forward(m, d)
        for _ in range(int(round(settle / self.timestep))):
            _mujoco().mj_step(m, d)
        self._peak[:] = 0.0
        return self.observation()

    def set_base_target(self, position: Any, quat: Any | None = None) -> None:
        """Move the base (TCP) towards ``position`` at ``GripperSpec.base_speed``.

        Args:
            position: target TCP position (3,), m, world frame.
            quat: target orientation (w, x, y, z); ``None`` keeps the current one.
                Orientation changes are applied at once (use small changes).
        """
        self._target_pos = np.asarray(position, dtype=float).reshape(3).copy()
        if quat is not None:
            q = np.asarray(quat, dtype=float).reshape(4)
            self._target_quat = q / np.linalg.norm(q)

    @property
    def base_target(self) -> np.ndarray:
        """The current base (TCP) target position (3,), m."""
        return self._target_pos.copy()

    def step(self, gripper_command: float) -> dict[str, Any]:
        """Advance one control tick with the gripper commanded to ``gripper_command``.

        Args:
            gripper_command: commanded closure in [0, 1] (clamped; non-finite
                values keep the previous command).

        Returns:
            The observation dict after the tick (see :meth:`observation`).
        """
        cmd = float(gripper_command)
        if math.isfinite(cmd):
            self._command = min(max(cmd, 0.0), 1.0)
        m, d, g = self.model, self.data, self.gripper
        ds_max = 2.0 * g.finger_speed * self.timestep / g.max_gap
        dp_max = g.base_speed * self.timestep
        k_target = self._ids.target_mocap
        pad_q = [self._ids.pad_qpos[s] for s in SIDES]
        for _ in range(self.substeps):
            tp = d.mocap_pos[k_target]
            delta = self._target_pos - tp
            dist = float(np.linalg.norm(delta))
            if dist > 0.0:
                d.mocap_pos[k_target] = tp + delta * min(1.0, dp_max / dist)
            d.mocap_quat[k_target] = self._target_quat
            err = self._command - self._closure
            if err > 0.0 and g.pad_stiffness * max(d.qpos[pad_q[0]], d.qpos[pad_q[1]]) >= (
                g.stall_force
            ):
                err = 0.0
            self._closure += min(max(err, -ds_max), ds_max)
            self._set_finger_setpoint()
            _mujoco().mj_step(m, d)
            np.maximum(self._peak, self._pad_normal_forces(), out=self._peak)
        return self.observation()

    def _finger_travel(self) -> float:
        return 0.5 * self.gripper.max_gap * self._closure

    def _set_finger_setpoint(self) -> None:
        q = self._finger_travel()
        for s in SIDES:
            self.model.eq_data[self._ids.servo_eq[s], 0] = q

    def _pad_normal_forces(self) -> np.ndarray:
        """Normal contact force on (left, right) pad, N (>= 0), from the solver."""
        d = self.data
        out = np.zeros(2)
        if d.ncon == 0:
            return out
        geoms = d.contact.geom
        adr = d.contact.efc_address
        for j, pad in enumerate(self._pad_geoms):
            hit = ((geoms[:, 0] == pad) | (geoms[:, 1] == pad)) & (adr >= 0)
            if hit.any():
                out[j] = float(d.efc_force[adr[hit]].sum())
        return out

    # ---------------------------------------------------------------- read-outs

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return float(self.data.time)

    @property
    def closure(self) -> float:
        """Measured gripper closure in [0, 1] (the servo's encoder: its set-point,
        which the stiff servo tracks)."""
        return float(self._closure)

    @property
    def command(self) -> float:
        """Current gripper command (closure in [0, 1])."""
        return float(self._command)

    @property
    def base_position(self) -> np.ndarray:
        """TCP position (3,), m, world frame."""
        return np.array(self.data.xpos[self._ids.base_body])

    @property
    def base_quat(self) -> np.ndarray:
        """TCP orientation (w, x, y, z)."""
        return np.array(self.data.xquat[self._ids.base_body])

    def base_rotation(self) -> np.ndarray:
        """TCP rotation matrix (3, 3), gripper -> world."""
        return np.array(self.data.xmat[self._ids.base_body]).reshape(3, 3)

    def gravity_local(self) -> np.ndarray:
        """Unit gravity direction (3,) in the gripper (TCP) frame."""
        g = np.asarray(self.model.opt.gravity, dtype=float)
        return self.base_rotation().T @ (g / np.linalg.norm(g))

    @property
    def object_position(self) -> np.ndarray:
        """Object centre of mass frame origin (3,), m, world frame."""
        return np.array(self.data.xpos[self._ids.object_body])

    @property
    def object_quat(self) -> np.ndarray:
        """Object orientation (w, x, y, z)."""
        return np.array(self.data.xquat[self._ids.object_body])

    def object_in_gripper(self) -> np.ndarray:
        """Object position (3,) in the gripper (TCP) frame, m."""
        return self.base_rotation().T @ (self.object_position - self.base_position)

    @property
    def pad_geom_ids(self) -> dict[str, int]:
        """MuJoCo geom id of each finger pad (``{"left": .., "right": ..}``)."""
        return dict(self._ids.pad_geom)

    @property
    def object_geom_id(self) -> int:
        """MuJoCo geom id of the object."""
        return self._ids.object_geom

    def sensor_frame(self, side: str = "left") -> tuple[np.ndarray, np.ndarray]:
        """The pad sensor site's world position (3,) and rotation (3, 3) (site -> world)."""
        k = self._ids.sensor_site[_side(side)]
        return np.array(self.data.site_xpos[k]), np.array(self.data.site_xmat[k]).reshape(3, 3)

    def pad_spring_force(self, side: str) -> float:
        """Pad spring force (N, >= 0 when compressed): what the finger motor feels."""
        q = float(self.data.qpos[self._ids.pad_qpos[_side(side)]])
        return self.gripper.pad_stiffness * max(q, 0.0)

    def pad_contacts(self, side: str = "left") -> list[ContactPoint]:
        """All current contacts on one pad, in that pad's sensor frame.

        Args:
            side: ``"left"`` or ``"right"``.

        Returns:
            A list of :class:`ContactPoint` (empty without contact).
        """
        pad = self._ids.pad_geom[_side(side)]
        origin, rot = self.sensor_frame(side)
        out = []
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            if c.geom1 != pad and c.geom2 != pad:
                continue
            _mujoco().mj_contactForce(self.model, d, i, self._force_buf)
            frame = np.asarray(c.frame).reshape(3, 3)
            f_world = frame.T @ self._force_buf[:3]
            # mj_contactForce is the force geom1 exerts on geom2 along the normal
            # (geom1 -> geom2); flip it when the pad is geom1.
            other = c.geom2 if c.geom1 == pad else c.geom1
            if c.geom1 == pad:
                f_world = -f_world
            out.append(
                ContactPoint(
                    position=rot.T @ (np.asarray(c.pos) - origin),
                    force=rot.T @ f_world,
                    geom=int(other),
                )
            )
        return out

    def pad_wrench(self, side: str = "left") -> np.ndarray:
        """The contact wrench on a pad, sensor frame: ``Fx, Fy, Fz, Mx, My, Mz``.

        Forces in N (compression: negative Fz), moments in N m about the sensor
        site. Torsional contact torques are included.

        Args:
            side: ``"left"`` (the reference sensor) or ``"right"``.

        Returns:
            (6,) float64 array.
        """
        w = np.zeros(6)
        for c in self.pad_contacts(side):
            w[:3] += c.force
            w[3:] += np.cross(c.position, c.force)
        return w

    def pad_normal_force(self, side: str = "left") -> float:
        """Total contact normal force on a pad, N (>= 0)."""
        return float(self._pad_normal_forces()[SIDES.index(_side(side))])

    @property
    def fz(self) -> float:
        """The force reference: ``Fz`` of the left pad, N (compression negative)."""
        return float(self.pad_wrench("left")[2])

    def peak_compression(self) -> float:
        """Largest pad normal force seen at any physics step since :meth:`reset`, N."""
        return float(self._peak.max())

    def observation(self) -> dict[str, Any]:
        """The current observation.

        Returns:
            A dict with ``time`` (s), ``gripper`` (measured closure),
            ``gripper_command``, ``gravity`` ((3,) unit vector, gripper frame),
            ``wrench`` ((6,) left-pad wrench, sensor frame), ``fz`` (N),
            ``base_position`` ((3,) m), ``base_quat`` ((4,)), ``object_position``
            ((3,) m).
        """
        wrench = self.pad_wrench("left")
        return {
            "time": self.time,
            "gripper": self.closure,
            "gripper_command": self.command,
            "gravity": self.gravity_local(),
            "wrench": wrench,
            "fz": float(wrench[2]),
            "base_position": self.base_position,
            "base_quat": self.base_quat,
            "object_position": self.object_position,
        }

    def closure_for_gap(self, gap: float) -> float:
        """The closure at which the (undeflected) pads are ``gap`` m apart."""
        return float(np.clip(1.0 - gap / self.gripper.max_gap, 0.0, 1.0))


def _side(side: str) -> str:
    if side not in SIDES:
        raise ValueError(f"side: expected 'left' or 'right', found {side!r}")
    return side

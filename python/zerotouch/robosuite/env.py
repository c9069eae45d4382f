"""robosuite's Lift with a ZeroTouch observation and an absolute gripper command.

:func:`make_env` builds robosuite's ``Lift`` task with a cube of chosen size, mass,
friction and fragility (:class:`CubeSpec`), headless (the OpenGL backend is chosen
by :func:`zerotouch._rendering.ensure_gl_backend` before robosuite is imported),
with images the right way up (``macros.IMAGE_CONVENTION = "opencv"``), shadows, reflections and skybox off
and a small eye-in-hand camera. :class:`ZeroTouchWrapper` turns it into what
ZeroTouch needs:

- ``image``: the wrist (eye-in-hand) RGB image, (H, W, 3) uint8, upright;
- ``gripper``: the measured closure in [0, 1] (0 = fully open, 1 = fully closed,
  calibrated per gripper from the pad-centre distance), ``gripper_width`` (m);
- ``gravity``: gravity in the gripper frame, ``R.T @ (0, 0, -9.81)`` with ``R`` from
  ``robot0_eef_quat_site`` (xyzw; the TCP site, not the hand body, which is rotated
  90 degrees about z), m/s^2;
- ``wrench``: the contact wrench on the left fingertip pad in the **pad frame**
  (origin at the pad centre, ``+z`` from the left pad towards the right pad, i.e.
  out of the pad surface towards the object, ``+x`` the approach axis), from
  ``mj_contactForce`` over the pad's contacts: the object's push on the pad is
  along ``-z``, so **compression is negative Fz** (SPEC's sensor convention).
  Never the wrist F/T sensor (``ee_force``), which barely sees a squeeze.

:meth:`ZeroTouchWrapper.step` applies the controller's absolute closure command by
setting ``gripper.current_action`` (robosuite's own gripper action only moves the
target by a fixed fraction per tick, by its sign) and sends a zero gripper action.
Panda and Robotiq85 grippers are supported (any gripper whose model names
``left_fingerpad`` / ``right_fingerpad`` geoms works the same way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["CUBES", "CubeSpec", "ZeroTouchWrapper", "make_env", "EYE_IN_HAND", "TABLE_TOP"]

EYE_IN_HAND = "robot0_eye_in_hand"
"""The wrist camera of robosuite's single-arm robots."""

TABLE_TOP = 0.8
"""Height of the Lift table's surface, m."""

GRAVITY = 9.81


@dataclass(frozen=True)
class CubeSpec:
    """The object of a trial: a cube on the Lift table.

    Attributes:
        half_size: half the edge length, m.
        mass: kg.
        friction: sliding friction coefficient (it takes precedence over the pads').
        compression_limit: pad normal force above which the object counts as
            damaged, N (the fragility limit).
        rgba: colour.
    """

    half_size: float = 0.021
    mass: float = 0.074
    friction: float = 1.0
    compression_limit: float = 40.0
    rgba: tuple[float, float, float, float] = (0.8, 0.1, 0.1, 1.0)


CUBES = {
    "lift": CubeSpec(),
    "heavy": CubeSpec(mass=0.6, friction=0.8, rgba=(0.2, 0.2, 0.8, 1.0)),
    "large": CubeSpec(half_size=0.03, mass=0.25, friction=0.8, rgba=(0.1, 0.6, 0.2, 1.0)),
    "slippery": CubeSpec(mass=0.2, friction=0.35, rgba=(0.9, 0.9, 0.9, 1.0)),
    "fragile": CubeSpec(mass=0.06, friction=0.8, compression_limit=6.0, rgba=(0.9, 0.7, 0.1, 1.0)),
}
"""The cubes of the robosuite benchmark: robosuite's Lift cube, and cubes that
vary mass, size, friction and the fragility limit."""

_LIFT: Any = None


def _lift_class() -> Any:
    """robosuite's Lift with a :class:`CubeSpec` cube (robosuite imported here, once)."""
    global _LIFT
    if _LIFT is not None:
        return _LIFT
    from zerotouch._rendering import ensure_gl_backend

    ensure_gl_backend()
    from robosuite import macros

    macros.IMAGE_CONVENTION = "opencv"  # images the right way up
    from robosuite.environments.manipulation.lift import Lift
    from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
    from robosuite.models.arenas import TableArena
    from robosuite.models.objects import BoxObject
    from robosuite.models.tasks import ManipulationTask
    from robosuite.utils.placement_samplers import UniformRandomSampler

    class ZeroTouchLift(Lift):  # type: ignore[misc,valid-type]
        """Lift with the cube of a :class:`CubeSpec`, placed at the table centre."""

        def __init__(self, *args: Any, cube: CubeSpec = CubeSpec(), **kwargs: Any) -> None:
            self.cube_spec = cube
            super().__init__(*args, **kwargs)

        def _load_model(self) -> None:
            ManipulationEnv._load_model(self)
            xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
            self.robots[0].robot_model.set_base_xpos(xpos)
            arena = TableArena(table_full_size=self.table_full_size, table_friction=self.table_friction, table_offset=self.table_offset)
            arena.set_origin([0, 0, 0])
            c = self.cube_spec
            h = float(c.half_size)
            self.cube = BoxObject(
                name="cube", size=[h, h, h], density=float(c.mass) / (8.0 * h**3),
                friction=[float(c.friction), 0.005, 0.0001], rgba=list(c.rgba),
            )
            self.placement_initializer = UniformRandomSampler(
                name="ObjectSampler", mujoco_objects=self.cube, x_range=[0.0, 0.0], y_range=[0.0, 0.0],
                rotation=0.0, ensure_object_boundary_in_range=False, ensure_valid_placement=True,
                reference_pos=self.table_offset, z_offset=0.002,
            )
            self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=self.cube)

        def _setup_references(self) -> None:
            super()._setup_references()
            m = self.sim.model
            self.cube_geom_ids = [m.geom_name2id(g) for g in self.cube.contact_geoms]
            raw = m._model
            raw.geom_priority[self.cube_geom_ids] = 1  # the cube's friction, not the pads'
            raw.light_castshadow[:] = 0  # no shadows: ~3.5x cheaper wrist images

    _LIFT = ZeroTouchLift
    return _LIFT


def make_env(
    robot: str = "Panda",
    *,
    gripper: str | None = None,
    cube: CubeSpec = CubeSpec(),
    camera: bool = True,
    image_size: int = 64,
    control_freq: int = 20,
    **kwargs: Any,
) -> Any:
    """robosuite's Lift with a :class:`CubeSpec` cube, headless.

    Args:
        robot: robosuite robot (``Panda``, ``Sawyer``, ``UR5e``, ...).
        gripper: gripper type (``PandaGripper``, ``Robotiq85Gripper``, ...); None:
            the robot's default.
        cube: the object.
        camera: render the eye-in-hand camera (``robot0_eye_in_hand``).
        image_size: camera image side, pixels.
        control_freq: control rate, Hz.
        **kwargs: passed to robosuite's ``Lift`` (e.g. ``controller_configs``).

    Returns:
        The robosuite environment (wrap it in :class:`ZeroTouchWrapper`).
    """
    from zerotouch.errors import InvalidInputError

    if isinstance(image_size, bool) or not isinstance(image_size, int) or not 8 <= image_size <= 1024:
        raise InvalidInputError(f"image_size: expected an integer in [8, 1024], found {image_size!r}")
    if isinstance(control_freq, bool) or not isinstance(control_freq, int) or not 1 <= control_freq <= 500:
        raise InvalidInputError(f"control_freq: expected an integer in [1, 500], found {control_freq!r}")
    options: dict[str, Any] = {
        "robots": robot,
        "gripper_types": gripper if gripper is not None else "default",
        "has_renderer": False,
        "has_offscreen_renderer": camera,
        "use_camera_obs": camera,
        "camera_names": EYE_IN_HAND,
        "camera_heights": image_size,
        "camera_widths": image_size,
        "control_freq": control_freq,
        "horizon": 1_000_000,
        "ignore_done": True,
        "hard_reset": False,
        "reward_shaping": False,
        "initialization_noise": None,
        "cube": cube,
    }
    options.update(kwargs)
    return _lift_class()(**options)


def _quat_xyzw_to_matrix(q: NDArray[np.float64]) -> NDArray[np.float64]:
    x, y, z, w = (float(v) for v in np.asarray(q, np.float64) / np.linalg.norm(q))
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _action_limits(gripper: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The gripper's ``current_action`` when fully open and fully closed.

    Found by driving its own ``format_action`` with -1 (open) and +1 (close) until
    it saturates, so the gripper's sign conventions are its own.
    """
    saved = np.array(gripper.current_action, copy=True)
    out = []
    try:
        for sign in (-1.0, 1.0):
            gripper.current_action = np.zeros(gripper.dof)
            for _ in range(64):
                a = np.array(gripper.format_action(np.full(gripper.dof, sign)), np.float64)
            out.append(a)
    finally:
        gripper.current_action = saved
    return out[0], out[1]


_WIDTHS: dict[tuple[str, str], tuple[float, float, float]] = {}

_SETTLE_CHECK_TICKS = 40
"""Control ticks the calibration holds the gripper closed after reading the closed width."""

_SETTLE_TOLERANCE = 1e-3
"""Largest pad movement over those ticks for a settled closure scale, m."""


class ZeroTouchWrapper:
    """The ZeroTouch observation and absolute gripper command for a robosuite env.

    Args:
        env: a robosuite single-arm environment (e.g. from :func:`make_env`).
        camera: the wrist camera (its image is in the observation when the env
            renders it).
        pad: the reference pad, ``"left"`` or ``"right"``.

    The closure scale (0 open, 1 closed) is calibrated once per robot and
    gripper type by opening and closing the gripper in free space (the env is
    reset afterwards). A gripper whose pads still move by more than 1 mm while
    held closed for 2 s after that (robosuite's Robotiq85) gets a
    ``RuntimeWarning``: its closure scale is unreliable.
    """

    def __init__(self, env: Any, *, camera: str = EYE_IN_HAND, pad: str = "left") -> None:
        from zerotouch.errors import InvalidInputError

        if pad not in ("left", "right"):
            raise InvalidInputError(f"pad: expected 'left' or 'right', found {pad!r}")
        import mujoco  # robosuite is imported, so the backend was chosen already

        self._mj = mujoco
        self.env = env
        self.robot = env.robots[0]
        self.arm = self.robot.arms[0]
        self.gripper = self.robot.gripper[self.arm]
        self.pad = pad
        self.other = "right" if pad == "left" else "left"
        geoms = self.gripper.important_geoms
        if f"{pad}_fingerpad" not in geoms or not geoms[f"{pad}_fingerpad"]:
            raise InvalidInputError(f"env: expected a gripper with fingerpad geoms, found {type(self.gripper).__name__}")
        m = env.sim.model
        self._pad_geoms = {s: [m.geom_name2id(g) for g in geoms[f"{s}_fingerpad"]] for s in ("left", "right")}
        self._eef_site = self.robot.eef_site_id[self.arm]
        self.camera = camera if getattr(env, "use_camera_obs", False) and camera in env.camera_names else None
        self._open_action, self._closed_action = _action_limits(self.gripper)
        self._buf = np.zeros(6)
        self.command = 0.0
        self.peak_compression = 0.0
        key = (type(self.robot.robot_model).__name__, type(self.gripper).__name__)
        if key not in _WIDTHS:
            _WIDTHS[key] = self._calibrate()
        self.open_width, self.closed_width, drift = _WIDTHS[key]
        if drift > _SETTLE_TOLERANCE:
            import warnings

            warnings.warn(
                f"{key[1]}: the pads moved {drift * 1e3:.1f} mm in the {_SETTLE_CHECK_TICKS} control ticks "
                f"after the closed calibration (expected at most {_SETTLE_TOLERANCE * 1e3:.0f} mm): its closure "
                "scale is unreliable, and force-based closing may reach the closed end before any force "
                "(README, robosuite: Robotiq85)",
                RuntimeWarning,
                stacklevel=2,
            )
        self._last: dict[str, Any] = {}

    # -- commands ---------------------------------------------------------------------
    def _set_command(self, closure: float) -> None:
        c = float(closure)
        if not math.isfinite(c):
            c = self.command
        self.command = c
        self.gripper.current_action = self._open_action + c * (self._closed_action - self._open_action)

    def closure_for_width(self, width: float) -> float:
        """The closure at which the pads' inner faces are ``width`` m apart."""
        return (self.open_width - (width + self.closed_width)) / (self.open_width - self.closed_width)

    def _calibrate(self) -> tuple[float, float, float]:
        """Open and closed pad-centre distances, and how far the pads still moved
        while held closed afterwards, m."""
        image = f"{self.camera}_image" if self.camera else None
        if image:  # no rendering while calibrating
            self.env.modify_observable(image, "enabled", False)
        try:
            self.env.reset()
            widths = []
            for c in (0.0, 1.0):
                for _ in range(20):
                    self.step(None, c)
                widths.append(self.gripper_width())
            # Held closed for 2 s more: a gripper whose pads still move has no
            # reliable closure scale (robosuite's Robotiq85 creeps several mm).
            for _ in range(_SETTLE_CHECK_TICKS):
                self.step(None, 1.0)
            drift = abs(self.gripper_width() - widths[1])
        finally:
            if image:
                self.env.modify_observable(image, "enabled", True)
        self.env.reset()
        return widths[0], widths[1], drift

    def _fast_rendering(self) -> None:
        """Shadows, reflections and the skybox off in robosuite's offscreen scene (~2.5x faster)."""
        ctx = getattr(self.env.sim, "_render_context_offscreen", None)
        scn = getattr(ctx, "scn", None)
        if scn is not None:
            flags = self._mj.mjtRndFlag
            for f in (flags.mjRND_SHADOW, flags.mjRND_REFLECTION, flags.mjRND_SKYBOX):
                scn.flags[f] = 0

    def reset(self, *, cube_xy: tuple[float, float] = (0.0, 0.0), mass: float | None = None, friction: float | None = None, closure: float = 0.0) -> dict[str, Any]:
        """Reset the env, place the cube and set its physics; return the observation.

        Args:
            cube_xy: cube centre offset from the table centre, m.
            mass: cube mass, kg (None: the env's cube).
            friction: cube friction (None: the env's cube).
            closure: initial gripper command.
        """
        env = self.env
        rs_obs = env.reset()
        self._fast_rendering()
        sim = env.sim
        cube = getattr(env, "cube", None)
        spec = getattr(env, "cube_spec", None)
        if cube is not None and spec is not None:
            raw = sim.model._model
            body = env.cube_body_id
            m0 = float(raw.body_mass[body])
            if mass is not None and mass > 0:
                raw.body_inertia[body] *= float(mass) / m0
                raw.body_mass[body] = float(mass)
            if friction is not None and friction > 0:
                raw.geom_friction[env.cube_geom_ids, 0] = float(friction)
            pose = np.array([cube_xy[0], cube_xy[1], TABLE_TOP + spec.half_size + 0.001, 1.0, 0.0, 0.0, 0.0])
            sim.data.set_joint_qpos(cube.joints[0], pose)
            sim.forward()
            rs_obs = env._get_observations(force_update=True)
        self._set_command(closure)
        self.peak_compression = 0.0
        return self.observation(rs_obs)

    def step(self, arm_delta: Any, closure: float) -> dict[str, Any]:
        """One control tick: an OSC position delta for the arm and an absolute closure.

        Args:
            arm_delta: (3,) end-effector position action in robosuite's OSC units
                ([-1, 1] per axis; None or zeros holds), orientation held.
            closure: gripper command in [0, 1] (0 open, 1 closed).

        Returns:
            The ZeroTouch observation (see :meth:`observation`).
        """
        self._set_command(closure)
        arm = np.zeros(6)
        if arm_delta is not None:
            arm[:3] = np.clip(np.asarray(arm_delta, np.float64), -1.0, 1.0)
        action = self.robot.create_action_vector({self.arm: arm, f"{self.arm}_gripper": np.zeros(self.gripper.dof)})
        rs_obs, _, _, _ = self.env.step(action)
        return self.observation(rs_obs)

    # -- read-outs --------------------------------------------------------------------
    def _pad_center(self, side: str) -> NDArray[np.float64]:
        return np.asarray(self.env.sim.data.geom_xpos[self._pad_geoms[side]], np.float64).mean(axis=0)

    def pad_frame(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The reference pad's frame: origin (3,) and rotation (3, 3) (pad -> world)."""
        o, other = self._pad_center(self.pad), self._pad_center(self.other)
        z = other - o
        z /= max(float(np.linalg.norm(z)), 1e-12)
        a = np.asarray(self.env.sim.data.site_xmat[self._eef_site], np.float64).reshape(3, 3)[:, 2]
        x = a - float(a @ z) * z
        x /= max(float(np.linalg.norm(x)), 1e-12)
        return o, np.column_stack([x, np.cross(z, x), z])

    def gripper_width(self) -> float:
        """Distance between the two pad centres, m."""
        return float(np.linalg.norm(self._pad_center(self.other) - self._pad_center(self.pad)))

    def closure(self) -> float:
        """The measured closure: 0 fully open, 1 fully closed (calibrated)."""
        w = self.gripper_width()
        if not hasattr(self, "open_width"):
            return math.nan
        return (self.open_width - w) / (self.open_width - self.closed_width)

    def pad_contacts(self) -> list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
        """The reference pad's contacts in the pad frame: ``(position, force, torque)``.

        ``force`` is what the other body exerts on the pad (compression: ``-z``),
        ``torque`` the contact's torsional/rolling torque on the pad (both (3,)).
        """
        sim = self.env.sim
        raw_m, raw_d = sim.model._model, sim.data._data
        pads = set(self._pad_geoms[self.pad])
        o, rot = self.pad_frame()
        out = []
        for i in range(raw_d.ncon):
            c = raw_d.contact[i]
            on1, on2 = c.geom1 in pads, c.geom2 in pads
            if on1 == on2:
                continue
            self._mj.mj_contactForce(raw_m, raw_d, i, self._buf)
            frame = np.asarray(c.frame).reshape(3, 3)
            f = frame.T @ self._buf[:3]  # force of geom1 on geom2 (normal: geom1 -> geom2), world
            t = frame.T @ self._buf[3:]
            if on1:  # the pad is geom1: it receives the opposite
                f, t = -f, -t
            out.append((rot.T @ (np.asarray(c.pos, np.float64) - o), rot.T @ f, rot.T @ t))
        return out

    def pad_wrench(self) -> NDArray[np.float64]:
        """Contact wrench on the reference pad, pad frame: ``Fx Fy Fz Mx My Mz``.

        N and N m about the pad centre; compression is negative ``Fz``.
        """
        w = np.zeros(6)
        for r, f, t in self.pad_contacts():
            w[:3] += f
            w[3:] += t + np.cross(r, f)
        return w

    def gravity(self, quat_xyzw: Any | None = None) -> NDArray[np.float64]:
        """Gravity in the gripper (TCP site) frame, ``R.T @ (0, 0, -9.81)``, m/s^2."""
        r: NDArray[np.float64]
        if quat_xyzw is None:
            r = np.asarray(self.env.sim.data.site_xmat[self._eef_site], np.float64).reshape(3, 3)
        else:
            r = _quat_xyzw_to_matrix(np.asarray(quat_xyzw, np.float64))
        return r.T @ np.array([0.0, 0.0, -GRAVITY])

    def observation(self, rs_obs: dict[str, Any]) -> dict[str, Any]:
        """The ZeroTouch observation from a robosuite observation dict.

        Keys: ``time`` (s), ``image`` ((H, W, 3) uint8 or None), ``gripper``
        (closure), ``gripper_width`` (m), ``gripper_command``, ``gravity`` ((3,)
        m/s^2, gripper frame), ``wrench`` ((6,) pad frame), ``fz`` (N),
        ``eef_pos`` ((3,) m), ``object_position`` ((3,) m, privileged) and
        ``robosuite`` (the raw observation).
        """
        pf = "robot0_"
        wrench = self.pad_wrench()
        self.peak_compression = max(self.peak_compression, -float(wrench[2]))
        image = rs_obs.get(f"{self.camera}_image") if self.camera else None
        return {
            "time": float(self.env.sim.data.time),
            "image": None if image is None else np.ascontiguousarray(image, dtype=np.uint8),
            "gripper": self.closure(),
            "gripper_width": self.gripper_width(),
            "gripper_command": self.command,
            "gravity": self.gravity(rs_obs.get(f"{pf}eef_quat_site")),
            "wrench": wrench,
            "fz": float(wrench[2]),
            "eef_pos": np.asarray(rs_obs.get(f"{pf}eef_pos", self.env.sim.data.site_xpos[self._eef_site]), np.float64),
            "object_position": np.asarray(rs_obs["cube_pos"], np.float64) if "cube_pos" in rs_obs else None,
            "robosuite": rs_obs,
        }

"""The learned closed-loop estimator: wrist camera -> frozen encoder -> Rust decoder.

:class:`DecoderEstimator` is the ``estimator(obs) -> (fz_hat, fstar_hat)`` of the
``estimator`` method (:mod:`zerotouch.sim.methods`) for a trained
:class:`zerotouch.ContactDecoder`: it renders the trial environment's wrist
camera, encodes the image and runs the decoder on (tokens, closure, gravity). It
reads no privileged field of the observation.

The ``learned`` method of the benchmark is :class:`ModelEstimator` (a model folder
run in Rust by :class:`zerotouch.ZeroTouch`) behind :class:`RestrictedEstimator`,
which hands it a :class:`RobotObservation` -- the wrist image, the gripper position,
gravity in the gripper frame and the phase -- and raises
:class:`PrivilegedFieldError` on any other field.
"""

from __future__ import annotations

import atexit
import json
import os
import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from zerotouch._core import ContactDecoder

__all__ = [
    "ROBOT_FIELDS",
    "DecoderEstimator",
    "ImageEncoder",
    "ModelEstimator",
    "PrivilegedFieldError",
    "RestrictedEstimator",
    "RobotObservation",
    "default_model_dir",
    "load_model_dir",
]


class ImageEncoder(Protocol):
    """A frozen image encoder: (H, W, 3) uint8 image -> (T, D) visual tokens."""

    def __call__(self, images: Any) -> NDArray[Any]: ...


class DecoderEstimator:
    """Closed-loop estimator for :mod:`zerotouch.sim`: wrist camera -> ``(F̂z, F̂*)``.

    Args:
        decoder: a loaded :class:`zerotouch.ContactDecoder`.
        encoder: the frozen encoder the decoder was trained with (e.g.
            :class:`zerotouch.encoders.PatchEncoder`).
        image_size: rendered image side (pixels), as in the training data.
    """

    def __init__(self, decoder: ContactDecoder, encoder: ImageEncoder, image_size: int = 64) -> None:
        self.decoder = decoder
        self.encoder = encoder
        self.image_size = int(image_size)
        self._env: Any = None
        self._renderer: Any = None

    def reset(self, trial: Any) -> None:
        """Drop the renderer of the previous trial's environment."""
        self.close()

    def close(self) -> None:
        """Release the renderer."""
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._env = None

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """Return ``(fz_hat, fstar_hat)`` in N for one observation."""
        from zerotouch.sim.scene import WRIST_CAMERA, make_renderer

        env = obs["env"]
        if env is not self._env:
            self.close()
            self._renderer = make_renderer(env.model, self.image_size)
            self._env = env
        self._renderer.update_scene(env.data, camera=WRIST_CAMERA)
        tokens = np.asarray(self.encoder(self._renderer.render()), np.float32)[None]
        p = self.decoder.predict(tokens, np.array([obs["gripper"]], np.float32), np.asarray(obs["gravity"], np.float32)[None])
        return float(p.wrench[0, 2]), float(p.fstar[0])


# ----------------------------------------------------------------- the learned method

ROBOT_FIELDS = ("time", "tick", "phase", "gripper", "gravity")
"""The observation fields a robot has, the only ones :class:`RobotObservation`
exposes (plus the wrist image through :meth:`RobotObservation.wrist_rgb`)."""


class PrivilegedFieldError(PermissionError):
    """An estimator asked a :class:`RobotObservation` for simulator ground truth."""


_CAMERAS: weakref.WeakSet[_WristCamera] = weakref.WeakSet()
_AT_EXIT = False


def _close_cameras() -> None:
    """Exit handler: close every open wrist renderer.

    Another library's exit handler may run first and terminate the EGL display
    that all of the process's contexts share (robosuite's EGL context registers
    ``eglTerminate`` when it first renders, after this handler). The contexts go
    with the display, so a renderer that can no longer close is forgotten instead:
    nothing is left for its finalizers to free at interpreter shutdown.
    """
    for camera in list(_CAMERAS):
        try:
            camera.close()
        except Exception:
            camera.forget()


class _WristCamera:
    """Renders the wrist camera of the current trial's environment (one renderer per
    environment, reused for every tick of the trial). Open renderers are closed at
    exit, before the GL library terminates its display (the handler is registered
    after the first renderer exists, so it runs before MuJoCo's)."""

    __slots__ = ("_env", "_renderer", "size", "__weakref__")

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self._env: Any = None
        self._renderer: Any = None

    def render(self, env: Any) -> NDArray[np.uint8]:
        from zerotouch.sim.scene import WRIST_CAMERA, make_renderer

        global _AT_EXIT
        if env is not self._env:
            self.close()
            self._renderer = make_renderer(env.model, self.size)
            self._env = env
            _CAMERAS.add(self)
            if not _AT_EXIT:
                atexit.register(_close_cameras)
                _AT_EXIT = True
        self._renderer.update_scene(env.data, camera=WRIST_CAMERA)
        return np.asarray(self._renderer.render())

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._env = None

    def forget(self) -> None:
        """Drop the renderer without freeing its GL resources (their display is
        gone), so that neither ``mujoco.Renderer.__del__`` nor its GL context's
        finalizer tries again."""
        renderer, self._renderer, self._env = self._renderer, None, None
        if renderer is None:
            return
        gl = getattr(renderer, "_gl_context", None)
        if gl is not None and hasattr(gl, "_context"):
            gl._context = None
        renderer._gl_context = None
        renderer._mjr_context = None


class RobotObservation:
    """What a real robot has at one control tick, and nothing else.

    ``obs["gripper"]`` (measured closure), ``obs["gravity"]`` ((3,) unit gravity in
    the gripper frame), ``obs["phase"]``, ``obs["tick"]``, ``obs["time"]`` and
    :meth:`wrist_rgb`, the rendered wrist-camera image. Any other key (``fz``,
    ``wrench``, ``fstar_ref``, ``object_position``, ``env``, ``appearance``,
    ``condition``, ...) raises :class:`PrivilegedFieldError`; the view holds no
    reference to the simulator's observation dict, only copies of the allowed
    values and a closure that renders the camera.
    """

    __slots__ = ("_values", "_render")
    _values: dict[str, Any]
    _render: Any

    def __init__(self, values: dict[str, Any], render: Any) -> None:
        object.__setattr__(self, "_values", values)
        object.__setattr__(self, "_render", render)

    @classmethod
    def of(cls, obs: dict[str, Any], render: Any, *, gravity_scale: float = 1.0) -> RobotObservation:
        """The view of a full observation: copies of its :data:`ROBOT_FIELDS`, with
        ``gravity`` divided by ``gravity_scale`` (9.81 for an observation in m/s^2),
        and ``render()`` as :meth:`wrist_rgb`."""
        values = {
            "time": float(obs["time"]),
            "tick": int(obs["tick"]),
            "phase": str(obs["phase"]),
            "gripper": float(obs["gripper"]),
            "gravity": (np.asarray(obs["gravity"], np.float64) / gravity_scale).astype(np.float32),
        }
        return cls(values, render)

    def __getitem__(self, key: str) -> Any:
        if key not in ROBOT_FIELDS:
            raise PrivilegedFieldError(
                f"obs[{key!r}]: expected one of {list(ROBOT_FIELDS)} (what a robot has), "
                f"found a privileged or unknown field"
            )
        return self._values[key]

    def get(self, key: str, default: Any = None) -> Any:
        """``obs[key]`` (privileged keys raise, whatever the default)."""
        return self[key]

    def __contains__(self, key: object) -> bool:
        return key in ROBOT_FIELDS

    def keys(self) -> tuple[str, ...]:
        """The allowed field names."""
        return ROBOT_FIELDS

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("RobotObservation is read-only")

    def wrist_rgb(self) -> NDArray[np.uint8]:
        """The wrist-camera image now, ``(S, S, 3)`` uint8 (S = the model's image size)."""
        image: NDArray[np.uint8] = self._render()
        return image


class RestrictedEstimator:
    """Runs an estimator on :class:`RobotObservation` views of the trial's observations.

    The benchmark's ``learned`` method wraps its model estimator in this: the model
    gets the wrist image, the gripper position and gravity, never the force, the
    reference F* or the object's pose. ``reset(trial)`` is not forwarded with the
    trial (its object has the hidden mass): the inner estimator's ``reset()`` is
    called without arguments.

    Args:
        inner: ``inner(view) -> (fz_hat, fstar_hat)``.
        image_size: side of the rendered wrist image, pixels.
    """

    def __init__(self, inner: Any, image_size: int) -> None:
        self.inner = inner
        self._camera = _WristCamera(image_size)

    def reset(self, trial: Any) -> None:
        """Start a new trial (the renderer follows the new environment)."""
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset()

    def close(self) -> None:
        """Release the renderer."""
        self._camera.close()

    def view(self, obs: dict[str, Any]) -> RobotObservation:
        """The restricted view of one full observation."""
        env = obs["env"]
        camera = self._camera
        return RobotObservation.of(obs, lambda: camera.render(env))

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """``inner(view(obs))``."""
        fz_hat, fstar_hat = self.inner(self.view(obs))
        return float(fz_hat), float(fstar_hat)


class ModelEstimator:
    """A model folder's encoder and decoder on the wrist image (Rust, :class:`zerotouch.ZeroTouch`).

    ``(F̂z, F̂*) = model(wrist RGB, gripper, gravity)``: ``F̂z`` is the predicted
    wrench's ``Fz``, ``F̂*`` the predicted F*, both in N. It reads a
    :class:`RobotObservation` (see :class:`RestrictedEstimator`).

    Args:
        model: a loaded :class:`zerotouch.ZeroTouch`.
        image_size: the rendered image side the encoder was trained on.
        fstar_scale: the grip safety factor a controller driven by it applies to
            the latched F̂* (a model folder's ``controller.json``; 1: none).
    """

    def __init__(self, model: Any, image_size: int, *, fstar_scale: float = 1.0) -> None:
        self.model = model
        self.image_size = int(image_size)
        self.fstar_scale = float(fstar_scale)
        self.calls = 0

    def reset(self) -> None:
        """Nothing to reset (one frame per prediction)."""

    def __call__(self, obs: RobotObservation) -> tuple[float, float]:
        """Predict ``(fz_hat, fstar_hat)`` in N from one restricted observation."""
        image = obs.wrist_rgb()[None]
        gripper = np.array([[obs["gripper"]]], np.float32)
        gravity = np.asarray(obs["gravity"], np.float32)[None]
        p = self.model.predict(image, gripper, gravity)
        self.calls += 1
        return float(p.wrench[0, 2]), float(p.fstar[0])


def default_model_dir() -> Path:
    """The bundled model folder (``zerotouch.data.bundled_model_dir()``).

    Raises:
        FileNotFoundError: the installed package has no bundled model folder.
    """
    import zerotouch.data as data

    fn = getattr(data, "bundled_model_dir", None)
    path = Path(fn()) if callable(fn) else None
    if path is None or not (path / "decoder.safetensors").is_file():
        raise FileNotFoundError(
            "model: the bundled model folder is not installed (zerotouch.data.bundled_model_dir); "
            "pass --model DIR, a folder with encoder/config.json, encoder/model.safetensors "
            "and decoder.safetensors"
        )
    return path


def load_model_dir(path: str | os.PathLike[str] | None = None, *, num_threads: int | None = None) -> ModelEstimator:
    """Load a model folder (``encoder/`` + ``decoder.safetensors``) as a :class:`ModelEstimator`.

    Args:
        path: the folder (default :func:`default_model_dir`).
        num_threads: Rust threads of the encoder and decoder (default: theirs).

    Returns:
        The estimator; its image size is the encoder's ``config.json`` ``image_size``,
        its ``fstar_scale`` the folder's (:func:`zerotouch.control.folder_fstar_scale`).

    Raises:
        FileNotFoundError: a file is missing (the message names it).
        ValueError: ``config.json`` has no valid ``image_size``, or
            ``controller.json`` no valid ``fstar_scale``.
    """
    import zerotouch
    from zerotouch.control import folder_fstar_scale

    root = default_model_dir() if path is None else Path(path)
    config_path = root / "encoder" / "config.json"
    for f in (config_path, root / "encoder" / "model.safetensors", root / "decoder.safetensors"):
        if not f.is_file():
            raise FileNotFoundError(f"model: expected {f} in the model folder {root}, found no such file")
    size = json.loads(config_path.read_text()).get("image_size")
    if isinstance(size, bool) or not isinstance(size, int) or not 8 <= size <= 1024:
        raise ValueError(f"model: expected an integer image_size in [8, 1024] in {config_path}, found {size!r}")
    model = zerotouch.ZeroTouch.load(
        root / "encoder",
        root / "decoder.safetensors",
        num_threads=num_threads,
        shortest_edge=size,
        crop_size=size,
    )
    return ModelEstimator(model, size, fstar_scale=folder_fstar_scale(root))

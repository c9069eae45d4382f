"""Headless OpenGL for MuJoCo rendering, chosen by zerotouch itself.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and then uses
GLFW (which needs a display) unless told otherwise. :func:`ensure_gl_backend` is
therefore called by zerotouch right before it first imports ``mujoco`` (or
``robosuite``) in a code path that may render -- never when a zerotouch module is
merely imported:

- ``MUJOCO_GL`` set: respected as it is (nothing is probed or changed);
- a display (``DISPLAY`` or ``WAYLAND_DISPLAY``): MuJoCo's default (GLFW) is left;
- otherwise EGL, then OSMesa, each tried in a short-lived subprocess that creates
  a tiny offscreen context (so a broken driver cannot abort this process); the
  first that works is written to ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM``. The
  result is cached for the process, and child processes inherit the variables.
  Neither working raises :class:`HeadlessRenderingError` naming the apt packages.

When ``mujoco`` was already imported before a backend was chosen (it then picked
GLFW, which cannot work without a display), the chosen backend's context class is
installed as ``mujoco.GLContext`` -- the one ``mujoco.Renderer`` creates -- and a
``RuntimeWarning`` says so; if that is not possible (PyOpenGL already bound to
another platform) a :class:`HeadlessRenderingError` says to set ``MUJOCO_GL``
before importing ``mujoco``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

from zerotouch.errors import ZeroTouchError

__all__ = ["APT_PACKAGES", "HEADLESS_BACKENDS", "HeadlessRenderingError", "ensure_gl_backend"]

HEADLESS_BACKENDS = ("egl", "osmesa")
"""Headless backends in the order they are tried."""

APT_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}
"""Debian/Ubuntu packages that provide each headless backend."""

_PROBE_TIMEOUT = 60.0
_PROBE = """
import os, sys
os.environ["MUJOCO_GL"] = sys.argv[1]
os.environ["PYOPENGL_PLATFORM"] = sys.argv[1]
import mujoco
ctx = mujoco.GLContext(8, 8)
ctx.make_current()
ctx.free()
"""

_chosen: str | None = None
_probed: dict[str, str] = {}


class HeadlessRenderingError(ZeroTouchError, RuntimeError):
    """No headless OpenGL backend works for MuJoCo (or it cannot be chosen any more)."""


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _probe(backend: str) -> str:
    """``""`` when ``backend`` creates an offscreen context, else the failure text."""
    if backend not in _probed:
        env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
        try:
            r = subprocess.run(
                [sys.executable, "-c", _PROBE, backend],
                env=env,
                capture_output=True,
                text=True,
                timeout=_PROBE_TIMEOUT,
            )
        except (OSError, subprocess.TimeoutExpired) as e:
            _probed[backend] = f"{type(e).__name__}: {e}"
        else:
            lines = (r.stderr or r.stdout).strip().splitlines()
            _probed[backend] = "" if r.returncode == 0 else (lines[-1] if lines else f"exit code {r.returncode}")
    return _probed[backend]


def _imported_backend() -> str | None:
    """The backend the already imported ``mujoco`` renders with, or ``None``."""
    gl = sys.modules.get("mujoco.rendering.classic.gl_context")
    if gl is None:
        return None
    cls = getattr(gl, "GLContext", None)
    module = getattr(cls, "__module__", "") or ""
    for name in ("egl", "osmesa", "glfw", "cgl"):
        if f"mujoco.{name}" in module:
            return name
    return module or None


def _install_into_imported_mujoco(backend: str) -> None:
    import importlib

    try:
        context = importlib.import_module(f"mujoco.{backend}").GLContext
    except Exception as e:  # PyOpenGL bound to another platform, missing library, ...
        raise HeadlessRenderingError(
            f"mujoco was imported before a headless OpenGL backend was chosen and cannot switch to "
            f"{backend!r} now ({type(e).__name__}: {e}); set MUJOCO_GL={backend} (or call "
            "zerotouch._rendering.ensure_gl_backend()) before importing mujoco"
        ) from e
    import mujoco

    gl = sys.modules["mujoco.rendering.classic.gl_context"]
    gl.GLContext = context  # type: ignore[attr-defined]
    mujoco.GLContext = context  # type: ignore[attr-defined,misc]
    warnings.warn(
        f"mujoco was imported before a rendering backend was chosen and there is no display; "
        f"zerotouch switched mujoco.Renderer to {backend!r}. Set MUJOCO_GL={backend} before "
        "importing mujoco to avoid this.",
        RuntimeWarning,
        stacklevel=3,
    )


def ensure_gl_backend() -> str:
    """Make sure MuJoCo will render headless when it has to; return the backend.

    Call it right before the first ``import mujoco`` (or ``import robosuite``) of a
    code path that renders. See the module docstring for the rules.

    Returns:
        The backend name: the value of ``MUJOCO_GL`` (lower case), ``"glfw"`` when a
        display is present, or the chosen ``"egl"`` / ``"osmesa"``.

    Raises:
        HeadlessRenderingError: neither EGL nor OSMesa works (the message names
            the apt packages to install), or ``mujoco`` was imported earlier and
            cannot be switched to the chosen backend.
    """
    global _chosen
    preset = os.environ.get("MUJOCO_GL", "").strip().lower()
    if preset:
        return preset
    if _has_display():
        return "glfw"
    if _chosen is None:
        errors = []
        for backend in HEADLESS_BACKENDS:
            failure = _probe(backend)
            if not failure:
                _chosen = backend
                break
            errors.append(f"{backend}: {failure}")
        else:
            raise HeadlessRenderingError(
                "no headless OpenGL backend for MuJoCo rendering works here (no DISPLAY, MUJOCO_GL unset; "
                + "; ".join(errors)
                + "). Install EGL (apt-get install "
                + APT_PACKAGES["egl"]
                + ") or OSMesa (apt-get install "
                + APT_PACKAGES["osmesa"]
                + "), or set MUJOCO_GL yourself."
            )
    imported = _imported_backend()
    os.environ["MUJOCO_GL"] = _chosen
    if os.environ.get("PYOPENGL_PLATFORM", "").strip().lower() in ("", _chosen):
        os.environ["PYOPENGL_PLATFORM"] = _chosen
    if imported is not None and imported != _chosen:
        _install_into_imported_mujoco(_chosen)
    return _chosen

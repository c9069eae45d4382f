"""zerotouch chooses a headless OpenGL backend itself, only when it renders."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from zerotouch import _rendering
from zerotouch._rendering import HeadlessRenderingError, ensure_gl_backend

_RENDER_VARS = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")


def _headless_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in _RENDER_VARS}


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], env=_headless_env(), capture_output=True, text=True, timeout=240)


@pytest.fixture
def fresh(monkeypatch):
    """No display, no MUJOCO_GL, nothing chosen or probed yet, mujoco not imported."""
    for k in _RENDER_VARS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setattr(_rendering, "_chosen", None)
    monkeypatch.setattr(_rendering, "_probed", {})
    monkeypatch.setattr(_rendering, "_imported_backend", lambda: None)
    return monkeypatch


def _probes(results: dict[str, str], calls: list[str]):
    def probe(backend: str) -> str:
        calls.append(backend)
        return results[backend]

    return probe


def test_importing_zerotouch_modules_leaves_the_environment_alone() -> None:
    code = """
import json, os, sys
before = dict(os.environ)
import zerotouch, zerotouch.sim, zerotouch.sim.scene, zerotouch.sim.benchmark, zerotouch.sim.methods
import zerotouch.sim.protocol, zerotouch.sim.estimator, zerotouch.sim.reference, zerotouch.pipeline
import zerotouch.training, zerotouch.cli, zerotouch.plotting, zerotouch.report, zerotouch._rendering
import zerotouch.datasets, zerotouch.datasets.generator
import zerotouch.robosuite, zerotouch.robosuite.env, zerotouch.robosuite.benchmark, zerotouch.robosuite.data
print(json.dumps({"changed": sorted(k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k)),
                  "mujoco": "mujoco" in sys.modules, "robosuite": "robosuite" in sys.modules}))
"""
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"changed": [], "mujoco": False, "robosuite": False}


def test_preset_backend_is_respected_without_probing(fresh) -> None:
    calls: list[str] = []
    fresh.setattr(_rendering, "_probe", _probes({}, calls))
    fresh.setenv("MUJOCO_GL", "OSMesa")
    assert ensure_gl_backend() == "osmesa"
    assert os.environ["MUJOCO_GL"] == "OSMesa" and "PYOPENGL_PLATFORM" not in os.environ
    assert calls == []


@pytest.mark.parametrize("var", ["DISPLAY", "WAYLAND_DISPLAY"])
def test_a_display_keeps_mujocos_default(fresh, var) -> None:
    calls: list[str] = []
    fresh.setattr(_rendering, "_probe", _probes({}, calls))
    fresh.setenv(var, ":0")
    assert ensure_gl_backend() == "glfw"
    assert "MUJOCO_GL" not in os.environ and "PYOPENGL_PLATFORM" not in os.environ
    assert calls == []


def test_egl_first_then_cached(fresh) -> None:
    calls: list[str] = []
    fresh.setattr(_rendering, "_probe", _probes({"egl": "", "osmesa": ""}, calls))
    assert ensure_gl_backend() == "egl"
    assert (os.environ["MUJOCO_GL"], os.environ["PYOPENGL_PLATFORM"]) == ("egl", "egl")
    fresh.delenv("MUJOCO_GL")
    assert ensure_gl_backend() == "egl"
    assert calls == ["egl"]


def test_osmesa_when_egl_fails(fresh) -> None:
    calls: list[str] = []
    fresh.setattr(_rendering, "_probe", _probes({"egl": "no EGL device", "osmesa": ""}, calls))
    assert ensure_gl_backend() == "osmesa"
    assert (os.environ["MUJOCO_GL"], os.environ["PYOPENGL_PLATFORM"]) == ("osmesa", "osmesa")
    assert calls == ["egl", "osmesa"]


def test_clear_error_naming_apt_packages_when_nothing_works(fresh) -> None:
    calls: list[str] = []
    fresh.setattr(_rendering, "_probe", _probes({"egl": "libEGL missing", "osmesa": "libOSMesa missing"}, calls))
    with pytest.raises(HeadlessRenderingError) as e:
        ensure_gl_backend()
    msg = str(e.value)
    assert "libegl1 libegl-mesa0 libgl1-mesa-dri" in msg and "libosmesa6" in msg
    assert "libEGL missing" in msg and "libOSMesa missing" in msg
    assert "MUJOCO_GL" not in os.environ and "PYOPENGL_PLATFORM" not in os.environ
    assert isinstance(e.value, RuntimeError)


def test_a_foreign_pyopengl_platform_is_not_overwritten(fresh) -> None:
    fresh.setattr(_rendering, "_probe", _probes({"egl": "", "osmesa": ""}, []))
    fresh.setenv("PYOPENGL_PLATFORM", "glx")
    assert ensure_gl_backend() == "egl"
    assert os.environ["PYOPENGL_PLATFORM"] == "glx"


def test_the_real_probe_finds_a_working_backend_here() -> None:
    # The machine has EGL and OSMesa installed (README's quick-start apt line).
    saved = dict(_rendering._probed)
    _rendering._probed.clear()
    try:
        assert _rendering._probe("egl") == ""
        assert _rendering._probe("no-such-backend") != ""
    finally:
        _rendering._probed.clear()
        _rendering._probed.update(saved)


def test_rendering_works_headless_without_any_variable() -> None:
    # The defect of the issue: no MUJOCO_GL, no display -> GLFW failed. Also when
    # mujoco was imported first (it then bound GLFW): switched, with a warning.
    code = """
import os, sys, warnings
first = sys.argv[1] == "mujoco-first"
if first:
    import mujoco
import numpy as np
from zerotouch.sim.objects import get_object
from zerotouch.sim.scene import GraspEnv, GraspPose, WRIST_CAMERA, make_renderer
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    env = GraspEnv(get_object("box"))
    env.reset(GraspPose(position=(0.0, 0.0, 0.1)))
    r = make_renderer(env.model, 16)
r.update_scene(env.data, camera=WRIST_CAMERA)
img = r.render()
r.close()
print(os.environ["MUJOCO_GL"], img.shape, int(img.max() > 0), sum("switched" in str(x.message) for x in w))
"""
    for mode, warned in (("plain", "0"), ("mujoco-first", "1")):
        r = subprocess.run([sys.executable, "-c", code, mode], env=_headless_env(), capture_output=True, text=True, timeout=240)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == ["egl", "(16,", "16,", "3)", "1", warned]


def test_wrist_cameras_exit_quietly_after_another_library_terminates_egl() -> None:
    # robosuite's EGL context registers eglTerminate on the shared display when it
    # first renders, so at exit it runs before zerotouch's handler: the wrist
    # renderers must not print "Exception ignored" tracebacks then.
    code = """
import atexit
from zerotouch.sim.estimator import _WristCamera
from zerotouch.sim.objects import get_object
from zerotouch.sim.scene import GraspEnv, GraspPose
envs = [GraspEnv(get_object("box")) for _ in range(2)]
cameras = [_WristCamera(16) for _ in envs]
for env, camera in zip(envs, cameras):
    env.reset(GraspPose(position=(0.0, 0.0, 0.1)))
    assert camera.render(env).shape == (16, 16, 3)
import mujoco.egl
atexit.register(mujoco.egl.EGL.eglTerminate, mujoco.egl.EGL_DISPLAY)  # as robosuite does, later
print("rendered")
"""
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["rendered"]
    assert "Exception ignored" not in r.stderr and "Traceback" not in r.stderr, r.stderr

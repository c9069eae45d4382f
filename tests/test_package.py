"""Package-level contract: version, error hierarchy, typed stubs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import zerotouch


def test_version_matches_distribution() -> None:
    from importlib.metadata import version

    assert zerotouch.__version__ == version("zerotouch")


def test_error_hierarchy() -> None:
    assert issubclass(zerotouch.CheckpointError, zerotouch.ZeroTouchError)
    assert issubclass(zerotouch.InvalidInputError, zerotouch.ZeroTouchError)
    assert issubclass(zerotouch.InvalidInputError, ValueError)
    assert issubclass(zerotouch.CheckpointNotFoundError, zerotouch.CheckpointError)
    assert issubclass(zerotouch.CheckpointNotFoundError, FileNotFoundError)


def test_all_names_exist() -> None:
    for name in zerotouch.__all__:
        assert hasattr(zerotouch, name), name


def test_core_stub_matches_extension() -> None:
    """The hand-written _core.pyi agrees with the compiled module (mypy.stubtest)."""
    result = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "zerotouch._core", "--ignore-missing-stub"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_package_type_checks() -> None:
    """mypy over python/zerotouch with pyproject.toml's settings: no errors."""
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(root / "pyproject.toml"), str(root / "python" / "zerotouch")],
        capture_output=True,
        text=True,
        cwd=root,
    )
    assert result.returncode == 0, result.stdout + result.stderr

"""The package's exception hierarchy.

Every error zerotouch raises on purpose derives from :class:`ZeroTouchError`, and
also from the builtin class a caller would expect (``ValueError`` for bad input,
``FileNotFoundError`` for a missing checkpoint), so ``except ValueError`` keeps
working. The Rust core maps its one error enum onto these classes in one place.
"""

from __future__ import annotations

__all__ = [
    "ZeroTouchError",
    "InvalidInputError",
    "CheckpointError",
    "CheckpointNotFoundError",
]


class ZeroTouchError(Exception):
    """Base class of all errors raised by zerotouch."""


class InvalidInputError(ZeroTouchError, ValueError):
    """An argument has the wrong shape, length, dtype or value.

    The message names the argument and gives the expected and the found value.
    """


class CheckpointError(ZeroTouchError, ValueError):
    """A checkpoint file is malformed: missing/unexpected tensor, wrong shape or
    dtype, non-finite weight, bad or missing config, truncated or corrupt file.

    The message names the tensor or config key and gives expected versus found.
    """


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """The checkpoint path does not exist (the message names the path)."""

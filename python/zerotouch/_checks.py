"""Argument checks shared by the Python-side modules (the Rust core checks its own)."""

from __future__ import annotations

import math
import numbers

from zerotouch.errors import InvalidInputError

__all__ = ["fraction"]


def fraction(name: str, value: object, *, open_interval: bool = False) -> float:
    """``value`` as a float in [0, 1], or in (0, 1) when ``open_interval``.

    Args:
        name: the argument's name, for the message.
        value: a real number (bool and strings are refused).
        open_interval: exclude 0 and 1.

    Returns:
        ``float(value)``.

    Raises:
        zerotouch.InvalidInputError: not a real number, not finite or out of range
            (a ``ValueError``).
    """
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    v = float(value) if real else math.nan  # type: ignore[arg-type]
    if not (0.0 < v < 1.0 if open_interval else 0.0 <= v <= 1.0):  # NaN fails both
        interval = "(0, 1)" if open_interval else "[0, 1]"
        raise InvalidInputError(f"{name}: expected a number in {interval}, found {value!r}")
    return v

"""Argument checks shared by the Python-side modules (the Rust core checks its own)."""

from __future__ import annotations

import math
import numbers

from zerotouch.errors import InvalidInputError

__all__ = ["count", "fraction", "in_range"]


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
    return in_range(name, value, 0.0, 1.0, open_low=open_interval, open_high=open_interval)


def in_range(name: str, value: object, low: float, high: float, *, open_low: bool = False, open_high: bool = False) -> float:
    """``value`` as a float in the interval from ``low`` to ``high``.

    Args:
        name: the argument's name, for the message.
        value: a real number (bool and strings are refused).
        low, high: the interval's ends.
        open_low, open_high: exclude that end.

    Raises:
        zerotouch.InvalidInputError: not a real number, not finite or out of range
            (a ``ValueError`` naming ``name``, the interval and the value found).
    """
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    v = float(value) if real else math.nan  # type: ignore[arg-type]
    above = v > low if open_low else v >= low
    below = v < high if open_high else v <= high
    if not (above and below):  # NaN fails both
        interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
        raise InvalidInputError(f"{name}: expected a number in {interval}, found {value!r}")
    return v


def count(name: str, value: object, low: int, high: int) -> int:
    """``value`` as an int in [``low``, ``high``] (a whole number: bool, floats and strings are refused).

    Raises:
        zerotouch.InvalidInputError: not an integer or out of range (a ``ValueError``
            naming ``name``, the interval and the value found).
    """
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or not low <= int(value) <= high:
        raise InvalidInputError(f"{name}: expected an integer in [{low}, {high}], found {value!r}")
    return int(value)

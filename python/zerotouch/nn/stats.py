"""Training-set normalization statistics (the ``norm.*`` checkpoint tensors)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zerotouch.errors import InvalidInputError

__all__ = ["NormalizationStats", "compute_normalization"]


@dataclass(frozen=True)
class NormalizationStats:
    """The statistics a decoder normalizes its inputs and targets with.

    Attributes (float32 numpy arrays):
        state_mean, state_std: (S,) gripper-state input normalization.
        wrench_mean, wrench_std: (6,) wrench target normalization (N, N·m).
        fstar_mean, fstar_std: (1,) F* target normalization (N).
        deform_scale: (3,) per-channel scale of the deformation ``dz, dx, dy``
            (sensor units per normalized unit).
    """

    state_mean: np.ndarray
    state_std: np.ndarray
    wrench_mean: np.ndarray
    wrench_std: np.ndarray
    fstar_mean: np.ndarray
    fstar_std: np.ndarray
    deform_scale: np.ndarray

    def to_dict(self) -> dict[str, list[float]]:
        """Returns: the statistics as plain lists (JSON-serializable)."""
        return {k: np.asarray(v).tolist() for k, v in self.__dict__.items()}


def _array(value: Any, name: str, shape_hint: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name}: expected a numeric {shape_hint} array, found {exc}") from exc
    return arr


def _floored_std(x: np.ndarray, min_std: float) -> np.ndarray:
    return np.maximum(x.std(axis=0), min_std)


def compute_normalization(
    state: Any,
    wrench: Any,
    fstar: Any = None,
    deformation: Any = None,
    *,
    fstar_mask: Any = None,
    min_std: float = 1e-4,
) -> NormalizationStats:
    """Compute normalization statistics from a training split (never from val/test).

    Means and population standard deviations (``ddof = 0``) per column; every std
    is floored at ``min_std`` so a constant column does not blow up. ``deform_scale``
    is the per-channel root mean square of the deformation (floored the same way):
    deformation is zero at rest, so it is scaled, not centred.

    Args:
        state: (N, S) or (N,) gripper states of the training frames.
        wrench: (N, 6) measured wrenches.
        fstar: (N,) per-frame F* targets (NaN where an episode has none), or None
            (mean 0, std 1).
        deformation: (N, gh, gw, 3) (or any (..., 3)) deformation maps in sensor
            units, or None (scale 1).
        fstar_mask: (N,) bool, frames whose F* counts (e.g. the pre-contact frames
            of eligible episodes); default: every frame with a finite ``fstar``.
        min_std: floor of every std and scale.

    Returns:
        A :class:`NormalizationStats` for :meth:`ZeroTouchDecoder.set_normalization`.

    Raises:
        zerotouch.InvalidInputError: a wrong shape, a non-finite state, wrench or
            deformation value, or no frame with a usable F*.
    """
    if not (np.isfinite(min_std) and min_std > 0):
        raise InvalidInputError(f"min_std: expected a finite value > 0, found {min_std!r}")
    s = _array(state, "state", "(N, S)")
    if s.ndim == 1:
        s = s[:, None]
    if s.ndim != 2 or s.shape[0] < 1:
        raise InvalidInputError(f"state: expected shape (N, S) with N >= 1, found {s.shape}")
    n = s.shape[0]
    w = _array(wrench, "wrench", "(N, 6)")
    if w.shape != (n, 6):
        raise InvalidInputError(f"wrench: expected shape ({n}, 6), found {w.shape}")
    for name, arr in (("state", s), ("wrench", w)):
        if not np.isfinite(arr).all():
            raise InvalidInputError(f"{name}: expected finite values, found NaN or inf")

    if fstar is None:
        f_mean: NDArray[np.float64] = np.zeros(1)
        f_std: NDArray[np.float64] = np.ones(1)
    else:
        f = _array(fstar, "fstar", "(N,)")
        if f.shape != (n,):
            raise InvalidInputError(f"fstar: expected shape ({n},), found {f.shape}")
        use = np.isfinite(f)
        if fstar_mask is not None:
            m = np.asarray(fstar_mask)
            if m.shape != (n,) or m.dtype != np.bool_:
                raise InvalidInputError(
                    f"fstar_mask: expected a ({n},) bool array, found {m.dtype} {m.shape}"
                )
            use &= m
        if not use.any():
            raise InvalidInputError("fstar: expected at least one finite, unmasked value, found none")
        f_mean = np.array([f[use].mean()])
        f_std = np.array([max(f[use].std(), min_std)])

    if deformation is None:
        scale = np.ones(3)
    else:
        d = _array(deformation, "deformation", "(N, gh, gw, 3)")
        if d.ndim < 2 or d.shape[-1] != 3 or d.size == 0:
            raise InvalidInputError(f"deformation: expected shape (..., 3), found {d.shape}")
        if not np.isfinite(d).all():
            raise InvalidInputError("deformation: expected finite values, found NaN or inf")
        scale = np.maximum(np.sqrt((d.reshape(-1, 3) ** 2).mean(axis=0)), min_std)

    f32 = np.float32
    return NormalizationStats(
        state_mean=s.mean(axis=0).astype(f32),
        state_std=_floored_std(s, min_std).astype(f32),
        wrench_mean=w.mean(axis=0).astype(f32),
        wrench_std=_floored_std(w, min_std).astype(f32),
        fstar_mean=f_mean.astype(f32),
        fstar_std=f_std.astype(f32),
        deform_scale=scale.astype(f32),
    )

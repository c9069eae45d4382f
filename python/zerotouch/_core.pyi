# Type stubs for the compiled extension zerotouch._core (checked by mypy.stubtest).
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

__version__: str

# --- labels ---
def extract_fstar(
    fz: npt.ArrayLike,
    gripper: npt.ArrayLike,
    episode_index: npt.ArrayLike,
    *,
    success: npt.ArrayLike | Mapping[int, bool] | None = None,
    contact: npt.ArrayLike | None = None,
    contact_threshold: float | None = None,
    stable_tol: float | None = None,
    stable_frames: int | None = None,
    settle_delay: int | None = None,
    min_frames: int | None = None,
) -> tuple[
    npt.NDArray[np.int64],
    npt.NDArray[np.float32],
    npt.NDArray[np.bool_],
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    list[str],
]: ...
def precontact_mask(
    fz: npt.ArrayLike,
    episode_index: npt.ArrayLike,
    *,
    contact_threshold: float | None = None,
    contact: npt.ArrayLike | None = None,
) -> npt.NDArray[np.bool_]: ...

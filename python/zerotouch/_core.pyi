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
# --- metrics ---
from typing import Any


def wrench_table(
    pred: Any, target: Any, episode_index: Any, *, mask: Any = None
) -> dict[str, Any]: ...
def deformation_table(
    pred: Any, target: Any, episode_index: Any, *, scale: Any = None, mask: Any = None
) -> dict[str, Any]: ...
def fstar_table(
    pred_fstar: Any,
    reference: Any,
    episode_index: Any,
    eligible: Any = None,
    fz: Any = None,
    contact_threshold: float = 0.2,
) -> dict[str, Any]: ...
def reduction_percent(baseline: float, value: float) -> float: ...

class MetricsState:
    def __new__(
        cls, *, deformation_scale: Any = None, contact_threshold: float = 0.2
    ) -> MetricsState: ...
    def update(
        self,
        episode_index: Any,
        *,
        wrench_pred: Any = None,
        wrench_target: Any = None,
        mask: Any = None,
        deformation_pred: Any = None,
        deformation_target: Any = None,
        fstar_pred: Any = None,
        fstar_reference: Any = None,
        eligible: Any = None,
        fz: Any = None,
    ) -> None: ...
    def merge(self, other: MetricsState) -> None: ...
    def compute(self) -> dict[str, Any]: ...
    def copy(self) -> MetricsState: ...
    def config(self) -> tuple[list[float] | None, float]: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(state: bytes) -> MetricsState: ...
    def __len__(self) -> int: ...
    def __reduce__(self) -> tuple[Any, tuple[bytes]]: ...

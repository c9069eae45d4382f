# Type stubs for the compiled extension zerotouch._core (checked by mypy.stubtest).
from __future__ import annotations

__version__: str

# --- decoder ---
import os
from typing import Any, final

import numpy as np
import numpy.typing as npt

@final
class Prediction:
    """The outputs of ContactDecoder.predict (float32 arrays)."""

    @property
    def deformation(self) -> npt.NDArray[np.float32] | None: ...
    @property
    def contact(self) -> npt.NDArray[np.float32] | None: ...
    @property
    def wrench(self) -> npt.NDArray[np.float32]: ...
    @property
    def fstar(self) -> npt.NDArray[np.float32]: ...
    @property
    def latent(self) -> npt.NDArray[np.float32]: ...
    @property
    def attention(self) -> npt.NDArray[np.float32] | None: ...

@final
class ContactDecoder:
    """The FiLM-conditioned cross-attention ContactDecoder (Rust inference)."""

    @staticmethod
    def load(path: str | os.PathLike[str], *, num_threads: int | None = None) -> ContactDecoder: ...
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def variant(self) -> str: ...
    @property
    def num_threads(self) -> int: ...
    def predict(
        self,
        visual: npt.ArrayLike,
        gripper: npt.ArrayLike,
        gravity: npt.ArrayLike,
        *,
        return_attention: bool = False,
    ) -> Prediction: ...

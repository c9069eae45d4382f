# Type stubs for the compiled extension zerotouch._core (checked by mypy.stubtest).
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, Literal, final, overload

import numpy as np
import numpy.typing as npt

__version__: str

# --- labels ---
FSTAR_REASONS: tuple[str, ...]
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
) -> FstarLabels: ...

@final
class FstarLabels:
    """Per-episode F* labels (SPEC section 3), episodes in ascending id order."""

    @property
    def episode(self) -> npt.NDArray[np.int64]: ...
    @property
    def fstar(self) -> npt.NDArray[np.float32]: ...
    @property
    def eligible(self) -> npt.NDArray[np.bool_]: ...
    @property
    def onset(self) -> npt.NDArray[np.int64]: ...
    @property
    def closure_end(self) -> npt.NDArray[np.int64]: ...
    @property
    def settle_start(self) -> npt.NDArray[np.int64]: ...
    @property
    def settle_end(self) -> npt.NDArray[np.int64]: ...
    @property
    def reason(self) -> list[str]: ...
    def __len__(self) -> int: ...
    def per_frame(self, episode_index: npt.ArrayLike) -> npt.NDArray[np.float32]: ...
    def to_dict(self) -> dict[str, Any]: ...
    def to_pandas(self) -> Any: ...
    @staticmethod
    def _from_state(
        state: tuple[list[int], list[float], list[list[int]], list[str]],
    ) -> FstarLabels: ...
    def __reduce__(self) -> tuple[Any, tuple[Any]]: ...
def precontact_mask(
    fz: npt.ArrayLike,
    episode_index: npt.ArrayLike,
    *,
    contact_threshold: float | None = None,
    contact: npt.ArrayLike | None = None,
) -> npt.NDArray[np.bool_]: ...


# --- metrics ---


WRENCH_COMPONENTS: tuple[str, ...]
AGGREGATES: tuple[str, ...]

@final
class EpisodeTable:
    """Per-episode errors of one metric, episodes in ascending id order."""

    @property
    def metric(self) -> str: ...
    @property
    def episode(self) -> npt.NDArray[np.int64]: ...
    @property
    def values(self) -> dict[str, npt.NDArray[np.float64]]: ...
    @property
    def frames(self) -> npt.NDArray[np.int64]: ...
    @property
    def dropped(self) -> npt.NDArray[np.int64]: ...
    @property
    def n_dropped(self) -> int: ...
    def __len__(self) -> int: ...
    def to_pandas(self) -> Any: ...
    @staticmethod
    def _from_state(
        state: tuple[str, list[int], list[tuple[str, list[float]]], list[int], list[int]],
    ) -> EpisodeTable: ...
    def __reduce__(self) -> tuple[Any, tuple[Any]]: ...

@final
class MetricsResult:
    """Per-episode tables and aggregates of one set of episodes."""

    @property
    def episodes(self) -> npt.NDArray[np.int64]: ...
    @property
    def wrench(self) -> EpisodeTable | None: ...
    @property
    def deformation(self) -> EpisodeTable | None: ...
    @property
    def fstar(self) -> EpisodeTable | None: ...
    @property
    def wrench_mae(self) -> dict[str, float] | None: ...
    @property
    def deformation_mae(self) -> float | None: ...
    @property
    def fstar_errors(self) -> dict[str, float | int] | None: ...
    @property
    def n_episodes(self) -> int: ...
    def aggregates(self) -> dict[str, float]: ...
    def per_episode(self, name: str) -> npt.NDArray[np.float64]: ...
    def intervals(
        self,
        *,
        n_resamples: int | None = None,
        confidence: float | None = None,
        seed: int | None = None,
    ) -> dict[str, tuple[float, float]]: ...
    @staticmethod
    def _from_state(state: Any) -> MetricsResult: ...
    def __reduce__(self) -> tuple[Any, tuple[Any]]: ...

def wrench_table(
    pred: Any, target: Any, episode_index: Any, *, mask: Any = None
) -> MetricsResult: ...
def deformation_table(
    pred: Any, target: Any, episode_index: Any, *, scale: Any = None, mask: Any = None
) -> MetricsResult: ...
def fstar_table(
    pred_fstar: Any,
    reference: Any,
    episode_index: Any,
    *,
    eligible: Any = None,
    fz: Any = None,
    contact_threshold: float | None = None,
) -> MetricsResult: ...
def reduction_percent(baseline: float, value: float) -> float: ...

@final
class MetricsState:
    def __new__(
        cls, *, deformation_scale: Any = None, contact_threshold: float | None = None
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
        frame_index: Any = None,
    ) -> None: ...
    def merge(self, other: MetricsState) -> None: ...
    def compute(self) -> MetricsResult: ...
    def copy(self) -> MetricsState: ...
    def config(self) -> tuple[list[float] | None, float]: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(state: bytes) -> MetricsState: ...
    def __len__(self) -> int: ...
    def __reduce__(self) -> tuple[Any, tuple[bytes]]: ...


# --- decoder ---

VARIANTS: tuple[str, ...]
ATTENTION_VARIANTS: tuple[str, ...]
DENSE_VARIANTS: tuple[str, ...]

def validate_decoder_config(config: dict[str, Any], *, complete: bool = False) -> dict[str, Any]: ...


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
    def load(
        path: str | os.PathLike[str],
        *,
        num_threads: int | None = None,
        precision: str = "fp32",
        kernel: str | None = None,
    ) -> ContactDecoder: ...
    @property
    def kernel(self) -> str: ...
    @property
    def precision(self) -> str: ...
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def normalization(self) -> dict[str, npt.NDArray[np.float32]]: ...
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


# --- encoder ---

#: the most patch tokens per image the encoder makes (and ``TrainConfig.force_tokens`` indexes)
MAX_TOKENS: int


@final
class EncoderOutput:
    """Patch tokens and CLS tokens (encode(..., return_cls=True))."""

    @property
    def tokens(self) -> npt.NDArray[np.float32]: ...
    @property
    def cls(self) -> npt.NDArray[np.float32]: ...

@final
class VisualEncoder:
    """The DINOv2 ViT visual encoder (Rust inference, fp32 or bf16)."""

    @staticmethod
    def load(
        path: str | os.PathLike[str],
        *,
        num_threads: int | None = None,
        precision: str = "fp32",
        interpolation: str = "transformers",
    ) -> VisualEncoder: ...
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def hidden_size(self) -> int: ...
    @property
    def patch_size(self) -> int: ...
    @property
    def layout(self) -> str: ...
    @property
    def interpolation(self) -> str: ...
    @property
    def num_threads(self) -> int: ...
    @property
    def kernel(self) -> str: ...
    @property
    def precision(self) -> str: ...
    @overload
    def encode_pixels(
        self, pixel_values: npt.ArrayLike, *, return_cls: Literal[False] = False
    ) -> npt.NDArray[np.float32]: ...
    @overload
    def encode_pixels(self, pixel_values: npt.ArrayLike, *, return_cls: Literal[True]) -> EncoderOutput: ...
    @overload
    def encode(
        self,
        images: npt.ArrayLike,
        *,
        shortest_edge: int | None = ...,
        crop_size: int | tuple[int, int] | None = ...,
        return_cls: Literal[False] = False,
    ) -> npt.NDArray[np.float32]: ...
    @overload
    def encode(
        self,
        images: npt.ArrayLike,
        *,
        shortest_edge: int | None = ...,
        crop_size: int | tuple[int, int] | None = ...,
        return_cls: Literal[True],
    ) -> EncoderOutput: ...
    def preprocess(
        self,
        images: npt.ArrayLike,
        *,
        shortest_edge: int | None = ...,
        crop_size: int | tuple[int, int] | None = ...,
    ) -> npt.NDArray[np.float32]: ...

@final
class ZeroTouch:
    """The encoder and the decoder in one call: RGB images to contact."""

    def __new__(
        cls,
        encoder: VisualEncoder,
        decoder: ContactDecoder,
        *,
        shortest_edge: int | None = ...,
        crop_size: int | tuple[int, int] | None = ...,
    ) -> ZeroTouch: ...
    @staticmethod
    def load(
        encoder_path: str | os.PathLike[str],
        decoder_path: str | os.PathLike[str],
        *,
        num_threads: int | None = None,
        shortest_edge: int | None = ...,
        crop_size: int | tuple[int, int] | None = ...,
        precision: str = "fp32",
    ) -> ZeroTouch: ...
    @property
    def encoder(self) -> VisualEncoder: ...
    @property
    def decoder(self) -> ContactDecoder: ...
    def predict(
        self,
        images: npt.ArrayLike,
        gripper: npt.ArrayLike,
        gravity: npt.ArrayLike,
        *,
        return_attention: bool = False,
    ) -> Prediction: ...


# --- control ---


@final
class TerminationController:
    def __new__(
        cls,
        *,
        step: float,
        closed_position: float,
        open_position: float = 0.0,
        fstar_window: int = 5,
        fstar_bounds: Sequence[float] = ...,
        fstar_scale: float = 1.0,
        confirm_frames: int = 1,
        slip_margin: float | None = None,
        timeout_steps: int | None = None,
        closing: str = "measured",
    ) -> TerminationController: ...
    def step(self, fz_hat: float | None, fstar_hat: float | None, gripper: float | None) -> float: ...
    def start_closing(self) -> None: ...
    def reset(self) -> None: ...
    @property
    def state(self) -> str: ...
    @property
    def reason(self) -> str: ...
    @property
    def target(self) -> float | None: ...
    @property
    def held_position(self) -> float | None: ...
    @property
    def step_count(self) -> int: ...
    @property
    def non_finite_steps(self) -> int: ...
    @property
    def window_len(self) -> int: ...
    @property
    def events_dropped(self) -> int: ...
    @property
    def events(self) -> list[tuple[int, str, str, str]]: ...
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def step_size(self) -> float: ...
    @property
    def closed_position(self) -> float: ...
    @property
    def open_position(self) -> float: ...
    @property
    def direction(self) -> float: ...
    @property
    def fstar_window(self) -> int: ...
    @property
    def fstar_bounds(self) -> tuple[float, float]: ...
    @property
    def fstar_scale(self) -> float: ...
    @property
    def confirm_frames(self) -> int: ...
    @property
    def slip_margin(self) -> float | None: ...
    @property
    def timeout_steps(self) -> int | None: ...
    @property
    def closing(self) -> str: ...

@final
class ReplayResult:
    @property
    def episode(self) -> npt.NDArray[np.int64]: ...
    @property
    def closing_start(self) -> npt.NDArray[np.int64]: ...
    @property
    def stop_frame(self) -> npt.NDArray[np.int64]: ...
    @property
    def fault_frame(self) -> npt.NDArray[np.int64]: ...
    @property
    def state(self) -> list[str]: ...
    @property
    def reason(self) -> list[str]: ...
    @property
    def target(self) -> npt.NDArray[np.float64]: ...
    @property
    def hold_position(self) -> npt.NDArray[np.float64]: ...
    @property
    def n_events(self) -> npt.NDArray[np.int64]: ...
    @property
    def commands(self) -> npt.NDArray[np.float64] | None: ...
    def __len__(self) -> int: ...
    def counts(self) -> dict[str, int]: ...
    def row(self, episode: int) -> dict[str, Any]: ...
    def to_pandas(self) -> Any: ...

@final
class CrossingAnalysis:
    @property
    def episode(self) -> npt.NDArray[np.int64]: ...
    @property
    def closing_start(self) -> npt.NDArray[np.int64]: ...
    @property
    def fstar(self) -> npt.NDArray[np.float64]: ...
    @property
    def fstar_hat(self) -> npt.NDArray[np.float64]: ...
    @property
    def predicted_frame(self) -> npt.NDArray[np.int64]: ...
    @property
    def reference_frame(self) -> npt.NDArray[np.int64]: ...
    @property
    def predicted_index(self) -> npt.NDArray[np.int64]: ...
    @property
    def reference_index(self) -> npt.NDArray[np.int64]: ...
    @property
    def error_frames(self) -> npt.NDArray[np.float64]: ...
    @property
    def error_seconds(self) -> npt.NDArray[np.float64]: ...
    @property
    def fz_at_predicted(self) -> npt.NDArray[np.float64]: ...
    @property
    def force_error(self) -> npt.NDArray[np.float64]: ...
    @property
    def summary(self) -> dict[str, Any]: ...
    def __len__(self) -> int: ...
    def row(self, episode: int) -> dict[str, Any]: ...
    def to_pandas(self) -> Any: ...
    def with_summary(self, summary: dict[str, Any]) -> CrossingAnalysis: ...

CONTROLLER_STATES: tuple[str, ...]
STOP_REASONS: tuple[str, ...]
DEFAULT_FSTAR_BOUNDS: tuple[float, float]
MAX_FSTAR_SCALE: float
CLOSING_MODES: tuple[str, ...]

def replay_episodes(
    fz_hat: Any,
    fstar_hat: Any,
    gripper: Any,
    episode_index: Any,
    closing_start: Any,
    *,
    return_commands: bool = False,
    step: float,
    closed_position: float,
    open_position: float = 0.0,
    fstar_window: int = 5,
    fstar_bounds: Sequence[float] = ...,
    fstar_scale: float = 1.0,
    confirm_frames: int = 1,
    slip_margin: float | None = None,
    timeout_steps: int | None = None,
    closing: str = "measured",
) -> ReplayResult: ...
def crossing_episodes(
    fz: Any,
    fz_hat: Any,
    fstar_hat: Any,
    episode_index: Any,
    closing_start: Any,
    fstar_reference: Any,
    *,
    fstar_window: int | None = None,
    fstar_bounds: Sequence[float] | None = None,
    timestamp: Any = None,
    sample_rate: float | None = None,
) -> CrossingAnalysis: ...

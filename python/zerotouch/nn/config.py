"""The decoder configuration (SPEC section 1): one dataclass, validated, JSON-able."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from zerotouch.errors import InvalidInputError

__all__ = ["DecoderConfig", "VARIANTS", "ATTENTION_VARIANTS", "DENSE_VARIANTS"]

#: The five ablation variants of the paper, from the weakest to the complete model.
VARIANTS = ("state_only", "pooled_rgb", "attention_film", "tactile_map", "full")
#: Variants with the FiLM-conditioned cross-attention decoder.
ATTENTION_VARIANTS = ("attention_film", "tactile_map", "full")
#: Variants with the dense tactile head (deformation + contact).
DENSE_VARIANTS = ("tactile_map", "full")

CHECKPOINT_FORMAT = "zerotouch-decoder"
CHECKPOINT_VERSION = 1

_INT_FIELDS = (
    "visual_dim",
    "state_dim",
    "dim",
    "depth",
    "heads",
    "mlp_ratio",
    "state_hidden",
    "latent_dim",
)


@dataclass(frozen=True)
class DecoderConfig:
    """Architecture of a ZeroTouch decoder (the keys of the checkpoint config).

    Args:
        variant: one of :data:`VARIANTS` (the rows of the paper's ablation table).
        visual_dim: width ``Dv`` of the visual patch tokens (384: DINOv2 ViT-S/14).
        state_dim: number ``S`` of gripper-state values per frame.
        dim: model width ``D`` of the attention decoder.
        depth: number of decoder blocks.
        heads: attention heads (``dim`` must be divisible by ``heads``).
        mlp_ratio: hidden width of each block MLP is ``mlp_ratio * dim``.
        state_hidden: width ``H`` of the state MLP.
        latent_dim: width ``Dz`` of the global latent ``z``.
        grid: tactile grid ``(gh, gw)``; one query token per cell.
        layer_norm_eps: epsilon of every LayerNorm.

    Raises:
        zerotouch.InvalidInputError: a field is out of range (the message names it).
    """

    variant: str = "full"
    visual_dim: int = 384
    state_dim: int = 1
    dim: int = 256
    depth: int = 4
    heads: int = 8
    mlp_ratio: int = 4
    state_hidden: int = 128
    latent_dim: int = 256
    grid: tuple[int, int] = (18, 24)
    layer_norm_eps: float = 1e-5

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise InvalidInputError(
                f"variant: expected one of {', '.join(VARIANTS)}, found {self.variant!r}"
            )
        for name in _INT_FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InvalidInputError(f"{name}: expected an integer >= 1, found {value!r}")
        grid = self.grid
        if (
            not isinstance(grid, (tuple, list))
            or len(grid) != 2
            or any(isinstance(g, bool) or not isinstance(g, int) or g < 1 for g in grid)
        ):
            raise InvalidInputError(f"grid: expected two integers >= 1, found {grid!r}")
        object.__setattr__(self, "grid", (int(grid[0]), int(grid[1])))
        if self.dim % self.heads != 0:
            raise InvalidInputError(
                f"heads: expected a divisor of dim={self.dim}, found {self.heads}"
            )
        if self.variant in DENSE_VARIANTS and self.dim % 2 != 0:
            raise InvalidInputError(
                f"dim: expected an even width for variant {self.variant!r} "
                f"(the dense head is dim/2 wide), found {self.dim}"
            )
        eps = self.layer_norm_eps
        if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not (
            math.isfinite(eps) and eps > 0
        ):
            raise InvalidInputError(f"layer_norm_eps: expected a finite value > 0, found {eps!r}")
        object.__setattr__(self, "layer_norm_eps", float(eps))

    @property
    def num_cells(self) -> int:
        """``G = gh * gw``: the number of tactile cells (query tokens)."""
        return self.grid[0] * self.grid[1]

    @property
    def num_tokens(self) -> int:
        """``T``: decoder tokens (``G`` queries, plus the wrench token for ``full``)."""
        return self.num_cells + (1 if self.variant == "full" else 0)

    @property
    def is_attention(self) -> bool:
        """Whether the variant has the cross-attention decoder."""
        return self.variant in ATTENTION_VARIANTS

    @property
    def is_dense(self) -> bool:
        """Whether the variant predicts the dense deformation and contact maps."""
        return self.variant in DENSE_VARIANTS

    def to_dict(self) -> dict[str, Any]:
        """The checkpoint config object (SPEC section 1), JSON-serializable.

        Returns:
            ``{"format": "zerotouch-decoder", "version": 1, <every field>}`` with
            ``grid`` as a two-element list.
        """
        out: dict[str, Any] = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION}
        out["variant"] = self.variant
        for name in _INT_FIELDS:
            out[name] = getattr(self, name)
        out["grid"] = [self.grid[0], self.grid[1]]
        out["layer_norm_eps"] = self.layer_norm_eps
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DecoderConfig:
        """Build a config from a checkpoint config object.

        ``format`` and ``version`` are checked when present; every architecture key
        is required (a checkpoint must describe its model completely). Integral
        floats (``4.0``) are accepted for integer fields.

        Args:
            data: the parsed ``zerotouch_config`` JSON object.

        Returns:
            The validated config.

        Raises:
            zerotouch.InvalidInputError: a key is missing, unknown or out of range.
        """
        if not isinstance(data, dict):
            raise InvalidInputError(
                f"config: expected a JSON object, found {type(data).__name__}"
            )
        if "format" in data and data["format"] != CHECKPOINT_FORMAT:
            raise InvalidInputError(
                f"format: expected {CHECKPOINT_FORMAT!r}, found {data['format']!r}"
            )
        if "version" in data and data["version"] != CHECKPOINT_VERSION:
            raise InvalidInputError(
                f"version: expected {CHECKPOINT_VERSION}, found {data['version']!r}"
            )
        known = {"format", "version", "variant", "grid", "layer_norm_eps", *_INT_FIELDS}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InvalidInputError(f"config: unexpected key(s) {unknown}")
        kwargs: dict[str, Any] = {}
        for name in ("variant", "grid", "layer_norm_eps", *_INT_FIELDS):
            if name not in data:
                raise InvalidInputError(f"{name}: expected a config key, found it missing")
            kwargs[name] = data[name]
        for name in _INT_FIELDS:
            kwargs[name] = _as_int(name, kwargs[name])
        grid = kwargs["grid"]
        if isinstance(grid, (list, tuple)):
            kwargs["grid"] = tuple(_as_int("grid", g) for g in grid)
        return cls(**kwargs)


def _as_int(name: str, value: Any) -> Any:
    """Integral floats become ints; anything else is left for validation to reject."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value

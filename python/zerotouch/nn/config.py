"""The decoder configuration (SPEC section 1): one dataclass, validated, JSON-able."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from zerotouch._core import ATTENTION_VARIANTS, DENSE_VARIANTS, VARIANTS, validate_decoder_config
from zerotouch.errors import InvalidInputError

__all__ = ["DecoderConfig", "VARIANTS", "ATTENTION_VARIANTS", "DENSE_VARIANTS"]

# VARIANTS: the five ablation variants of the paper in SPEC order, from the weakest
# to the complete model; ATTENTION_VARIANTS have the FiLM-conditioned
# cross-attention decoder; DENSE_VARIANTS the dense tactile head. All three come
# from the Rust core (one source).

CHECKPOINT_FORMAT = "zerotouch-decoder"
CHECKPOINT_VERSION = 1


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
        # The rules live once, in the Rust core (the checkpoint loader's rules).
        checked = validate_decoder_config(self._fields())
        object.__setattr__(self, "grid", (int(checked["grid"][0]), int(checked["grid"][1])))
        object.__setattr__(self, "layer_norm_eps", float(checked["layer_norm_eps"]))

    def _fields(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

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
        out.update(self._fields())
        out["grid"] = [self.grid[0], self.grid[1]]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DecoderConfig:
        """Build a config from a checkpoint config object.

        ``format`` and ``version`` are checked when present; every architecture key
        is required (a checkpoint must describe its model completely). The rules
        are :func:`zerotouch._core.validate_decoder_config`'s: unknown keys and
        non-integer values of integer keys (``4.0`` included) are errors.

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
        checked = validate_decoder_config(data, complete=True)
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in checked.items() if k in names})

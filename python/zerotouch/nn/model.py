"""The ZeroTouch decoder in PyTorch: SPEC section 2, tensor names of SPEC section 1."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zerotouch.errors import InvalidInputError
from zerotouch.nn import checkpoint
from zerotouch.nn.config import DecoderConfig

if TYPE_CHECKING:
    from os import PathLike

    from zerotouch.nn.stats import NormalizationStats

__all__ = ["ZeroTouchDecoder", "DecoderOutput", "from_checkpoint"]


@dataclass
class DecoderOutput:
    """Everything one forward pass produces.

    The first six fields are the SPEC ``Prediction``; the last three are the raw,
    normalized heads the training losses use.

    Attributes:
        deformation: (B, gh, gw, 3) ``dz, dx, dy`` in normalized units (multiply by
            ``norm.deform_scale`` for sensor units), or None (no dense head).
        contact: (B, gh, gw) contact probability (sigmoid), or None.
        wrench: (B, 6) ``Fx, Fy, Fz, Mx, My, Mz`` in N and N·m (denormalized).
        fstar: (B,) desired compression force F* in N (denormalized).
        latent: (B, Dz) the global latent ``z``.
        attention: (B, T, N) last block's cross-attention weights averaged over
            heads, when asked for and the variant has attention; else None.
        contact_logits: (B, gh, gw) pre-sigmoid contact, or None.
        wrench_norm: (B, 6) the wrench head's output before denormalization.
        fstar_norm: (B,) the F* head's output before denormalization.
        pooled_wrench_norm, pooled_fstar_norm: ``full`` with ``pooled_readout=True``
            only (else None): the same latent and heads applied to the mean of the
            query tokens (``tactile_map``'s readout) instead of the wrench token,
            for the training loss ``LossWeights.pooled``. Not part of the SPEC
            forward: the prediction is always the wrench token's.
    """

    deformation: Tensor | None
    contact: Tensor | None
    wrench: Tensor
    fstar: Tensor
    latent: Tensor
    attention: Tensor | None
    contact_logits: Tensor | None
    wrench_norm: Tensor
    fstar_norm: Tensor
    pooled_wrench_norm: Tensor | None = None
    pooled_fstar_norm: Tensor | None = None


def multi_head_attention(
    q: Tensor, k: Tensor, v: Tensor, heads: int, *, need_weights: bool = False
) -> tuple[Tensor, Tensor | None]:
    """Scaled dot-product attention with ``heads`` heads and no mask.

    Head ``h`` owns columns ``h*dh .. (h+1)*dh - 1`` of ``q``, ``k`` and ``v``
    (``dh = D / heads``) and the heads are concatenated back in order. Without
    ``need_weights`` this is one fused ``F.scaled_dot_product_attention`` call;
    with it, the exact softmax formula, so the weights can be returned.

    Args:
        q: (B, T, D) queries.
        k: (B, N, D) keys.
        v: (B, N, D) values.
        heads: number of heads.
        need_weights: also return the attention weights.

    Returns:
        ``(out, weights)``: (B, T, D) attended values and (B, heads, T, N)
        weights (None unless ``need_weights``).
    """
    b, t, d = q.shape
    n = k.shape[1]
    dh = d // heads
    qh = q.reshape(b, t, heads, dh).transpose(1, 2)
    kh = k.reshape(b, n, heads, dh).transpose(1, 2)
    vh = v.reshape(b, n, heads, dh).transpose(1, 2)
    if need_weights:
        weights = torch.softmax((qh @ kh.transpose(-1, -2)) * (1.0 / math.sqrt(dh)), dim=-1)
        out = weights @ vh
    else:
        weights = None
        out = F.scaled_dot_product_attention(qh, kh, vh)
    return out.transpose(1, 2).reshape(b, t, d), weights


class SelfAttention(nn.Module):
    """Self-attention over the decoder tokens with a fused ``qkv`` projection."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        """Args: x (B, T, D). Returns: (B, T, D), the projected attention output."""
        q, k, v = self.qkv(x).chunk(3, dim=-1)
        out, _ = multi_head_attention(q, k, v, self.heads)
        return self.proj(out)


class CrossAttention(nn.Module):
    """Cross-attention from the decoder tokens to the (FiLM-modulated) visual memory,
    with a fused ``kv`` projection of the memory."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(
        self, x: Tensor, memory: Tensor, *, need_weights: bool = False
    ) -> tuple[Tensor, Tensor | None]:
        """Args: x (B, T, D), memory (B, N, D). Returns: (B, T, D) and the
        (B, h, T, N) weights when ``need_weights`` (else None)."""
        k, v = self.kv(memory).chunk(2, dim=-1)
        out, weights = multi_head_attention(
            self.q(x), k, v, self.heads, need_weights=need_weights
        )
        return self.proj(out), weights


class Mlp(nn.Module):
    """Two linear layers with an exact (erf) GELU between them."""

    def __init__(self, dim: int, hidden: int, out: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, out)

    def forward(self, x: Tensor) -> Tensor:
        """Args: x (..., dim). Returns: (..., out)."""
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    """Pre-LN decoder block: self-attention, cross-attention, MLP, each residual."""

    def __init__(self, config: DecoderConfig) -> None:
        super().__init__()
        d, eps = config.dim, config.layer_norm_eps
        self.norm1 = nn.LayerNorm(d, eps=eps)
        self.self_attn = SelfAttention(d, config.heads)
        self.norm2 = nn.LayerNorm(d, eps=eps)
        self.cross_attn = CrossAttention(d, config.heads)
        self.norm3 = nn.LayerNorm(d, eps=eps)
        self.mlp = Mlp(d, config.mlp_ratio * d, d)

    def forward(
        self, x: Tensor, memory: Tensor, *, need_weights: bool = False
    ) -> tuple[Tensor, Tensor | None]:
        """Args: x (B, T, D), memory (B, N, D). Returns: new x and the cross-attention
        weights (None unless ``need_weights``)."""
        x = x + self.self_attn(self.norm1(x))
        attended, weights = self.cross_attn(self.norm2(x), memory, need_weights=need_weights)
        x = x + attended
        x = x + self.mlp(self.norm3(x))
        return x, weights


class Normalization(nn.Module):
    """Training-set normalization statistics, stored as buffers (``norm.*`` tensors)."""

    state_mean: Tensor
    state_std: Tensor
    wrench_mean: Tensor
    wrench_std: Tensor
    fstar_mean: Tensor
    fstar_std: Tensor
    deform_scale: Tensor

    #: buffer name -> length (``None``: ``state_dim``)
    SHAPES: dict[str, int | None] = {
        "state_mean": None,
        "state_std": None,
        "wrench_mean": 6,
        "wrench_std": 6,
        "fstar_mean": 1,
        "fstar_std": 1,
        "deform_scale": 3,
    }

    def __init__(self, state_dim: int) -> None:
        super().__init__()
        for name, length in self.SHAPES.items():
            n = state_dim if length is None else length
            init = torch.zeros(n) if name.endswith("_mean") else torch.ones(n)
            self.register_buffer(name, init)


class ZeroTouchDecoder(nn.Module):
    """The ZeroTouch decoder (any of the five ablation variants).

    Its ``state_dict`` is exactly the SPEC section 1 tensor table, so
    :meth:`export` writes a checkpoint ``zerotouch.ContactDecoder.load`` reads.

    Args:
        config: the architecture; ``DecoderConfig()`` is the paper's full model.
    """

    def __init__(self, config: DecoderConfig | None = None) -> None:
        super().__init__()
        config = DecoderConfig() if config is None else config
        if not isinstance(config, DecoderConfig):
            raise InvalidInputError(
                f"config: expected a DecoderConfig, found {type(config).__name__}"
            )
        self.config = config
        c = config
        d, h = c.dim, c.state_hidden
        self.norm = Normalization(c.state_dim)
        self.state_mlp = nn.Sequential(
            nn.Linear(c.state_dim + 3, h), nn.GELU(), nn.Linear(h, h), nn.GELU()
        )
        if c.variant != "state_only":
            self.vis_proj = nn.Linear(c.visual_dim, d)
        if c.is_attention:
            self.vis_norm = nn.LayerNorm(d, eps=c.layer_norm_eps)
            self.film = nn.Linear(h, 2 * d)
            self.queries = nn.Parameter(torch.randn(c.num_cells, d) * 0.02)
            if c.variant == "full":
                self.wrench_token = nn.Parameter(torch.randn(1, d) * 0.02)
            self.blocks = nn.ModuleList(Block(c) for _ in range(c.depth))
            self.final_norm = nn.LayerNorm(d, eps=c.layer_norm_eps)
            # FiLM starts as the identity: gamma = beta = 0.
            nn.init.zeros_(self.film.weight)
            nn.init.zeros_(self.film.bias)
        if c.is_dense:
            self.dense_head = Mlp(d, d // 2, 4)
        latent_in = {"state_only": h, "pooled_rgb": d + h}.get(c.variant, d)
        self.latent = nn.Linear(latent_in, c.latent_dim)
        self.wrench_head = nn.Linear(c.latent_dim, 6)
        self.fstar_head = nn.Linear(c.latent_dim, 1)

    # ------------------------------------------------------------------ inputs
    def _check_inputs(
        self, visual: Tensor | None, gripper: Tensor, gravity: Tensor
    ) -> tuple[Tensor | None, Tensor, Tensor]:
        c = self.config
        if gripper.ndim == 1:
            gripper = gripper[:, None]
        if gripper.ndim != 2 or gripper.shape[1] != c.state_dim:
            raise InvalidInputError(
                f"gripper: expected shape (B, {c.state_dim}), found {tuple(gripper.shape)}"
            )
        b = gripper.shape[0]
        if gravity.ndim != 2 or gravity.shape != (b, 3):
            raise InvalidInputError(
                f"gravity: expected shape ({b}, 3), found {tuple(gravity.shape)}"
            )
        if visual is None:
            if c.variant != "state_only":
                raise InvalidInputError(
                    f"visual: expected (B, N, {c.visual_dim}) tokens, found None"
                )
        elif visual.ndim != 3 or visual.shape[0] != b or visual.shape[2] != c.visual_dim:
            raise InvalidInputError(
                f"visual: expected shape ({b}, N, {c.visual_dim}), found {tuple(visual.shape)}"
            )
        elif visual.shape[1] < 1:
            raise InvalidInputError("visual: expected at least one token, found N = 0")
        for name, t in (("visual", visual), ("gripper", gripper), ("gravity", gravity)):
            if t is not None and not bool(torch.isfinite(t).all()):
                raise InvalidInputError(f"{name}: expected finite values, found NaN or inf")
        norm = torch.linalg.vector_norm(gravity, dim=-1)
        if bool((norm < 1e-6).any()):
            raise InvalidInputError(
                f"gravity: expected a vector of norm >= 1e-6, found {float(norm.min()):.3g}"
            )
        return visual, gripper, gravity

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        visual: Tensor | None,
        gripper: Tensor,
        gravity: Tensor,
        *,
        return_attention: bool = False,
        pooled_readout: bool = False,
    ) -> DecoderOutput:
        """Run SPEC section 2.

        Args:
            visual: (B, N, Dv) visual patch tokens (N >= 1); may be None for
                ``state_only`` (which ignores it).
            gripper: (B, S) gripper state, or (B,) when ``state_dim == 1``.
            gravity: (B, 3) gravity direction in the gripper/TCP frame (any norm
                >= 1e-6; it is normalized here).
            return_attention: also return the last block's cross-attention map.
            pooled_readout: ``full`` only: also read the latent and heads from the
                mean of the query tokens (``DecoderOutput.pooled_*``; training).

        Returns:
            A :class:`DecoderOutput`.

        Raises:
            zerotouch.InvalidInputError: a shape mismatch, non-finite input or a
                near-zero gravity vector (the message names the argument).
        """
        visual, gripper, gravity = self._check_inputs(visual, gripper, gravity)
        return self.forward_unchecked(
            visual, gripper, gravity, return_attention=return_attention, pooled_readout=pooled_readout
        )

    def forward_unchecked(
        self,
        visual: Tensor | None,
        gripper: Tensor,
        gravity: Tensor,
        *,
        return_attention: bool = False,
        pooled_readout: bool = False,
    ) -> DecoderOutput:
        """:meth:`forward` without input validation (no data-dependent branches,
        so it traces for ``torch.onnx.export`` / ``torch.jit.trace``).

        Args:
            visual: (B, N, Dv) tokens (None only for ``state_only``).
            gripper: (B, S) gripper state (2-D).
            gravity: (B, 3) gravity direction, any non-zero norm.
            return_attention: also return the last block's cross-attention map.
            pooled_readout: see :meth:`forward`.

        Returns:
            A :class:`DecoderOutput`.
        """
        c = self.config
        nrm = self.norm
        g = gravity / torch.linalg.vector_norm(gravity, dim=-1, keepdim=True)
        s = self.state_mlp(torch.cat([(gripper - nrm.state_mean) / nrm.state_std, g], dim=-1))

        deformation = contact = logits = attention = None
        pooled_u: Tensor | None = None
        if c.is_attention:
            assert visual is not None
            d, b, cells = c.dim, gripper.shape[0], c.num_cells
            m = self.vis_norm(self.vis_proj(visual))
            gamma, beta = self.film(s).split([d, d], dim=-1)
            m = m * (1 + gamma[:, None, :]) + beta[:, None, :]
            tokens: Tensor = self.queries
            if c.variant == "full":
                tokens = torch.cat([self.queries, self.wrench_token], dim=0)
            x = tokens[None].expand(b, -1, -1)
            weights = None
            last = len(self.blocks) - 1
            for i, block in enumerate(self.blocks):
                x, weights = block(x, m, need_weights=return_attention and i == last)
            x = self.final_norm(x)
            if return_attention and weights is not None:
                attention = weights.mean(dim=1)
            if c.is_dense:
                y = self.dense_head(x[:, :cells]).reshape(b, c.grid[0], c.grid[1], 4)
                deformation = y[..., 0:3]
                logits = y[..., 3]
                contact = torch.sigmoid(logits)
            u = x[:, cells] if c.variant == "full" else x[:, :cells].mean(dim=1)
            if pooled_readout and c.variant == "full":
                pooled_u = x[:, :cells].mean(dim=1)
        elif c.variant == "pooled_rgb":
            assert visual is not None
            u = torch.cat([self.vis_proj(visual).mean(dim=1), s], dim=-1)
        else:
            u = s

        z, wrench_norm, fstar_norm = self._readout(u)
        pooled_wrench = pooled_fstar = None
        if pooled_u is not None:
            _, pooled_wrench, pooled_fstar = self._readout(pooled_u)
        return DecoderOutput(
            deformation=deformation,
            contact=contact,
            wrench=wrench_norm * nrm.wrench_std + nrm.wrench_mean,
            fstar=fstar_norm * nrm.fstar_std[0] + nrm.fstar_mean[0],
            latent=z,
            attention=attention,
            contact_logits=logits,
            wrench_norm=wrench_norm,
            fstar_norm=fstar_norm,
            pooled_wrench_norm=pooled_wrench,
            pooled_fstar_norm=pooled_fstar,
        )

    def _readout(self, u: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """SPEC's latent and heads on ``u``: ``(z, wrench_norm, fstar_norm)``."""
        z = F.gelu(self.latent(u))
        return z, self.wrench_head(z), self.fstar_head(z)[:, 0]

    # ------------------------------------------------------------------ stats & I/O
    def set_normalization(self, stats: NormalizationStats) -> None:
        """Copy training-set normalization statistics into the ``norm.*`` buffers.

        Args:
            stats: from :func:`zerotouch.nn.compute_normalization`.

        Raises:
            zerotouch.InvalidInputError: a statistic has the wrong length or is not
                finite, or a std/scale is not > 0.
        """
        for name, length in Normalization.SHAPES.items():
            n = self.config.state_dim if length is None else length
            value = torch.as_tensor(getattr(stats, name), dtype=torch.float32).reshape(-1)
            if value.numel() != n:
                raise InvalidInputError(
                    f"stats.{name}: expected {n} values, found {value.numel()}"
                )
            if not bool(torch.isfinite(value).all()):
                raise InvalidInputError(f"stats.{name}: expected finite values, found NaN or inf")
            if not name.endswith("_mean") and not bool((value > 0).all()):
                raise InvalidInputError(f"stats.{name}: expected values > 0, found {value.tolist()}")
            buffer = getattr(self.norm, name)
            with torch.no_grad():
                buffer.copy_(value.to(buffer.device))

    def export(self, path: str | PathLike[str], *, dtype: torch.dtype = torch.float32) -> None:
        """Write the SPEC section 1 safetensors checkpoint.

        Args:
            path: destination file (``.safetensors``).
            dtype: tensor dtype in the file: float32 (default, exact) or float16 /
                bfloat16 (half the size; the loader widens them to float32).
        """
        checkpoint.export(self, path, dtype=dtype)

    @classmethod
    def from_checkpoint(cls, path: str | PathLike[str]) -> ZeroTouchDecoder:
        """Load a checkpoint written by :meth:`export`, strictly, for fine-tuning.

        Args:
            path: a ``.safetensors`` checkpoint.

        Returns:
            A decoder in training mode with the checkpoint's weights and statistics.
        """
        config = checkpoint.read_config(path)
        model = cls(config)
        expected = {name: tuple(t.shape) for name, t in model.state_dict().items()}
        model.load_state_dict(checkpoint.read_tensors(path, config, expected), strict=True)
        return model

    def extra_repr(self) -> str:
        """The variant and sizes, for ``print(model)``."""
        c = self.config
        return f"variant={c.variant!r}, dim={c.dim}, depth={c.depth}, heads={c.heads}"


def from_checkpoint(path: str | PathLike[str]) -> ZeroTouchDecoder:
    """Load a SPEC checkpoint into a new :class:`ZeroTouchDecoder`, strictly.

    F16/BF16 tensors are widened to float32. Every tensor of the variant must be
    present with its exact shape, nothing else may be, and every value is finite.

    Args:
        path: a ``.safetensors`` checkpoint.

    Returns:
        The decoder (training mode, float32, CPU), ready for fine-tuning or export.

    Raises:
        zerotouch.CheckpointNotFoundError: the file does not exist.
        zerotouch.CheckpointError: anything wrong with the file; the message names
            the tensor or config key and gives expected versus found.
    """
    return ZeroTouchDecoder.from_checkpoint(path)

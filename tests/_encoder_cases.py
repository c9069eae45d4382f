"""Seeded random DINOv2 models (transformers and timm layouts) for the encoder tests.

Nothing is downloaded: the models are built from a config with seeded random
weights, and every LayerNorm, layer scale and bias is moved off its init value.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np
import torch

SMALL = dict(hidden_size=64, num_hidden_layers=2, num_attention_heads=4, image_size=518, patch_size=14)
VIT_S = dict(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, image_size=518, patch_size=14)


def perturb(model: torch.nn.Module, seed: int) -> None:
    """Move every LayerNorm, layer-scale and bias parameter off its init value."""
    gen = torch.Generator().manual_seed(seed + 1000)
    with torch.no_grad():
        for name, p in model.named_parameters():
            noise = torch.randn(p.shape, generator=gen)
            if "lambda1" in name or name.endswith(".gamma"):
                p.copy_(0.5 + torch.rand(p.shape, generator=gen))
            elif ("norm" in name or "layernorm" in name) and name.endswith("weight"):
                p.copy_(1.0 + 0.2 * noise)
            elif name.endswith("bias"):
                p.copy_(0.05 * noise)
            elif "cls_token" in name or "position_embeddings" in name or "pos_embed" in name:
                p.copy_(0.5 * noise)


def hf_model(seed: int = 0, **overrides: Any) -> Any:
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(seed)
    config = Dinov2Config(**{**SMALL, **overrides})
    config._attn_implementation = "eager"
    model = Dinov2Model(config).eval()
    perturb(model, seed)
    return model


def save_hf(model: Any, folder: pathlib.Path) -> pathlib.Path:
    model.save_pretrained(folder, safe_serialization=True)
    return folder


def hf_tokens(model: Any, pixels: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        out = model(pixel_values=torch.from_numpy(pixels)).last_hidden_state
    return out[:, 1:].numpy()


def hf_to_timm(state: dict[str, torch.Tensor], layers: int) -> dict[str, torch.Tensor]:
    """Rename a transformers Dinov2Model state dict to timm's layout."""
    out = {
        "cls_token": state["embeddings.cls_token"],
        "pos_embed": state["embeddings.position_embeddings"],
        "patch_embed.proj.weight": state["embeddings.patch_embeddings.projection.weight"],
        "patch_embed.proj.bias": state["embeddings.patch_embeddings.projection.bias"],
        "norm.weight": state["layernorm.weight"],
        "norm.bias": state["layernorm.bias"],
    }
    for i in range(layers):
        h, t = f"encoder.layer.{i}", f"blocks.{i}"
        a = f"{h}.attention.attention"
        out[f"{t}.attn.qkv.weight"] = torch.cat([state[f"{a}.{n}.weight"] for n in ("query", "key", "value")])
        out[f"{t}.attn.qkv.bias"] = torch.cat([state[f"{a}.{n}.bias"] for n in ("query", "key", "value")])
        pairs = {
            "norm1": "norm1",
            "norm2": "norm2",
            "attn.proj": "attention.output.dense",
            "mlp.fc1": "mlp.fc1",
            "mlp.fc2": "mlp.fc2",
        }
        for tn, hn in pairs.items():
            out[f"{t}.{tn}.weight"] = state[f"{h}.{hn}.weight"]
            out[f"{t}.{tn}.bias"] = state[f"{h}.{hn}.bias"]
        out[f"{t}.ls1.gamma"] = state[f"{h}.layer_scale1.lambda1"]
        out[f"{t}.ls2.gamma"] = state[f"{h}.layer_scale2.lambda1"]
    return {k: v.contiguous() for k, v in out.items()}


def pixels(batch: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((batch, 3, height, width)).astype(np.float32)


def photo(height: int, width: int, seed: int) -> np.ndarray:
    """A photo-like uint8 RGB image: smooth shading, a few sharp-edged shapes, noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    img = np.zeros((height, width, 3))
    for c in range(3):
        a, b, p = rng.uniform(-1, 1, 3)
        img[..., c] = 128 + 60 * np.sin(a * yy / 17 + b * xx / 23 + p * 6)
    for _ in range(6):
        cy, cx, r = rng.uniform(0, height), rng.uniform(0, width), rng.uniform(5, max(6, min(height, width) / 3))
        mask = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        img[mask] = rng.uniform(0, 255, 3)
    img += rng.normal(0, 12, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)

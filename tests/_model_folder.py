"""A model folder laid out as the bundled one (``encoder/`` + ``decoder.safetensors``),
with seeded random weights: a small transformers DINOv2 and a ``zerotouch.nn`` decoder."""

from __future__ import annotations

import pathlib


def make_model_folder(root: pathlib.Path, image_size: int) -> pathlib.Path:
    """Write the folder at ``root`` (patch 8, hidden 32; decoder dim 16) and return it."""
    import torch
    from transformers import Dinov2Config, Dinov2Model

    from zerotouch.nn import DecoderConfig, ZeroTouchDecoder

    torch.manual_seed(0)
    config = Dinov2Config(
        image_size=image_size, patch_size=8, hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64
    )
    Dinov2Model(config).eval().save_pretrained(root / "encoder", safe_serialization=True)
    decoder = ZeroTouchDecoder(DecoderConfig(visual_dim=32, dim=16, depth=1, heads=2, state_hidden=16, latent_dim=16))
    decoder.export(root / "decoder.safetensors")
    return root

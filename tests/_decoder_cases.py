"""Random-weight decoders and inputs shared by the zerotouch.nn and parity tests."""

from __future__ import annotations

import numpy as np
import torch

from zerotouch.nn import DecoderConfig, ZeroTouchDecoder

VARIANTS = ["state_only", "pooled_rgb", "attention_film", "tactile_map", "full"]
ATTENTION = {"attention_film", "tactile_map", "full"}
DENSE = {"tactile_map", "full"}

#: Sizes that catch layout mistakes: heads not a power of two, latent_dim != dim,
#: a non-default grid, state_dim > 1, odd widths.
SIZES: dict[str, dict] = {
    "default": {},
    "odd3": dict(visual_dim=10, state_dim=3, dim=36, depth=2, heads=3, mlp_ratio=2,
                 state_hidden=8, latent_dim=20, grid=(3, 5), layer_norm_eps=1e-3),
    "odd6": dict(visual_dim=17, state_dim=1, dim=36, depth=1, heads=6, mlp_ratio=3,
                 state_hidden=5, latent_dim=50, grid=(2, 7)),
}


def config(variant: str, sizes: str) -> DecoderConfig:
    return DecoderConfig(variant=variant, **SIZES[sizes])


def random_decoder(c: DecoderConfig, seed: int = 0) -> ZeroTouchDecoder:
    """A decoder with every tensor random, norm buffers included (stds > 0)."""
    model = ZeroTouchDecoder(c)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if name.endswith("_std") or name.endswith("deform_scale"):
                t.copy_(0.5 + torch.rand(t.shape, generator=gen))
            elif name.endswith("_mean"):
                t.copy_(torch.randn(t.shape, generator=gen))
            else:
                fan_in = t.shape[-1] if t.ndim == 2 and name.endswith("weight") else 1
                t.copy_(torch.randn(t.shape, generator=gen) / max(fan_in, 1) ** 0.5)
    return model.eval()


def random_inputs(c: DecoderConfig, b: int, n: int, seed: int = 1):
    """float32 numpy (visual, gripper, gravity); gravity has non-unit norm."""
    rng = np.random.default_rng(seed)
    visual = rng.standard_normal((b, n, c.visual_dim)).astype(np.float32)
    gripper = rng.standard_normal((b, c.state_dim)).astype(np.float32)
    gravity = (rng.standard_normal((b, 3)) * rng.uniform(0.5, 9.81, (b, 1))).astype(np.float32)
    return visual, gripper, gravity


def torch_forward(model: ZeroTouchDecoder, visual, gripper, gravity):
    with torch.no_grad():
        return model(torch.from_numpy(visual), torch.from_numpy(gripper),
                     torch.from_numpy(gravity), return_attention=True)

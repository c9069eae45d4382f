"""Parity: zerotouch.ContactDecoder (Rust) vs the zerotouch.nn forward (PyTorch) vs
the independent numpy reference, on random-weight checkpoints of every variant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import reference_numpy
import zerotouch
from _decoder_cases import (
    ATTENTION,
    DENSE,
    SIZES,
    VARIANTS,
    config,
    random_decoder,
    random_inputs,
    torch_forward,
)
from zerotouch.nn import from_checkpoint

FIELDS = ("deformation", "contact", "wrench", "fstar", "latent", "attention")


def _close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    np.testing.assert_allclose(np.asarray(got, np.float64), np.asarray(want, np.float64),
                               rtol=1e-4, atol=1e-4, err_msg=what)


def _check(pred, out, ref, variant: str, b: int, n: int, c) -> None:
    expect_none = {
        "deformation": variant not in DENSE,
        "contact": variant not in DENSE,
        "attention": variant not in ATTENTION,
    }
    shapes = {
        "deformation": (b, *c.grid, 3), "contact": (b, *c.grid), "wrench": (b, 6),
        "fstar": (b,), "latent": (b, c.latent_dim), "attention": (b, c.num_tokens, n),
    }
    for field in FIELDS:
        got = getattr(pred, field)
        if expect_none.get(field, False):
            assert got is None, field
            assert getattr(out, field) is None and getattr(ref, field) is None, field
            continue
        assert isinstance(got, np.ndarray) and got.dtype == np.float32, field
        assert got.shape == shapes[field], (field, got.shape)
        _close(got, getattr(out, field).numpy(), f"{field}: rust vs torch")
        _close(got, getattr(ref, field), f"{field}: rust vs numpy")


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("sizes", list(SIZES))
def test_rust_matches_torch_and_numpy(variant: str, sizes: str, tmp_path: Path) -> None:
    c = config(variant, sizes)
    model = random_decoder(c, seed=100 + VARIANTS.index(variant) * 10 + list(SIZES).index(sizes))
    path = tmp_path / "m.safetensors"
    model.export(path)
    decoder = zerotouch.ContactDecoder.load(str(path))
    for key, value in c.to_dict().items():
        got = decoder.config[key]
        assert (list(got) if key == "grid" else got) == value, key
    cfg, tensors = reference_numpy.load(str(path))
    for b, n in [(1, 1), (3, 7), (1, 7), (3, 1)]:
        visual, gripper, gravity = random_inputs(c, b, n, seed=b * 10 + n)
        out = torch_forward(model, visual, gripper, gravity)
        ref = reference_numpy.forward(cfg, tensors, visual, gripper, gravity)
        pred = decoder.predict(visual, gripper, gravity, return_attention=True)
        _check(pred, out, ref, variant, b, n, c)
        plain = decoder.predict(visual, gripper, gravity)
        assert plain.attention is None
        _close(plain.wrench, pred.wrench, "wrench without attention")


@pytest.mark.parametrize("variant", ["pooled_rgb", "full"])
def test_gripper_vector_and_torch_tensors(variant: str, tmp_path: Path) -> None:
    """A (B,) gripper is S = 1; CPU torch tensors are accepted as array-likes."""
    c = config(variant, "odd6")  # state_dim 1
    model = random_decoder(c, seed=7)
    model.export(tmp_path / "m.safetensors")
    decoder = zerotouch.ContactDecoder.load(str(tmp_path / "m.safetensors"))
    visual, gripper, gravity = random_inputs(c, 3, 5, seed=2)
    out = torch_forward(model, visual, gripper, gravity)
    pred = decoder.predict(torch.from_numpy(visual), gripper[:, 0], torch.from_numpy(gravity))
    _close(pred.wrench, out.wrench.numpy(), "wrench")
    _close(pred.fstar, out.fstar.numpy(), "fstar")


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
@pytest.mark.parametrize("variant", ["state_only", "full"])
def test_half_precision_checkpoints_match_widened_weights(
    dtype: torch.dtype, variant: str, tmp_path: Path
) -> None:
    c = config(variant, "odd3")
    path = tmp_path / "h.safetensors"
    random_decoder(c, seed=9).export(path, dtype=dtype)
    widened = from_checkpoint(path).eval()  # the F16/BF16 values as float32
    decoder = zerotouch.ContactDecoder.load(str(path))
    cfg, tensors = reference_numpy.load_bf16_as_f32(str(path))
    visual, gripper, gravity = random_inputs(c, 3, 7, seed=4)
    out = torch_forward(widened, visual, gripper, gravity)
    ref = reference_numpy.forward(cfg, tensors, visual, gripper, gravity)
    pred = decoder.predict(visual, gripper, gravity, return_attention=True)
    _check(pred, out, ref, variant, 3, 7, c)

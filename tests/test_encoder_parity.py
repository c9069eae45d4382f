"""VisualEncoder against transformers' Dinov2Model and timm's DINOv2 ViT, with
seeded random weights (no download): tokens within 1e-4 abs + 1e-4 rel."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
import torch
from _encoder_cases import VIT_S, hf_model, hf_to_timm, hf_tokens, pixels, save_hf
from safetensors.torch import save_file

import zerotouch

TOL = dict(atol=1e-4, rtol=1e-4)


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, pathlib.Path]:
    model = hf_model(seed=1)
    return model, save_hf(model, tmp_path_factory.mktemp("small"))


@pytest.mark.parametrize(
    "height, width, batch",
    [(224, 224, 2), (518, 518, 1), (224, 308, 2), (308, 224, 1), (14, 42, 3)],
)
def test_small_config_matches_transformers(small: tuple[object, pathlib.Path], height: int, width: int, batch: int) -> None:
    model, folder = small
    encoder = zerotouch.VisualEncoder.load(folder, num_threads=2)
    x = pixels(batch, height, width, seed=height + width)
    want = hf_tokens(model, x)
    got = encoder.encode_pixels(x)
    assert got.shape == want.shape == (batch, (height // 14) * (width // 14), 64)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, **TOL)


def test_cls_token_and_file_path(small: tuple[object, pathlib.Path]) -> None:
    model, folder = small
    encoder = zerotouch.VisualEncoder.load(folder / "model.safetensors", num_threads=1)
    x = pixels(2, 224, 280, seed=5)
    with torch.no_grad():
        full = model(pixel_values=torch.from_numpy(x)).last_hidden_state.numpy()
    out = encoder.encode_pixels(x, return_cls=True)
    assert isinstance(out, zerotouch.EncoderOutput)
    np.testing.assert_allclose(out.tokens, full[:, 1:], **TOL)
    np.testing.assert_allclose(out.cls, full[:, 0], **TOL)


def test_row_split_and_per_sample_paths_agree(small: tuple[object, pathlib.Path]) -> None:
    """Batch 3 on 2 threads runs two samples one per thread and one split by rows."""
    _, folder = small
    one = zerotouch.VisualEncoder.load(folder, num_threads=1)
    two = zerotouch.VisualEncoder.load(folder, num_threads=2)
    x = pixels(3, 224, 224, seed=9)
    np.testing.assert_allclose(two.encode_pixels(x), one.encode_pixels(x), atol=1e-6, rtol=1e-6)
    for i in range(3):
        np.testing.assert_allclose(two.encode_pixels(x[i : i + 1])[0], one.encode_pixels(x)[i], atol=1e-6, rtol=1e-6)


def test_vit_s_config_at_224_matches_transformers(tmp_path: pathlib.Path) -> None:
    model = hf_model(seed=2, **VIT_S)
    encoder = zerotouch.VisualEncoder.load(save_hf(model, tmp_path), num_threads=2)
    assert encoder.config["hidden_size"] == 384 and encoder.config["num_hidden_layers"] == 12
    x = pixels(1, 224, 224, seed=3)
    np.testing.assert_allclose(encoder.encode_pixels(x), hf_tokens(model, x), **TOL)


def test_timm_layout_gives_the_same_tokens(small: tuple[object, pathlib.Path], tmp_path: pathlib.Path) -> None:
    model, folder = small
    state = hf_to_timm(model.state_dict(), layers=2)  # type: ignore[attr-defined]
    save_file(state, tmp_path / "timm.safetensors")
    hf = zerotouch.VisualEncoder.load(folder, num_threads=2)
    # timm does not store the head count; DINOv2 heads are 64 wide, so a
    # 64-wide model has one head: give the timm file its own 1-head twin.
    timm_enc = zerotouch.VisualEncoder.load(tmp_path / "timm.safetensors", num_threads=2)
    assert timm_enc.layout == "timm" and hf.layout == "huggingface"
    assert timm_enc.config["num_attention_heads"] == 1
    one_head = hf_model(seed=1, num_attention_heads=1)
    one_head.load_state_dict(model.state_dict())  # type: ignore[attr-defined]
    for h, w in [(224, 224), (518, 518), (224, 308)]:
        x = pixels(1, h, w, seed=h * w)
        np.testing.assert_allclose(timm_enc.encode_pixels(x), hf_tokens(one_head, x), **TOL)


def test_timm_model_matches(tmp_path: pathlib.Path) -> None:
    """timm's own vit_small_patch14_dinov2 (random weights, narrowed) at its native grid."""
    import timm

    torch.manual_seed(4)
    model = timm.create_model(
        "vit_small_patch14_dinov2", pretrained=False, img_size=224, embed_dim=128, depth=2, num_heads=2
    ).eval()
    from _encoder_cases import perturb

    perturb(model, 4)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, tmp_path / "timm.safetensors")
    encoder = zerotouch.VisualEncoder.load(tmp_path / "timm.safetensors", num_threads=2)
    assert encoder.config["num_attention_heads"] == 2 and encoder.config["image_size"] == 224
    x = pixels(2, 224, 224, seed=6)
    with torch.no_grad():
        want = model.forward_features(torch.from_numpy(x))[:, 1:].numpy()
    np.testing.assert_allclose(encoder.encode_pixels(x), want, **TOL)


def test_torch_hub_interpolation_option(small: tuple[object, pathlib.Path]) -> None:
    """interpolation="torch_hub": the facebookresearch model's scale_factor=(g'+0.1)/g."""
    model, folder = small
    encoder = zerotouch.VisualEncoder.load(folder, num_threads=2, interpolation="torch_hub")
    assert encoder.interpolation == "torch_hub"
    pos = model.embeddings.position_embeddings.detach()  # type: ignore[attr-defined]
    g, d = 37, 64
    grid = pos[:, 1:].reshape(1, g, g, d).permute(0, 3, 1, 2)
    h, w = 16, 22
    resized = torch.nn.functional.interpolate(
        grid, scale_factor=((h + 0.1) / g, (w + 0.1) / g), mode="bicubic", antialias=False
    )
    assert resized.shape[-2:] == (h, w)
    new_pos = torch.cat([pos[:, :1], resized.permute(0, 2, 3, 1).reshape(1, h * w, d)], dim=1)
    x = pixels(1, h * 14, w * 14, seed=8)
    emb = model.embeddings  # type: ignore[attr-defined]
    with torch.no_grad():
        tokens = emb.patch_embeddings(torch.from_numpy(x))
        hidden = torch.cat([emb.cls_token, tokens], dim=1) + new_pos
        hidden = model.encoder(hidden).last_hidden_state  # type: ignore[attr-defined]
        want = model.layernorm(hidden)[:, 1:].numpy()  # type: ignore[attr-defined]
    np.testing.assert_allclose(encoder.encode_pixels(x), want, **TOL)
    default = zerotouch.VisualEncoder.load(folder, num_threads=2)
    assert np.abs(default.encode_pixels(x) - want).max() > 1e-3

"""ZeroTouch (RGB images to contact in one call) and the token cache."""

from __future__ import annotations

import pathlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from _encoder_cases import hf_model, photo, save_hf
from test_decoder_load import checkpoint

import zerotouch
from zerotouch.vision import TokenCache


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> tuple[pathlib.Path, pathlib.Path]:
    tmp = tmp_path_factory.mktemp("zt")
    enc = save_hf(hf_model(seed=7, num_hidden_layers=1), tmp / "enc")
    dec = checkpoint(tmp, visual_dim=64, dim=16, heads=2)
    return enc, dec


def test_predict_equals_encoder_then_decoder(models: tuple[pathlib.Path, pathlib.Path]) -> None:
    enc_path, dec_path = models
    encoder = zerotouch.VisualEncoder.load(enc_path, num_threads=2)
    decoder = zerotouch.ContactDecoder.load(dec_path, num_threads=2)
    model = zerotouch.ZeroTouch(encoder, decoder)
    assert model.encoder is encoder and model.decoder is decoder
    images = np.stack([photo(240, 320, seed=s) for s in range(2)])
    gripper = np.array([[0.3], [0.7]], np.float32)
    gravity = np.array([[0, 0, -1], [0, 1, 0]], np.float32)
    got = model.predict(images, gripper, gravity, return_attention=True)
    want = decoder.predict(encoder.encode(images), gripper, gravity, return_attention=True)
    for field in ("deformation", "contact", "wrench", "fstar", "latent", "attention"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    one = zerotouch.ZeroTouch.load(enc_path, dec_path, num_threads=1).predict(images[0], 0.3, gravity[0])
    np.testing.assert_allclose(one.wrench, want.wrench[0], rtol=1e-5, atol=1e-6)
    # Shared across threads.
    with ThreadPoolExecutor(max_workers=3) as pool:
        outs = list(pool.map(lambda _: model.predict(images, gripper, gravity).fstar, range(6)))
    for f in outs:
        np.testing.assert_allclose(f, want.fstar, rtol=1e-6, atol=1e-7)


def test_hidden_size_must_match_visual_dim(models: tuple[pathlib.Path, pathlib.Path], tmp_path: pathlib.Path) -> None:
    enc_path, _ = models
    encoder = zerotouch.VisualEncoder.load(enc_path)
    decoder = zerotouch.ContactDecoder.load(checkpoint(tmp_path, visual_dim=32, dim=16, heads=2))
    with pytest.raises(zerotouch.InvalidInputError, match="encoder: expected hidden size 32"):
        zerotouch.ZeroTouch(encoder, decoder)


def test_token_cache_round_trip(models: tuple[pathlib.Path, pathlib.Path], tmp_path: pathlib.Path) -> None:
    enc_path, _ = models
    encoder = zerotouch.VisualEncoder.load(enc_path, num_threads=2)
    images = np.stack([photo(100, 150, seed=s) for s in range(5)])
    frames = np.array([40, 10, 30, 20, 50])
    cache = TokenCache.build(encoder, images, frames, tmp_path / "cache", batch_size=2, crop_size=98, shortest_edge=112)
    want = encoder.encode(images, shortest_edge=112, crop_size=98)
    assert len(cache) == 5 and cache.tokens.shape == (5, 49, 64)
    np.testing.assert_array_equal(cache[30], want[2])
    np.testing.assert_array_equal(cache[[50, 10, 10]], want[[4, 1, 1]])
    assert 20 in cache and 21 not in cache
    with pytest.raises(zerotouch.InvalidInputError, match="frames"):
        cache[[10, 11]]
    reopened = TokenCache.open(tmp_path / "cache")
    np.testing.assert_array_equal(reopened[np.array([[20, 40]])], want[[[3, 0]]])
    assert reopened.meta["crop_size"] == 98
    assert reopened.meta["precision"] == "fp32" and reopened.meta["kernel"] == encoder.kernel
    # An iterable of single images works too; an existing cache is not overwritten.
    with pytest.raises(zerotouch.InvalidInputError, match="path"):
        TokenCache.build(encoder, iter(images), frames, tmp_path / "cache")
    again = TokenCache.build(encoder, iter(images), frames, tmp_path / "cache", overwrite=True, crop_size=98, shortest_edge=112)
    np.testing.assert_array_equal(again.tokens, cache.tokens)
    with pytest.raises(zerotouch.InvalidInputError, match="images: expected 6 images"):
        TokenCache.build(encoder, images, np.arange(6), tmp_path / "short")
    with pytest.raises(zerotouch.InvalidInputError, match="frames: expected unique"):
        TokenCache.build(encoder, images, np.zeros(5, int), tmp_path / "dup")

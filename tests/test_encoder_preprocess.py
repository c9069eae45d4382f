"""VisualEncoder preprocessing against transformers' BitImageProcessor (the slow
Pillow path, DINOv2's preprocessor_config.json) on photo-like images."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
from _encoder_cases import hf_model, hf_tokens, photo, save_hf

import zerotouch

MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32).reshape(3, 1, 1)
STD = np.array([0.229, 0.224, 0.225], dtype=np.float32).reshape(3, 1, 1)


def processor(**overrides: object) -> object:
    from transformers import BitImageProcessor

    # facebook/dinov2-small's preprocessor_config.json, written out (no download).
    config = dict(
        do_convert_rgb=True,
        do_normalize=True,
        do_rescale=True,
        do_resize=True,
        do_center_crop=True,
        crop_size={"height": 224, "width": 224},
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
        resample=3,
        rescale_factor=1 / 255,
        size={"shortest_edge": 256},
    )
    config.update(overrides)
    return BitImageProcessor(**config)


@pytest.fixture(scope="module")
def encoder(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, zerotouch.VisualEncoder]:
    model = hf_model(seed=3)
    folder = save_hf(model, tmp_path_factory.mktemp("prep"))
    return model, zerotouch.VisualEncoder.load(folder, num_threads=2)


SIZES = [(480, 640), (300, 200), (256, 256), (227, 1000), (100, 90), (224, 224), (1080, 1920)]


@pytest.mark.parametrize("height, width", SIZES)
def test_preprocess_matches_bit_image_processor(encoder: tuple[object, zerotouch.VisualEncoder], height: int, width: int) -> None:
    _, enc = encoder
    img = photo(height, width, seed=height * 7 + width)
    want = processor()(img, return_tensors="np")["pixel_values"]  # type: ignore[operator]
    got = enc.preprocess(img[None])
    assert got.shape == want.shape == (1, 3, 224, 224)
    # Within 1/255 per pixel before normalization (in practice: identical).
    unnorm = lambda x: x * STD + MEAN  # noqa: E731
    diff = np.abs(unnorm(got) - unnorm(want))
    assert diff.max() <= 1 / 255 + 1e-5, diff.max()
    assert np.mean(diff > 1e-5) < 1e-3
    np.testing.assert_allclose(enc.preprocess(img), got[0])


def test_other_crop_and_no_crop(encoder: tuple[object, zerotouch.VisualEncoder]) -> None:
    _, enc = encoder
    img = photo(240, 427, seed=11)
    want = processor(crop_size={"height": 196, "width": 308}, size={"shortest_edge": 224})(img, return_tensors="np")["pixel_values"]  # type: ignore[operator]
    got = enc.preprocess(img, shortest_edge=224, crop_size=(196, 308))
    assert np.abs(got - want[0]).max() * 0.229 <= 1 / 255 + 1e-5
    # No crop: one resize to the nearest multiples of 14 (224 x 398 -> 224 x 392).
    whole = enc.preprocess(img, shortest_edge=224, crop_size=None)
    assert whole.shape == (3, 224, 392)
    want = processor(do_center_crop=False, size={"height": 224, "width": 392})(img, return_tensors="np")["pixel_values"]  # type: ignore[operator]
    assert np.abs(whole - want[0]).max() * 0.229 <= 1 / 255 + 1e-5


def test_encode_equals_processor_then_model(encoder: tuple[object, zerotouch.VisualEncoder]) -> None:
    model, enc = encoder
    images = np.stack([photo(300, 400, seed=s) for s in range(2)])
    pixel_values = processor()(list(images), return_tensors="np")["pixel_values"]  # type: ignore[operator]
    want = hf_tokens(model, pixel_values.astype(np.float32))
    np.testing.assert_allclose(enc.encode(images), want, atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(enc.encode(images[0]), want[0], atol=1e-4, rtol=1e-4)
    # Floats in [0, 1] are rounded to uint8 first.
    np.testing.assert_array_equal(enc.encode(images.astype(np.float64) / 255), enc.encode(images))

"""The frozen patch encoder: shapes, determinism, patch order and the documented formula."""

from __future__ import annotations

import numpy as np
import pytest

from zerotouch.encoders import TOKEN_DIM, PatchEncoder


def _images(n: int, size: int = 32, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def test_shapes_and_dtype() -> None:
    enc = PatchEncoder(patch=8)
    t = enc(_images(3))
    assert t.shape == (3, 16, TOKEN_DIM) and t.dtype == np.float32
    assert enc(_images(1)[0]).shape == (16, TOKEN_DIM)
    assert enc.num_tokens(33, 47) == 4 * 5
    assert enc(np.zeros((1, 33, 47, 3), np.uint8)).shape == (1, 20, TOKEN_DIM)


def test_deterministic_across_instances_and_batches() -> None:
    imgs = _images(5)
    a = PatchEncoder(seed=3)(imgs)
    b = PatchEncoder(seed=3)(imgs, batch=2)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[2], PatchEncoder(seed=3)(imgs[2]))
    assert not np.allclose(a, PatchEncoder(seed=4)(imgs))


def test_tokens_are_layer_normalised() -> None:
    t = PatchEncoder()(_images(2))
    np.testing.assert_allclose(t.mean(-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(t.var(-1), 1.0, rtol=1e-3)


def test_row_major_patch_order_and_locality() -> None:
    enc = PatchEncoder(patch=8)
    img = _images(1)[0]
    changed = img.copy()
    changed[8:16, 16:24] = 255 - changed[8:16, 16:24]  # patch row 1, column 2
    a, b = enc(img), enc(changed)
    diff = np.abs(a - b).max(axis=-1)
    assert np.flatnonzero(diff > 0).tolist() == [1 * 4 + 2]


def test_matches_the_documented_formula() -> None:
    enc = PatchEncoder(patch=4, hidden=16, seed=1, dim=8)
    img = _images(1, size=8, seed=2)[0]
    rng = np.random.default_rng(1)
    w1 = rng.standard_normal((48, 16)) / np.sqrt(48)
    b1 = 0.1 * rng.standard_normal(16)
    w2 = rng.standard_normal((16, 8)) / np.sqrt(16)
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
    x = (img / 255.0 - mean) / std
    tokens = []
    for r in range(2):
        for c in range(2):
            patch = x[r * 4 : (r + 1) * 4, c * 4 : (c + 1) * 4].reshape(-1)
            omega = 1.0 / 10000.0 ** (np.arange(2) / 2)
            pos = np.concatenate([np.sin(r * omega), np.cos(r * omega), np.sin(c * omega), np.cos(c * omega)])
            t = np.tanh(patch @ w1 + b1) @ w2 + pos
            tokens.append((t - t.mean()) / np.sqrt(t.var() + 1e-6))
    np.testing.assert_allclose(enc(img), np.array(tokens), rtol=1e-4, atol=1e-4)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="images"):
        PatchEncoder()(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="at least"):
        PatchEncoder(patch=16)(np.zeros((1, 8, 8, 3), np.uint8))

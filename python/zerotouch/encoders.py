"""Image encoders: wrist RGB images -> visual tokens for the decoder.

- :class:`ModelEncoder` / :func:`bundled_encoder`: a trained DINOv2-architecture
  encoder run by :class:`zerotouch.VisualEncoder` in Rust (the bundled model's
  ``encoder/``), at its training resolution;
- :class:`PatchEncoder`: a frozen, deterministic random patch projection (below).

PatchEncoder
------------

ZeroTouch deployments encode the wrist image with a frozen **DINOv2 ViT-S/14**
backbone and feed its 384-d patch tokens to the decoder. No pretrained weights can be
downloaded here, so the simulated pipeline uses :class:`PatchEncoder`, a stand-in
with the same interface and output layout:

1. the image (H, W, 3) uint8 is scaled to [0, 1] and normalised with the ImageNet
   mean/std (as DINOv2's preprocessing does);
2. it is cut into non-overlapping ``patch x patch`` patches in row-major order
   (``N = (H // patch) * (W // patch)`` tokens; a remainder border is dropped);
3. each flattened patch (``3 * patch^2`` values, channel-last) goes through a fixed
   two-layer random projection ``t = LN(W2 tanh(W1 x + b1) + P)`` where ``W1``
   (``hidden x 3 patch^2``), ``b1`` and ``W2`` (``384 x hidden``) are drawn once from
   ``numpy.random.default_rng(seed)`` (Gaussian, variance-preserving scale), ``P`` is
   a fixed 2-D sine/cosine embedding of the patch's grid position (so tokens carry
   their location, like DINOv2 tokens do) and ``LN`` is a parameter-free layer norm
   over the 384 features (DINOv2 ends with a LayerNorm too).

Nothing is trained: the same seed gives bit-identical tokens on every machine. The
decoder never depends on ``N`` or on how the tokens were made, so real DINOv2 ViT-S/14
patch tokens (``(N, 384)``, e.g. 256 tokens for a 224x224 image) drop in unchanged:
train and infer with them instead and nothing else changes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PatchEncoder", "ModelEncoder", "bundled_encoder", "TOKEN_DIM"]

TOKEN_DIM = 384
_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def _position_embedding(rows: int, cols: int, dim: int) -> NDArray[np.float32]:
    """Fixed 2-D sine/cosine position embedding, (rows * cols, dim)."""
    quarter = dim // 4
    omega = 1.0 / (10000.0 ** (np.arange(quarter, dtype=np.float64) / quarter))
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    out_r = r.reshape(-1, 1) * omega[None]
    out_c = c.reshape(-1, 1) * omega[None]
    emb = np.concatenate([np.sin(out_r), np.cos(out_r), np.sin(out_c), np.cos(out_c)], axis=1)
    return emb.astype(np.float32)


def _image_batch(images: Any) -> tuple[NDArray[Any], bool]:
    """``images`` as a (B, H, W, 3) array, and whether it was a single (H, W, 3) image."""
    arr = np.asarray(images)
    single = arr.ndim == 3
    if single:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f"images: expected (H, W, 3) or (B, H, W, 3), found {arr.shape}")
    return arr, single


class PatchEncoder:
    """Frozen random patch projection producing DINOv2-shaped (N, 384) tokens.

    Args:
        patch: patch size in pixels (DINOv2 ViT-S/14 uses 14).
        hidden: width of the hidden random layer.
        seed: seed of the fixed weights.
        dim: token width (384 = DINOv2 ViT-S).
    """

    def __init__(self, patch: int = 8, hidden: int = 256, seed: int = 0, dim: int = TOKEN_DIM) -> None:
        if patch < 1 or hidden < 1 or dim < 4 or dim % 4:
            raise ValueError(f"patch, hidden, dim: expected patch >= 1, hidden >= 1, dim % 4 == 0, found {patch}, {hidden}, {dim}")
        self.patch = int(patch)
        self.hidden = int(hidden)
        self.seed = int(seed)
        self.dim = int(dim)
        rng = np.random.default_rng(seed)
        fan_in = 3 * patch * patch
        self._w1 = (rng.standard_normal((fan_in, hidden)) / np.sqrt(fan_in)).astype(np.float32)
        self._b1 = (0.1 * rng.standard_normal(hidden)).astype(np.float32)
        self._w2 = (rng.standard_normal((hidden, dim)) / np.sqrt(hidden)).astype(np.float32)

    def num_tokens(self, height: int, width: int) -> int:
        """Number of tokens for an image of ``height x width`` pixels."""
        return (height // self.patch) * (width // self.patch)

    def __call__(self, images: ArrayLike, *, batch: int = 256) -> NDArray[np.float32]:
        """Encode images.

        Args:
            images: (H, W, 3) or (B, H, W, 3) uint8 RGB (floats are taken as [0, 1]).
            batch: images per internal chunk (bounds memory).

        Returns:
            (N, 384) tokens for one image, (B, N, 384) for a batch, float32.
        """
        arr, single = _image_batch(images)
        b, h, w, _ = arr.shape
        p = self.patch
        rows, cols = h // p, w // p
        if rows == 0 or cols == 0:
            raise ValueError(f"images: expected at least {p}x{p} pixels, found {h}x{w}")
        pos = _position_embedding(rows, cols, self.dim)
        out = np.empty((b, rows * cols, self.dim), dtype=np.float32)
        for s in range(0, b, batch):
            chunk = arr[s : s + batch, : rows * p, : cols * p]
            x = chunk.astype(np.float32)
            if np.issubdtype(chunk.dtype, np.integer):
                x /= 255.0
            x = (x - _MEAN) / _STD
            n = x.shape[0]
            x = x.reshape(n, rows, p, cols, p, 3).transpose(0, 1, 3, 2, 4, 5).reshape(n, rows * cols, -1)
            t = np.tanh(x @ self._w1 + self._b1) @ self._w2 + pos
            t -= t.mean(axis=-1, keepdims=True)
            t /= np.sqrt((t * t).mean(axis=-1, keepdims=True) + 1e-6)
            out[s : s + n] = t
        return out[0] if single else out


class ModelEncoder:
    """A DINOv2-architecture encoder folder run by :class:`zerotouch.VisualEncoder`.

    Callable like :class:`PatchEncoder`: ``(H, W, 3)`` or ``(B, H, W, 3)`` uint8
    images -> ``(N, D)`` / ``(B, N, D)`` float32 patch tokens. Images are resized
    (shortest edge) and centre-cropped to ``image_size`` (the ``config.json`` value
    the encoder was trained at; renders of that size pass unchanged), rescaled and
    ImageNet-normalised in Rust.

    Args:
        path: the encoder folder (``config.json`` + ``model.safetensors``).
        num_threads: Rust thread pool size (default: all cores).
    """

    def __init__(self, path: str | os.PathLike[str], *, num_threads: int | None = None) -> None:
        from zerotouch._core import VisualEncoder

        self.path = Path(path)
        config: dict[str, Any] = json.loads((self.path / "config.json").read_text()) if self.path.is_dir() else {}
        self.encoder = VisualEncoder.load(self.path, num_threads=num_threads)
        self.image_size = int(config.get("image_size", self.encoder.config.get("image_size", 224)))
        self.dim = int(self.encoder.hidden_size)

    def __call__(self, images: Any, *, batch: int = 256) -> NDArray[np.float32]:
        """Patch tokens of one image (N, D) or a batch (B, N, D)."""
        arr, single = _image_batch(images)
        s = self.image_size
        out = [
            np.asarray(self.encoder.encode(arr[i : i + batch], shortest_edge=s, crop_size=s), np.float32)
            for i in range(0, arr.shape[0], batch)
        ]
        tokens = np.concatenate(out, axis=0)
        return tokens[0] if single else tokens


def bundled_encoder(*, num_threads: int | None = None) -> ModelEncoder:
    """The bundled model's encoder (``zerotouch.data.bundled_model_dir() / "encoder"``)."""
    from zerotouch.data import bundled_model_dir

    return ModelEncoder(bundled_model_dir() / "encoder", num_threads=num_threads)

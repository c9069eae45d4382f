"""A token cache for training on frozen visual tokens.

Encode a dataset's images once with the Rust :class:`zerotouch.VisualEncoder` into
a memory-mapped ``.npy`` array keyed by frame, so that training reads tokens, not
images::

    encoder = zerotouch.VisualEncoder.load("dinov2-small")
    cache = TokenCache.build(encoder, images, frames, "cache/dinov2-small")
    tokens = TokenCache.open("cache/dinov2-small")[frame_indices]   # (B, N, D)

The cache is a folder with ``tokens.npy`` (F, N, D) float32, ``frames.npy`` (F,)
int64 and ``meta.json`` (the encoder config and the preprocessing). It is written to
temporary names and renamed when complete, so a crash never leaves a half cache.
"""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zerotouch._core import VisualEncoder
from zerotouch.errors import InvalidInputError

__all__ = ["TokenCache"]

_FORMAT = "zerotouch-token-cache"
_MAX_BATCH = 4096


def _batches(images: Any, batch_size: int) -> Iterable[np.ndarray]:
    """Yield (b, H, W, 3) batches from an array-like or an iterable of images/batches."""
    if hasattr(images, "shape") and hasattr(images, "__getitem__"):
        for start in range(0, len(images), batch_size):
            yield np.asarray(images[start : start + batch_size])
        return
    pending: list[np.ndarray] = []
    for item in images:
        arr = np.asarray(item)
        if arr.ndim == 4:
            if pending:
                yield np.stack(pending)
                pending = []
            yield arr
            continue
        pending.append(arr)
        if len(pending) == batch_size:
            yield np.stack(pending)
            pending = []
    if pending:
        yield np.stack(pending)


class TokenCache:
    """Patch tokens of a dataset's frames, memory-mapped and keyed by frame index.

    Attributes:
        path: the cache folder.
        tokens: (F, N, D) float32 memory map (read-only).
        frames: (F,) int64 frame index of each row.
        meta: the encoder config and preprocessing the cache was built with.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = pathlib.Path(path)
        meta_path = self.path / "meta.json"
        if not meta_path.is_file():
            raise InvalidInputError(f"path: expected a token cache folder with meta.json, found {self.path}")
        self.meta: dict[str, Any] = json.loads(meta_path.read_text())
        if self.meta.get("format") != _FORMAT:
            raise InvalidInputError(f"path: expected format {_FORMAT!r}, found {self.meta.get('format')!r}")
        self.tokens: np.memmap = np.load(self.path / "tokens.npy", mmap_mode="r")
        self.frames: NDArray[np.int64] = np.load(self.path / "frames.npy")
        if self.tokens.shape[0] != self.frames.shape[0]:
            raise InvalidInputError(
                f"path: expected as many token rows as frames, found {self.tokens.shape[0]} and {self.frames.shape[0]}"
            )
        self._order = np.argsort(self.frames, kind="stable")
        self._sorted = self.frames[self._order]

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> TokenCache:
        """Open an existing cache folder."""
        return cls(path)

    @classmethod
    def build(
        cls,
        encoder: VisualEncoder,
        images: Any,
        frames: ArrayLike,
        path: str | os.PathLike[str],
        *,
        batch_size: int = 16,
        shortest_edge: int | None = 256,
        crop_size: int | tuple[int, int] | None = 224,
        overwrite: bool = False,
    ) -> TokenCache:
        """Encode every image once and write the cache.

        Args:
            encoder: the VisualEncoder.
            images: (F, H, W, 3) uint8 array-like (numpy array, memory map), or an
                iterable of (H, W, 3) images or (b, H, W, 3) batches, in frame order.
            frames: (F,) unique integer frame index of each image (the key).
            path: the cache folder to create.
            batch_size: images per encoder call (1 to 4096).
            shortest_edge, crop_size: the preprocessing (as VisualEncoder.encode).
            overwrite: replace an existing cache.

        Returns:
            The opened TokenCache.
        """
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or not 1 <= batch_size <= _MAX_BATCH:
            raise InvalidInputError(f"batch_size: expected an int in [1, {_MAX_BATCH}], found {batch_size!r}")
        keys = np.asarray(frames)
        if keys.ndim != 1 or keys.size == 0 or keys.dtype.kind not in "iu":
            raise InvalidInputError(f"frames: expected a non-empty 1-d integer array, found {keys.dtype} {keys.shape}")
        keys = keys.astype(np.int64)
        if np.unique(keys).size != keys.size:
            raise InvalidInputError("frames: expected unique frame indices, found duplicates")
        out = pathlib.Path(path)
        if (out / "meta.json").exists() and not overwrite:
            raise InvalidInputError(f"path: expected a new folder (or overwrite=True), found an existing cache {out}")
        out.mkdir(parents=True, exist_ok=True)
        tmp_tokens = out / "tokens.npy.partial"
        memmap: np.memmap | None = None
        row = 0
        try:
            for batch in _batches(images, batch_size):
                tok = encoder.encode(batch, shortest_edge=shortest_edge, crop_size=crop_size)
                if tok.ndim == 2:
                    tok = tok[None]
                if memmap is None:
                    memmap = np.lib.format.open_memmap(
                        tmp_tokens, mode="w+", dtype=np.float32, shape=(keys.size, *tok.shape[1:])
                    )
                if row + tok.shape[0] > keys.size:
                    raise InvalidInputError(f"images: expected {keys.size} images (one per frame), found more")
                memmap[row : row + tok.shape[0]] = tok
                row += tok.shape[0]
            if row != keys.size or memmap is None:
                raise InvalidInputError(f"images: expected {keys.size} images (one per frame), found {row}")
            memmap.flush()
            del memmap
            np.save(out / "frames.npy.partial.npy", keys)
            os.replace(tmp_tokens, out / "tokens.npy")
            os.replace(out / "frames.npy.partial.npy", out / "frames.npy")
            meta = {
                "format": _FORMAT,
                "encoder": encoder.config,
                "layout": encoder.layout,
                "interpolation": encoder.interpolation,
                "precision": encoder.precision,
                "kernel": encoder.kernel,
                "shortest_edge": shortest_edge,
                "crop_size": crop_size,
            }
            (out / "meta.json").write_text(json.dumps(meta, indent=1))
        finally:
            for leftover in (tmp_tokens, out / "frames.npy.partial.npy"):
                if leftover.exists():
                    leftover.unlink()
        return cls(out)

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def __contains__(self, frame: object) -> bool:
        try:
            self.rows(np.asarray([frame]))
        except (InvalidInputError, TypeError, ValueError):
            return False
        return True

    def rows(self, frames: ArrayLike) -> NDArray[np.int64]:
        """Row of each frame index in :attr:`tokens` (InvalidInputError if absent)."""
        keys = np.asarray(frames)
        if keys.dtype.kind not in "iu":
            raise InvalidInputError(f"frames: expected integer frame indices, found dtype {keys.dtype}")
        keys = keys.astype(np.int64)
        pos = np.searchsorted(self._sorted, keys)
        pos = np.clip(pos, 0, len(self._sorted) - 1)
        missing = self._sorted[pos] != keys
        if np.any(missing):
            raise InvalidInputError(f"frames: expected cached frame indices, found {keys[missing].ravel()[:5].tolist()} not in the cache")
        return self._order[pos]

    def __getitem__(self, frames: ArrayLike) -> NDArray[np.float32]:
        """Tokens of one frame (N, D) or of an array of frames (..., N, D)."""
        rows = self.rows(frames)
        if rows.ndim == 0:
            return np.asarray(self.tokens[int(rows)])
        flat = rows.ravel()
        order = np.argsort(flat, kind="stable")
        out = np.empty((flat.size, *self.tokens.shape[1:]), dtype=np.float32)
        out[order] = self.tokens[flat[order]]
        return out.reshape(*rows.shape, *self.tokens.shape[1:])

    def __repr__(self) -> str:
        return f"TokenCache({str(self.path)!r}, frames={len(self)}, tokens={tuple(self.tokens.shape)})"

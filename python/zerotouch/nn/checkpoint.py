"""Write and read the SPEC section 1 safetensors checkpoint from PyTorch.

This module knows the file format only; :mod:`zerotouch.nn.model` builds the
module from what it reads (``from_checkpoint``), so the import goes one way.
"""

from __future__ import annotations

import json
import os
from os import PathLike
from typing import TYPE_CHECKING

import torch

from zerotouch.errors import CheckpointError, CheckpointNotFoundError, InvalidInputError
from zerotouch.nn.config import DecoderConfig

if TYPE_CHECKING:
    from zerotouch.nn.model import ZeroTouchDecoder

__all__ = ["export", "read_config", "read_tensors", "CONFIG_KEY"]

#: The safetensors metadata key holding the config JSON.
CONFIG_KEY = "zerotouch_config"

_FILE_DTYPES = (torch.float32, torch.float16, torch.bfloat16)


def export(
    model: ZeroTouchDecoder,
    path: str | PathLike[str],
    *,
    dtype: torch.dtype = torch.float32,
) -> None:
    """Write ``model`` as a SPEC checkpoint: its ``state_dict`` (contiguous, CPU,
    ``dtype``) and the config JSON under the metadata key ``zerotouch_config``.

    Args:
        model: the decoder to save.
        path: destination file.
        dtype: float32 (default), float16 or bfloat16.

    Raises:
        zerotouch.InvalidInputError: an unsupported ``dtype`` or a non-finite weight
            (a checkpoint with NaN/inf would be rejected by every loader).
    """
    from safetensors.torch import save_file

    if dtype not in _FILE_DTYPES:
        raise InvalidInputError(
            f"dtype: expected torch.float32, torch.float16 or torch.bfloat16, found {dtype}"
        )
    tensors: dict[str, torch.Tensor] = {}
    for name, value in model.state_dict().items():
        t = value.detach().to(device="cpu", dtype=torch.float32)
        if not bool(torch.isfinite(t).all()):
            raise InvalidInputError(f"{name}: expected finite values, found NaN or inf")
        tensors[name] = t.to(dtype).contiguous().clone()
    metadata = {CONFIG_KEY: json.dumps(model.config.to_dict())}
    save_file(tensors, os.fspath(path), metadata=metadata)


def read_config(path: str | PathLike[str]) -> DecoderConfig:
    """Read and validate only the config of a checkpoint.

    Args:
        path: a ``.safetensors`` checkpoint.

    Returns:
        Its :class:`DecoderConfig`.

    Raises:
        zerotouch.CheckpointNotFoundError: the file does not exist.
        zerotouch.CheckpointError: unreadable file, missing or malformed config.
    """
    from safetensors import safe_open

    path = os.fspath(path)
    if not os.path.exists(path):
        raise CheckpointNotFoundError(f"{path}: checkpoint file not found")
    try:
        with safe_open(path, framework="pt") as f:
            metadata = f.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from exc
    return _parse_config(metadata)


def _parse_config(metadata: dict[str, str]) -> DecoderConfig:
    if CONFIG_KEY not in metadata:
        raise CheckpointError(f"{CONFIG_KEY}: expected a metadata key, found it missing")
    try:
        data = json.loads(metadata[CONFIG_KEY])
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{CONFIG_KEY}: expected a JSON object, found invalid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise CheckpointError(f"{CONFIG_KEY}: expected a JSON object, found {type(data).__name__}")
    for key in ("format", "version"):
        if key not in data:
            raise CheckpointError(f"{key}: expected a config key, found it missing")
    try:
        return DecoderConfig.from_dict(data)
    except InvalidInputError as exc:
        raise CheckpointError(str(exc)) from exc


def read_tensors(
    path: str | PathLike[str], config: DecoderConfig, expected: dict[str, tuple[int, ...]]
) -> dict[str, torch.Tensor]:
    """Read every tensor of a checkpoint, strictly, as float32.

    F16/BF16 tensors are widened to float32. Every tensor in ``expected`` must be
    present with its exact shape, nothing else may be, and every value is finite.

    Args:
        path: a ``.safetensors`` checkpoint.
        config: its config (for messages).
        expected: tensor name -> shape (the model's ``state_dict`` table).

    Returns:
        The tensors by name.

    Raises:
        zerotouch.CheckpointError: anything wrong with the file; the message names
            the tensor and gives expected versus found.
    """
    from safetensors import safe_open

    loaded: dict[str, torch.Tensor] = {}
    try:
        with safe_open(os.fspath(path), framework="pt") as f:
            names = set(f.keys())
            extra = sorted(names - set(expected))
            if extra:
                raise CheckpointError(
                    f"{extra[0]}: expected no such tensor for variant {config.variant!r}, "
                    f"found it ({len(extra)} unexpected tensor(s))"
                )
            for name, shape in expected.items():
                if name not in names:
                    raise CheckpointError(f"{name}: expected tensor of shape {shape}, found none")
                t = f.get_tensor(name)
                if t.dtype not in _FILE_DTYPES:
                    raise CheckpointError(f"{name}: expected dtype F32, F16 or BF16, found {t.dtype}")
                if tuple(t.shape) != shape:
                    raise CheckpointError(
                        f"{name}: expected shape {shape}, found {tuple(t.shape)}"
                    )
                t = t.to(torch.float32)
                if not bool(torch.isfinite(t).all()):
                    raise CheckpointError(f"{name}: expected finite values, found NaN or inf")
                loaded[name] = t
    except CheckpointError:
        raise
    except Exception as exc:
        raise CheckpointError(f"{os.fspath(path)}: corrupt safetensors file ({exc})") from exc
    return loaded

"""VisualEncoder: bad inputs raise InvalidInputError naming the argument; the
loader is strict (CheckpointError naming the tensor, expected vs found)."""

from __future__ import annotations

import json
import pathlib
import shutil
import sys
import threading
import time

import numpy as np
import pytest
from _encoder_cases import hf_model, pixels, save_hf
from safetensors.numpy import load_file, save_file

import zerotouch


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    return save_hf(hf_model(seed=5, num_hidden_layers=1), tmp_path_factory.mktemp("errors"))


@pytest.fixture(scope="module")
def encoder(folder: pathlib.Path) -> zerotouch.VisualEncoder:
    return zerotouch.VisualEncoder.load(folder, num_threads=2)


@pytest.mark.parametrize(
    "value, words",
    [
        (np.zeros((3, 224, 224), np.float32), "4-d"),
        (np.zeros((1, 3, 224, 224), np.uint8), "float"),
        (np.zeros((1, 3, 224, 224), bool), "float"),
        (np.full((1, 3, 224, 224), "x"), "float"),
        (np.zeros((1, 3, 225, 224), np.float32), "multiples of the patch size 14"),
        (np.zeros((1, 3, 0, 224), np.float32), "multiples"),
        (np.zeros((1, 4, 224, 224), np.float32), "(B, 3, H, W)"),
        (np.zeros((0, 3, 224, 224), np.float32), "B >= 1"),
    ],
)
def test_bad_pixel_values(encoder: zerotouch.VisualEncoder, value: np.ndarray, words: str) -> None:
    with pytest.raises(zerotouch.InvalidInputError, match="pixel_values") as info:
        encoder.encode_pixels(value)
    assert words in str(info.value)


def test_nan_pixel_values(encoder: zerotouch.VisualEncoder) -> None:
    x = pixels(2, 28, 28)
    x[1, 2, 3, 4] = np.nan
    with pytest.raises(zerotouch.InvalidInputError, match="pixel_values: expected finite values, found NaN in image 1"):
        encoder.encode_pixels(x)


@pytest.mark.parametrize(
    "value, name",
    [
        (np.zeros((32, 32, 4), np.uint8), "images"),
        (np.zeros((32, 32), np.uint8), "images"),
        (np.full((32, 32, 3), 1.5), "images"),
        (np.full((32, 32, 3), np.nan), "images"),
        (np.full((32, 32, 3), 300), "images"),
        (np.full((32, 32, 3), "a"), "images"),
    ],
)
def test_bad_images(encoder: zerotouch.VisualEncoder, value: np.ndarray, name: str) -> None:
    with pytest.raises(zerotouch.InvalidInputError, match=name):
        encoder.encode(value)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(crop_size=225), "crop_size"),
        (dict(crop_size=0), "crop_size"),
        (dict(crop_size=(224,)), "crop_size"),
        (dict(crop_size="x"), "crop_size"),
        (dict(shortest_edge=-1), "shortest_edge"),
        (dict(shortest_edge="x"), "shortest_edge"),
        (dict(shortest_edge=10**9), "shortest_edge"),
    ],
)
def test_bad_preprocessing_sizes(encoder: zerotouch.VisualEncoder, kwargs: dict, name: str) -> None:
    with pytest.raises(zerotouch.InvalidInputError, match=name):
        encoder.encode(np.zeros((32, 32, 3), np.uint8), **kwargs)


def test_bad_load_arguments(folder: pathlib.Path) -> None:
    for kwargs, name in [
        (dict(precision="fp16"), "precision"),
        (dict(precision=16), "precision"),
        (dict(interpolation="bilinear"), "interpolation"),
        (dict(num_threads=0), "num_threads"),
        (dict(num_threads=-1), "num_threads"),
        (dict(num_threads=2**40), "num_threads"),
    ]:
        with pytest.raises(zerotouch.InvalidInputError, match=name):
            zerotouch.VisualEncoder.load(folder, **kwargs)


def _variant(folder: pathlib.Path, tmp: pathlib.Path, edit) -> pathlib.Path:  # type: ignore[no-untyped-def]
    out = tmp / "variant"
    shutil.copytree(folder, out)
    tensors = load_file(out / "model.safetensors")
    edit(tensors)
    save_file(tensors, out / "model.safetensors")
    return out


def test_strict_loader(folder: pathlib.Path, tmp_path: pathlib.Path) -> None:
    q = "encoder.layer.0.attention.attention.query.weight"
    cases = [
        (lambda t: t.pop(q), f"checkpoint {q}: expected a tensor of shape (64, 64), found no such tensor"),
        (lambda t: t.update(extra=np.zeros(2, np.float32)), "checkpoint extra: expected no such tensor"),
        (lambda t: t.update({q: np.zeros((64, 32), np.float32)}), f"checkpoint {q}: expected shape (64, 64), found shape (64, 32)"),
        (lambda t: t.update({q: np.zeros((64, 64), np.int32)}), "dtype F32, F16 or BF16"),
        (lambda t: t.update({"layernorm.bias": np.full(64, np.inf, np.float32)}), "checkpoint layernorm.bias: expected finite values"),
    ]
    for i, (edit, message) in enumerate(cases):
        path = _variant(folder, tmp_path / str(i), edit)
        with pytest.raises(zerotouch.CheckpointError) as info:
            zerotouch.VisualEncoder.load(path)
        assert message in str(info.value)


def test_bad_files(folder: pathlib.Path, tmp_path: pathlib.Path) -> None:
    with pytest.raises(zerotouch.CheckpointNotFoundError):
        zerotouch.VisualEncoder.load(tmp_path / "missing")
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes((folder / "model.safetensors").read_bytes()[:5000])
    with pytest.raises(zerotouch.CheckpointError, match="truncated or corrupt"):
        zerotouch.VisualEncoder.load(corrupt)
    no_config = tmp_path / "alone"
    no_config.mkdir()
    shutil.copy(folder / "model.safetensors", no_config / "model.safetensors")
    with pytest.raises(zerotouch.CheckpointError, match="config.json"):
        zerotouch.VisualEncoder.load(no_config)
    relu = tmp_path / "relu"
    shutil.copytree(folder, relu)
    config = json.loads((relu / "config.json").read_text())
    config["hidden_act"] = "relu"
    (relu / "config.json").write_text(json.dumps(config))
    with pytest.raises(zerotouch.CheckpointError, match="hidden_act: expected \"gelu\""):
        zerotouch.VisualEncoder.load(relu)


def test_concurrent_calls_and_gil_release(encoder: zerotouch.VisualEncoder) -> None:
    from concurrent.futures import ThreadPoolExecutor

    jobs = [pixels(1 + i % 3, 28 * (1 + i % 2), 42, seed=i) for i in range(8)]
    want = [encoder.encode_pixels(x) for x in jobs]
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(encoder.encode_pixels, jobs))
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, atol=1e-6, rtol=1e-6)

    big = pixels(2, 224, 224)
    encoder.encode_pixels(big)
    done = threading.Event()
    calls = 0

    def work() -> None:
        nonlocal calls
        start = time.perf_counter()
        while time.perf_counter() - start < 0.3:
            encoder.encode_pixels(big)
            calls += 1
        done.set()

    counter = 0
    old = sys.getswitchinterval()
    sys.setswitchinterval(2.0)
    try:
        worker = threading.Thread(target=work)
        worker.start()
        while not done.is_set():
            counter += 1
            time.sleep(1e-4)
        worker.join()
    finally:
        sys.setswitchinterval(old)
    assert calls >= 1 and counter > 20, (counter, calls)

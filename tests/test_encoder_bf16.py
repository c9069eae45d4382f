"""precision="bf16" for VisualEncoder and ZeroTouch: the kernel path, and the
accuracy gates against independent fp32 references (seeded random weights).

- Tokens: per image, ``||bf16 - ref||_F / ||ref||_F <= 1%``, ``ref`` the
  transformers ``Dinov2Model`` tokens (fp32) of the same pixel values.
- ZeroTouch: wrench, F* and deformation within 1% of the reference output's
  range (max abs error), the reference being the numpy SPEC decoder on the
  transformers tokens of transformers' own preprocessing (BitImageProcessor).

The AMX path is checked against AVX512-BF16 and fp32 in the Rust tests
(``src/vision/tests.rs``), which can pick the kernel.
"""

from __future__ import annotations

import pathlib
from pathlib import Path

import numpy as np
import pytest
from _decoder_cases import random_decoder
from _encoder_cases import VIT_S, hf_model, hf_tokens, photo, pixels, save_hf
from test_encoder_preprocess import processor

import reference_numpy
import zerotouch
from zerotouch.nn import DecoderConfig

BF16_PATHS = {"amx-bf16", "avx512-bf16"}


def _cpu_has_bf16() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " avx512_bf16" in flags or " amx_bf16" in flags


def _rel(got: np.ndarray, want: np.ndarray) -> float:
    return max(float(np.linalg.norm(g - w) / np.linalg.norm(w)) for g, w in zip(got, want))


@pytest.fixture(scope="module")
def vit_s(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, pathlib.Path]:
    model = hf_model(seed=21, **VIT_S)
    return model, save_hf(model, tmp_path_factory.mktemp("vit_s"))


def test_fp32_is_the_default(vit_s: tuple[object, pathlib.Path]) -> None:
    _, folder = vit_s
    enc = zerotouch.VisualEncoder.load(folder, num_threads=1)
    assert enc.precision == "fp32" and enc.kernel in {"fp32-avx512", "fp32-avx2", "fp32-faer"}
    assert enc.kernel in repr(enc)


def test_bf16_tokens_within_one_percent(vit_s: tuple[object, pathlib.Path]) -> None:
    model, folder = vit_s
    if not _cpu_has_bf16():
        with pytest.warns(RuntimeWarning, match="bf16"):
            enc = zerotouch.VisualEncoder.load(folder, precision="bf16")
        assert enc.precision == "fp32"
        return
    enc = zerotouch.VisualEncoder.load(folder, precision="bf16", num_threads=2)
    assert enc.precision == "bf16" and enc.kernel in BF16_PATHS
    # Batch 2 on 2 threads (one sample per thread in attention), then batch 1
    # (attention per head) at a non-square size (interpolated positions).
    for b, h, w in [(2, 224, 224), (1, 168, 252)]:
        x = pixels(b, h, w, seed=h + w)
        want = hf_tokens(model, x)
        got = enc.encode_pixels(x)
        assert got.shape == want.shape and got.dtype == np.float32
        rel = _rel(got, want)
        assert rel <= 0.01, f"{b}x{h}x{w}: ||bf16 - fp32|| / ||fp32|| = {rel:.4f}"
        # bf16 does round: not the fp32 result.
        assert rel > 1e-5


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A 3-layer encoder, a default-size `full` decoder, 8 photo-like frames and
    the fp32 reference outputs (transformers preprocessing and tokens, numpy decoder)."""
    tmp = tmp_path_factory.mktemp("pipeline")
    enc_model = hf_model(seed=23, num_hidden_layers=3)
    enc_path = save_hf(enc_model, tmp / "enc")
    c = DecoderConfig(variant="full", visual_dim=64, depth=2)
    dec_path = tmp / "dec.safetensors"
    random_decoder(c, seed=24).export(dec_path)
    images = np.stack([photo(240, 320, seed=s) for s in range(8)])
    rng = np.random.default_rng(5)
    gripper = rng.uniform(0, 1, (8, c.state_dim)).astype(np.float32)
    gravity = rng.standard_normal((8, 3)).astype(np.float32)
    px = processor()(list(images), return_tensors="np")["pixel_values"].astype(np.float32)  # type: ignore[operator]
    cfg, tensors = reference_numpy.load(str(dec_path))
    ref = reference_numpy.forward(cfg, tensors, hf_tokens(enc_model, px), gripper, gravity)
    return dict(enc=enc_path, dec=dec_path, inputs=(images, gripper, gravity), ref=ref)


def _gate(ref: object, got: object, field: str) -> None:
    want = np.asarray(getattr(ref, field), np.float64)
    have = np.asarray(getattr(got, field), np.float64)
    gate = 0.01 * (want.max() - want.min())
    err = np.abs(have - want).max()
    assert err <= gate, f"{field}: max error {err:.3g} > 1% of the range {gate:.3g}"


FIELDS = ["wrench", "fstar", "deformation"]


@pytest.mark.parametrize("field", FIELDS)
def test_zerotouch_with_a_bf16_encoder_within_one_percent_of_the_fp32_range(pipeline: dict, field: str) -> None:
    """The encoder's share: bf16 encoder, fp32 decoder."""
    encoder = zerotouch.VisualEncoder.load(pipeline["enc"], precision="bf16", num_threads=2)
    model = zerotouch.ZeroTouch(encoder, zerotouch.ContactDecoder.load(pipeline["dec"], num_threads=2))
    _gate(pipeline["ref"], model.predict(*pipeline["inputs"]), field)


# Both models in bf16: the decoder's bf16 products carry a correction of the weights'
# rounding (kernels::pack, compensated weights), without which F* missed this gate.
@pytest.mark.parametrize("field", FIELDS)
def test_zerotouch_load_bf16_within_one_percent_of_the_fp32_range(pipeline: dict, field: str) -> None:
    model = zerotouch.ZeroTouch.load(pipeline["enc"], pipeline["dec"], num_threads=2, precision="bf16")
    if not _cpu_has_bf16():
        assert model.encoder.precision == model.decoder.precision == "fp32"
        return
    assert model.encoder.kernel in BF16_PATHS and model.decoder.kernel in BF16_PATHS
    _gate(pipeline["ref"], model.predict(*pipeline["inputs"]), field)


def test_precision_is_validated(vit_s: tuple[object, pathlib.Path], tmp_path: pathlib.Path) -> None:
    _, folder = vit_s
    dec_path = tmp_path / "dec.safetensors"
    random_decoder(DecoderConfig(variant="full", visual_dim=384, depth=1)).export(dec_path)
    for bad in ["fp16", "BF16", 16]:
        with pytest.raises(zerotouch.InvalidInputError, match="precision"):
            zerotouch.VisualEncoder.load(folder, precision=bad)  # type: ignore[arg-type]
        with pytest.raises(zerotouch.InvalidInputError, match="precision"):
            zerotouch.ZeroTouch.load(folder, dec_path, precision=bad)  # type: ignore[arg-type]
    fp32 = zerotouch.ZeroTouch.load(folder, dec_path, num_threads=1)
    assert fp32.encoder.precision == fp32.decoder.precision == "fp32"

"""precision="bf16": the kernel path, and the accuracy gate against the fp32
reference (wrench, F*, deformation within 1% of the fp32 output's range)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import reference_numpy
import zerotouch
from _decoder_cases import DENSE, SIZES, VARIANTS, config, random_decoder, random_inputs

BF16_PATHS = {"amx-bf16", "avx512-bf16"}


def _cpu_has_bf16() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " avx512_bf16" in flags or " amx_bf16" in flags


# tactile_map's wrench and F* read the mean of the 432 query tokens: with random
# weights the samples differ little after that mean, and the bf16 rounding of the
# shared weights does not average out over the tokens (uncompensated: F* error
# 0.0081 against a gate of 0.0053). The bf16 products therefore compensate the
# weights' rounding for the rows' mean and, exactly, for the last row (the wrench
# token); see zerotouch::kernels::PackedWeight::from_weight_t_compensated.
def _cases() -> list:
    return [pytest.param(v, s) for s in ["default", "odd3"] for v in VARIANTS]


@pytest.mark.parametrize(("variant", "sizes"), _cases())
def test_bf16_within_one_percent_of_the_fp32_range(variant: str, sizes: str,
                                                    tmp_path: Path) -> None:
    c = config(variant, sizes)
    model = random_decoder(c, seed=300 + VARIANTS.index(variant) * 10 + list(SIZES).index(sizes))
    path = tmp_path / "m.safetensors"
    model.export(path)
    fp32 = zerotouch.ContactDecoder.load(str(path))
    assert fp32.precision == "fp32" and fp32.kernel.startswith("fp32-")
    if not _cpu_has_bf16():
        with pytest.warns(RuntimeWarning, match="bf16"):
            bf16 = zerotouch.ContactDecoder.load(str(path), precision="bf16")
        assert bf16.precision == "fp32"
        return
    bf16 = zerotouch.ContactDecoder.load(str(path), precision="bf16", num_threads=2)
    assert bf16.precision == "bf16" and bf16.kernel in BF16_PATHS
    cfg, tensors = reference_numpy.load(str(path))
    b, n = 8, 64 if sizes == "default" else 9
    visual, gripper, gravity = random_inputs(c, b, n, seed=7)
    ref = reference_numpy.forward(cfg, tensors, visual, gripper, gravity)
    got = bf16.predict(visual, gripper, gravity)
    fields = ["wrench", "fstar"] + (["deformation"] if variant in DENSE else [])
    for field in fields:
        want = np.asarray(getattr(ref, field), np.float64)
        have = np.asarray(getattr(got, field), np.float64)
        gate = 0.01 * (want.max() - want.min())
        err = np.abs(have - want).max()
        assert err <= gate, f"{field}: max error {err:.3g} > 1% of the range {gate:.3g}"


def test_precision_is_validated(tmp_path: Path) -> None:
    c = config("full", "odd3")
    path = tmp_path / "m.safetensors"
    random_decoder(c).export(path)
    with pytest.raises(zerotouch.InvalidInputError, match="precision"):
        zerotouch.ContactDecoder.load(str(path), precision="fp16")


def test_kernel_option_forces_a_path_and_is_validated(tmp_path: Path) -> None:
    c = config("full", "odd3")
    path = tmp_path / "m.safetensors"
    random_decoder(c, seed=5).export(path)
    with pytest.raises(zerotouch.InvalidInputError, match="kernel"):
        zerotouch.ContactDecoder.load(str(path), kernel="fp64-magic")
    with pytest.raises(zerotouch.InvalidInputError, match="kernel"):
        zerotouch.ContactDecoder.load(str(path), precision="fp32", kernel="avx512-bf16")
    faer = zerotouch.ContactDecoder.load(str(path), kernel="fp32-faer")
    assert faer.kernel == "fp32-faer" and faer.precision == "fp32"
    if not _cpu_has_bf16():
        return
    cfg, tensors = reference_numpy.load(str(path))
    visual, gripper, gravity = random_inputs(c, 4, 9, seed=2)
    ref = reference_numpy.forward(cfg, tensors, visual, gripper, gravity)
    outs = {}
    for kernel in sorted(BF16_PATHS):
        try:
            dec = zerotouch.ContactDecoder.load(str(path), kernel=kernel, num_threads=2)
        except zerotouch.InvalidInputError:
            continue  # not on this CPU (AMX needs the OS's permission too)
        assert dec.kernel == kernel and dec.precision == "bf16"
        outs[kernel] = got = dec.predict(visual, gripper, gravity)
        for field in ["wrench", "fstar", "deformation"]:
            want = np.asarray(getattr(ref, field), np.float64)
            err = np.abs(np.asarray(getattr(got, field), np.float64) - want).max()
            assert err <= 0.01 * (want.max() - want.min()), (kernel, field, err)
    assert "avx512-bf16" in outs

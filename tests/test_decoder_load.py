"""ContactDecoder.load: the strict checkpoint checks of SPEC section 1, and
predict's input validation (SPEC section 2).

Checkpoints are built here from SPEC's tensor table with numpy and the
``safetensors`` package (or a hand-written safetensors encoder for dtypes numpy
lacks and for deliberately unaligned data); no torch needed.
"""

from __future__ import annotations

import json
import pathlib
import struct
from typing import Any

import numpy as np
import pytest
from safetensors.numpy import save_file

import zerotouch

VARIANTS = ["state_only", "pooled_rgb", "attention_film", "tactile_map", "full"]
ATTENTION = {"attention_film", "tactile_map", "full"}


def make_config(variant: str = "full", **overrides: Any) -> dict[str, Any]:
    config: dict[str, Any] = {
        "format": "zerotouch-decoder",
        "version": 1,
        "variant": variant,
        "visual_dim": 6,
        "state_dim": 1,
        "dim": 8,
        "depth": 2,
        "heads": 2,
        "mlp_ratio": 2,
        "state_hidden": 5,
        "latent_dim": 7,
        "grid": [2, 3],
        "layer_norm_eps": 1e-5,
    }
    config.update(overrides)
    return config


def spec_shapes(c: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    """The SPEC section 1 tensor table for config ``c``."""
    d, dv, s, h, dz = c["dim"], c["visual_dim"], c["state_dim"], c["state_hidden"], c["latent_dim"]
    g, r, v = c["grid"][0] * c["grid"][1], int(c["mlp_ratio"] * d), c["variant"]
    shapes: dict[str, tuple[int, ...]] = {
        "norm.state_mean": (s,),
        "norm.state_std": (s,),
        "norm.wrench_mean": (6,),
        "norm.wrench_std": (6,),
        "norm.fstar_mean": (1,),
        "norm.fstar_std": (1,),
        "norm.deform_scale": (3,),
    }

    def lin(name: str, out: int, inp: int) -> None:
        shapes[f"{name}.weight"] = (out, inp)
        shapes[f"{name}.bias"] = (out,)

    def norm(name: str) -> None:
        shapes[f"{name}.weight"] = (d,)
        shapes[f"{name}.bias"] = (d,)

    lin("state_mlp.0", h, s + 3)
    lin("state_mlp.2", h, h)
    if v != "state_only":
        lin("vis_proj", d, dv)
    if v in ATTENTION:
        norm("vis_norm")
        lin("film", 2 * d, h)
        shapes["queries"] = (g, d)
        if v == "full":
            shapes["wrench_token"] = (1, d)
        for i in range(c["depth"]):
            p = f"blocks.{i}"
            for n in ("norm1", "norm2", "norm3"):
                norm(f"{p}.{n}")
            lin(f"{p}.self_attn.qkv", 3 * d, d)
            lin(f"{p}.self_attn.proj", d, d)
            lin(f"{p}.cross_attn.q", d, d)
            lin(f"{p}.cross_attn.kv", 2 * d, d)
            lin(f"{p}.cross_attn.proj", d, d)
            lin(f"{p}.mlp.fc1", r, d)
            lin(f"{p}.mlp.fc2", d, r)
        norm("final_norm")
    if v in ("full", "tactile_map"):
        lin("dense_head.fc1", d // 2, d)
        lin("dense_head.fc2", 4, d // 2)
    u = {"state_only": h, "pooled_rgb": d + h}.get(v, d)
    lin("latent", dz, u)
    lin("wrench_head", 6, dz)
    lin("fstar_head", 1, dz)
    return shapes


def random_tensors(config: dict[str, Any], seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    tensors = {}
    for name, shape in spec_shapes(config).items():
        if name.endswith("_std") or name.endswith("deform_scale"):
            value = rng.uniform(0.5, 1.5, shape)
        else:
            value = rng.normal(0.0, 1.0 / np.sqrt(shape[-1]), shape)
        tensors[name] = value.astype(np.float32)
    return tensors


def save(path: pathlib.Path, tensors: dict[str, np.ndarray], config: Any) -> pathlib.Path:
    metadata = None if config is None else {"zerotouch_config": config if isinstance(config, str) else json.dumps(config)}
    save_file(tensors, str(path), metadata=metadata)
    return path


def write_raw(
    path: pathlib.Path,
    tensors: dict[str, tuple[str, tuple[int, ...], bytes]],
    metadata: dict[str, str] | None,
) -> pathlib.Path:
    """A minimal safetensors encoder: no header padding, tensors in the given
    order (so data offsets can be deliberately unaligned)."""
    header: dict[str, Any] = {}
    if metadata is not None:
        header["__metadata__"] = metadata
    offset, blobs = 0, []
    for name, (dtype, shape, data) in tensors.items():
        header[name] = {"dtype": dtype, "shape": list(shape), "data_offsets": [offset, offset + len(data)]}
        offset += len(data)
        blobs.append(data)
    text = json.dumps(header).encode()
    path.write_bytes(struct.pack("<Q", len(text)) + text + b"".join(blobs))
    return path


def checkpoint(tmp_path: pathlib.Path, variant: str = "full", seed: int = 0, **overrides: Any) -> pathlib.Path:
    config = make_config(variant, **overrides)
    return save(tmp_path / f"{variant}.safetensors", random_tensors(config, seed), config)


def inputs(config: dict[str, Any], batch: int = 2, tokens: int = 5, seed: int = 1) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    visual = rng.normal(size=(batch, tokens, config["visual_dim"])).astype(np.float32)
    gripper = rng.normal(size=(batch, config["state_dim"])).astype(np.float32)
    gravity = rng.normal(size=(batch, 3)).astype(np.float32)
    return visual, gripper, gravity


def load_error(path: pathlib.Path) -> str:
    with pytest.raises(zerotouch.CheckpointError) as info:
        zerotouch.ContactDecoder.load(path)
    return str(info.value)


# ------------------------------------------------------------------ loading ---


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_loads_and_predicts_the_spec_shapes(tmp_path: pathlib.Path, variant: str) -> None:
    config = make_config(variant)
    decoder = zerotouch.ContactDecoder.load(checkpoint(tmp_path, variant))
    assert decoder.variant == variant
    assert decoder.config == config
    assert variant in repr(decoder)
    out = decoder.predict(*inputs(config, batch=3, tokens=4), return_attention=True)
    assert out.wrench.shape == (3, 6) and out.wrench.dtype == np.float32
    assert out.fstar.shape == (3,)
    assert out.latent.shape == (3, 7)
    dense = variant in ("full", "tactile_map")
    assert (out.deformation is not None) == dense and (out.contact is not None) == dense
    if dense:
        assert out.deformation.shape == (3, 2, 3, 3) and out.contact.shape == (3, 2, 3)
        assert np.all((out.contact > 0) & (out.contact < 1))
    if variant in ATTENTION:
        tokens = 6 + (variant == "full")
        assert out.attention.shape == (3, tokens, 4)
        np.testing.assert_allclose(out.attention.sum(axis=-1), 1.0, rtol=1e-5)
    else:
        assert out.attention is None
    assert "wrench=[3, 6]" in repr(out)
    assert decoder.predict(*inputs(config)).attention is None


def test_path_like_and_thread_count(tmp_path: pathlib.Path) -> None:
    path = checkpoint(tmp_path)
    a = zerotouch.ContactDecoder.load(path, num_threads=1)
    b = zerotouch.ContactDecoder.load(str(path), num_threads=2)
    assert (a.num_threads, b.num_threads) == (1, 2)
    x = inputs(make_config(), batch=3)
    np.testing.assert_allclose(a.predict(*x).wrench, b.predict(*x).wrench, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="num_threads"):
        zerotouch.ContactDecoder.load(path, num_threads=0)


def test_missing_file_names_its_path(tmp_path: pathlib.Path) -> None:
    missing = tmp_path / "nope" / "decoder.safetensors"
    with pytest.raises(zerotouch.CheckpointNotFoundError) as info:
        zerotouch.ContactDecoder.load(missing)
    assert isinstance(info.value, FileNotFoundError)
    assert str(missing) in str(info.value)


def test_missing_tensor(tmp_path: pathlib.Path) -> None:
    config = make_config()
    tensors = random_tensors(config)
    del tensors["blocks.1.cross_attn.kv.weight"]
    message = load_error(save(tmp_path / "x.safetensors", tensors, config))
    assert "blocks.1.cross_attn.kv.weight" in message
    assert "(16, 8)" in message and "no such tensor" in message


def test_unexpected_tensor(tmp_path: pathlib.Path) -> None:
    config = make_config("pooled_rgb")
    tensors = random_tensors(config)
    tensors["queries"] = np.zeros((6, 8), np.float32)  # only attention variants have it
    message = load_error(save(tmp_path / "x.safetensors", tensors, config))
    assert "queries" in message and "unexpected" in message


def test_wrong_shape_names_expected_and_found(tmp_path: pathlib.Path) -> None:
    config = make_config()
    tensors = random_tensors(config)
    tensors["film.weight"] = np.zeros((16, 4), np.float32)
    message = load_error(save(tmp_path / "x.safetensors", tensors, config))
    assert "film.weight" in message
    assert "expected shape (16, 5)" in message and "found shape (16, 4)" in message


@pytest.mark.parametrize("dtype", [np.float64, np.int32, np.int64, np.uint8])
def test_wrong_dtype(tmp_path: pathlib.Path, dtype: Any) -> None:
    config = make_config()
    tensors = random_tensors(config)
    tensors["norm.wrench_std"] = tensors["norm.wrench_std"].astype(dtype)
    message = load_error(save(tmp_path / "x.safetensors", tensors, config))
    assert "norm.wrench_std" in message and "F32, F16 or BF16" in message


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_weight(tmp_path: pathlib.Path, bad: float) -> None:
    config = make_config()
    tensors = random_tensors(config)
    tensors["blocks.0.mlp.fc1.bias"][3] = bad
    message = load_error(save(tmp_path / "x.safetensors", tensors, config))
    assert "blocks.0.mlp.fc1.bias" in message and "finite" in message and "index 3" in message


def test_missing_and_malformed_config(tmp_path: pathlib.Path) -> None:
    tensors = random_tensors(make_config())
    message = load_error(save(tmp_path / "a.safetensors", tensors, None))
    assert "zerotouch_config" in message
    message = load_error(save(tmp_path / "b.safetensors", tensors, "{'dim': 8"))
    assert "zerotouch_config" in message and "malformed JSON" in message
    message = load_error(save(tmp_path / "c.safetensors", tensors, "[1, 2]"))
    assert "zerotouch_config" in message and "JSON object" in message


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("format", "other-format", '"zerotouch-decoder"'),
        ("version", 2, "expected 1"),
        ("variant", "transformer", "state_only"),
        ("heads", 3, "divisor of dim"),
        ("dim", 0, "positive integer"),
        ("visual_dim", "384", "positive integer"),
        ("grid", [18], "[gh, gw]"),
        ("layer_norm_eps", -1.0, "positive"),
        ("mlp_ratio", 0.3, "mlp_ratio"),
    ],
)
def test_bad_config_values_name_the_key(tmp_path: pathlib.Path, key: str, value: Any, expected: str) -> None:
    config = make_config(**{key: value})
    tensors = random_tensors(make_config())
    message = load_error(save(tmp_path / "x.safetensors", tensors, config))
    assert f"zerotouch_config.{key}" in message and expected in message
    assert json.dumps(value) in message or str(value) in message


def test_missing_config_key(tmp_path: pathlib.Path) -> None:
    config = make_config()
    del config["state_hidden"]
    message = load_error(save(tmp_path / "x.safetensors", random_tensors(make_config()), config))
    assert "zerotouch_config.state_hidden" in message and "missing" in message


def test_odd_dim_for_the_dense_head(tmp_path: pathlib.Path) -> None:
    config = make_config("tactile_map", dim=9, heads=3)
    message = load_error(save(tmp_path / "x.safetensors", {}, config))
    assert "zerotouch_config.dim" in message and "even" in message
    # attention_film has no dense head: an odd dim is fine.
    decoder = zerotouch.ContactDecoder.load(checkpoint(tmp_path, "attention_film", dim=9, heads=3))
    assert decoder.config["dim"] == 9


def test_truncated_empty_and_garbage_files(tmp_path: pathlib.Path) -> None:
    data = checkpoint(tmp_path).read_bytes()
    for cut in (0, 4, 8, 30, len(data) // 2, len(data) - 1):
        bad = tmp_path / f"cut{cut}.safetensors"
        bad.write_bytes(data[:cut])
        assert "file" in load_error(bad)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(np.random.default_rng(0).bytes(5000))
    load_error(garbage)
    huge_header = tmp_path / "header.safetensors"
    huge_header.write_bytes(struct.pack("<Q", 1 << 60) + b"{}")
    load_error(huge_header)


def test_f16_and_bf16_are_widened(tmp_path: pathlib.Path) -> None:
    config = make_config()
    tensors = random_tensors(config)
    half = {k: v.astype(np.float16) for k, v in tensors.items()}
    widened = {k: v.astype(np.float32) for k, v in half.items()}
    x = inputs(config)
    a = zerotouch.ContactDecoder.load(save(tmp_path / "h.safetensors", half, config)).predict(*x)
    b = zerotouch.ContactDecoder.load(save(tmp_path / "w.safetensors", widened, config)).predict(*x)
    np.testing.assert_array_equal(a.wrench, b.wrench)
    np.testing.assert_array_equal(a.deformation, b.deformation)

    # bfloat16: the top 16 bits of each float32.
    bf16 = {k: (v.view(np.uint32) >> 16).astype(np.uint16) for k, v in tensors.items()}
    truncated = {k: (v.astype(np.uint32) << 16).view(np.float32) for k, v in bf16.items()}
    raw = {k: ("BF16", v.shape, v.astype("<u2").tobytes()) for k, v in bf16.items()}
    meta = {"zerotouch_config": json.dumps(config)}
    c = zerotouch.ContactDecoder.load(write_raw(tmp_path / "bf.safetensors", raw, meta)).predict(*x)
    d = zerotouch.ContactDecoder.load(save(tmp_path / "t.safetensors", truncated, config)).predict(*x)
    np.testing.assert_array_equal(c.wrench, d.wrench)
    np.testing.assert_array_equal(c.latent, d.latent)


def test_unaligned_tensor_data(tmp_path: pathlib.Path) -> None:
    config = make_config()
    tensors = random_tensors(config)
    # A 3-byte-long first tensor (an odd number of F16 values + no header
    # padding) leaves every later F32 tensor at an unaligned offset.
    raw: dict[str, tuple[str, tuple[int, ...], bytes]] = {}
    first = "norm.deform_scale"
    raw[first] = ("F16", (3,), tensors[first].astype("<f2").tobytes())
    for k, v in tensors.items():
        if k != first:
            raw[k] = ("F32", v.shape, v.astype("<f4").tobytes())
    meta = {"zerotouch_config": json.dumps(config)}
    unaligned = zerotouch.ContactDecoder.load(write_raw(tmp_path / "u.safetensors", raw, meta))
    tensors[first] = tensors[first].astype(np.float16).astype(np.float32)
    aligned = zerotouch.ContactDecoder.load(save(tmp_path / "a.safetensors", tensors, config))
    x = inputs(config)
    np.testing.assert_array_equal(unaligned.predict(*x).fstar, aligned.predict(*x).fstar)


# ------------------------------------------------------------ predict inputs ---


@pytest.fixture(scope="module")
def decoder(tmp_path_factory: pytest.TempPathFactory) -> zerotouch.ContactDecoder:
    return zerotouch.ContactDecoder.load(checkpoint(tmp_path_factory.mktemp("ckpt")))


def test_predict_rejects_bad_shapes_naming_the_argument(decoder: zerotouch.ContactDecoder) -> None:
    visual, gripper, gravity = inputs(decoder.config, batch=2)
    cases = [
        ("visual", (visual[..., :5], gripper, gravity), "(B, N, 6)"),
        ("visual", (visual[:, :0], gripper, gravity), "N >= 1"),
        ("visual", (visual[:0], gripper[:0], gravity[:0]), "B >= 1"),
        ("visual", (visual[None], gripper, gravity), "dimensions"),
        ("gripper", (visual, gripper[:1], gravity), "(2, 1)"),
        ("gripper", (visual, np.zeros((2, 2), np.float32), gravity), "(2, 1)"),
        ("gravity", (visual, gripper, gravity[:, :2]), "(2, 3)"),
        ("gravity", (visual, gripper, gravity[0]), "2-d"),
    ]
    for name, args, expected in cases:
        with pytest.raises(zerotouch.InvalidInputError) as info:
            decoder.predict(*args)
        assert str(info.value).startswith(name), (name, str(info.value))
        assert expected in str(info.value), (name, str(info.value))


@pytest.mark.parametrize("name", ["visual", "gripper", "gravity"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_predict_rejects_non_finite_input(decoder: zerotouch.ContactDecoder, name: str, bad: float) -> None:
    args = dict(zip(["visual", "gripper", "gravity"], inputs(decoder.config)))
    args[name].flat[1] = bad
    with pytest.raises(ValueError, match=f"^{name}: expected finite"):
        decoder.predict(**args)


def test_predict_rejects_zero_gravity_and_non_numeric(decoder: zerotouch.ContactDecoder) -> None:
    visual, gripper, gravity = inputs(decoder.config)
    gravity[1] = [0.0, 1e-8, 0.0]
    with pytest.raises(zerotouch.InvalidInputError, match="^gravity: .*norm"):
        decoder.predict(visual, gripper, gravity)
    with pytest.raises(zerotouch.InvalidInputError, match="^visual"):
        decoder.predict("not an array", gripper, gravity)


def test_layout_and_array_likes_give_the_same_answer(decoder: zerotouch.ContactDecoder) -> None:
    visual, gripper, gravity = inputs(decoder.config, batch=3)
    want = decoder.predict(visual, gripper, gravity, return_attention=True)
    fortran = decoder.predict(
        np.asfortranarray(visual), np.asfortranarray(gripper), np.asfortranarray(gravity), return_attention=True
    )
    strided_visual = np.repeat(visual, 2, axis=2)[:, :, ::2]
    strided = decoder.predict(strided_visual, gripper[:, 0], gravity.tolist(), return_attention=True)
    doubles = decoder.predict(visual.astype(np.float64), gripper, gravity, return_attention=True)
    for got in (fortran, strided, doubles):
        for field in ("deformation", "contact", "wrench", "fstar", "latent", "attention"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field))


def test_unbatched_sample_matches_its_batch_row(decoder: zerotouch.ContactDecoder) -> None:
    visual, gripper, gravity = inputs(decoder.config, batch=2)
    batch = decoder.predict(visual, gripper, gravity, return_attention=True)
    for scalar in (gripper[1, 0], gripper[1]):
        one = decoder.predict(visual[1], scalar, gravity[1], return_attention=True)
        assert one.wrench.shape == (6,) and one.fstar.shape == () and one.deformation.shape == (2, 3, 3)
        for field in ("deformation", "contact", "wrench", "fstar", "latent", "attention"):
            np.testing.assert_allclose(getattr(one, field), getattr(batch, field)[1], rtol=1e-6, atol=1e-6)


def test_predictions_do_not_depend_on_the_other_samples(decoder: zerotouch.ContactDecoder) -> None:
    visual, gripper, gravity = inputs(decoder.config, batch=5, tokens=3)
    whole = decoder.predict(visual, gripper, gravity)
    for i in range(5):
        alone = decoder.predict(visual[i : i + 1], gripper[i : i + 1], gravity[i : i + 1])
        np.testing.assert_allclose(alone.wrench[0], whole.wrench[i], rtol=1e-6, atol=1e-6)
    # Scaling gravity does not change anything (it is normalised).
    scaled = decoder.predict(visual, gripper, gravity * 9.81)
    np.testing.assert_allclose(scaled.wrench, whole.wrench, rtol=1e-5, atol=1e-5)


# ------------------------------------------------- boundary (config, norms) ---


def test_variant_lists_come_from_the_core_in_spec_order() -> None:
    from zerotouch import _core

    assert _core.VARIANTS == tuple(VARIANTS)
    assert _core.ATTENTION_VARIANTS == ("attention_film", "tactile_map", "full")
    assert _core.DENSE_VARIANTS == ("tactile_map", "full")


def test_validate_decoder_config_fills_defaults_and_is_strict() -> None:
    from zerotouch import _core

    full = _core.validate_decoder_config({"variant": "pooled_rgb", "dim": 64})
    spec_defaults = make_config("pooled_rgb", visual_dim=384, dim=64, depth=4, heads=8, mlp_ratio=4,
                                state_hidden=128, latent_dim=256, grid=[18, 24])
    assert full == spec_defaults
    cases = [
        ({"bogus": 1}, "bogus", "unknown key"),
        ({"mlp_ratio": 2.5}, "mlp_ratio", "2.5"),
        ({"mlp_ratio": 4.0}, "mlp_ratio", "4.0"),
        ({"dim": True}, "dim", "true"),
        ({"grid": [3, 0]}, "grid", "[3, 0]"),
        ({"heads": 2**70}, "heads", str(2**70)),
        ({"version": 2}, "version", "2"),
    ]
    for config, key, found in cases:
        with pytest.raises(zerotouch.InvalidInputError) as info:
            _core.validate_decoder_config(config)
        assert str(info.value).startswith(f"{key}: expected"), str(info.value)
        assert found in str(info.value), str(info.value)
    with pytest.raises(zerotouch.InvalidInputError, match="^latent_dim: .*missing"):
        config = make_config()
        del config["latent_dim"]
        _core.validate_decoder_config(config, complete=True)
    with pytest.raises(zerotouch.InvalidInputError, match="^config"):
        _core.validate_decoder_config([("dim", 8)])  # type: ignore[arg-type]


@pytest.mark.parametrize(("key", "value"), [("extra_key", 1), ("mlp_ratio", 2.0), ("mlp_ratio", 1.5)])
def test_loader_rejects_unknown_keys_and_float_mlp_ratio(tmp_path: pathlib.Path, key: str, value: Any) -> None:
    config = make_config(**{key: value})
    message = load_error(save(tmp_path / "x.safetensors", random_tensors(make_config()), config))
    assert f"zerotouch_config.{key}" in message


@pytest.mark.parametrize("name", ["norm.state_std", "norm.wrench_std", "norm.fstar_std", "norm.deform_scale"])
@pytest.mark.parametrize("value", [0.0, -2.0])
def test_loader_rejects_non_positive_std(tmp_path: pathlib.Path, name: str, value: float) -> None:
    config = make_config()
    tensors = random_tensors(config)
    tensors[name][-1] = value
    message = load_error(save(tmp_path / "x.safetensors", tensors, config))
    assert name in message and "> 0" in message, message


def test_normalization_returns_the_checkpoint_statistics(tmp_path: pathlib.Path) -> None:
    config = make_config(state_dim=2)
    tensors = random_tensors(config, seed=3)
    decoder = zerotouch.ContactDecoder.load(save(tmp_path / "x.safetensors", tensors, config))
    norm = decoder.normalization
    names = ["state_mean", "state_std", "wrench_mean", "wrench_std", "fstar_mean", "fstar_std", "deform_scale"]
    assert list(norm) == names
    for name in names:
        assert norm[name].dtype == np.float32
        np.testing.assert_array_equal(norm[name], tensors[f"norm.{name}"])


@pytest.mark.parametrize("bad", [-1, 0, 1025, 2**64, True, 2.0, "2"])
def test_bad_num_threads_is_invalid_input(tmp_path: pathlib.Path, bad: Any) -> None:
    with pytest.raises(zerotouch.InvalidInputError, match="^num_threads: expected"):
        zerotouch.ContactDecoder.load(checkpoint(tmp_path), num_threads=bad)
    assert zerotouch.ContactDecoder.load(checkpoint(tmp_path), num_threads=np.int64(2)).num_threads == 2


def test_huge_gravity_gives_the_unit_direction_prediction(decoder: zerotouch.ContactDecoder) -> None:
    visual, gripper, gravity = inputs(decoder.config, batch=2)
    want = decoder.predict(visual, gripper, gravity)
    unit = gravity / np.linalg.norm(gravity.astype(np.float64), axis=1, keepdims=True)
    for scale in (1e20, 1e30 / np.abs(unit).max()):
        got = decoder.predict(visual, gripper, (unit * scale).astype(np.float32))
        np.testing.assert_allclose(got.wrench, want.wrench, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(got.fstar, want.fstar, rtol=1e-5, atol=1e-5)


def test_huge_finite_visual_raises_instead_of_non_finite_outputs(decoder: zerotouch.ContactDecoder) -> None:
    visual, gripper, gravity = inputs(decoder.config, batch=2)
    visual[1] = 3e38  # finite, but its projection overflows float32
    with pytest.raises(zerotouch.InvalidInputError, match="^visual: .*sample 1"):
        decoder.predict(visual, gripper, gravity)


def test_prediction_is_frozen_and_typed(decoder: zerotouch.ContactDecoder) -> None:
    out = decoder.predict(*inputs(decoder.config))
    with pytest.raises(AttributeError):
        out.wrench = np.zeros((2, 6), np.float32)  # type: ignore[misc]
    assert out.wrench.dtype == np.float32 and out.wrench.shape == (2, 6)

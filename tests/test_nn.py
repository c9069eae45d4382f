"""zerotouch.nn: tensor table, checkpoint round trip, losses, statistics, training."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import zerotouch
from zerotouch.nn import (
    DecoderConfig,
    LossWeights,
    ZeroTouchDecoder,
    compute_normalization,
    contact_loss,
    decoder_losses,
    deformation_loss,
    fstar_loss,
    from_checkpoint,
    wrench_loss,
)

from _decoder_cases import (
    ATTENTION, DENSE, VARIANTS, SIZES, config, random_decoder, random_inputs, torch_forward,
)
import reference_numpy


def spec_table(c: DecoderConfig) -> dict[str, tuple[int, ...]]:
    """SPEC section 1's tensor table, written out by hand."""
    d, dv, s, h, dz = c.dim, c.visual_dim, c.state_dim, c.state_hidden, c.latent_dim
    g, r, v = c.grid[0] * c.grid[1], c.mlp_ratio * c.dim, c.variant
    t: dict[str, tuple[int, ...]] = {
        "norm.state_mean": (s,),
        "norm.state_std": (s,),
        "norm.wrench_mean": (6,),
        "norm.wrench_std": (6,),
        "norm.fstar_mean": (1,),
        "norm.fstar_std": (1,),
        "norm.deform_scale": (3,),
        "state_mlp.0.weight": (h, s + 3),
        "state_mlp.0.bias": (h,),
        "state_mlp.2.weight": (h, h),
        "state_mlp.2.bias": (h,),
    }
    if v != "state_only":
        t["vis_proj.weight"] = (d, dv)
        t["vis_proj.bias"] = (d,)
    if v in ATTENTION:
        t["vis_norm.weight"] = t["vis_norm.bias"] = (d,)
        t["film.weight"] = (2 * d, h)
        t["film.bias"] = (2 * d,)
        t["queries"] = (g, d)
        if v == "full":
            t["wrench_token"] = (1, d)
        for i in range(c.depth):
            p = f"blocks.{i}."
            for n in ("norm1", "norm2", "norm3"):
                t[p + n + ".weight"] = t[p + n + ".bias"] = (d,)
            t[p + "self_attn.qkv.weight"], t[p + "self_attn.qkv.bias"] = (3 * d, d), (3 * d,)
            t[p + "self_attn.proj.weight"], t[p + "self_attn.proj.bias"] = (d, d), (d,)
            t[p + "cross_attn.q.weight"], t[p + "cross_attn.q.bias"] = (d, d), (d,)
            t[p + "cross_attn.kv.weight"], t[p + "cross_attn.kv.bias"] = (2 * d, d), (2 * d,)
            t[p + "cross_attn.proj.weight"], t[p + "cross_attn.proj.bias"] = (d, d), (d,)
            t[p + "mlp.fc1.weight"], t[p + "mlp.fc1.bias"] = (r, d), (r,)
            t[p + "mlp.fc2.weight"], t[p + "mlp.fc2.bias"] = (d, r), (d,)
        t["final_norm.weight"] = t["final_norm.bias"] = (d,)
    if v in ("full", "tactile_map"):
        t["dense_head.fc1.weight"], t["dense_head.fc1.bias"] = (d // 2, d), (d // 2,)
        t["dense_head.fc2.weight"], t["dense_head.fc2.bias"] = (4, d // 2), (4,)
    u = {"state_only": h, "pooled_rgb": d + h}.get(v, d)
    t["latent.weight"], t["latent.bias"] = (dz, u), (dz,)
    t["wrench_head.weight"], t["wrench_head.bias"] = (6, dz), (6,)
    t["fstar_head.weight"], t["fstar_head.bias"] = (1, dz), (1,)
    return t


SMALL = dict(visual_dim=10, state_dim=2, dim=12, depth=2, heads=3, mlp_ratio=2,
             state_hidden=8, latent_dim=7, grid=(3, 5))


def small(variant: str) -> DecoderConfig:
    return DecoderConfig(variant=variant, **SMALL)


def randomize(model: ZeroTouchDecoder, seed: int = 0) -> ZeroTouchDecoder:
    model.load_state_dict(random_decoder(model.config, seed).state_dict())
    return model


def inputs(c: DecoderConfig, b: int = 3, n: int = 7, seed: int = 1):
    gen = torch.Generator().manual_seed(seed)
    return (
        torch.randn(b, n, c.visual_dim, generator=gen),
        torch.randn(b, c.state_dim, generator=gen),
        torch.randn(b, 3, generator=gen) * 4.0,
    )


# --------------------------------------------------------------------- config
def test_config_defaults_match_spec() -> None:
    d = DecoderConfig().to_dict()
    assert d == {
        "format": "zerotouch-decoder", "version": 1, "variant": "full", "visual_dim": 384,
        "state_dim": 1, "dim": 256, "depth": 4, "heads": 8, "mlp_ratio": 4,
        "state_hidden": 128, "latent_dim": 256, "grid": [18, 24], "layer_norm_eps": 1e-5,
    }
    assert DecoderConfig.from_dict(json.loads(json.dumps(d))) == DecoderConfig()


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"variant": "transformer"}, "variant"),
        ({"dim": 10, "heads": 3}, "heads"),
        ({"dim": 0}, "dim"),
        ({"depth": -1}, "depth"),
        ({"grid": (18,)}, "grid"),
        ({"layer_norm_eps": 0.0}, "layer_norm_eps"),
        ({"variant": "full", "dim": 9, "heads": 3}, "dim"),
        ({"mlp_ratio": 2.5}, "mlp_ratio"),
    ],
)
def test_config_rejects_bad_fields(kwargs: dict, field: str) -> None:
    with pytest.raises(zerotouch.InvalidInputError, match=field):
        DecoderConfig(**kwargs)


def test_config_from_dict_requires_every_key() -> None:
    d = DecoderConfig().to_dict()
    del d["latent_dim"]
    with pytest.raises(zerotouch.InvalidInputError, match="latent_dim"):
        DecoderConfig.from_dict(d)


@pytest.mark.parametrize(
    ("edit", "field"),
    [({"extra": 1}, "extra"), ({"mlp_ratio": 4.0}, "mlp_ratio"), ({"mlp_ratio": 2.5}, "mlp_ratio")],
)
def test_config_from_dict_uses_the_core_rule(edit: dict, field: str) -> None:
    # One rule (zerotouch._core.validate_decoder_config), the same as the Rust
    # loader's: unknown keys and float mlp_ratio values are rejected.
    d = DecoderConfig().to_dict()
    d.update(edit)
    with pytest.raises(zerotouch.InvalidInputError, match=f"^{field}: expected"):
        DecoderConfig.from_dict(d)
    with pytest.raises(zerotouch.InvalidInputError, match=f"^{field}: expected"):
        zerotouch._core.validate_decoder_config(d)


def test_nn_variant_lists_are_the_core_lists() -> None:
    import zerotouch.nn as ztnn

    assert ztnn.VARIANTS is zerotouch._core.VARIANTS
    assert ztnn.ATTENTION_VARIANTS is zerotouch._core.ATTENTION_VARIANTS
    assert ztnn.DENSE_VARIANTS is zerotouch._core.DENSE_VARIANTS


# --------------------------------------------------------------------- tensor table
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("sizes", ["default", "small"])
def test_state_dict_is_spec_table(variant: str, sizes: str) -> None:
    c = DecoderConfig(variant=variant) if sizes == "default" else small(variant)
    got = {k: tuple(v.shape) for k, v in ZeroTouchDecoder(c).state_dict().items()}
    assert got == spec_table(c)


# --------------------------------------------------------------------- forward
@pytest.mark.parametrize("variant", VARIANTS)
def test_forward_shapes_and_none(variant: str) -> None:
    c = small(variant)
    model = randomize(ZeroTouchDecoder(c))
    out = model(*inputs(c), return_attention=True)
    assert out.wrench.shape == (3, 6) and out.fstar.shape == (3,)
    assert out.latent.shape == (3, 7)
    if variant in ("full", "tactile_map"):
        assert out.deformation.shape == (3, 3, 5, 3) and out.contact.shape == (3, 3, 5)
        assert torch.all((out.contact > 0) & (out.contact < 1))
    else:
        assert out.deformation is None and out.contact is None
    if variant in ATTENTION:
        t = 16 if variant == "full" else 15
        assert out.attention.shape == (3, t, 7)
        torch.testing.assert_close(out.attention.sum(-1), torch.ones(3, t))
    else:
        assert out.attention is None
    assert model(*inputs(c)).attention is None
    # denormalization
    nrm = model.norm
    torch.testing.assert_close(out.wrench, out.wrench_norm * nrm.wrench_std + nrm.wrench_mean)
    torch.testing.assert_close(out.fstar, out.fstar_norm * nrm.fstar_std + nrm.fstar_mean)


def test_gripper_vector_is_state_dim_one() -> None:
    c = DecoderConfig(variant="full", **{**SMALL, "state_dim": 1})
    model = randomize(ZeroTouchDecoder(c))
    v, grip, grav = inputs(c)
    a = model(v, grip, grav)
    b = model(v, grip[:, 0], grav)
    torch.testing.assert_close(a.wrench, b.wrench)


def test_gravity_norm_does_not_matter() -> None:
    c = small("full")
    model = randomize(ZeroTouchDecoder(c))
    v, grip, grav = inputs(c)
    torch.testing.assert_close(model(v, grip, grav).wrench, model(v, grip, grav * 7.5).wrench)


@pytest.mark.parametrize(
    ("arg", "bad"),
    [
        ("visual", torch.randn(3, 7, 11)),
        ("visual", torch.full((3, 7, 10), float("nan"))),
        ("gripper", torch.randn(3, 3)),
        ("gravity", torch.zeros(3, 3)),
        ("gravity", torch.randn(2, 3)),
    ],
)
def test_forward_rejects_bad_input(arg: str, bad: torch.Tensor) -> None:
    c = small("full")
    model = ZeroTouchDecoder(c)
    v, grip, grav = inputs(c)
    kw = {"visual": v, "gripper": grip, "gravity": grav, arg: bad}
    with pytest.raises(zerotouch.InvalidInputError, match=arg):
        model(kw["visual"], kw["gripper"], kw["gravity"])


def test_film_is_applied_before_attention() -> None:
    """Changing the state changes the attention map only through FiLM."""
    c = small("attention_film")
    model = randomize(ZeroTouchDecoder(c))
    v, grip, grav = inputs(c)
    a = model(v, grip, grav, return_attention=True).attention
    b = model(v, grip + 1.0, grav, return_attention=True).attention
    assert not torch.allclose(a, b)
    with torch.no_grad():
        model.film.weight.zero_()
    a = model(v, grip, grav, return_attention=True).attention
    b = model(v, grip + 1.0, grav, return_attention=True).attention
    torch.testing.assert_close(a, b)


# --------------------------------------------------------------------- checkpoint
@pytest.mark.parametrize("variant", VARIANTS)
def test_export_round_trip(variant: str, tmp_path: Path) -> None:
    from safetensors import safe_open

    c = small(variant)
    model = randomize(ZeroTouchDecoder(c), seed=3)
    path = tmp_path / "m.safetensors"
    model.export(path)
    with safe_open(str(path), framework="pt") as f:
        meta = json.loads(f.metadata()["zerotouch_config"])
        assert meta == c.to_dict()
        assert meta["format"] == "zerotouch-decoder" and meta["version"] == 1
        for k in f.keys():
            assert f.get_tensor(k).dtype == torch.float32
        assert set(f.keys()) == set(spec_table(c))
    loaded = from_checkpoint(path)
    assert loaded.config == c
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    loaded2 = ZeroTouchDecoder.from_checkpoint(path)
    x = inputs(c)
    torch.testing.assert_close(loaded2(*x).wrench, model(*x).wrench, rtol=0, atol=0)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_export_half_precision_widens(dtype: torch.dtype, tmp_path: Path) -> None:
    model = randomize(ZeroTouchDecoder(small("full")))
    model.export(tmp_path / "h.safetensors", dtype=dtype)
    loaded = from_checkpoint(tmp_path / "h.safetensors")
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v.to(dtype).float()), k


def test_from_checkpoint_strict(tmp_path: Path) -> None:
    from safetensors.torch import save_file

    model = ZeroTouchDecoder(small("tactile_map"))
    meta = {"zerotouch_config": json.dumps(model.config.to_dict())}
    sd = {k: v.clone() for k, v in model.state_dict().items()}

    extra = dict(sd, wrench_token=torch.zeros(1, 12))
    save_file(extra, str(tmp_path / "a.safetensors"), metadata=meta)
    with pytest.raises(zerotouch.CheckpointError, match="wrench_token"):
        from_checkpoint(tmp_path / "a.safetensors")

    missing = {k: v for k, v in sd.items() if k != "queries"}
    save_file(missing, str(tmp_path / "b.safetensors"), metadata=meta)
    with pytest.raises(zerotouch.CheckpointError, match="queries"):
        from_checkpoint(tmp_path / "b.safetensors")

    wrong = dict(sd, **{"latent.weight": torch.zeros(7, 13)})
    save_file(wrong, str(tmp_path / "c.safetensors"), metadata=meta)
    with pytest.raises(zerotouch.CheckpointError, match=r"latent\.weight.*\(7, 12\).*\(7, 13\)"):
        from_checkpoint(tmp_path / "c.safetensors")

    save_file(sd, str(tmp_path / "d.safetensors"))
    with pytest.raises(zerotouch.CheckpointError, match="zerotouch_config"):
        from_checkpoint(tmp_path / "d.safetensors")

    bad_variant = {"zerotouch_config": json.dumps({**model.config.to_dict(), "variant": "x"})}
    save_file(sd, str(tmp_path / "e.safetensors"), metadata=bad_variant)
    with pytest.raises(zerotouch.CheckpointError, match="variant"):
        from_checkpoint(tmp_path / "e.safetensors")

    (tmp_path / "f.safetensors").write_bytes(b"\x10\x00garbage")
    with pytest.raises(zerotouch.CheckpointError):
        from_checkpoint(tmp_path / "f.safetensors")

    with pytest.raises(zerotouch.CheckpointNotFoundError, match="nope"):
        from_checkpoint(tmp_path / "nope.safetensors")


# --------------------------------------------------------------------- losses
def _huber(x: float) -> float:
    return 0.5 * x * x if abs(x) < 1 else abs(x) - 0.5


def test_wrench_loss_by_hand() -> None:
    pred = torch.tensor([[0.0, 1.0, -2.0, 0.5, 0.0, 3.0]])
    target = torch.tensor([[2.0, 2.0, 2.0, 2.0, 2.0, 2.0]])
    mean = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    std = torch.tensor([1.0, 2.0, 2.0, 1.0, 4.0, 1.0])
    # normalized targets: 1, 1, 1, 2, 0.5, 2 -> residuals -1, 0, -3, -1.5, -0.5, 1
    expected = (0.5 + 0 + 2.5 + 1.0 + 0.125 + 0.5) / 6
    assert wrench_loss(pred, target, mean, std).item() == pytest.approx(expected)


def test_deformation_and_contact_loss_by_hand() -> None:
    pred = torch.tensor([[[[0.5, 0.0, 2.0]]]])
    target = torch.tensor([[[[2.0, 0.0, 1.0]]]])
    scale = torch.tensor([2.0, 1.0, 4.0])
    # residuals 0.5-1, 0, 2-0.25 -> 0.125, 0, 1.25
    assert deformation_loss(pred, target, scale).item() == pytest.approx((0.125 + 1.25) / 3)
    logits = torch.tensor([[[0.0, 2.0]]])
    tgt = torch.tensor([[[1.0, 0.0]]])
    expected = (math.log(2) + math.log(1 + math.exp(2))) / 2
    assert contact_loss(logits, tgt).item() == pytest.approx(expected)


def test_fstar_loss_ignores_masked_frames() -> None:
    pred = torch.tensor([0.0, 5.0, -1.0, 100.0], requires_grad=True)
    target = torch.tensor([-3.0, float("nan"), -1.0, 7.0])
    mask = torch.tensor([True, False, True, False])
    mean, std = torch.tensor([-1.0]), torch.tensor([2.0])
    loss = fstar_loss(pred, target, mask, mean, std)
    # normalized targets of frames 0, 2: -1, 0 -> residuals 1, -1 -> 0.5 each
    assert loss.item() == pytest.approx(0.5)
    loss.backward()
    assert pred.grad[1] == 0 and pred.grad[3] == 0 and pred.grad[0] != 0
    empty = fstar_loss(pred, target, torch.zeros(4, dtype=torch.bool), mean, std)
    assert empty.item() == 0.0 and empty.requires_grad


def test_fstar_loss_safety_weighs_asking_too_little() -> None:
    mean, std = torch.tensor([-4.0]), torch.tensor([2.0])
    target = torch.tensor([-6.0, -6.0, -6.0])  # normalized: -1
    pred = torch.tensor([0.5, -3.0, -1.5])  # residuals +1.5, -2 (asks more), -0.5 (asks more)
    mask = torch.ones(3, dtype=torch.bool)
    # smooth L1 (beta 1): 1.0, 1.5, 0.125
    plain = fstar_loss(pred, target, mask, mean, std)
    assert plain.item() == pytest.approx((1.0 + 1.5 + 0.125) / 3)
    assert fstar_loss(pred, target, mask, mean, std, safety=0.5).item() == pytest.approx(plain.item())
    # safety 0.8: asking too little (frame 0) x1.6, asking more (frames 1, 2) x0.4
    weighted = fstar_loss(pred, target, mask, mean, std, safety=0.8)
    assert weighted.item() == pytest.approx((1.6 * 1.0 + 0.4 * 1.5 + 0.4 * 0.125) / 3)
    for bad in (0.0, 1.0, -0.2, float("nan"), True, "0.8"):
        with pytest.raises(zerotouch.InvalidInputError, match="safety"):
            fstar_loss(pred, target, mask, mean, std, safety=bad)


def test_fstar_loss_safety_moves_the_minimiser_to_the_quantile() -> None:
    # one prediction for ten frames that look alike but have different labels: in the
    # L1 regime the minimiser of the weighted loss is the (1 - safety) quantile of F*
    labels = torch.tensor([-1.0, -2.0, -3.0, -4.0, -5.0, -6.0, -7.0, -8.0, -9.0, -10.0])
    mask = torch.ones(10, dtype=torch.bool)
    mean, std = torch.tensor([0.0]), torch.tensor([1.0])
    grid = torch.linspace(-11.0, 0.0, 1101)
    for safety, lo, hi in ((0.5, -6.0, -5.0), (0.85, -9.0, -8.0)):
        losses = [fstar_loss(p.repeat(10), labels, mask, mean, std, beta=1e-3, safety=safety).item() for p in grid]
        best = float(grid[int(np.argmin(losses))])
        # numpy's quantile brackets the same interval of minimisers
        q = float(np.quantile(labels.numpy(), 1.0 - safety))
        assert lo - 1e-6 <= best <= hi + 1e-6 and lo - 1e-6 <= q <= hi + 1e-6, (safety, best, q)


def loss_targets(seed: int) -> dict[str, torch.Tensor]:
    """Random targets of 3 frames for small("full") (grid 3 x 5); the third has no F*."""
    gen = torch.Generator().manual_seed(seed)
    return {
        "wrench": torch.randn(3, 6, generator=gen),
        "deformation": torch.randn(3, 3, 5, 3, generator=gen),
        "contact": (torch.rand(3, 3, 5, generator=gen) > 0.5).float(),
        "fstar": torch.tensor([-2.0, -3.0, float("nan")]),
        "fstar_mask": torch.tensor([True, True, False]),
    }


def test_decoder_losses_weighted_total() -> None:
    c = small("full")
    model = randomize(ZeroTouchDecoder(c))
    out = model(*inputs(c))
    t = loss_targets(5)
    wrench, deformation, contact, fstar, mask = (t[k] for k in ("wrench", "deformation", "contact", "fstar", "fstar_mask"))
    w = LossWeights(wrench=2.0, deformation=0.5, contact=0.25, fstar=3.0)
    total, terms = decoder_losses(model, out, wrench=wrench, deformation=deformation,
                                  contact=contact, fstar=fstar, fstar_mask=mask, weights=w)
    assert set(terms) == {"wrench", "deformation", "contact", "fstar"}
    expected = (2 * terms["wrench"] + 0.5 * terms["deformation"] + 0.25 * terms["contact"]
                + 3 * terms["fstar"])
    torch.testing.assert_close(total, expected)
    assert torch.isfinite(total)
    with pytest.raises(zerotouch.InvalidInputError, match="deformation"):
        decoder_losses(model, out, wrench=wrench)
    with pytest.raises(zerotouch.InvalidInputError, match="fstar_mask"):
        decoder_losses(model, out, wrench=wrench, deformation=deformation, contact=contact,
                       fstar=fstar)
    # a variant without the dense head ignores the dense targets
    m2 = ZeroTouchDecoder(small("attention_film"))
    _, terms2 = decoder_losses(m2, m2(*inputs(c)), wrench=wrench, deformation=deformation)
    assert set(terms2) == {"wrench"}


def test_pooled_readout_reads_the_mean_of_the_query_tokens() -> None:
    """full's training-only pooled readout: SPEC's latent and heads on the mean of
    the G query tokens after the final norm (captured with a hook), and the
    prediction itself unchanged."""
    c = small("full")
    model = randomize(ZeroTouchDecoder(c)).eval()
    args = inputs(c)
    seen: list[torch.Tensor] = []
    hook = model.final_norm.register_forward_hook(lambda _m, _i, o: seen.append(o))
    with torch.no_grad():
        plain = model(*args)
        out = model(*args, pooled_readout=True)
    hook.remove()
    assert plain.pooled_wrench_norm is None and plain.pooled_fstar_norm is None
    torch.testing.assert_close(out.wrench, plain.wrench, rtol=0, atol=0)
    torch.testing.assert_close(out.fstar, plain.fstar, rtol=0, atol=0)
    g = c.grid[0] * c.grid[1]
    x = seen[-1]
    assert x.shape[1] == g + 1  # the queries, then the wrench token
    u = x[:, :g].mean(dim=1)
    pre = u @ model.latent.weight.T + model.latent.bias
    z = 0.5 * pre * (1 + torch.erf(pre / math.sqrt(2.0)))
    expect_w = z @ model.wrench_head.weight.T + model.wrench_head.bias
    expect_f = (z @ model.fstar_head.weight.T + model.fstar_head.bias)[:, 0]
    assert out.pooled_wrench_norm is not None and out.pooled_fstar_norm is not None
    torch.testing.assert_close(out.pooled_wrench_norm, expect_w, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.pooled_fstar_norm, expect_f, rtol=1e-5, atol=1e-6)
    # other variants already read the pooled tokens: nothing extra
    tm = ZeroTouchDecoder(small("tactile_map"))
    assert tm(*inputs(c), pooled_readout=True).pooled_wrench_norm is None


def test_decoder_losses_pooled_term() -> None:
    c = small("full")
    model = randomize(ZeroTouchDecoder(c))
    targets = loss_targets(6)
    wrench, fstar, mask = targets["wrench"], targets["fstar"], targets["fstar_mask"]
    out = model(*inputs(c), pooled_readout=True)
    base = LossWeights(wrench=2.0, fstar=3.0, fstar_safety=0.8)
    total0, _ = decoder_losses(model, out, weights=base, **targets)
    w = LossWeights(wrench=2.0, fstar=3.0, fstar_safety=0.8, pooled=0.5)
    total, terms = decoder_losses(model, out, weights=w, **targets)
    assert out.pooled_wrench_norm is not None and out.pooled_fstar_norm is not None
    nrm = model.norm
    pw = wrench_loss(out.pooled_wrench_norm, wrench, nrm.wrench_mean, nrm.wrench_std)
    pf = fstar_loss(out.pooled_fstar_norm, fstar, mask, nrm.fstar_mean, nrm.fstar_std, safety=0.8)
    torch.testing.assert_close(terms["pooled_wrench"], pw)
    torch.testing.assert_close(terms["pooled_fstar"], pf)
    torch.testing.assert_close(total, total0 + 0.5 * (2 * pw + 3 * pf))
    # the pooled term trains the query tokens through the shared heads
    model.zero_grad()
    (total - total0).backward()
    assert model.queries.grad is not None and model.queries.grad.abs().sum() > 0
    with pytest.raises(zerotouch.InvalidInputError, match="pooled_readout=True"):
        decoder_losses(model, model(*inputs(c)), weights=w, **targets)


def test_train_config_pooled_weight() -> None:
    from zerotouch.training import TrainConfig

    assert TrainConfig().pooled_weight == 0.0 and not TrainConfig().pooled_readout
    assert TrainConfig(pooled_weight=0.3).pooled_readout
    assert not TrainConfig(variant="tactile_map", pooled_weight=0.3).pooled_readout
    for bad in (-0.1, 1.5, float("nan"), "0.3"):
        with pytest.raises(zerotouch.InvalidInputError, match="pooled_weight"):
            TrainConfig(pooled_weight=bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------- statistics
def test_compute_normalization_by_hand() -> None:
    state = np.array([0.0, 2.0, 4.0, 6.0])
    wrench = np.tile(np.arange(6.0), (4, 1))
    wrench[:, 2] = [-1.0, -3.0, -1.0, -3.0]
    fstar = np.array([-5.0, -7.0, np.nan, 100.0])
    mask = np.array([True, True, True, False])
    deformation = np.zeros((4, 2, 2, 3))
    deformation[..., 0] = 2.0
    deformation[0, 0, 0, 1] = 4.0
    st = compute_normalization(state, wrench, fstar, deformation, fstar_mask=mask, min_std=1e-3)
    np.testing.assert_allclose(st.state_mean, [3.0])
    np.testing.assert_allclose(st.state_std, [math.sqrt(5.0)], rtol=1e-6)
    np.testing.assert_allclose(st.wrench_mean, [0, 1, -2, 3, 4, 5])
    np.testing.assert_allclose(st.wrench_std, [1e-3, 1e-3, 1.0, 1e-3, 1e-3, 1e-3], rtol=1e-6)
    np.testing.assert_allclose(st.fstar_mean, [-6.0])
    np.testing.assert_allclose(st.fstar_std, [1.0])
    np.testing.assert_allclose(st.deform_scale, [2.0, 1.0, 1e-3], rtol=1e-6)
    assert st.state_mean.dtype == np.float32

    model = ZeroTouchDecoder(DecoderConfig(variant="state_only", **{**SMALL, "state_dim": 1}))
    model.set_normalization(st)
    sd = model.state_dict()
    np.testing.assert_allclose(sd["norm.fstar_mean"].numpy(), [-6.0])
    np.testing.assert_allclose(sd["norm.deform_scale"].numpy(), [2.0, 1.0, 1e-3], rtol=1e-6)


def test_compute_normalization_rejects_bad_input() -> None:
    with pytest.raises(zerotouch.InvalidInputError, match="wrench"):
        compute_normalization(np.zeros(4), np.zeros((4, 5)))
    with pytest.raises(zerotouch.InvalidInputError, match="fstar"):
        compute_normalization(np.zeros(2), np.zeros((2, 6)), np.full(2, np.nan))
    st = compute_normalization(np.zeros((4, 2)), np.zeros((4, 6)))
    model = ZeroTouchDecoder(small("full"))  # state_dim 2: fine
    model.set_normalization(st)
    with pytest.raises(zerotouch.InvalidInputError, match="state_mean"):
        ZeroTouchDecoder(DecoderConfig(variant="full", **{**SMALL, "state_dim": 1})
                         ).set_normalization(st)


# --------------------------------------------------------------------- isolation
def test_import_zerotouch_does_not_import_torch() -> None:
    code = "import sys, zerotouch; assert 'torch' not in sys.modules; assert 'zerotouch.nn' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_import_nn_without_torch_explains() -> None:
    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "try:\n    import zerotouch.nn\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert 'pip install "zerotouch[torch]"' in out.stdout


# --------------------------------------------------------------------- training
@pytest.mark.parametrize("variant", VARIANTS)
def test_tiny_training_run_reduces_loss(variant: str) -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: threads only add contention
    try:
        _train(variant)
    finally:
        torch.set_num_threads(threads)


def _train(variant: str) -> None:
    torch.manual_seed(0)
    c = small(variant)
    gen = torch.Generator().manual_seed(11)
    n = 32
    visual = torch.randn(n, 4, c.visual_dim, generator=gen)
    gripper = torch.rand(n, c.state_dim, generator=gen)
    gravity = torch.randn(n, 3, generator=gen)
    wrench = visual[:, :, :6].mean(1) * 3 + gripper[:, :1] * 2
    deformation = visual[:, :1, :3].mean(1)[:, None, None, :].expand(n, 3, 5, 3) * 0.01
    contact = (deformation[..., 0] > 0).float()
    fstar = -2.0 - 5 * gripper[:, 0]
    mask = torch.arange(n) % 2 == 0
    st = compute_normalization(gripper.numpy(), wrench.numpy(), fstar.numpy(),
                               deformation.numpy(), fstar_mask=mask.numpy())
    model = ZeroTouchDecoder(c)
    model.set_normalization(st)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        out = model(visual, gripper, gravity)
        total, _ = decoder_losses(model, out, wrench=wrench, deformation=deformation,
                                  contact=contact, fstar=fstar, fstar_mask=mask)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.7 * losses[0], losses[::10]


# --------------------------------------------------------------------- numpy reference
def _close(got, want, what: str) -> None:
    np.testing.assert_allclose(np.asarray(got, np.float64), want, rtol=1e-4, atol=1e-4,
                               err_msg=what)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("sizes", list(SIZES))
@pytest.mark.parametrize(("b", "n"), [(1, 1), (3, 7)])
def test_torch_matches_numpy_reference(variant: str, sizes: str, b: int, n: int,
                                       tmp_path: Path) -> None:
    c = config(variant, sizes)
    model = random_decoder(c, seed=VARIANTS.index(variant) * 10 + list(SIZES).index(sizes))
    path = tmp_path / "m.safetensors"
    model.export(path)
    visual, gripper, gravity = random_inputs(c, b, n, seed=b * 10 + n)
    out = torch_forward(model, visual, gripper, gravity)
    ref = reference_numpy.forward(*reference_numpy.load(str(path)), visual, gripper, gravity)
    for field in ("deformation", "contact", "wrench", "fstar", "latent", "attention"):
        got, want = getattr(out, field), getattr(ref, field)
        assert (got is None) == (want is None), field
        if want is not None:
            assert tuple(got.shape) == want.shape, field
            _close(got.numpy(), want, field)


# --------------------------------------------------------------------- labels integration
def test_fstar_mask_uses_precontact_mask() -> None:
    """fstar_mask = zerotouch.labels.precontact_mask (frames strictly before onset),
    optionally restricted to eligible frames; interleaved episodes."""
    from zerotouch.nn import fstar_mask

    episode = np.array([4, 4, 2, 4, 2, 2, 4, 9, 9], dtype=np.int64)
    fz = np.array([0.0, -0.1, 0.0, -0.5, -0.3, 0.0, 0.0, 0.1, -0.19])
    # episode 4: frames 0, 1, 3, 6 -> onset at its 3rd frame (index 3)
    # episode 2: frames 2, 4, 5 -> onset at index 4; episode 9: no contact
    expected = np.array([True, True, True, False, False, False, False, True, True])
    got = fstar_mask(fz, episode)
    assert got.dtype == torch.bool
    np.testing.assert_array_equal(got.numpy(), expected)
    eligible = episode != 9
    np.testing.assert_array_equal(fstar_mask(fz, episode, eligible=eligible).numpy(),
                                  expected & eligible)
    strict = fstar_mask(fz, episode, contact_threshold=0.05)
    np.testing.assert_array_equal(strict.numpy()[[0, 1, 7, 8]], [True, False, True, False])

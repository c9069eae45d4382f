"""The bundled model folder, the learned-encoder training path and the offline goals.

References: transformers' ``Dinov2Model`` and ``BitImageProcessor`` (the encoder and
its preprocessing), the PyTorch twin for the decoder, numpy loops for the goals.
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

import zerotouch
from zerotouch.data import BUNDLED_VARIANTS, bundled_model_dir, bundled_training_summary

import torch  # noqa: E402
import transformers  # noqa: E402

MEAN, STD = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]


def _processor(size: int):
    from transformers import BitImageProcessor

    return BitImageProcessor(
        do_resize=True, size={"shortest_edge": size}, resample=3, do_center_crop=True,
        crop_size={"height": size, "width": size}, do_rescale=True, rescale_factor=1 / 255,
        do_normalize=True, image_mean=MEAN, image_std=STD, do_convert_rgb=True,
    )


def _images(n: int, size: int = 64, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (n, size // 8, size // 8, 3)).astype(np.uint8)
    return np.repeat(np.repeat(base, 8, axis=1), 8, axis=2) ^ rng.integers(0, 16, (n, size, size, 3)).astype(np.uint8)


def test_bundled_folder_layout_and_size() -> None:
    d = bundled_model_dir()
    files = [p for p in d.rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in files) <= 20_000_000
    cfg = json.loads((d / "encoder" / "config.json").read_text())
    assert cfg["model_type"] == "dinov2" and cfg["image_size"] == 64 and cfg["patch_size"] == 8
    assert (d / "encoder" / "model.safetensors").is_file()
    full = zerotouch.ContactDecoder.load(str(d / "decoder.safetensors"))
    assert full.config["variant"] == "full" and full.config["visual_dim"] == cfg["hidden_size"]
    assert zerotouch.default_checkpoint_path() == d / "decoder.safetensors"
    for v in BUNDLED_VARIANTS:
        dec = zerotouch.ContactDecoder.load(str(d / "ablation" / f"{v}.safetensors"))
        assert dec.config["variant"] == v and dec.config["visual_dim"] == cfg["hidden_size"]
        assert zerotouch.default_checkpoint_path(v).is_file()
    rec = bundled_training_summary()
    for key in ("dataset", "encoder", "stage1", "ablation", "timings_seconds", "selection"):
        assert key in rec
    assert set(rec["ablation"]) == set(BUNDLED_VARIANTS)
    assert len(rec["stage1"]["history"]) >= 1
    # the controller's grip safety factor, calibrated on the validation episodes
    from zerotouch.control import folder_fstar_scale

    assert folder_fstar_scale(d) == rec["controller"]["fstar_scale"] and 1.0 < folder_fstar_scale(d) <= 10.0
    assert rec["controller"]["calibration"]["split"] == "validation"
    with pytest.raises(ValueError, match="variant"):
        zerotouch.default_checkpoint_path("nope")


def test_bundled_encoder_matches_transformers() -> None:
    """zerotouch.VisualEncoder on the trained weights == transformers (preprocessing included)."""
    from transformers import Dinov2Model

    from zerotouch.encoders import bundled_encoder

    d = bundled_model_dir() / "encoder"
    ref_model = Dinov2Model.from_pretrained(d).eval()
    imgs = _images(3)
    pix = _processor(64)(list(imgs), return_tensors="pt")["pixel_values"]
    with torch.no_grad():
        ref = ref_model(pixel_values=pix).last_hidden_state[:, 1:].numpy()
    ours = bundled_encoder(num_threads=2)(imgs)
    assert ours.shape == ref.shape == (3, 64, ref_model.config.hidden_size)
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-4)
    # The training-time preprocessing is the deployment one.
    from zerotouch.training import pixel_values

    np.testing.assert_allclose(pixel_values(imgs).numpy(), pix.numpy(), rtol=1e-5, atol=1e-5)


def test_bundled_zerotouch_load_runs_the_folder() -> None:
    d = bundled_model_dir()
    model = zerotouch.ZeroTouch.load(d / "encoder", d / "decoder.safetensors", shortest_edge=64, crop_size=64)
    imgs = _images(2, seed=3)
    g, grav = np.array([0.2, 0.6], np.float32), np.array([[0, 0, -1.0], [0, 0.1, -1.0]], np.float32)
    p = model.predict(imgs, g, grav)
    from zerotouch.encoders import bundled_encoder

    q = zerotouch.ContactDecoder.load(str(d / "decoder.safetensors")).predict(bundled_encoder()(imgs), g, grav)
    np.testing.assert_allclose(p.wrench, q.wrench, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(p.fstar, q.fstar, rtol=1e-5, atol=1e-5)


def _synthetic_data(n: int, seed: int):
    from zerotouch.training import TrainingData

    rng = np.random.default_rng(seed)
    imgs = _images(n, seed=seed)
    grip = rng.uniform(0, 1, n).astype(np.float32)
    fz = np.where(grip > 0.5, -10 * (grip - 0.5), 0).astype(np.float32)
    wrench = np.zeros((n, 6), np.float32)
    wrench[:, 2] = fz
    wrench[:, :2] = rng.normal(0, 0.1, (n, 2))
    ep = np.repeat(np.arange(n // 8), 8)
    fstar = (-3.0 - ep % 3).astype(np.float32)
    return TrainingData(
        visual=None, gripper=grip, gravity=np.tile([0, 0, -1.0], (n, 1)).astype(np.float32), wrench=wrench,
        deformation=rng.normal(0, 0.1, (n, 18, 24, 3)).astype(np.float32), contact=(rng.random((n, 18, 24)) < 0.2).astype(np.float32),
        fstar=fstar, fstar_mask=fz == 0, episode_index=ep.astype(np.int64), images=imgs,
    )


def test_joint_training_exports_a_folder_rust_reproduces(tmp_path) -> None:
    """train_joint -> save_pretrained + export -> ZeroTouch.load matches torch end to end."""
    from zerotouch.training import EncoderConfig, TrainConfig, predict_torch, train_joint

    tr, va = _synthetic_data(64, 0), _synthetic_data(32, 1)
    enc_cfg = EncoderConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2)
    cfg = TrainConfig(dim=16, depth=1, heads=2, state_hidden=16, latent_dim=16, epochs=2, batch_size=16)
    res = train_joint(tr, va, cfg, enc_cfg, progress=False)
    assert len(res.history) == 2 and res.history[res.best_epoch]["val_score"] == min(h["val_score"] for h in res.history)
    np.testing.assert_allclose(res.model.norm.wrench_mean.numpy(), tr.wrench.mean(0), rtol=1e-4, atol=1e-5)
    res.encoder.save_pretrained(tmp_path / "encoder")
    res.export(tmp_path / "decoder.safetensors")
    ref = predict_torch(res.model, va, encoder=res.encoder)
    model = zerotouch.ZeroTouch.load(tmp_path / "encoder", tmp_path / "decoder.safetensors", shortest_edge=64, crop_size=64)
    assert va.images is not None
    p = model.predict(va.images[:8], va.gripper[:8], va.gravity[:8])
    np.testing.assert_allclose(p.wrench, ref["wrench"][:8], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(p.fstar, ref["fstar"][:8], rtol=1e-4, atol=1e-4)


def test_image_force_head_loss_and_joint_training(tmp_path) -> None:
    """TrainConfig.image_force_weight: the head reads standardised Fz from the mean token
    (numpy reference of the target and the smooth L1 loss), its term reaches the joint
    step's log, and the exported folder keeps its form."""
    from zerotouch.training import EncoderConfig, TrainConfig, _ImageForceHead, train_joint

    for bad in (-0.1, 101.0, float("nan"), True, "1"):
        with pytest.raises(ValueError, match="image_force_weight"):
            TrainConfig(image_force_weight=bad)  # type: ignore[arg-type]
    tr, va = _synthetic_data(64, 0), _synthetic_data(32, 1)
    torch.manual_seed(0)
    head = _ImageForceHead(32, tr)
    tokens = torch.randn(8, 16, 32)
    idx = np.array([0, 3, 5, 7, 11, 13, 17, 63])
    lin1, lin2 = head.net[0], head.net[2]
    m = tokens.mean(1).numpy().astype(np.float64)
    h = m @ lin1.weight.detach().numpy().T.astype(np.float64) + lin1.bias.detach().numpy()
    h = 0.5 * h * (1 + np.vectorize(math.erf)(h / math.sqrt(2)))
    pred = (h @ lin2.weight.detach().numpy().T.astype(np.float64) + lin2.bias.detach().numpy())[:, 0]
    fz = tr.wrench[:, 2].astype(np.float64)
    target = ((fz - fz.mean()) / fz.std())[idx]
    d = np.abs(pred - target)
    ref = np.where(d < 1, 0.5 * d**2, d - 0.5).mean()
    assert float(head.loss(tokens, idx)) == pytest.approx(ref, rel=1e-5)

    enc_cfg = EncoderConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2)
    base = dict(dim=16, depth=1, heads=2, state_hidden=16, latent_dim=16, epochs=1, batch_size=16)
    res = train_joint(tr, va, TrainConfig(**base, image_force_weight=0.5), enc_cfg, progress=False)  # type: ignore[arg-type]
    plain = train_joint(tr, va, TrainConfig(**base), enc_cfg, progress=False)  # type: ignore[arg-type]
    assert res.history[-1]["train_image_force"] > 0 and "train_image_force" not in plain.history[-1]
    a, b = res.encoder.state_dict(), plain.encoder.state_dict()
    assert a.keys() == b.keys() and any(not torch.equal(a[k], b[k]) for k in a)
    res.encoder.save_pretrained(tmp_path / "encoder")
    res.export(tmp_path / "decoder.safetensors")
    zerotouch.ZeroTouch.load(tmp_path / "encoder", tmp_path / "decoder.safetensors", shortest_edge=64, crop_size=64)


def test_gripper_jitter_offsets_only_the_training_input() -> None:
    """TrainConfig.gripper_jitter: uniform offsets within +-j on the training step's input, none at 0."""
    from zerotouch.training import TrainConfig, _gripper_input

    grip = np.linspace(0, 1, 4000, dtype=np.float32)
    data = SimpleNamespace(gripper=grip, wrench=np.zeros((4000, 6), np.float32))
    idx = np.arange(0, 4000, 2)
    exact = _gripper_input(data, idx, TrainConfig(), np.random.default_rng(0)).numpy()  # type: ignore[arg-type]
    np.testing.assert_array_equal(exact, grip[idx])
    noisy = _gripper_input(data, idx, TrainConfig(gripper_jitter=0.08), np.random.default_rng(0)).numpy()  # type: ignore[arg-type]
    d = noisy - grip[idx]
    assert noisy.dtype == np.float32 and np.abs(d).max() <= 0.08 + 1e-6
    # uniform on [-0.08, 0.08]: mean ~0, standard deviation 0.08 / sqrt(3)
    assert abs(d.mean()) < 0.006 and d.std() == pytest.approx(0.08 / np.sqrt(3), rel=0.08)
    for name in ("gripper_jitter", "contact_jitter"):
        for bad in (-0.1, 1.5, float("nan"), True, "0.1"):
            with pytest.raises(ValueError, match=name):
                TrainConfig(**{name: bad})


def test_lr_floor_is_where_the_cosine_ends() -> None:
    """TrainConfig.lr_floor: linear warm-up, then cosine from 1 to the floor (1: constant); a fraction."""
    from zerotouch.training import TrainConfig, _Schedule

    def factors(floor: float) -> list[float]:
        sched = _Schedule(100, None, warmup=10, floor=floor)
        out = []
        for step in (0, 9, 10, 55, 100, 130):
            sched.step = step
            out.append(sched.factor())
        return out

    # warm-up (step + 1) / 10; then floor + (1 - floor) (1 + cos(pi step / 100)) / 2, held at the end
    np.testing.assert_allclose(factors(0.05), [0.1, 1.0, 0.05 + 0.95 * (1 + np.cos(0.1 * np.pi)) / 2,
                                               0.05 + 0.95 * (1 + np.cos(0.55 * np.pi)) / 2, 0.05, 0.05])
    np.testing.assert_allclose(factors(1.0), [0.1, 1.0, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(factors(0.0)[4:], [0.0, 0.0], atol=1e-12)
    assert TrainConfig().lr_floor == 0.05
    for bad in (-0.1, 1.5, float("nan"), True, "1"):
        with pytest.raises(ValueError, match="lr_floor"):
            TrainConfig(lr_floor=bad)  # type: ignore[arg-type]


def _smooth_l1(x: np.ndarray) -> np.ndarray:
    return np.where(np.abs(x) < 1.0, 0.5 * x**2, np.abs(x) - 0.5)


@pytest.mark.parametrize("ema_decay", [0.0, 0.9])
def test_force_first_trains_fz_alone_then_only_the_heads(monkeypatch, ema_decay: float) -> None:
    """TrainConfig.force_first: phase 1 trains on the Fz component alone (numpy smooth
    L1 over six components, five of them weighted 0) plus force_first_fstar_weight
    times the F* term, and is selected on validation Fz;
    phase 2 leaves the trunk and the wrench head's Fz row exactly as phase 1 selected
    them (with a weight average too) and fits the other heads; the model is left
    trainable, without hooks."""
    import zerotouch.training as zt
    from zerotouch.training import TrainConfig, train, train_joint

    for bad in (-1, 1.5, True, "3", 10**7):
        with pytest.raises(ValueError, match="force_first"):
            TrainConfig(force_first=bad)  # type: ignore[arg-type]
    for bad_weight in (-0.1, float("nan"), 101.0, "1"):
        with pytest.raises(ValueError, match="force_first_fstar_weight"):
            TrainConfig(force_first_fstar_weight=bad_weight)  # type: ignore[arg-type]
    for bad_budget in (0.0, -5.0, float("inf"), float("nan"), 2e6, "60"):
        with pytest.raises(ValueError, match="force_first_budget"):
            TrainConfig(force_first_budget=bad_budget)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="time_budget"):
            TrainConfig(time_budget=bad_budget)  # type: ignore[arg-type]
    data = _synthetic_data(64, seed=3)
    tokens = np.random.default_rng(4).normal(0, 1, (64, 16, 8)).astype(np.float32)
    tr, va = data.take(slice(0, 48)).with_visual(tokens[:48]), data.take(slice(48, 64)).with_visual(tokens[48:])
    with pytest.raises(ValueError, match="force_first"):
        train_joint(data, data, TrainConfig(force_first=5), progress=False)

    phase1_losses: list[tuple[float, float]] = []
    real_force_loss = zt._force_loss_terms

    def force_loss(model, out, d, idx, config):
        from zerotouch.nn import fstar_loss  # checked against numpy in test_nn

        loss, terms = real_force_loss(model, out, d, idx, config)
        z = (d.wrench[idx] - model.norm.wrench_mean.numpy()) / model.norm.wrench_std.numpy()
        ref = _smooth_l1(out.wrench_norm.detach().numpy()[:, 2] - z[:, 2]).sum() / (6 * len(idx))
        fs = fstar_loss(out.fstar_norm, torch.from_numpy(np.nan_to_num(d.fstar[idx])), torch.from_numpy(d.fstar_mask[idx]),
                        model.norm.fstar_mean, model.norm.fstar_std, safety=config.fstar_safety)
        phase1_losses.append((float(loss), float(ref + 0.5 * float(fs))))
        return loss, terms

    at_phase2: dict[str, np.ndarray] = {}
    real_heads_only = zt._heads_only

    def heads_only(model, lr):
        at_phase2.update({k: v.detach().numpy().copy() for k, v in model.state_dict().items()})
        return real_heads_only(model, lr)

    monkeypatch.setattr(zt, "_force_loss_terms", force_loss)
    monkeypatch.setattr(zt, "_heads_only", heads_only)
    cfg = TrainConfig(variant="full", dim=16, depth=1, heads=2, state_hidden=16, latent_dim=16, epochs=4, batch_size=8,
                      eval_every=2, force_first=12, force_first_fstar_weight=0.5, fstar_safety=0.8, threads=1,
                      ema_decay=ema_decay)
    r = train(tr, va, cfg, progress=False)
    assert len(phase1_losses) == 12
    np.testing.assert_allclose(*zip(*phase1_losses), rtol=1e-5, atol=1e-7)
    first = [h for h in r.history if h["phase"] == 1.0]
    later = [h for h in r.history if h["phase"] == 2.0]
    assert len(first) == 4 and len(later) == 8 and r.steps == 12 + 4 * 6  # 6 steps an epoch, 2 evaluations each
    for h in first:  # selected on validation Fz alone
        assert h["val_score"] == h["val_fz_rel"] and set(k for k in h if k.startswith("train_")) == {"train_wrench_fz", "train_fstar"}
    assert r.history[r.best_epoch]["phase"] == 2.0
    final = {k: v.detach().numpy() for k, v in r.model.state_dict().items()}
    heads = ("wrench_head", "fstar_head", "dense_head")
    for k, v in final.items():
        if not k.startswith(heads):
            np.testing.assert_array_equal(v, at_phase2[k], err_msg=k)
    np.testing.assert_array_equal(final["wrench_head.weight"][2], at_phase2["wrench_head.weight"][2])
    np.testing.assert_array_equal(final["wrench_head.bias"][2], at_phase2["wrench_head.bias"][2])
    assert not np.array_equal(final["wrench_head.weight"][[0, 1, 3, 4, 5]], at_phase2["wrench_head.weight"][[0, 1, 3, 4, 5]])
    for k in ("fstar_head.weight", "dense_head.fc2.weight"):
        assert not np.array_equal(final[k], at_phase2[k]), k
    assert all(p.requires_grad for p in r.model.parameters())
    assert not r.model.wrench_head.weight._backward_hooks and not r.model.wrench_head.bias._backward_hooks


def test_force_swap_replaces_the_contact_frames_context_in_the_force_first_phase_only(monkeypatch) -> None:
    """TrainConfig.force_swap: in each force-first step, every contact frame (fraction 1)
    reaches the decoder with its force_tokens and, everywhere else, the tokens of one
    contact frame of the training split; the approach frames and every phase-2 step
    read their own tokens. Bad settings are refused by name."""
    import zerotouch.nn as ztnn
    import zerotouch.training as zt
    from zerotouch._core import MAX_TOKENS
    from zerotouch.training import TrainConfig, train

    for bad in (-0.1, 1.5, float("nan"), "0.5", True):
        with pytest.raises(ValueError, match="force_swap"):
            TrainConfig(force_first=5, force_tokens=(0,), force_swap=bad)  # type: ignore[arg-type]
    for bad_tokens in ((-1,), (MAX_TOKENS,), (1.5,), (True,), "5", tuple(range(MAX_TOKENS + 1))):
        with pytest.raises(ValueError, match="force_tokens"):
            TrainConfig(force_tokens=bad_tokens)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="force_swap.*force_first=0"):
        TrainConfig(force_swap=0.5, force_tokens=(0,))
    with pytest.raises(ValueError, match="force_swap.*force_tokens=\\(\\)"):
        TrainConfig(force_swap=0.5, force_first=5)
    assert TrainConfig(force_tokens=[3, 4]).force_tokens == (3, 4)

    data = _synthetic_data(64, seed=5)
    n_tok, keep = 6, (1, 4)
    tokens = np.random.default_rng(6).normal(0, 1, (64, n_tok, 8)).astype(np.float32)
    tr, va = data.take(slice(0, 48)).with_visual(tokens[:48]), data.take(slice(48, 64)).with_visual(tokens[48:])
    cfg = TrainConfig(variant="full", dim=16, depth=1, heads=2, state_hidden=16, latent_dim=16, epochs=2, batch_size=8,
                      force_first=10, force_swap=1.0, force_tokens=keep, threads=1)
    with pytest.raises(ValueError, match="force_tokens"):
        train(tr, va, TrainConfig(force_first=2, force_swap=1.0, force_tokens=(n_tok,), threads=1), progress=False)

    steps: list[list] = []
    real_input, real_forward = zt._gripper_input, ztnn.ZeroTouchDecoder.forward

    # a training step builds its gripper input (the batch's frame indices) before the forward pass
    def gripper_input(d, idx, config, rng):
        steps.append([None, idx.copy()])
        return real_input(d, idx, config, rng)

    def forward(self, visual, *a, **k):
        if self.training:
            steps[-1][0] = visual.detach().numpy().copy()
        return real_forward(self, visual, *a, **k)

    monkeypatch.setattr(ztnn.ZeroTouchDecoder, "forward", forward)
    monkeypatch.setattr(zt, "_gripper_input", gripper_input)
    train(tr, va, cfg, progress=False)
    assert len(steps) == 10 + 2 * 6
    own = tr.visual.astype(np.float32)
    contact = np.abs(tr.wrench[:, 2]) > 0.2
    context = [t for t in range(n_tok) if t not in keep]
    swapped = 0
    for k, (seen, idx) in enumerate(steps):
        for row, f in zip(seen, idx):
            if k >= 10 or not contact[f]:
                np.testing.assert_array_equal(row, own[f])
                continue
            np.testing.assert_array_equal(row[list(keep)], own[f][list(keep)])
            src = [j for j in np.flatnonzero(contact) if np.array_equal(row[context], own[j][context])]
            assert src, (k, f)
            swapped += src != [f]
    assert swapped > 10


def test_contact_jitter_widens_only_the_contact_frames() -> None:
    """TrainConfig.contact_jitter: +-c on frames with |Fz| > 0.2 N, +-gripper_jitter elsewhere."""
    from zerotouch.training import TrainConfig, _gripper_input

    n = 6000
    grip = np.full(n, 0.5, np.float32)
    wrench = np.zeros((n, 6), np.float32)
    fz = np.resize(np.array([0.0, -0.1, -0.2, -0.21, -3.0, 0.5], np.float32), n)
    wrench[:, 2] = fz
    data = SimpleNamespace(gripper=grip, wrench=wrench)
    idx = np.arange(n)
    cfg = TrainConfig(gripper_jitter=0.05, contact_jitter=0.3)
    d = _gripper_input(data, idx, cfg, np.random.default_rng(1)).numpy() - grip  # type: ignore[arg-type]
    contact = np.abs(fz) > 0.2  # -0.21, -3.0 and +0.5 N (by magnitude)
    assert np.abs(d[~contact]).max() <= 0.05 + 1e-6
    assert np.abs(d[contact]).max() <= 0.3 + 1e-6 and np.abs(d[contact]).max() > 0.25
    assert d[contact].std() == pytest.approx(0.3 / np.sqrt(3), rel=0.08)
    assert d[~contact].std() == pytest.approx(0.05 / np.sqrt(3), rel=0.08)
    # contact_jitter alone leaves the other frames exact
    d0 = _gripper_input(data, idx, TrainConfig(contact_jitter=0.3), np.random.default_rng(1)).numpy() - grip  # type: ignore[arg-type]
    assert (d0[~contact] == 0).all() and (d0[contact] != 0).all()


def test_contact_resample_draws_other_contact_closures() -> None:
    """TrainConfig.contact_resample: a fraction p of the contact frames takes a random
    contact frame's closure; the other frames keep theirs; validated as a fraction."""
    from zerotouch.training import TrainConfig, _gripper_input

    n = 8000
    grip = np.linspace(0, 1, n, dtype=np.float32)
    wrench = np.zeros((n, 6), np.float32)
    wrench[:, 2] = np.where(grip > 0.6, -20 * (grip - 0.6), 0.0)  # contact above 0.61
    data = SimpleNamespace(gripper=grip, wrench=wrench)
    contact = np.abs(wrench[:, 2]) > 0.2
    idx = np.arange(n)
    out = _gripper_input(data, idx, TrainConfig(contact_resample=1.0), np.random.default_rng(3)).numpy()  # type: ignore[arg-type]
    np.testing.assert_array_equal(out[~contact], grip[~contact])
    assert np.isin(out[contact], grip[contact]).all()
    # independent of the frame's own closure, uniform over the contact closures
    assert abs(np.corrcoef(out[contact], grip[contact])[0, 1]) < 0.1
    assert out[contact].mean() == pytest.approx(grip[contact].mean(), abs=0.01)
    half = _gripper_input(data, idx, TrainConfig(contact_resample=0.5), np.random.default_rng(4)).numpy()  # type: ignore[arg-type]
    assert (half[contact] != grip[contact]).mean() == pytest.approx(0.5, abs=0.04)
    # offsets still apply on top (gripper_jitter everywhere here)
    both = _gripper_input(data, idx, TrainConfig(contact_resample=1.0, gripper_jitter=0.05), np.random.default_rng(5)).numpy()  # type: ignore[arg-type]
    assert np.abs(both[~contact] - grip[~contact]).max() <= 0.05 + 1e-6 and (both[~contact] != grip[~contact]).any()
    for bad in (-0.1, 1.5, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="contact_resample"):
            TrainConfig(contact_resample=bad)  # type: ignore[arg-type]


def test_ema_decay_selects_the_averaged_weights() -> None:
    """TrainConfig.ema_decay: validation and the kept snapshot see the moving average of
    the weights after each step (numpy reference over the recorded trajectory); the
    trained weights are restored after each evaluation."""
    from zerotouch.training import TrainConfig, _fit

    for bad in (-0.1, 1.0, 1.5, float("nan"), True, "0.9"):
        with pytest.raises(ValueError, match="ema_decay"):
            TrainConfig(ema_decay=bad)  # type: ignore[arg-type]
    torch.manual_seed(0)
    w = torch.nn.Parameter(torch.randn(3))
    target = torch.tensor([1.0, -2.0, 0.5])
    seen: list[np.ndarray] = []
    evaluated: list[np.ndarray] = []

    def step(idx: np.ndarray) -> dict[str, float]:
        seen.append(w.detach().numpy().copy())
        ((w - target) ** 2).sum().backward()
        return {}

    def evaluate() -> dict[str, float]:
        evaluated.append(w.detach().numpy().copy())
        return {"score": -float(len(evaluated))}  # the last evaluation is the best

    cfg = TrainConfig(epochs=1, batch_size=1, eval_every=2, ema_decay=0.8, lr=0.05)
    best, best_index, history, steps = _fit(
        step, evaluate, lambda: w.detach().clone(), [w], [{"params": [w], "lr": cfg.lr}], 20, cfg, "t", False, None,
    )
    assert steps == 20 and len(history) == 2 and best_index == 1
    trajectory = seen + [w.detach().numpy().copy()]  # the weights before each step, and the last
    avg = trajectory[0].astype(np.float64)
    averages = []
    for p in trajectory[1:]:
        avg = 0.8 * avg + 0.2 * p
        averages.append(avg.copy())
    np.testing.assert_allclose(evaluated[0], averages[9], rtol=1e-5, atol=1e-6)  # after step 10
    np.testing.assert_allclose(evaluated[1], averages[19], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(best.numpy(), averages[19], rtol=1e-5, atol=1e-6)
    # training goes on from the trained weights: the same trajectory as without averaging
    with_average = list(seen)
    seen.clear()
    evaluated.clear()
    with torch.no_grad():
        w.copy_(torch.from_numpy(trajectory[0]))
    _fit(step, evaluate, lambda: None, [w], [{"params": [w], "lr": cfg.lr}], 20, TrainConfig(epochs=1, batch_size=1, eval_every=2, lr=0.05), "t", False, None)
    np.testing.assert_array_equal(np.array(seen), np.array(with_average))
    np.testing.assert_array_equal(evaluated[0], seen[10])  # without averaging: the trained weights


def test_fstar_safety_reaches_the_loss() -> None:
    """TrainConfig.fstar_safety: validated, and the training step's F* term is the weighted one."""
    import torch

    from zerotouch.nn import LossWeights
    from zerotouch.training import TrainConfig

    for bad in (0.0, 1.0, -0.1, float("nan"), True, "0.8"):
        with pytest.raises(ValueError, match="fstar_safety"):
            TrainConfig(fstar_safety=bad)  # type: ignore[arg-type]
    assert TrainConfig().fstar_safety == 0.5 and LossWeights().fstar_safety == 0.5
    # the training step's loss: a decoder whose F* head asks for too little on every frame
    import zerotouch.training as zt
    from zerotouch.nn import DecoderConfig, ZeroTouchDecoder

    model = ZeroTouchDecoder(DecoderConfig(variant="state_only", visual_dim=8, dim=8, heads=2, state_hidden=8, latent_dim=8))
    n = 4
    data = SimpleNamespace(wrench=np.zeros((n, 6), np.float32), deformation=np.zeros((n, 18, 24, 3), np.float32),
                           contact=np.zeros((n, 18, 24), np.float32), fstar=np.full(n, -3.0, np.float32),
                           fstar_mask=np.ones(n, bool))
    out = SimpleNamespace(wrench_norm=torch.zeros(n, 6), fstar_norm=torch.full((n,), 1.0), deformation=None, contact_logits=None)
    idx = np.arange(n)
    # norm buffers at their init (mean 0, std 1): target -3, prediction +1 -> smooth L1 3.5
    _, plain = zt._loss_terms(model, out, data, idx, TrainConfig())
    _, safe = zt._loss_terms(model, out, data, idx, TrainConfig(fstar_safety=0.8))
    assert plain["fstar"] == pytest.approx(3.5) and safe["fstar"] == pytest.approx(2 * 0.8 * 3.5)


def test_offline_goals_against_numpy() -> None:
    from zerotouch.report import offline_goals

    rng = np.random.default_rng(5)
    ep = np.repeat(np.arange(6), 10)
    wt = rng.normal(0, 1, (60, 6))
    wt[:, 2] = np.where(np.arange(60) % 10 >= 4, -rng.uniform(1, 5, 60), 0.0)
    wp = wt + rng.normal(0, 0.3, wt.shape)
    fr = np.repeat(-rng.uniform(3, 8, 6), 10)
    fp = fr + rng.normal(0, 0.5, 60)
    el = np.arange(60) % 10 < 4
    grp = np.repeat(np.array(["a", "b", "a", "b", "b", "a"]), 10)
    rep = offline_goals(ep, wrench_pred=wp, wrench_target=wt, fstar_pred=fp, fstar_reference=fr, eligible=el,
                        groups=grp, n_resamples=200)
    rows = {(r["group"], r["metric"]): r for r in rep.rows}
    assert set(rows) == {(g, m) for g in ("all", "a", "b") for m in ("Fz", "fstar")}
    for g in ("all", "a", "b"):
        sel = np.ones(60, bool) if g == "all" else grp == g
        eps = np.unique(ep[sel])
        contact = np.abs(wt[:, 2]) > 0.2
        fz = np.mean([np.mean(np.abs(wp[(ep == e) & contact, 2] - wt[(ep == e) & contact, 2])) for e in eps])
        scale = np.mean(np.abs(wt[sel & contact, 2]))
        r = rows[(g, "Fz")]
        assert r["mae"] == pytest.approx(fz, rel=1e-6)
        assert r["scale"] == pytest.approx(scale, rel=1e-6)
        assert r["relative"] == pytest.approx(fz / scale, rel=1e-6)
        assert r["low"] <= r["mae"] <= r["high"]
        assert r["met"] == (fz / scale <= 0.10)
        fs = rows[(g, "fstar")]
        assert fs["scale"] == pytest.approx(np.mean(np.abs(fr[sel][::10])), rel=1e-6)
        assert fs["episodes"] == len(eps)
    md = rep.table.to_markdown()
    assert "F* episode MAE" in md and "Fz MAE, contact frames" in md and md.count("\n") == 2 + 6

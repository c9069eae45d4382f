"""End to end on a tiny simulated dataset: train -> export -> Rust load -> demo report."""

from __future__ import annotations

import json

import numpy as np
import pytest

import zerotouch
from zerotouch.data import BUNDLED_VARIANTS, bundled_training_summary


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from zerotouch.datasets import load_lerobot
    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

    root = tmp_path_factory.mktemp("pipe") / "ds"
    generate_dataset(root, episode_specs(4, 2, 3, seed=11), GeneratorConfig(), progress=False)
    return load_lerobot(root)


def test_bundled_checkpoints_load_in_rust() -> None:
    summary = bundled_training_summary()
    hidden = summary["encoder"]["config"]["hidden_size"]
    for v in BUNDLED_VARIANTS:
        path = zerotouch.default_checkpoint_path(v)
        assert path.stat().st_size < 2_000_000
        dec = zerotouch.ContactDecoder.load(str(path))
        assert dec.config["variant"] == v
        assert dec.config["visual_dim"] == hidden
        assert v in summary["ablation"]
    with pytest.raises(ValueError, match="variant"):
        zerotouch.default_checkpoint_path("nope")


def test_fstar_targets_follow_labels(tiny) -> None:
    from zerotouch.labels import extract_fstar, precontact_mask
    from zerotouch.training import fstar_targets

    fstar, mask, lab = fstar_targets(tiny)
    success = tiny.episode_values("success").astype(bool)
    ref = extract_fstar(tiny.fz, tiny.gripper, tiny.episode_index, success=success)
    for e, f, ok in zip(ref.episode, ref.fstar, ref.eligible):
        m = tiny.episode_index == e
        if ok:
            np.testing.assert_allclose(fstar[m], f)
        else:
            assert np.isnan(fstar[m]).all() and not mask[m].any()
    pre = np.asarray(precontact_mask(tiny.fz, tiny.episode_index))
    assert np.all(mask <= pre)
    assert lab.episode.tolist() == ref.episode.tolist()


def test_train_export_and_rust_parity(tiny, tmp_path) -> None:
    from zerotouch.training import TrainConfig, predict_torch, prepare, train

    tr, va = prepare(tiny.split("train")), prepare(tiny.split("validation"))
    # default tokens: the bundled encoder's (64 patches of 8x8 on the 64x64 renders)
    assert tr.visual.shape[1:] == (64, bundled_training_summary()["encoder"]["config"]["hidden_size"])
    res = train(tr, va, TrainConfig(variant="full", epochs=2, batch_size=32), progress=False)
    assert len(res.history) == 2 and 0 <= res.best_epoch < 2
    best = min(h["val_score"] for h in res.history)
    assert res.history[res.best_epoch]["val_score"] == best
    # training-set statistics only
    np.testing.assert_allclose(res.model.norm.wrench_mean.numpy(), tr.wrench.mean(0), rtol=1e-4, atol=1e-5)
    path = res.export(tmp_path / "m.safetensors")
    dec = zerotouch.ContactDecoder.load(str(path))
    ref = predict_torch(res.model, va)
    p = dec.predict(va.visual[:40].astype(np.float32), va.gripper[:40], va.gravity[:40])
    np.testing.assert_allclose(p.wrench, ref["wrench"][:40], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(p.fstar, ref["fstar"][:40], rtol=1e-4, atol=1e-4)
    scale = res.model.norm.deform_scale.numpy()
    np.testing.assert_allclose(p.deformation * scale, ref["deformation"][:40], rtol=1e-4, atol=1e-4)


def saved_conditions(out):
    from zerotouch.datasets import load_lerobot

    ds = load_lerobot(out / "dataset")
    return set(ds.episodes.loc[ds.episodes["split"] == "test", "condition"])


def test_demo_writes_report(tmp_path) -> None:
    from zerotouch.pipeline import run_pipeline_demo

    out = tmp_path / "demo"
    m = run_pipeline_demo(out, episodes=(2, 2, 3), closed_loop_trials=1, progress=False)
    report = (out / "report.md").read_text()
    for heading in ("Offline evaluation", "Ablation", "Controller replay", "Closed loop"):
        assert heading in report
    for name in ("State only", "Pooled RGB", "Attention + FiLM", "tactile-map", "full"):
        assert name in m["tables"]["ablation"]
    for row in ("Fz", "Deformation", "F"):
        assert row in m["tables"]["offline"]
    # offline goals on the test split: overall and one row pair per shift
    assert {r["group"] for r in m["offline_goals"]} == {"all", *saved_conditions(out)}
    assert "Offline goals" in report
    for f in m["figures"].values():
        assert (out / "figures" / f).stat().st_size > 1000
    assert len(m["closed_loop"]) == 3 * 2
    assert {r["method"] for r in m["closed_loop"]} == {"binary", "zerotouch (decoder)"}
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["dataset"]["episodes"] == {"train": 2, "validation": 2, "test": 3}
    assert (out / "dataset" / "meta" / "info.json").is_file()

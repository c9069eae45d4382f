"""The dataset generator: the benchmark's world, the paper's splits, determinism and resuming."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from zerotouch.datasets import load_lerobot
from zerotouch.datasets import generator as gen
from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset, record_episode
from zerotouch.sim.objects import CATALOG, TRAINING_OBJECTS
from zerotouch.sim.protocol import CONDITIONS, PAPER_CONDITIONS, TRAINING_CONDITIONS, make_trial

SMALL = GeneratorConfig(image_size=16)
FIRM = GeneratorConfig(image_size=16, firm_splits=("train", "validation"))


def test_default_plan_follows_the_paper() -> None:
    specs = episode_specs()
    counts = Counter(s.split for s in specs)
    assert counts == {"train": 187, "validation": 31, "test": 46}
    assert [s.split for s in specs] == ["train"] * 187 + ["validation"] * 31 + ["test"] * 46
    test = [s for s in specs if s.split == "test"]
    assert Counter(s.condition for s in test) == {"unseen_object": 16, "unseen_grasp": 15, "content_shift": 15}
    # the three shifts never leak into train or validation
    seen = [s for s in specs if s.split != "test"]
    assert {s.condition for s in seen} == set(TRAINING_CONDITIONS)
    assert not {"can", "bottle_filled"} & {s.object for s in seen}
    offcentre = CONDITIONS["unseen_grasp"].offset_range[0]
    for s in seen:
        trial = s.trial()
        assert trial.obj.name not in ("can", "bottle_filled")
        if trial.obj.name == "bottle":
            assert abs(trial.offset) < offcentre
    # validation configurations are held out: none equals a training one
    train_keys = {s.trial().key for s in specs if s.split == "train"}
    assert not train_keys & {s.trial().key for s in specs if s.split == "validation"}
    # test episodes are the benchmark's conditions, from a stream no small benchmark seed uses
    stream = gen.split_seed(0, "test")
    assert {s.seed for s in test} == {stream} and stream > 10_000
    assert test[0].trial().pose != make_trial("unseen_object", 0, seed=0).pose
    assert episode_specs(seed=0) == specs and episode_specs(seed=1) != specs
    # the training objects add variety; none of them is a benchmark condition's object
    assert not set(TRAINING_OBJECTS) & {c.object for c in CONDITIONS.values()}
    benchmark_looks = {CATALOG[c.object].appearance for c in CONDITIONS.values()}
    assert not {CATALOG[o].appearance for o in TRAINING_OBJECTS} & benchmark_looks
    # hidden-content variants: same look and geometry as one other training object,
    # more mass; every other training object has a look of its own
    looks = Counter(CATALOG[o].appearance for o in TRAINING_OBJECTS)
    assert sorted(a for a, n in looks.items() if n > 1) == ["cup", "jar", "tube"]
    assert len(looks) == len(TRAINING_OBJECTS) - 3
    for base, variant in (("cup", "cup_filled"), ("jar", "jar_filled"), ("tube", "tube_filled")):
        a, b = CATALOG[base], CATALOG[variant]
        assert (a.shape, a.size, a.rgba, a.lying) == (b.shape, b.size, b.rgba, b.lying)
        assert b.mass > a.mass


def test_plan_rejects_bad_counts() -> None:
    with pytest.raises(ValueError, match="n_train"):
        episode_specs(-1)
    with pytest.raises(ValueError, match="train_conditions"):
        episode_specs(2, 1, 1, train_conditions=["unseen_object"])
    with pytest.raises(ValueError, match="record_every"):
        GeneratorConfig(record_every=3)  # 50 Hz / 3 is not a whole frame rate


def test_episode_is_the_reference_demonstration() -> None:
    spec = episode_specs(1, 0, 0, seed=3)[0]
    frames, meta = record_episode(spec, GeneratorConfig(image_size=32))
    fz = frames["observation.wrench"][:, 2]
    n = len(fz)
    assert frames["observation.images.wrist"].shape == (n, 32, 32, 3)
    assert frames["observation.images.wrist"].std() > 0
    # the protocol: 50 Hz recorded every 2nd tick; approach, closing, settle, lift, 2 s hold
    assert meta["record_every"] == 2 and meta["start_hold"] - meta["start_lift"] >= 5
    assert n - meta["start_hold"] >= 2.0 * 25 - 1
    # approach frames: no contact, flat pad
    start = meta["closing_start"]
    assert start > 0 and np.all(fz[:start] == 0) and not frames["observation.tactile.contact"][:start].any()
    # the search's label and target: the lifted-and-held closure, below the object's limit
    assert meta["success"] and meta["lifted"] > 0.04
    assert meta["fstar_ref"] < 0 and meta["demo_target"] < 0 and meta["required_force"] == -meta["demo_target"]
    assert meta["peak_compression"] <= meta["compression_limit"]
    hold = fz[meta["start_hold"]:]
    assert abs(float(np.median(hold)) - meta["fstar_ref"]) < 0.25 * abs(meta["fstar_ref"])
    pressed = fz < -0.5
    assert pressed.any()
    assert np.all(frames["observation.tactile.deformation"][pressed, ..., 0].min(axis=(1, 2)) < 0)
    assert np.all(frames["observation.tactile.contact"][pressed].max(axis=(1, 2)) > 0.1)
    # gravity is a unit vector in the gripper frame; a top-down grasp sees it along +z
    np.testing.assert_allclose(np.linalg.norm(frames["observation.gravity"], axis=1), 1.0, rtol=1e-5)
    assert frames["observation.gravity"][0, 2] > 0.9
    # the state is [closure, gravity]; the gripper closes monotonically and holds
    np.testing.assert_array_equal(frames["observation.state"][:, 1:], frames["observation.gravity"])
    g = frames["observation.state"][:, 0]
    assert np.all(np.diff(g) >= -1e-6)
    assert np.ptp(g[meta["start_settle"]:]) < 1e-6
    assert meta["split"] == "train" and meta["condition"] == spec.condition and meta["object"] == spec.object


def test_firm_episode_closes_harder_than_the_demonstration() -> None:
    spec = episode_specs(1, 0, 0, seed=3)[0]
    config = GeneratorConfig(image_size=16)
    frames, meta = record_episode(spec, config)
    firm = gen.record_firm_episode(spec, meta, config)
    assert firm is not None
    ff, fm = firm
    assert fm["kind"] == "firm" and not fm["demonstration"] and meta["demonstration"]
    assert fm["fstar_ref"] == meta["fstar_ref"] and fm["trial_seed"] == meta["trial_seed"]
    # the target lies between 1.3x the demonstration's and 0.8x the object's limit
    assert 1.3 * abs(meta["demo_target"]) <= -fm["firm_target"] <= 0.8 * meta["compression_limit"]
    # the recorded force goes beyond the demonstration's, up to the firm target
    assert ff["observation.wrench"][:, 2].min() < frames["observation.wrench"][:, 2].min()
    assert abs(float(np.median(ff["observation.wrench"][fm["start_hold"]:, 2])) - fm["firm_target"]) < 0.2 * abs(fm["firm_target"])
    # deterministic
    again = gen.record_firm_episode(spec, meta, config)
    assert again is not None and again[1]["firm_target"] == fm["firm_target"]
    np.testing.assert_array_equal(again[0]["observation.wrench"], ff["observation.wrench"])
    with pytest.raises(ValueError, match="firm_range"):
        GeneratorConfig(firm_range=(0.5, 0.8))
    with pytest.raises(ValueError, match="firm_splits"):
        GeneratorConfig(firm_splits=("holdout",))


def test_random_colours_change_the_look_only() -> None:
    specs = episode_specs(1, 0, 1, seed=3)
    train, test = specs[0], specs[-1]
    assert (train.split, test.split) == ("train", "test")
    plain, coloured = GeneratorConfig(image_size=24), GeneratorConfig(image_size=24, colour_splits=("train", "validation"))
    f0, m0 = record_episode(train, plain)
    f1, m1 = record_episode(train, coloured)
    catalogue = CATALOG[train.object].rgba[:3]
    assert (m0["colour_r"], m0["colour_g"], m0["colour_b"]) == pytest.approx(catalogue)
    rgb = (m1["colour_r"], m1["colour_g"], m1["colour_b"])
    assert rgb == pytest.approx(gen.episode_colour(m1["trial_seed"])[:3])
    assert all(gen.COLOUR_RANGE[0] <= c <= gen.COLOUR_RANGE[1] for c in rgb) and rgb != pytest.approx(catalogue)
    # the physics and the labels are the demonstration's, tick for tick; the image is not
    for key in ("observation.wrench", "observation.state", "observation.tactile.deformation", "action"):
        np.testing.assert_array_equal(f0[key], f1[key])
    assert m1["fstar_ref"] == m0["fstar_ref"] and m1["demo_target"] == m0["demo_target"]
    changed = np.any(f0["observation.images.wrist"] != f1["observation.images.wrist"], axis=-1)
    assert changed[0].mean() > 0.01
    # the test split keeps the catalogue look (its shifts are defined by it)
    _, mt = record_episode(test, coloured)
    assert (mt["colour_r"], mt["colour_g"], mt["colour_b"]) == pytest.approx(CATALOG[test.object].rgba[:3])
    # per configuration, not per call; uniform over the range
    draws = np.array([gen.episode_colour(s)[:3] for s in range(2000)])
    assert np.array_equal(draws[7], gen.episode_colour(7)[:3])
    np.testing.assert_allclose(draws.mean(0), np.mean(gen.COLOUR_RANGE), atol=0.03)
    np.testing.assert_allclose(draws.std(0), np.ptp(gen.COLOUR_RANGE) / np.sqrt(12), atol=0.02)
    for bad in (("holdout",), "train"):
        with pytest.raises(ValueError, match="colour_splits"):
            GeneratorConfig(colour_splits=bad)


def test_generation_is_deterministic_and_resumable(tmp_path, monkeypatch) -> None:
    specs = episode_specs(2, 1, 1, seed=5)
    a = generate_dataset(tmp_path / "a", specs, FIRM, workers=2, progress=False)
    # a run killed after one episode, then started again: it records only the rest
    calls: list[str] = []
    real = gen.record_episode

    def dies_after_one(spec, config=None):
        if calls:
            raise KeyboardInterrupt
        calls.append(spec.condition)
        return real(spec, config)

    monkeypatch.setattr(gen, "record_episode", dies_after_one)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(tmp_path / "b", specs, FIRM, workers=1, progress=False)
    assert (tmp_path / "b.partial").is_dir() and not (tmp_path / "b").exists()

    def counts(spec, config=None):
        calls.append(spec.condition)
        return real(spec, config)

    monkeypatch.setattr(gen, "record_episode", counts)
    b = generate_dataset(tmp_path / "b", specs, FIRM, workers=1, progress=False)
    assert len(calls) == len(specs)  # one before the kill, the other three after
    assert not (tmp_path / "b.partial").exists()
    da, db = load_lerobot(a), load_lerobot(b)
    np.testing.assert_array_equal(da.wrench, db.wrench)
    np.testing.assert_array_equal(da.images(), db.images())
    np.testing.assert_array_equal(da.episode_index, db.episode_index)
    ea = da.episodes
    demos = ea[ea["demonstration"].astype(bool)]
    assert list(demos["split"]) == ["train", "train", "validation", "test"]
    assert list(demos["condition"])[-1] == "unseen_object" and bool(demos["success"].all())
    # every train/validation configuration is followed by its firm episode; test has none
    firm = ea[~ea["demonstration"].astype(bool)]
    assert list(ea["kind"]) == ["demonstration", "firm"] * 3 + ["demonstration"]
    assert list(firm["trial_seed"]) == list(demos["trial_seed"])[:3]
    assert np.all(firm["peak_compression"].to_numpy() > demos["peak_compression"].to_numpy()[:3])
    record = json.loads((a / "meta" / gen.GENERATOR_RECORD).read_text())
    assert record["demonstrations"] == {"train": 2, "validation": 1, "test": 1} and record["record_every"] == 2
    assert record["episodes"] == {"train": 4, "validation": 2, "test": 1}
    # firm episodes supervise the wrench, not F*: only demonstrations get an F* label
    from zerotouch.training import fstar_targets

    _, _, labels = fstar_targets(da)
    np.testing.assert_array_equal(np.asarray(labels.eligible), ea["demonstration"].astype(bool).to_numpy())
    # a different plan does not reuse another plan's shards
    (tmp_path / "c.partial").mkdir()
    (tmp_path / "c.partial" / "plan.sha256").write_text("0" * 64)
    with pytest.raises(ValueError, match="different plan"):
        generate_dataset(tmp_path / "c", specs, FIRM, workers=1, progress=False)


def test_a_failed_search_is_replaced_by_the_next_configuration(tmp_path, monkeypatch) -> None:
    specs = episode_specs(2, 0, 0, seed=5, train_conditions=["seen_box_small"])
    real = gen.record_episode

    def first_fails(spec, config=None):
        if spec.index == 0:
            raise gen.NoDemonstrationError("no_successful_closure")
        return real(spec, config)

    monkeypatch.setattr(gen, "record_episode", first_fails)
    root = generate_dataset(tmp_path / "d", specs, SMALL, workers=1, progress=False)
    ep = load_lerobot(root).episodes
    assert list(ep["trial_index"]) == [1, 2]
    record = json.loads((root / "meta" / gen.GENERATOR_RECORD).read_text())
    assert record["skipped_configurations"] == {"train/seen_box_small": 1}


def test_generate_cli(tmp_path) -> None:
    from zerotouch.cli import main

    assert main(["generate", "--out", str(tmp_path / "g"), "--train", "1", "--validation", "0", "--test", "0",
                 "--image-size", "16", "--no-progress"]) == 0
    ds = load_lerobot(tmp_path / "g")
    assert ds.fps == 25 and list(ds.episodes["split"]) == ["train"]
    assert main(["generate", "--out", str(tmp_path / "f"), "--train", "1", "--validation", "0", "--test", "0",
                 "--image-size", "16", "--firm", "--no-progress"]) == 0
    assert list(load_lerobot(tmp_path / "f").episodes["kind"]) == ["demonstration", "firm"]
    assert main(["generate", "--out", str(tmp_path / "c"), "--train", "1", "--validation", "0", "--test", "0",
                 "--image-size", "16", "--random-colours", "--no-progress"]) == 0
    ep = load_lerobot(tmp_path / "c").episodes
    assert float(ep["colour_r"][0]) == pytest.approx(gen.episode_colour(int(ep["trial_seed"][0]))[0])
    assert main(["generate", "--out", str(tmp_path / "h"), "--record-every", "3", "--no-progress"]) == 2


def test_content_variants_are_opt_in(tmp_path, monkeypatch) -> None:
    from zerotouch.cli import main
    from zerotouch.sim.protocol import CONTENT_VARIANT_CONDITIONS

    # the default plan has none; asking for them adds each after the training conditions
    assert not {s.condition for s in episode_specs()} & set(CONTENT_VARIANT_CONDITIONS)
    conds = [*TRAINING_CONDITIONS, *CONTENT_VARIANT_CONDITIONS]
    specs = episode_specs(len(conds), 0, 0, train_conditions=conds)
    assert [s.condition for s in specs] == conds
    for key in CONTENT_VARIANT_CONDITIONS:
        trial = make_trial(key, 0, seed=3)
        base = CATALOG[trial.obj.name.split("_")[0]]
        assert trial.obj.appearance == base.appearance and trial.obj.mass != pytest.approx(base.mass, rel=0.1)
    with pytest.raises(ValueError, match="train_conditions"):
        episode_specs(1, 0, 0, train_conditions=["content_shift"])

    # the CLI flag passes exactly that plan to the generator
    seen: list = []

    def record(out, plan, config, **kwargs):
        seen.append(plan)
        raise ValueError("stop before recording")

    monkeypatch.setattr(gen, "generate_dataset", record)
    args = ["generate", "--out", str(tmp_path / "v"), "--train", str(len(conds)), "--validation", "0", "--test", "0"]
    assert main([*args, "--content-variants", "--no-progress"]) == 2
    assert main([*args, "--no-progress"]) == 2
    assert seen[0] == specs
    assert [s.condition for s in seen[1]] == [*TRAINING_CONDITIONS, *list(TRAINING_CONDITIONS)[:3]]

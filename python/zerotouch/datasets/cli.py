"""The ``zerotouch train`` and ``zerotouch evaluate`` subcommands (any LeRobot dataset) and
``zerotouch generate`` (the simulated dataset)."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_subcommands"]


def _mapping(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("feature names (LeRobot keys)")
    g.add_argument("--state-key", default="observation.state", help="state vector (default %(default)s)")
    g.add_argument("--gripper-index", type=int, default=0, help="gripper entry of the state (default 0)")
    g.add_argument("--wrench-key", default="observation.wrench", help="(6,) wrench (or Fx..Mz named in the state)")
    g.add_argument("--gravity-key", default="observation.gravity", help="(3,) gravity (or gx gy gz named in the state)")
    g.add_argument("--image-key", default="observation.images.wrist", help="camera (image or video)")


def _load_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    return {"state_key": args.state_key, "gripper_index": args.gripper_index, "wrench_key": args.wrench_key,
            "gravity_key": args.gravity_key, "image_key": args.image_key}


def add_subcommands(subparsers: Any) -> None:
    """Register ``train``, ``evaluate`` and ``generate`` on an argparse ``subparsers`` object."""
    t = subparsers.add_parser("train", help="train a decoder on a LeRobot v3.0 dataset",
                              description="Train a ZeroTouch decoder (the paper's losses, F* labels from the "
                              "dataset's force and success columns, episode splits) and export its checkpoint.")
    t.add_argument("--dataset", required=True, help="LeRobot dataset folder (meta/info.json)")
    t.add_argument("--out", required=True, help="output folder: decoder.safetensors, training.json")
    t.add_argument("--variant", default=None, help="decoder variant (default full; attention_film without tactile maps)")
    t.add_argument("--epochs", type=int, default=None, help="epochs (default 6)")
    t.add_argument("--batch-size", type=int, default=None, help="frames per step (default 64)")
    t.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    t.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _mapping(t)
    t.set_defaults(func=_train)
    e = subparsers.add_parser("evaluate", help="offline table of a decoder on a LeRobot dataset",
                              description="Run a decoder checkpoint over a LeRobot dataset and write the paper's "
                              "offline table per split with episode-level bootstrap intervals.")
    e.add_argument("--dataset", required=True, help="LeRobot dataset folder")
    e.add_argument("--model", required=True, help="decoder checkpoint (.safetensors)")
    e.add_argument("--out", default=None, help="folder for offline.md, offline.tex, metrics.json")
    e.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples (default 2000)")
    _mapping(e)
    e.set_defaults(func=_evaluate)
    g = subparsers.add_parser("generate", help="record simulated grasp demonstrations as a LeRobot v3.0 dataset",
                              description="Record the reference-F* demonstrations of the grasp benchmark's world "
                              "(zerotouch.datasets.generator): train/validation on the training objects, test on "
                              "the benchmark's three shifts. Resumable: run the same command again after a kill.")
    g.add_argument("--out", required=True, help="dataset folder (empty or absent)")
    g.add_argument("--train", type=int, default=187, help="training episodes (default %(default)s)")
    g.add_argument("--validation", type=int, default=31, help="validation episodes (default %(default)s)")
    g.add_argument("--test", type=int, default=46, help="test episodes (default %(default)s)")
    g.add_argument("--seed", type=int, default=0, help="dataset seed (default %(default)s)")
    g.add_argument("--workers", type=int, default=2, help="processes (default %(default)s)")
    g.add_argument("--image-size", type=int, default=64, help="wrist image side, pixels (default %(default)s)")
    g.add_argument("--record-every", type=int, default=2, help="record every k-th 50 Hz tick (default %(default)s)")
    g.add_argument("--firm", action="store_true",
                   help="also record a firm episode per train/validation configuration (closed harder than its "
                        "demonstration; supervises the wrench, never F*)")
    g.add_argument("--random-colours", action="store_true",
                   help="draw each train/validation object's colour at random per configuration (physics and labels "
                        "unchanged; the test split keeps the catalogue colours)")
    g.add_argument("--content-variants", action="store_true",
                   help="also train on the hidden-content variants of the cup, jar and tube (same look, more "
                        "mass: zerotouch.sim.protocol.CONTENT_VARIANT_CONDITIONS)")
    g.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    g.set_defaults(func=_generate)


def _train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from zerotouch.datasets.lerobot import load_lerobot
    from zerotouch.datasets.train import train_dataset
    from zerotouch.training import TrainConfig

    cfg = None
    if args.variant or args.epochs or args.batch_size or args.seed:
        cfg = TrainConfig()
        if args.variant is None:
            ds = load_lerobot(args.dataset, **_load_kwargs(args))
            if ds.deformation is None:
                cfg = replace(cfg, variant="attention_film" if ds.has_images else "state_only")
        for k, v in (("variant", args.variant), ("epochs", args.epochs), ("batch_size", args.batch_size), ("seed", args.seed)):
            if v is not None:
                cfg = replace(cfg, **{k: v})
    r = train_dataset(args.dataset, args.out, config=cfg, progress=not args.no_progress, **_load_kwargs(args))
    print(f"checkpoint: {r.checkpoint} (epoch {r.best_epoch}, {len(r.train_episodes)} train / "
          f"{len(r.val_episodes)} validation episodes, {r.seconds:.0f} s)")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from zerotouch.datasets.evaluate import evaluate_dataset

    r = evaluate_dataset(args.dataset, args.model, out=args.out, n_resamples=args.resamples, **_load_kwargs(args))
    print(r.table.to_markdown())
    if r.markdown is not None:
        print(f"\ntable: {r.markdown}")
    return 0


def _generate(args: argparse.Namespace) -> int:
    import sys

    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

    try:
        from zerotouch.sim.protocol import training_condition_keys

        conditions = training_condition_keys(content_variants=args.content_variants)
        specs = episode_specs(args.train, args.validation, args.test, seed=args.seed, train_conditions=conditions)
        firm = ("train", "validation") if args.firm else ()
        colours = ("train", "validation") if args.random_colours else ()
        config = GeneratorConfig(
            image_size=args.image_size, record_every=args.record_every, firm_splits=firm, colour_splits=colours
        )
        root = generate_dataset(args.out, specs, config, workers=args.workers, progress=not args.no_progress)
    except ValueError as e:
        print(f"zerotouch generate: error: {e}", file=sys.stderr)
        return 2
    import json

    record = json.loads((root / "meta" / "zerotouch_generator.json").read_text())
    total = sum(record["episodes"].values())
    print(f"wrote {root} ({len(specs)} demonstrations, {total - len(specs)} firm episodes, {record['wall_time_s']:.0f} s)")
    return 0

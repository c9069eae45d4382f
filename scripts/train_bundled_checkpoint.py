"""(Re)generate the checkpoints bundled in python/zerotouch/data/.

Simulates the training dataset (seeded), encodes the wrist images with the frozen
patch encoder, trains the five ablation variants with training-set statistics and
validation checkpoint selection, and exports them as
``python/zerotouch/data/zerotouch-sim-<variant>.safetensors`` plus
``zerotouch-sim-training.json`` (settings, per-epoch history, selected epochs).

    MUJOCO_GL=egl python scripts/train_bundled_checkpoint.py [--epochs 6] [--out DIR]

Takes roughly 20-30 minutes on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from zerotouch._core import VARIANTS
from zerotouch.datasets import load_lerobot
from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset
from zerotouch.training import TrainConfig, _episode_mae, predict_torch, prepare, train


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "python" / "zerotouch" / "data")
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--train-episodes", type=int, default=64)
    parser.add_argument("--val-episodes", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stride", type=int, default=2, help="train on every n-th frame (consecutive frames are near-duplicates)")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS))
    args = parser.parse_args()

    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="zerotouch-train-"))
    try:
        gen = GeneratorConfig()
        specs = [s for s in episode_specs(args.train_episodes, args.val_episodes, 0, seed=args.seed)]
        root = generate_dataset(tmp / "data", specs, gen)
        ds = load_lerobot(root)
        tr, va = prepare(ds.split("train")).take(slice(None, None, args.stride)), prepare(ds.split("validation"))
        print(f"dataset: {len(tr)} train / {len(va)} validation frames, {time.perf_counter() - t0:.0f} s", flush=True)
        args.out.mkdir(parents=True, exist_ok=True)
        summary = {
            "generator": {k: v for k, v in asdict(gen).items() if k != "pad"},
            "dataset": {"train_episodes": args.train_episodes, "validation_episodes": args.val_episodes, "seed": args.seed, "stride": args.stride,
                        "train_frames": len(tr), "validation_frames": len(va)},
            "encoder": {"name": "PatchEncoder", "patch": 16, "hidden": 256, "seed": 0},
            "variants": {},
        }
        for variant in args.variants:
            cfg = TrainConfig(variant=variant, epochs=args.epochs, seed=args.seed)
            res = train(tr, va, cfg, log=lambda line, v=variant: print(v, line, flush=True))
            path = res.export(args.out / f"zerotouch-sim-{variant}.safetensors")
            pred = predict_torch(res.model, va)
            summary["variants"][variant] = {
                "config": asdict(cfg),
                "best_epoch": res.best_epoch,
                "validation_fz_mae": _episode_mae(pred["wrench"][:, 2], va.wrench[:, 2], va.episode_index),
                "history": res.history,
                "seconds": res.seconds,
                "file": path.name,
            }
            (args.out / "zerotouch-sim-training.json").write_text(json.dumps(summary, indent=2))
            print(f"{variant}: exported {path} ({path.stat().st_size / 1024:.0f} KiB)", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Train the bundled model (python/zerotouch/data/zerotouch-sim/) on a grasp dataset.

Stage 1 trains a small DINOv2-architecture encoder (patch 8 on the 64x64 wrist
renders) jointly with the ``full`` decoder on the images; stage 2 freezes that
encoder, caches its tokens and trains the five ablation variants on them. The
checkpoints are selected on the validation split (``zerotouch.training.selection_score``)
and the test split is evaluated with the Rust encoder + decoder
(``zerotouch.report``, bootstrap intervals, overall and per shift).

    zerotouch generate --out data/world --random-colours --firm --content-variants
    python scripts/train_bundled_model.py --dataset data/world [--out DIR]
    python scripts/train_bundled_model.py            # generates that dataset first
    python scripts/train_bundled_model.py --no-content-variants   # ... without the
                                                     # hidden-content training objects

Writes ``DIR/encoder/`` (``Dinov2Model.save_pretrained``), ``DIR/decoder.safetensors``,
``DIR/ablation/<variant>.safetensors``, ``DIR/controller.json`` (the grip safety factor
``fstar_scale`` calibrated on the validation episodes, ``--fstar-coverage``) and
``DIR/training.json``. ``--compare`` also
trains the alternative encoder recipe (masked-patch pretraining on the images, then
frozen) at the same decoder size and records both in ``training.json``.
"""

from __future__ import annotations

import argparse
import functools
import json
import shutil
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from zerotouch._core import VARIANTS
from zerotouch.datasets import load_lerobot
from zerotouch.training import (
    EncoderConfig,
    TrainConfig,
    TrainingData,
    calibrate_folder_fstar_scale,
    encode_images,
    predict_torch,
    prepare,
    pretrain_encoder,
    selection_score,
    train,
    train_joint,
)

_STAGE2_SHARE = {"state_only": 0.4, "pooled_rgb": 0.8, "attention_film": 2.4, "tactile_map": 3.0, "full": 3.4}
"""Relative shares of the stage-2 time budget (the attention variants cost ~30x more per step)."""

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "python" / "zerotouch" / "data" / "zerotouch-sim"


def _dataset_description(ds: Any, root: Path) -> dict[str, Any]:
    eps = ds.episodes
    out: dict[str, Any] = {"root": str(root), "frames": len(ds), "fps": int(ds.fps), "episodes": {}}
    for split in ("train", "validation", "test"):
        sel = eps[eps["split"] == split]
        row: dict[str, Any] = {"episodes": len(sel), "frames": int(sel["length"].sum())}
        if "condition" in sel.columns:
            row["conditions"] = {str(k): int(v) for k, v in sel["condition"].value_counts().items()}
        if "object" in sel.columns:
            row["objects"] = {str(k): int(v) for k, v in sel["object"].value_counts().items()}
        out["episodes"][split] = row
    return out


def _rust_test_eval(model_dir: Path, ds: Any, variants: dict[str, Path], n_resamples: int) -> dict[str, Any]:
    """Offline goals on the test split with the Rust encoder + decoders, overall and per shift."""
    import zerotouch
    from zerotouch.encoders import ModelEncoder
    from zerotouch.report import offline_goals, offline_table
    from zerotouch.training import fstar_targets

    test = ds.split("test")
    enc = ModelEncoder(model_dir / "encoder")
    t0 = time.perf_counter()
    tokens = np.concatenate([enc(test.images(np.arange(s, min(len(test), s + 512)))) for s in range(0, len(test), 512)])
    encode_s = time.perf_counter() - t0
    fstar, fmask, _ = fstar_targets(test)
    cond = test.episode_values("condition") if "condition" in test.episodes.columns else np.full(len(test), "test")
    out: dict[str, Any] = {"encode_seconds": round(encode_s, 2), "frames": len(test), "variants": {}}
    for v, path in variants.items():
        dec = zerotouch.ContactDecoder.load(str(path))
        pw, pf = [], []
        for s in range(0, len(test), 512):
            p = dec.predict(tokens[s : s + 512], test.gripper[s : s + 512], test.gravity[s : s + 512])
            pw.append(np.asarray(p.wrench))
            pf.append(np.asarray(p.fstar))
        wrench, fs = np.concatenate(pw), np.concatenate(pf)
        goals = offline_goals(test.episode_index, wrench_pred=wrench, wrench_target=test.wrench, fstar_pred=fs,
                              fstar_reference=np.where(fmask | np.isfinite(fstar), fstar, np.nan), eligible=fmask,
                              groups=cond, n_resamples=n_resamples)
        out["variants"][v] = {"goals": goals.rows, "markdown": goals.table.to_markdown()}
        if v == "full":
            from zerotouch.report import evaluate_split

            res = {name: evaluate_split(test.episode_index[m], wrench_pred=wrench[m], wrench_target=test.wrench[m],
                                        fstar_pred=fs[m], fstar_reference=fstar[m], eligible=fmask[m])
                   for name, m in [("Test", np.ones(len(test), bool))] + [(str(c), cond == c) for c in sorted(set(cond))]}
            out["offline_table"] = offline_table(res, ci=True, n_resamples=n_resamples).to_markdown()
    return out


def _row_tokens(rows: list[int], grid: int) -> tuple[int, ...]:
    """The row-major token indices of whole patch rows of a ``grid`` x ``grid`` patch grid."""
    bad = [r for r in rows if not 0 <= r < grid]
    if bad:
        raise SystemExit(f"--force-rows: expected rows in [0, {grid}) of the {grid} x {grid} patch grid, found {bad}")
    return tuple(r * grid + c for r in sorted(set(rows)) for c in range(grid))


def _latency(model_dir: Path, image_size: int) -> dict[str, float]:
    """Median batch-1 latency (ms) of the Rust encoder and decoder, 2 threads."""
    import zerotouch
    from zerotouch.encoders import ModelEncoder

    enc = ModelEncoder(model_dir / "encoder", num_threads=2)
    dec = zerotouch.ContactDecoder.load(str(model_dir / "decoder.safetensors"), num_threads=2)
    img = np.random.default_rng(0).integers(0, 255, (1, image_size, image_size, 3), dtype=np.uint8)
    tok = enc(img)
    g, grav = np.array([0.5], np.float32), np.array([[0, 0, -1]], np.float32)
    te, td = [], []
    for _ in range(30):
        t0 = time.perf_counter()
        enc(img)
        t1 = time.perf_counter()
        dec.predict(tok, g, grav)
        t2 = time.perf_counter()
        te.append(t1 - t0)
        td.append(t2 - t1)
    return {"encoder_ms": round(1e3 * float(np.median(te)), 3), "decoder_ms": round(1e3 * float(np.median(td)), 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, default=None, help="LeRobot v3 grasp dataset (default: generate one)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--no-content-variants", dest="content_variants", action="store_false",
                        help="when generating the dataset, leave out the hidden-content training objects "
                             "(the bundled model's data has them: zerotouch generate --content-variants)")
    parser.add_argument("--stage1-minutes", type=float, default=20.0, help="wall-time budget of the joint training")
    parser.add_argument("--stage2-minutes", type=float, default=12.0, help="wall-time budget of the five ablation variants together")
    parser.add_argument("--epochs", type=int, default=40, help="upper bound on stage-1 epochs")
    parser.add_argument("--stage2-epochs", type=int, default=30)
    parser.add_argument("--stride", type=int, default=1, help="train on every n-th frame (consecutive frames are near-duplicates)")
    parser.add_argument("--val-stride", type=int, default=3)
    parser.add_argument("--patch", type=int, default=8, help="encoder patch side, pixels (divides the image size)")
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--layers", type=int, default=1)
    parser.add_argument("--heads", type=int, default=2, help="encoder attention heads")
    parser.add_argument("--dim", type=int, default=64)
    parser.add_argument("--depth", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr-floor", type=float, default=0.05,
                        help="both stages: fraction of the peak learning rates the cosine decays to "
                             "(zerotouch.training.TrainConfig.lr_floor; 1: constant after the warm-up)")
    parser.add_argument("--gripper-jitter", type=float, default=0.08,
                        help="uniform offset (closure units) added to the training frames' gripper input "
                             "(zerotouch.training.TrainConfig.gripper_jitter; 0 for none)")
    parser.add_argument("--contact-jitter", type=float, default=0.25,
                        help="offset on the contact frames' gripper input instead of --gripper-jitter "
                             "(zerotouch.training.TrainConfig.contact_jitter; 0: they get --gripper-jitter too)")
    parser.add_argument("--fstar-safety", type=float, default=0.95,
                        help="asymmetry of the F* loss (zerotouch.training.TrainConfig.fstar_safety; 0.5 for none)")
    parser.add_argument("--pooled-weight", type=float, default=0.0,
                        help="full only: weight of the pooled-readout loss (zerotouch.training.TrainConfig.pooled_weight)")
    parser.add_argument("--contact-resample", type=float, default=0.0,
                        help="fraction of the contact frames whose gripper input is another contact frame's closure "
                             "(TrainConfig.contact_resample)")
    parser.add_argument("--force-first", type=int, default=0,
                        help="stage 2 full only: steps of a first phase on the Fz term alone (plus --force-first-fstar-weight times F*), "
                             "after which only the heads are fitted in full's share of --stage2-minutes "
                             "(zerotouch.training.TrainConfig.force_first; 0: none)")
    parser.add_argument("--force-first-minutes", type=float, default=8.0,
                        help="with --force-first: wall-time limit of the first phase, on top of --stage2-minutes "
                             "(TrainConfig.force_first_budget)")
    parser.add_argument("--force-first-fstar-weight", type=float, default=0.0,
                        help="with --force-first: weight of the F* term in the first phase "
                             "(zerotouch.training.TrainConfig.force_first_fstar_weight)")
    parser.add_argument("--force-swap", type=float, default=0.0,
                        help="with --force-first: fraction of the first phase's contact frames whose tokens outside --force-rows "
                             "are another contact frame's (TrainConfig.force_swap; 0: none)")
    parser.add_argument("--force-rows", type=int, nargs="+", default=[5],
                        help="with --force-swap: the patch rows kept, where the renders show the fingers' gauges "
                             "(default 5: pixels 40-47 of a 64 px render at patch 8)")
    parser.add_argument("--ema-decay", type=float, default=0.0,
                        help="both stages: select and ship an exponential moving average of the weights (TrainConfig.ema_decay; 0: none)")
    parser.add_argument("--image-force-weight", type=float, default=0.0,
                        help="stage 1: weight of the auxiliary image-only Fz readout on the encoder's tokens "
                             "(TrainConfig.image_force_weight; 0: none)")
    parser.add_argument("--fstar-coverage", type=float, default=0.93,
                        help="calibrate the folder's grip safety factor (controller.json fstar_scale) on the validation "
                             "episodes to this coverage (zerotouch.training.calibrate_folder_fstar_scale; 0: none)")
    parser.add_argument("--eval-every", type=int, default=6, help="validation passes per epoch (selection candidates)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS))
    parser.add_argument("--stage1-from", type=Path, default=None,
                        help="skip stage 1: reuse the encoder, full decoder and stage-1 record of a folder this script wrote")
    parser.add_argument("--compare", action="store_true", help="also train the pretrained-and-frozen encoder recipe")
    parser.add_argument("--compare-minutes", type=float, default=6.0, help="budget of each recipe in the comparison")
    parser.add_argument("--bootstrap", type=int, default=2000)
    parser.add_argument("--no-eval", action="store_true", help="skip the Rust test-split evaluation")
    args = parser.parse_args()
    if not args.content_variants and args.dataset is not None:
        parser.error("--no-content-variants: only when the script generates its dataset (zerotouch generate "
                     "adds the variants only with --content-variants)")

    import torch

    torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    tmp = None
    root = args.dataset
    if root is None:
        from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset
        from zerotouch.sim.protocol import training_condition_keys

        tmp = Path(tempfile.mkdtemp(prefix="zerotouch-train-"))
        splits = ("train", "validation")
        root = generate_dataset(
            tmp / "data",
            episode_specs(train_conditions=training_condition_keys(content_variants=args.content_variants)),
            GeneratorConfig(colour_splits=splits, firm_splits=splits),
        )
        timings["generate_dataset"] = round(time.perf_counter() - t_start, 1)
    try:
        t0 = time.perf_counter()
        ds = load_lerobot(root)
        tr = prepare(ds.split("train"), encoder=None, images=True).take(slice(None, None, args.stride))
        va = prepare(ds.split("validation"), encoder=None, images=True).take(slice(None, None, args.val_stride))
        assert tr.images is not None
        image_size = int(tr.images.shape[1])
        timings["load"] = round(time.perf_counter() - t0, 1)
        print(f"dataset {root}: {len(tr)} train / {len(va)} validation frames (image {image_size} px), {timings['load']:.0f} s", flush=True)

        enc_cfg = EncoderConfig(image_size=image_size, patch_size=args.patch, hidden_size=args.hidden, num_hidden_layers=args.layers,
                                num_attention_heads=args.heads)
        cfg = TrainConfig(variant="full", dim=args.dim, depth=args.depth, epochs=args.epochs, seed=args.seed, batch_size=args.batch_size,
                          eval_every=args.eval_every, threads=args.threads, time_budget=60.0 * args.stage1_minutes,
                          gripper_jitter=args.gripper_jitter, contact_jitter=args.contact_jitter, contact_resample=args.contact_resample,
                          fstar_safety=args.fstar_safety, pooled_weight=args.pooled_weight, image_force_weight=args.image_force_weight,
                          ema_decay=args.ema_decay, lr_floor=args.lr_floor)
        record: dict[str, Any] = {
            "format": "zerotouch-model-folder", "version": 1,
            "command": " ".join(sys.argv),
            "dataset": _dataset_description(ds, Path(root)) | {"stride": args.stride, "val_stride": args.val_stride,
                                                               "train_frames": len(tr), "validation_frames": len(va)},
            "encoder": {"architecture": "Dinov2Model (transformers)", "config": asdict(enc_cfg),
                        "training": "stage 1: joint with the full decoder (end to end on the images)",
                        "preprocessing": "rescale 1/255, ImageNet mean/std; zerotouch.VisualEncoder.encode(shortest_edge=S, crop_size=S)"},
            "selection": "lowest validation score = Fz MAE on contact frames / mean |Fz| + F* MAE on pre-contact frames / mean |F*|",
        }

        if args.compare:
            record["encoder_comparison"] = _compare(tr, va, enc_cfg, cfg, args)
            timings["compare"] = round(time.perf_counter() - t0, 1)

        out: Path = args.out
        if args.stage1_from is not None:
            # stage 1 of an earlier run of this script: its encoder, full decoder and record
            encoder, stage1 = _load_stage1(args.stage1_from, va)
            record["encoder"]["config"] = stage1.pop("encoder_config")
            if out.exists():
                shutil.rmtree(out)
            (out / "ablation").mkdir(parents=True)
            shutil.copytree(args.stage1_from / "encoder", out / "encoder")
            shutil.copyfile(args.stage1_from / "decoder.safetensors", out / "decoder.safetensors")
            record["stage1"] = stage1
            timings["stage1"] = stage1.get("seconds", 0.0)
            print(f"stage 1 from {args.stage1_from}: {stage1['validation']}", flush=True)
        else:
            # stage 1: encoder + full decoder, end to end
            t0 = time.perf_counter()
            res = train_joint(tr, va, cfg, enc_cfg, log=lambda line: print("stage1", line, flush=True))
            timings["stage1"] = round(time.perf_counter() - t0, 1)
            if out.exists():
                shutil.rmtree(out)
            (out / "ablation").mkdir(parents=True)
            res.encoder.save_pretrained(out / "encoder", safe_serialization=True)
            res.export(out / "decoder.safetensors")
            encoder = res.encoder
            record["stage1"] = {"config": asdict(cfg), "best_epoch": res.best_epoch, "steps": res.steps,
                                "seconds": round(res.seconds, 1), "history": res.history,
                                "validation": selection_score(predict_torch(res.model, va, encoder=res.encoder), va)}
            print(f"stage 1 done in {res.seconds:.0f} s, selected epoch {res.best_epoch:.2f}: {record['stage1']['validation']}", flush=True)
        # written now, so that a stopped run keeps its stage 1 (--stage1-from reads it)
        (out / "training.json").write_text(json.dumps(record | {"timings_seconds": timings}, indent=1, default=float))

        # stage 2: frozen encoder, cached tokens, the five variants
        t0 = time.perf_counter()
        assert va.images is not None
        tr_t = tr.with_visual(encode_images(tr.images, encoder))
        va_t = va.with_visual(encode_images(va.images, encoder))
        timings["cache_tokens"] = round(time.perf_counter() - t0, 1)
        record["ablation"] = {}
        share = {v: _STAGE2_SHARE.get(v, 1.0) for v in args.variants}
        for v in args.variants:
            vcfg = TrainConfig(variant=v, dim=args.dim, depth=args.depth, epochs=args.stage2_epochs, seed=args.seed,
                               batch_size=args.batch_size, eval_every=args.eval_every, threads=args.threads,
                               time_budget=60.0 * args.stage2_minutes * share[v] / sum(share.values()),
                               gripper_jitter=args.gripper_jitter, contact_jitter=args.contact_jitter, contact_resample=args.contact_resample,
                               fstar_safety=args.fstar_safety, pooled_weight=args.pooled_weight, ema_decay=args.ema_decay,
                               lr_floor=args.lr_floor, force_first=args.force_first if v == "full" else 0,
                               force_first_fstar_weight=args.force_first_fstar_weight,
                               force_first_budget=60.0 * args.force_first_minutes,
                               force_swap=args.force_swap if v == "full" else 0.0,
                               force_tokens=_row_tokens(args.force_rows, image_size // int(encoder.config.patch_size)) if args.force_swap > 0 and v == "full" else ())
            r = train(tr_t, va_t, vcfg, log=functools.partial(print, "stage2", v, flush=True))
            r.export(out / "ablation" / f"{v}.safetensors")
            tr_pred = predict_torch(r.model, tr_t)
            record["ablation"][v] = {"config": asdict(vcfg), "best_epoch": r.best_epoch, "steps": r.steps,
                                     "seconds": round(r.seconds, 1), "history": r.history,
                                     "train": selection_score(tr_pred, tr_t), "validation": selection_score(predict_torch(r.model, va_t), va_t)}
            print(f"stage 2 {v}: {record['ablation'][v]['validation']}", flush=True)
        timings["stage2"] = round(time.perf_counter() - t0, 1)
        # the shipped full decoder: stage 1 (joint) or stage 2 (frozen tokens), lower validation score
        if "full" in record["ablation"] and record["ablation"]["full"]["validation"]["score"] < record["stage1"]["validation"]["score"]:
            shutil.copyfile(out / "ablation" / "full.safetensors", out / "decoder.safetensors")
            record["decoder"] = "ablation/full.safetensors (stage 2, frozen encoder): lower validation score than stage 1"
        else:
            record["decoder"] = "stage 1 (trained jointly with the encoder): lower validation score than stage 2"
        print(record["decoder"], flush=True)
        timings["training_total"] = round(time.perf_counter() - t_start, 1)
        record["timings_seconds"] = timings
        if args.fstar_coverage > 0:
            # the grip safety factor of controller.json, on the validation split (every frame)
            record["controller"] = calibrate_folder_fstar_scale(out, ds.split("validation"), coverage=args.fstar_coverage)
            print(f"controller.json: fstar_scale {record['controller']['fstar_scale']} "
                  f"(coverage {args.fstar_coverage} of {record['controller']['calibration']['episodes']} validation episodes)", flush=True)
        record["latency_ms_batch1_2threads"] = _latency(out, image_size)
        (out / "training.json").write_text(json.dumps(record, indent=1, default=float))

        if not args.no_eval:
            t0 = time.perf_counter()
            variants = {"full": out / "decoder.safetensors"} | {f"ablation/{v}": out / "ablation" / f"{v}.safetensors" for v in args.variants}
            record["test"] = _rust_test_eval(out, ds, variants, args.bootstrap)
            timings["test_eval"] = round(time.perf_counter() - t0, 1)
            print(record["test"]["offline_table"])
            for v, r in record["test"]["variants"].items():
                print(f"\n{v}\n{r['markdown']}")
        timings["total"] = round(time.perf_counter() - t_start, 1)
        record["files_bytes"] = {str(p.relative_to(out)): p.stat().st_size for p in sorted(out.rglob("*")) if p.is_file()}
        (out / "training.json").write_text(json.dumps(record, indent=1, default=float))
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
        print(f"done in {timings['total']:.0f} s; model folder {out}: {size / 1e6:.2f} MB", flush=True)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _load_stage1(folder: Path, va: TrainingData) -> tuple[Any, dict[str, Any]]:
    """The encoder and stage-1 record of a model folder written by this script.

    The record is the folder's ``training.json`` ``stage1`` entry (``config``, ``steps``,
    ``history``, ...); its validation score is computed again here on ``va``, and the
    encoder's size is read from its ``config.json``.
    """
    from transformers import Dinov2Model

    from zerotouch.nn import from_checkpoint

    for name in ("encoder/config.json", "decoder.safetensors", "training.json"):
        if not (folder / name).is_file():
            raise SystemExit(f"--stage1-from: expected a model folder with {name}, found none in {folder}")
    stage1 = json.loads((folder / "training.json").read_text()).get("stage1")
    if not isinstance(stage1, dict):
        raise SystemExit(f"--stage1-from: {folder / 'training.json'} has no stage1 record")
    encoder = Dinov2Model.from_pretrained(folder / "encoder").eval()
    decoder = from_checkpoint(folder / "decoder.safetensors").eval()
    c = encoder.config
    enc_cfg = EncoderConfig(image_size=c.image_size, patch_size=c.patch_size, hidden_size=c.hidden_size,
                            num_hidden_layers=c.num_hidden_layers, num_attention_heads=c.num_attention_heads,
                            mlp_ratio=c.mlp_ratio, layerscale_value=c.layerscale_value)
    return encoder, stage1 | {"from": str(folder), "encoder_config": asdict(enc_cfg),
                              "validation": selection_score(predict_torch(decoder, va, encoder=encoder), va)}


def _compare(tr: TrainingData, va: TrainingData, enc_cfg: EncoderConfig, cfg: TrainConfig, args: Any) -> dict[str, Any]:
    """The two encoder recipes at the same budget: (a) joint, (b) pretrained on images, frozen."""
    from dataclasses import replace

    budget = 60.0 * args.compare_minutes
    out: dict[str, Any] = {"budget_seconds_each": budget}
    t0 = time.perf_counter()
    a = train_joint(tr, va, replace(cfg, time_budget=budget), enc_cfg, progress=True)
    out["joint"] = {"validation": selection_score(predict_torch(a.model, va, encoder=a.encoder), va),
                    "seconds": round(time.perf_counter() - t0, 1), "steps": a.steps}
    print("compare joint", out["joint"], flush=True)
    t0 = time.perf_counter()
    enc, hist = pretrain_encoder(tr.images, enc_cfg, steps=1_000_000, time_budget=budget / 2, seed=cfg.seed, threads=cfg.threads)  # type: ignore[arg-type]
    assert va.images is not None and tr.images is not None
    tr_t, va_t = tr.with_visual(encode_images(tr.images, enc)), va.with_visual(encode_images(va.images, enc))
    b = train(tr_t, va_t, replace(cfg, time_budget=budget / 2))
    out["pretrained_frozen"] = {"validation": selection_score(predict_torch(b.model, va_t), va_t),
                                "seconds": round(time.perf_counter() - t0, 1), "pretrain_history": hist,
                                "decoder_steps": b.steps}
    print("compare pretrained+frozen", out["pretrained_frozen"], flush=True)
    return out


if __name__ == "__main__":
    sys.exit(main())

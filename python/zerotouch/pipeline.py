"""The end-to-end demo: simulated wrist images -> Rust decoder -> tables, replay, closed loop.

:func:`run_pipeline_demo` (the ``zerotouch demo`` command) runs the whole ZeroTouch
pipeline on data that exists here:

1. simulates a fresh small LeRobot v3.0 dataset of grasp episodes (train /
   validation / test conditions, :mod:`zerotouch.datasets.generator`) and reads it
   back with :func:`zerotouch.datasets.load_lerobot`;
2. encodes the wrist images into patch tokens with the bundled model's trained
   DINOv2-architecture encoder, run in Rust by :class:`zerotouch.VisualEncoder`
   (:class:`zerotouch.encoders.ModelEncoder`);
3. runs the bundled decoders (the ``full`` model and the ablation variants) with the
   Rust :class:`zerotouch.ContactDecoder`;
4. labels F* from the simulated tactile (pad force) traces (:mod:`zerotouch.labels`);
5. renders the paper's offline table (train / val / test) for the full model and the
   ablation table for every bundled variant (:mod:`zerotouch.report`);
6. replays the termination controller on the recorded test episodes and runs the
   force-crossing analysis (:mod:`zerotouch.control`);
7. runs a short closed-loop evaluation in MuJoCo from pixels: every control tick the
   rendered wrist image goes through the Rust encoder and decoder, whose ``F̂z`` and
   ``F̂*`` drive :class:`zerotouch.TerminationController` (:mod:`zerotouch.sim`);
8. writes ``report.md``, ``metrics.json`` and figures (deformation maps, force
   crossing, six-axis wrench, PCA of episode-median latents) to ``out_dir``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from zerotouch import _core
from zerotouch.plotting import demo_figures
from zerotouch.report import demo_report_markdown

if TYPE_CHECKING:
    from zerotouch._core import ContactDecoder

__all__ = ["DEMO_VARIANTS", "run_pipeline_demo", "predict_dataset"]

DEMO_VARIANTS: tuple[str, ...] = _core.VARIANTS
"""Ablation rows in the paper's order (first = baseline)."""

_ROW_NAMES = {
    "state_only": "State only",
    "pooled_rgb": "Pooled RGB + state",
    "attention_film": "Attention + FiLM",
    "tactile_map": "+ tactile-map loss",
    "full": "+ wrench token (full)",
}


def _bar(total: int, desc: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=True)



def predict_dataset(
    decoder: ContactDecoder, visual: NDArray[Any], gripper: NDArray[Any], gravity: NDArray[Any], *, batch: int = 256
) -> dict[str, NDArray[np.float32]]:
    """Run a :class:`zerotouch.ContactDecoder` over many frames in batches.

    Args:
        decoder: a loaded ``ContactDecoder``.
        visual: (N, T, D) tokens.
        gripper: (N,) gripper positions.
        gravity: (N, 3) gravity directions.
        batch: frames per call.

    Returns:
        ``wrench``, ``fstar``, ``latent`` and (dense variants) ``deformation`` /
        ``contact``, concatenated over frames.
    """
    out: dict[str, list[NDArray[np.float32]]] = {}
    for s in range(0, len(gripper), batch):
        p = decoder.predict(np.asarray(visual[s : s + batch], dtype=np.float32), gripper[s : s + batch], gravity[s : s + batch])
        for k in ("wrench", "fstar", "latent", "deformation", "contact"):
            v = getattr(p, k)
            if v is not None:
                out.setdefault(k, []).append(np.asarray(v))
    return {k: np.concatenate(v) for k, v in out.items()}


def _checkpoint(model_dir: Path, variant: str) -> Path:
    """``full``: the model folder's decoder; other variants: ``ablation/<variant>.safetensors``."""
    from zerotouch.errors import CheckpointNotFoundError

    path = model_dir / "decoder.safetensors" if variant == "full" else model_dir / "ablation" / f"{variant}.safetensors"
    if not path.is_file():
        raise CheckpointNotFoundError(f"checkpoint not found: {path}")
    return path


def run_pipeline_demo(
    out_dir: str | Path,
    *,
    episodes: tuple[int, int, int] = (6, 3, 6),
    closed_loop_trials: int = 3,
    variants: Sequence[str] = DEMO_VARIANTS,
    checkpoints: dict[str, str | Path] | None = None,
    seed: int = 7,
    image_size: int = 64,
    model_dir: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the end-to-end ZeroTouch demo and write a report.

    Args:
        out_dir: output folder (created): ``report.md``, ``metrics.json``,
            ``figures/*.png`` and the generated dataset under ``dataset/``.
        episodes: (train, validation, test) episodes to simulate.
        closed_loop_trials: closed-loop trials per paper condition and method
            (0 skips the closed loop).
        variants: decoder variants to evaluate (``full`` = ``decoder.safetensors``,
            the others from ``ablation/``; variants missing there are skipped).
        checkpoints: variant -> checkpoint path overrides (default: the model folder).
        seed: seed of the simulated dataset (different from the training data's).
        image_size: wrist image side, pixels (the bundled model uses 64).
        model_dir: model folder (``encoder/``, ``decoder.safetensors``,
            ``ablation/``); default :func:`zerotouch.data.bundled_model_dir`.
        progress: show progress bars.

    Returns:
        The metrics dict also written to ``metrics.json`` (tables as Markdown
        under ``"tables"``, timings under ``"seconds"``).
    """
    import zerotouch
    from zerotouch import labels as zl
    from zerotouch.control import crossing_analysis, replay
    from zerotouch.datasets import load_lerobot
    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset
    from zerotouch.data import bundled_model_dir
    from zerotouch.encoders import ModelEncoder
    from zerotouch.report import ablation_table, evaluate_split, offline_goals, offline_table

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)

    def lap(name: str, t0: float) -> float:
        timings[name] = round(time.perf_counter() - t0, 2)
        return time.perf_counter()

    # 1. data
    t0 = time.perf_counter()
    data_root = out / "dataset"
    if data_root.exists():
        import shutil

        shutil.rmtree(data_root)
    gen = GeneratorConfig(image_size=image_size, firm_splits=())  # demonstrations only: the paper's evaluation data
    generate_dataset(data_root, episode_specs(*episodes, seed=seed), gen, progress=progress)
    ds = load_lerobot(data_root)
    t0 = lap("simulate_and_write", t0)

    # 2. tokens: the model folder's encoder in Rust
    mdir = Path(model_dir) if model_dir is not None else bundled_model_dir()
    encoder = ModelEncoder(mdir / "encoder")
    visual = np.concatenate([encoder(ds.images(np.arange(s, min(len(ds), s + 512)))) for s in range(0, len(ds), 512)])
    t0 = lap("encode_images", t0)

    # 3. Rust inference for every variant
    paths: dict[str, Path] = {}
    for v in variants:
        if checkpoints and v in checkpoints:
            paths[v] = Path(checkpoints[v])
        elif v == "full" or (mdir / "ablation" / f"{v}.safetensors").is_file():
            paths[v] = _checkpoint(mdir, v)
    preds: dict[str, dict[str, NDArray[np.float32]]] = {}
    bar = _bar(len(paths), "Rust decoder inference", progress)
    deform_scale: dict[str, NDArray[np.float32]] = {}
    for v, path in paths.items():
        dec = zerotouch.ContactDecoder.load(str(path))
        preds[v] = predict_dataset(dec, visual, ds.gripper, ds.gravity)
        deform_scale[v] = dec.normalization["deform_scale"]
        if "deformation" in preds[v]:  # normalized units -> sensor units (mm)
            preds[v]["deformation"] = preds[v]["deformation"] * deform_scale[v]
        bar.update(1)
    bar.close()
    t0 = lap("decoder_inference", t0)

    # 4. F* labels from the simulated pad-force traces
    lab = zl.extract_fstar(ds.fz, ds.gripper, ds.episode_index, success=ds.fstar_success())
    ref = np.full(len(ds), np.nan, np.float32)
    lut = {int(e): float(f) for e, f, ok in zip(lab.episode, lab.fstar, lab.eligible) if ok}
    for e, f in lut.items():
        ref[ds.episode_index == e] = f
    eligible = np.asarray(zl.precontact_mask(ds.fz, ds.episode_index), dtype=bool)
    t0 = lap("fstar_labels", t0)

    # 5. offline and ablation tables
    split_of = ds.episode_values("split")
    splits = {"Train": "train", "Val": "validation", "Test": "test"}
    main_variant = "full" if "full" in preds else list(preds)[-1]

    def results(v: str, split: str) -> Any:
        m = split_of == split
        p = preds[v]
        kw: dict[str, Any] = {}
        if "deformation" in p and ds.deformation is not None:
            # "normalized" deformation MAE: per-channel error over the training-set
            # scale of the checkpoint (norm.deform_scale)
            kw = {"deformation_pred": p["deformation"][m], "deformation_target": ds.deformation[m], "deformation_scale": deform_scale[v]}
        return evaluate_split(
            ds.episode_index[m], wrench_pred=p["wrench"][m], wrench_target=ds.wrench[m],
            fstar_pred=p["fstar"][m], fstar_reference=ref[m], eligible=eligible[m], **kw,
        )

    offline = offline_table({name: results(main_variant, s) for name, s in splits.items()})
    ablation_rows = [(_ROW_NAMES.get(v, v), results(v, "train"), results(v, "validation")) for v in preds]
    ablation = ablation_table(ablation_rows)
    tm = split_of == "test"
    goals = offline_goals(
        ds.episode_index[tm], wrench_pred=preds[main_variant]["wrench"][tm], wrench_target=ds.wrench[tm],
        fstar_pred=preds[main_variant]["fstar"][tm], fstar_reference=ref[tm], eligible=eligible[tm],
        groups=ds.episode_values("condition")[tm], n_resamples=1000,
    )
    t0 = lap("tables", t0)

    # 6. controller replay and crossing analysis on the recorded test episodes
    test = split_of == "test"
    p = preds[main_variant]
    closing = {int(e): int(c) for e, c in zip(ds.episodes["episode_index"], ds.episodes["closing_start"])}
    ctl: dict[str, Any] = {"step": _closing_step(gen), "closed_position": 1.0, "open_position": 0.0}
    if paths[main_variant] == mdir / "decoder.safetensors":
        # the folder's own decoder: the controller applies the folder's grip safety factor
        from zerotouch.control import folder_fstar_scale

        ctl["fstar_scale"] = folder_fstar_scale(mdir)
    rep = replay(p["wrench"][test, 2], p["fstar"][test], ds.gripper[test], ds.episode_index[test], {e: closing[e] for e in np.unique(ds.episode_index[test])}, **ctl)
    cross = crossing_analysis(
        ds.fz[test], p["wrench"][test, 2], p["fstar"][test], ds.gripper[test], ds.episode_index[test],
        fstar_reference={e: lut.get(int(e), math.nan) for e in np.unique(ds.episode_index[test])},
        closing_start={e: closing[int(e)] for e in np.unique(ds.episode_index[test])},
        sample_rate=float(ds.fps),
    )
    t0 = lap("replay_and_crossing", t0)

    # 7. closed loop in MuJoCo
    closed_rows: list[dict[str, Any]] = []
    if closed_loop_trials > 0:
        from zerotouch.sim import methods as sim_methods
        from zerotouch.sim.estimator import DecoderEstimator
        from zerotouch.sim.methods import make_method
        from zerotouch.sim.protocol import PAPER_CONDITIONS, ProtocolSpec, make_trial, run_trial

        proto = getattr(gen, "protocol", None)
        spec = proto if proto is not None else ProtocolSpec(control_hz=float(gen.fps), preopen_margin=gen.open_margin, hold_time=1.0)
        est: Any = None
        if "learned" in sim_methods.METHOD_NAMES and paths[main_variant] == mdir / "decoder.safetensors":
            # the benchmark's learned method: the model folder in Rust on the rendered wrist pixels
            learned = make_method("learned", model=mdir)
        else:
            # wrist render -> Rust encoder (tokens) -> Rust decoder, every control tick
            est = DecoderEstimator(zerotouch.ContactDecoder.load(str(paths[main_variant])), encoder, image_size)
            learned = make_method("estimator", estimator=est, step=_closing_step(gen))
        methods = {"binary": make_method("binary"), "zerotouch (decoder)": learned}
        bar = _bar(len(PAPER_CONDITIONS) * closed_loop_trials * len(methods), "closed loop (MuJoCo)", progress)
        for cond in PAPER_CONDITIONS:
            for i in range(closed_loop_trials):
                trial = make_trial(cond, i, seed=seed)
                for name, method in methods.items():
                    r = run_trial(trial, method, spec=spec, record=False)
                    closed_rows.append({"condition": cond, "method": name, "trial": i, "outcome": r.outcome, "success": bool(r.success), "target": r.target, "peak_compression": r.peak_compression, "stop_reason": r.stop_reason})
                    bar.update(1)
        bar.close()
        if est is not None:
            est.close()
    t0 = lap("closed_loop", t0)

    # 8. figures
    figures = demo_figures(fig_dir, ds, preds[main_variant], ref, cross, split_of, main_variant)
    lap("figures", t0)
    timings["total"] = round(time.perf_counter() - t_start, 2)

    metrics = {
        "dataset": {"root": str(data_root), "frames": len(ds), "episodes": {s: int((ds.episodes["split"] == s).sum()) for s in ("train", "validation", "test")}},
        "checkpoints": {v: str(p) for v, p in paths.items()},
        "fstar_labels": {"eligible": int(np.sum(lab.eligible)), "episodes": len(lab.episode)},
        "replay": _replay_rows(rep, cross, ds),
        "crossing": {k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v) for k, v in cross.summary.items()},
        "closed_loop": closed_rows,
        "tables": {"offline": offline.to_markdown(), "ablation": ablation.to_markdown(), "goals": goals.table.to_markdown()},
        "offline_goals": goals.rows,
        "figures": figures,
        "seconds": timings,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    (out / "report.md").write_text(demo_report_markdown(metrics, closed_rows))
    return metrics


def _closing_step(gen: Any) -> float:
    """Closure increment per recorded frame of the generator's scripted closing."""
    step = getattr(gen, "close_step", None)
    if step is not None:
        return float(step)
    proto = gen.protocol
    return float(getattr(proto.gripper, "close_step", 0.004)) * int(getattr(gen, "record_every", 1))


def _replay_rows(rep: Any, cross: Any, ds: Any) -> list[dict[str, Any]]:
    cond = dict(zip(ds.episodes["episode_index"], ds.episodes["condition"]))
    rows = []
    for i, e in enumerate(rep.episode.tolist()):
        j = int(np.flatnonzero(cross.episode == e)[0])
        rows.append({
            "episode": int(e), "condition": str(cond[e]), "state": rep.state[i], "reason": rep.reason[i],
            "stop_frame": int(rep.stop_frame[i]), "target": float(rep.target[i]), "fstar": float(cross.fstar[j]),
            "predicted_frame": int(cross.predicted_frame[j]), "reference_frame": int(cross.reference_frame[j]),
            "force_error": float(cross.force_error[j]),
        })
    return rows

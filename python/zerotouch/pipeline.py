"""The end-to-end demo: simulated wrist images -> Rust decoder -> tables, replay, closed loop.

:func:`run_pipeline_demo` (the ``zerotouch demo`` command) runs the whole ZeroTouch
pipeline on data that exists here:

1. simulates a fresh small LeRobot v3.0 dataset of grasp episodes (train /
   validation / test conditions, :mod:`zerotouch.datasets.generator`) and reads it
   back with :func:`zerotouch.datasets.load_lerobot`;
2. encodes the wrist images into (N, 384) tokens (:class:`zerotouch.encoders.PatchEncoder`);
3. runs the bundled checkpoints with the Rust :class:`zerotouch.ContactDecoder`;
4. labels F* from the simulated tactile (pad force) traces (:mod:`zerotouch.labels`);
5. renders the paper's offline table (train / val / test) for the full model and the
   ablation table for every bundled variant (:mod:`zerotouch.report`);
6. replays the termination controller on the recorded test episodes and runs the
   force-crossing analysis (:mod:`zerotouch.control`);
7. runs a short closed-loop evaluation in MuJoCo: the decoder, fed by the wrist
   camera, drives :class:`zerotouch.TerminationController` (:mod:`zerotouch.sim`);
8. writes ``report.md``, ``metrics.json`` and figures (deformation maps, force
   crossing, six-axis wrench, PCA of episode-median latents) to ``out_dir``.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

os.environ.setdefault("MUJOCO_GL", "egl")

__all__ = ["DEMO_VARIANTS", "DecoderEstimator", "checkpoint_tensor", "run_pipeline_demo", "predict_dataset"]

DEMO_VARIANTS = ("state_only", "pooled_rgb", "attention_film", "tactile_map", "full")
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


def checkpoint_tensor(path: str | Path, name: str) -> NDArray[np.float32]:
    """Read one tensor of a safetensors checkpoint (e.g. ``norm.deform_scale``).

    A minimal reader of the safetensors layout (8-byte little-endian header length,
    JSON header, raw little-endian data) so the demo needs no extra package.

    Args:
        path: checkpoint file.
        name: tensor name.

    Returns:
        The tensor as float32.
    """
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        header = json.loads(f.read(n))
        if name not in header:
            raise KeyError(f"name: expected a tensor of {path}, found no {name!r}")
        meta = header[name]
        start, end = meta["data_offsets"]
        f.seek(8 + n + start)
        raw = f.read(end - start)
    dtype = {"F32": "<f4", "F16": "<f2", "BF16": None}[meta["dtype"]]
    if dtype is None:
        arr = (np.frombuffer(raw, "<u2").astype(np.uint32) << 16).view(np.float32)
    else:
        arr = np.frombuffer(raw, dtype).astype(np.float32)
    return arr.reshape(meta["shape"])


def predict_dataset(decoder: Any, visual: NDArray[Any], gripper: NDArray[Any], gravity: NDArray[Any], *, batch: int = 256) -> dict[str, NDArray[np.float32]]:
    """Run a :class:`zerotouch.ContactDecoder` over many frames in batches.

    Args:
        decoder: a loaded ``ContactDecoder``.
        visual: (N, T, 384) tokens.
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


class DecoderEstimator:
    """Closed-loop estimator for :mod:`zerotouch.sim`: wrist camera -> ``(F̂z, F̂*)``.

    Renders the wrist camera of the trial's environment, encodes the image with the
    frozen encoder and runs the Rust decoder on (tokens, closure, gravity). Reads no
    privileged field of the observation.

    Args:
        decoder: a loaded ``ContactDecoder``.
        encoder: the frozen encoder used for training.
        image_size: rendered image side (pixels), as in the training data.
    """

    def __init__(self, decoder: Any, encoder: Any, image_size: int = 64) -> None:
        self.decoder = decoder
        self.encoder = encoder
        self.image_size = int(image_size)
        self._env: Any = None
        self._renderer: Any = None

    def reset(self, trial: Any) -> None:
        """Drop the renderer of the previous trial's environment."""
        self.close()

    def close(self) -> None:
        """Release the renderer."""
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._env = None

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """Return ``(fz_hat, fstar_hat)`` in N for one observation."""
        import mujoco

        from zerotouch.sim.scene import WRIST_CAMERA

        env = obs["env"]
        if env is not self._env:
            self.close()
            self._renderer = mujoco.Renderer(env.model, self.image_size, self.image_size)
            for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
                self._renderer.scene.flags[f] = 0
            self._env = env
        self._renderer.update_scene(env.data, camera=WRIST_CAMERA)
        tokens = self.encoder(self._renderer.render())[None]
        p = self.decoder.predict(tokens, np.array([obs["gripper"]], np.float32), np.asarray(obs["gravity"], np.float32)[None])
        return float(p.wrench[0, 2]), float(p.fstar[0])


def _bundled(variant: str) -> Path:
    from zerotouch import default_checkpoint_path

    return default_checkpoint_path(variant)


def _pca2(x: NDArray[np.float64]) -> NDArray[np.float64]:
    xc = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(xc, full_matrices=False)
    return xc @ vt[:2].T


def _episode_median_latents(latent: NDArray[Any], episode_index: NDArray[np.int64], contact: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    ids = np.unique(episode_index)
    rows = []
    for e in ids:
        m = (episode_index == e) & contact
        if not m.any():
            m = episode_index == e
        rows.append(np.median(latent[m], axis=0))
    return ids, np.asarray(rows, dtype=np.float64)


def _fmt_number(value: object) -> str:
    """Counts as integers, other floats with 3 decimals."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def run_pipeline_demo(
    out_dir: str | Path,
    *,
    episodes: tuple[int, int, int] = (16, 8, 9),
    closed_loop_trials: int = 3,
    variants: Sequence[str] = DEMO_VARIANTS,
    checkpoints: dict[str, str | Path] | None = None,
    seed: int = 7,
    image_size: int = 64,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the end-to-end ZeroTouch demo and write a report.

    Args:
        out_dir: output folder (created): ``report.md``, ``metrics.json``,
            ``figures/*.png`` and the generated dataset under ``dataset/``.
        episodes: (train, validation, test) episodes to simulate.
        closed_loop_trials: closed-loop trials per paper condition and method
            (0 skips the closed loop).
        variants: decoder variants to evaluate (bundled checkpoints).
        checkpoints: variant -> checkpoint path overrides (default: bundled).
        seed: seed of the simulated dataset (different from the training data's).
        image_size: wrist image side, pixels (the bundled models use 64).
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
    from zerotouch.encoders import PatchEncoder
    from zerotouch.report import ablation_table, evaluate_split, offline_table
    from zerotouch.training import encode_images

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
    gen = GeneratorConfig(image_size=image_size)
    generate_dataset(data_root, episode_specs(*episodes, seed=seed), gen, progress=progress)
    ds = load_lerobot(data_root)
    t0 = lap("simulate_and_write", t0)

    # 2. tokens
    encoder = PatchEncoder(patch=16)
    visual = encode_images(ds, encoder)
    t0 = lap("encode_images", t0)

    # 3. Rust inference for every variant
    paths = {v: Path(checkpoints[v]) if checkpoints and v in checkpoints else _bundled(v) for v in variants}
    preds: dict[str, dict[str, NDArray[np.float32]]] = {}
    bar = _bar(len(paths), "Rust decoder inference", progress)
    deform_scale: dict[str, NDArray[np.float32]] = {}
    for v, path in paths.items():
        dec = zerotouch.ContactDecoder.load(str(path))
        preds[v] = predict_dataset(dec, visual, ds.gripper, ds.gravity)
        deform_scale[v] = checkpoint_tensor(path, "norm.deform_scale")
        if "deformation" in preds[v]:  # normalized units -> sensor units (mm)
            preds[v]["deformation"] = preds[v]["deformation"] * deform_scale[v]
        bar.update(1)
    bar.close()
    t0 = lap("decoder_inference", t0)

    # 4. F* labels from the simulated pad-force traces
    success = ds.episode_values("success").astype(bool)
    lab = zl.extract_fstar(ds.fz, ds.gripper, ds.episode_index, success=success)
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
    t0 = lap("tables", t0)

    # 6. controller replay and crossing analysis on the recorded test episodes
    test = split_of == "test"
    p = preds[main_variant]
    closing = {int(e): int(c) for e, c in zip(ds.episodes["episode_index"], ds.episodes["closing_start"])}
    ctl = {"step": gen.close_step, "closed_position": 1.0, "open_position": 0.0}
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
        from zerotouch.sim.methods import make_method
        from zerotouch.sim.protocol import PAPER_CONDITIONS, ProtocolSpec, make_trial, run_trial

        spec = ProtocolSpec(control_hz=float(gen.fps), preopen_margin=gen.open_margin, hold_time=1.0)
        dec = zerotouch.ContactDecoder.load(str(paths[main_variant]))
        est = DecoderEstimator(dec, encoder, image_size)
        methods = {"binary": make_method("binary"), "zerotouch (decoder)": make_method("estimator", estimator=est, step=gen.close_step)}
        bar = _bar(len(PAPER_CONDITIONS) * closed_loop_trials * len(methods), "closed loop (MuJoCo)", progress)
        for cond in PAPER_CONDITIONS:
            for i in range(closed_loop_trials):
                trial = make_trial(cond, i, seed=seed)
                for name, method in methods.items():
                    r = run_trial(trial, method, spec=spec, record=False)
                    closed_rows.append({"condition": cond, "method": name, "trial": i, "outcome": r.outcome, "success": bool(r.success), "target": r.target, "peak_compression": r.peak_compression, "stop_reason": r.stop_reason})
                    bar.update(1)
        bar.close()
        est.close()
    t0 = lap("closed_loop", t0)

    # 8. figures
    figures = _figures(fig_dir, ds, preds[main_variant], ref, cross, split_of, closing, main_variant)
    lap("figures", t0)
    timings["total"] = round(time.perf_counter() - t_start, 2)

    metrics = {
        "dataset": {"root": str(data_root), "frames": len(ds), "episodes": {s: int((ds.episodes["split"] == s).sum()) for s in ("train", "validation", "test")}},
        "checkpoints": {v: str(p) for v, p in paths.items()},
        "fstar_labels": {"eligible": int(np.sum(lab.eligible)), "episodes": len(lab.episode)},
        "replay": _replay_rows(rep, cross, ds),
        "crossing": {k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v) for k, v in cross.summary.items()},
        "closed_loop": closed_rows,
        "tables": {"offline": offline.to_markdown(), "ablation": ablation.to_markdown()},
        "figures": figures,
        "seconds": timings,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    (out / "report.md").write_text(_report(metrics, closed_rows))
    return metrics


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


def _replay_table(rows: list[dict[str, Any]]) -> str:
    lines = ["| Episode | Condition | Final state | F̂* [N] | F* [N] | Stop frame | Predicted / reference crossing | Force error [N] |",
             "|---:|---|---|---:|---:|---:|---|---:|"]
    for r in rows:
        lines.append(f"| {r['episode']} | {r['condition']} | {r['state']} ({r['reason']}) | {r['target']:.2f} | {r['fstar']:.2f} | "
                     f"{r['stop_frame']} | {r['predicted_frame']} / {r['reference_frame']} | {r['force_error']:.2f} |")
    return "\n".join(lines) + "\n\n"


def _closed_loop_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "(skipped)\n"
    from zerotouch.metrics import wilson_interval

    lines = ["| Condition | Method | Success | Wilson 95% |", "|---|---|---|---|"]
    keys = sorted({(r["condition"], r["method"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for cond, method in keys:
        sel = [r for r in rows if r["condition"] == cond and r["method"] == method]
        k, n = sum(r["success"] for r in sel), len(sel)
        lo, hi = wilson_interval(k, n)
        lines.append(f"| {cond} | {method} | {k}/{n} | [{lo:.2f}, {hi:.2f}] |")
    return "\n".join(lines) + "\n"


def _report(m: dict[str, Any], closed_rows: list[dict[str, Any]]) -> str:
    c = m["crossing"]
    fig = m["figures"]
    parts = [
        "# ZeroTouch end-to-end demo (simulated visuo-tactile data)\n",
        f"Dataset: {m['dataset']['frames']} frames; episodes {m['dataset']['episodes']} "
        f"(LeRobot v3.0 at `{m['dataset']['root']}`). F* labels: {m['fstar_labels']['eligible']} of "
        f"{m['fstar_labels']['episodes']} episodes eligible.\n",
        "Visual tokens come from the frozen random patch encoder (`zerotouch.encoders.PatchEncoder`), "
        "a stand-in for DINOv2 ViT-S/14; the decoders are the bundled checkpoints trained on simulated "
        "data (`scripts/train_bundled_checkpoint.py`); all inference below runs in the Rust core.\n",
        "## Offline evaluation (full model)\n",
        m["tables"]["offline"],
        "\n## Ablation (Fz MAE, N)\n",
        m["tables"]["ablation"],
        "\n## Controller replay and force crossing (test episodes)\n",
        "The termination controller replayed on the recorded test episodes (the decoder's F̂z and F̂*), "
        "and the predicted versus sensor-reference force crossing (frames; force error = recorded Fz at "
        "the predicted crossing minus F*).\n",
        _replay_table(m["replay"]),
        "\n".join(f"- {k}: {_fmt_number(v)}" for k, v in c.items() if not k.endswith("_ci")) + "\n",
        "\n## Closed loop in MuJoCo (lift 5 cm, hold)\n",
        _closed_loop_table(closed_rows),
        "\n## Figures\n",
        "\n".join(f"![{k}](figures/{v})" for k, v in fig.items()) + "\n",
        "\n## Timings (s)\n",
        "\n".join(f"- {k}: {v}" for k, v in m["seconds"].items()) + "\n",
    ]
    return "\n".join(parts)


def _figures(
    fig_dir: Path, ds: Any, pred: dict[str, NDArray[np.float32]], ref: NDArray[np.float32], cross: Any,
    split_of: NDArray[Any], closing: dict[int, int], variant: str,
) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zerotouch.plotting import plot_force_crossing, plot_wrench

    figs: dict[str, str] = {}
    test_ids = np.unique(ds.episode_index[split_of == "test"])
    # an episode with a reference F*, else the first test episode
    with_ref = [e for e in test_ids if np.isfinite(ref[ds.episode_index == e]).any()]
    ep = int(with_ref[0] if with_ref else test_ids[0])
    m = ds.episode_index == ep
    ts = ds.timestamp[m]
    # deformation maps: recorded vs predicted at the frame of peak compression
    if "deformation" in pred and ds.deformation is not None:
        k = int(np.argmin(ds.fz[m]))
        rec, hat = ds.deformation[m][k], pred["deformation"][m][k]
        fig, axes = plt.subplots(2, 4, figsize=(12, 5))
        names = ["dz [mm]", "dx [mm]", "dy [mm]", "contact"]
        for j in range(4):
            a = rec[..., j] if j < 3 else ds.contact[m][k]
            b = hat[..., j] if j < 3 else pred["contact"][m][k]
            lim = float(max(np.abs(a).max(), np.abs(b).max(), 1e-6))
            cmap, vmin = ("viridis", 0.0) if j == 3 else ("coolwarm", -lim)
            for row, img in enumerate((a, b)):
                im = axes[row, j].imshow(img, cmap=cmap, vmin=vmin, vmax=lim)
                axes[row, j].set_title(f"{'recorded' if row == 0 else 'predicted'} {names[j]}", fontsize=9)
                axes[row, j].axis("off")
            fig.colorbar(im, ax=axes[:, j], shrink=0.6)
        fig.suptitle(f"Tactile map, test episode {ep}, frame {k} (peak compression)")
        fig.savefig(fig_dir / "deformation_maps.png", dpi=110)
        plt.close(fig)
        figs["deformation_maps"] = "deformation_maps.png"
    # force crossing
    row = int(np.flatnonzero(cross.episode == ep)[0]) if ep in set(cross.episode.tolist()) else None
    fstar = float(ref[m][0]) if np.isfinite(ref[m][0]) else None
    fstar_hat = float(cross.fstar_hat[row]) if row is not None and np.isfinite(cross.fstar_hat[row]) else None
    fig, _ = plot_force_crossing(ds.fz[m], pred["wrench"][m, 2], fstar, fstar_hat, timestamp=ts, title=f"Force crossing, test episode {ep}")
    fig.savefig(fig_dir / "force_crossing.png", dpi=110)
    plt.close(fig)
    figs["force_crossing"] = "force_crossing.png"
    # six-axis wrench
    fig, _ = plot_wrench(ds.wrench[m], pred["wrench"][m], timestamp=ts, title=f"Six-axis wrench, test episode {ep}")
    fig.savefig(fig_dir / "wrench.png", dpi=110)
    plt.close(fig)
    figs["wrench"] = "wrench.png"
    # PCA of episode-median contact latents
    ids, lat = _episode_median_latents(pred["latent"], ds.episode_index, ds.fz <= -0.2)
    xy = _pca2(lat)
    obj = dict(zip(ds.episodes["episode_index"], ds.episodes["object"]))
    spl = dict(zip(ds.episodes["episode_index"], ds.episodes["split"]))
    fig, ax = plt.subplots(figsize=(6, 5))
    markers = {"train": "o", "validation": "s", "test": "^"}
    objects = sorted(set(obj.values()))
    colors = plt.get_cmap("tab10")
    for e, (x, y) in zip(ids, xy):
        ax.scatter(x, y, marker=markers.get(spl[e], "o"), color=colors(objects.index(obj[e]) % 10), s=40)
    for j, o in enumerate(objects):
        ax.scatter([], [], color=colors(j % 10), label=o)
    for s, mk in markers.items():
        ax.scatter([], [], marker=mk, color="gray", label=s)
    ax.legend(fontsize=8)
    ax.set_title(f"PCA of episode-median contact latents ({variant})")
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    fig.savefig(fig_dir / "latent_pca.png", dpi=110)
    plt.close(fig)
    figs["latent_pca"] = "latent_pca.png"
    return figs

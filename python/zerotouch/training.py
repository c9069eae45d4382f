"""Train, select and export ZeroTouch decoders on a grasp dataset (CPU-sized).

The recipe of the paper, at a size that trains on a 2-core CPU:

* inputs: visual tokens of the wrist images (:class:`zerotouch.encoders.PatchEncoder`
  here; DINOv2 ViT-S/14 tokens on real data), the gripper closure and the gravity
  direction in the gripper frame;
* targets: the recorded wrench, the tactile deformation/contact maps (tactile-map
  variants) and the episode's F* label (:func:`zerotouch.labels.extract_fstar` on the
  recorded ``Fz`` and gripper traces), supervising F* on the eligible pre-contact
  frames only;
* normalization statistics from the training split only
  (:func:`zerotouch.nn.compute_normalization`);
* the losses of :func:`zerotouch.nn.decoder_losses`, AdamW with a cosine schedule;
* checkpoint selection on the validation split: the epoch with the lowest
  episode-averaged validation ``Fz`` MAE is kept and exported.
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zerotouch.datasets.lerobot import GraspDataset
from zerotouch.encoders import PatchEncoder
from zerotouch.metrics import wrench_mae

__all__ = ["TrainConfig", "TrainResult", "TrainingData", "prepare", "train", "encode_images", "fstar_targets"]


@dataclass(frozen=True)
class TrainConfig:
    """Model size and optimisation settings (defaults: small enough for 2 CPU cores).

    Attributes:
        variant: decoder variant (``full``, ``tactile_map``, ``attention_film``,
            ``pooled_rgb``, ``state_only``).
        dim, depth, heads, mlp_ratio, state_hidden, latent_dim: decoder size
            (:class:`zerotouch.nn.DecoderConfig`).
        epochs: passes over the training frames.
        batch_size: frames per step.
        lr: peak AdamW learning rate (cosine decay to 5 %).
        weight_decay: AdamW weight decay.
        seed: torch / shuffling seed.
        threads: torch intra-op threads.
    """

    variant: str = "full"
    dim: int = 32
    depth: int = 1
    heads: int = 2
    mlp_ratio: int = 2
    state_hidden: int = 32
    latent_dim: int = 32
    epochs: int = 6
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 2

    def decoder_config(self) -> Any:
        """The :class:`zerotouch.nn.DecoderConfig` of this run."""
        from zerotouch.nn import DecoderConfig

        return DecoderConfig(
            variant=self.variant, dim=self.dim, depth=self.depth, heads=self.heads, mlp_ratio=self.mlp_ratio,
            state_hidden=self.state_hidden, latent_dim=self.latent_dim,
        )


@dataclass
class TrainingData:
    """Model-ready arrays of one split.

    Attributes:
        visual: (N, T, 384) float16 visual tokens.
        gripper, gravity, wrench, deformation, contact: per-frame inputs and targets.
        fstar: (N,) per-frame F* label of the frame's episode (NaN: none).
        fstar_mask: (N,) bool, the frames supervising F* (pre-contact, eligible).
        episode_index: (N,) int64.
    """

    visual: NDArray[np.float16]
    gripper: NDArray[np.float32]
    gravity: NDArray[np.float32]
    wrench: NDArray[np.float32]
    deformation: NDArray[np.float32]
    contact: NDArray[np.float32]
    fstar: NDArray[np.float32]
    fstar_mask: NDArray[np.bool_]
    episode_index: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.gripper.shape[0])

    def take(self, index: NDArray[np.integer[Any]] | slice) -> TrainingData:
        """The frames at ``index`` (e.g. ``slice(None, None, 2)`` for every other frame)."""
        return TrainingData(*(getattr(self, f)[index] for f in self.__dataclass_fields__))


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        model: the selected ``zerotouch.nn.ZeroTouchDecoder`` (eval mode).
        config: the run's :class:`TrainConfig`.
        best_epoch: selected epoch (0-based).
        history: per-epoch dicts (train loss terms, validation Fz MAE, seconds).
        seconds: wall time.
    """

    model: Any
    config: TrainConfig
    best_epoch: int
    history: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0

    def export(self, path: str | Path, **kwargs: Any) -> Path:
        """Export the selected model (``ZeroTouchDecoder.export``) and return the path."""
        self.model.export(path, **kwargs)
        return Path(path)


def encode_images(ds: GraspDataset, encoder: PatchEncoder | None = None, *, batch: int = 512) -> NDArray[np.float16]:
    """Visual tokens of every frame of ``ds`` (decoded lazily, in chunks).

    Args:
        ds: a dataset with a wrist image feature.
        encoder: the frozen encoder (default :class:`PatchEncoder` with patch 16).
        batch: frames per chunk.

    Returns:
        (N, T, 384) float16 tokens.
    """
    enc = encoder or PatchEncoder(patch=16)
    chunks = []
    for s in range(0, len(ds), batch):
        idx = np.arange(s, min(len(ds), s + batch))
        chunks.append(enc(ds.images(idx)).astype(np.float16))
    return np.concatenate(chunks, axis=0)


def fstar_targets(ds: GraspDataset) -> tuple[NDArray[np.float32], NDArray[np.bool_], Any]:
    """F* labels of a dataset's episodes, broadcast to frames.

    Uses :func:`zerotouch.labels.extract_fstar` on the recorded ``Fz`` and gripper
    traces (with the episode ``success`` column when the dataset has one) and the
    pre-contact mask.

    Args:
        ds: the dataset.

    Returns:
        ``(fstar, mask, labels)``: (N,) per-frame F* (NaN for ineligible episodes),
        (N,) bool frames that supervise F* (pre-contact frames of eligible
        episodes), and the :class:`zerotouch.labels.FstarLabels`.
    """
    from zerotouch import labels as zl

    success = ds.episode_values("success").astype(bool) if "success" in ds.episodes.columns else None
    lab = zl.extract_fstar(ds.fz, ds.gripper, ds.episode_index, success=success)
    fstar = np.asarray(lab.per_frame(ds.episode_index), dtype=np.float32)
    mask = np.asarray(zl.precontact_mask(ds.fz, ds.episode_index), dtype=bool) & np.isfinite(fstar)
    return fstar, mask, lab


def prepare(ds: GraspDataset, visual: NDArray[Any] | None = None, *, encoder: PatchEncoder | None = None) -> TrainingData:
    """Arrays for training/evaluation from a dataset (images encoded unless given).

    Args:
        ds: the dataset (one split).
        visual: precomputed (N, T, 384) tokens, or None to encode the images.
        encoder: encoder used when ``visual`` is None.

    Returns:
        A :class:`TrainingData`.
    """
    if ds.deformation is None or ds.contact is None:
        raise ValueError("ds: expected tactile deformation and contact features, found none")
    vis = encode_images(ds, encoder) if visual is None else np.asarray(visual, dtype=np.float16)
    fstar, mask, _ = fstar_targets(ds)
    return TrainingData(
        visual=vis, gripper=ds.gripper.astype(np.float32), gravity=ds.gravity.astype(np.float32),
        wrench=ds.wrench.astype(np.float32), deformation=ds.deformation.astype(np.float32),
        contact=ds.contact.astype(np.float32), fstar=fstar, fstar_mask=mask, episode_index=ds.episode_index,
    )


def predict_torch(model: Any, data: TrainingData, *, batch: int = 256) -> dict[str, NDArray[np.float32]]:
    """Run a PyTorch decoder over ``data`` (eval mode, no grad).

    Returns:
        ``wrench`` (N, 6), ``fstar`` (N,), ``latent`` (N, Dz) and, for dense
        variants, ``deformation`` (N, gh, gw, 3) in sensor units and ``contact``.
    """
    import torch

    model.eval()
    out: dict[str, list[NDArray[np.float32]]] = {}
    with torch.no_grad():
        for s in range(0, len(data), batch):
            sl = slice(s, s + batch)
            o = model(
                torch.from_numpy(data.visual[sl].astype(np.float32)),
                torch.from_numpy(data.gripper[sl]),
                torch.from_numpy(data.gravity[sl]),
            )
            out.setdefault("wrench", []).append(o.wrench.numpy())
            out.setdefault("fstar", []).append(o.fstar.numpy())
            out.setdefault("latent", []).append(o.latent.numpy())
            if o.deformation is not None:
                out.setdefault("deformation", []).append((o.deformation * model.norm.deform_scale).numpy())
                out.setdefault("contact", []).append(o.contact.numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


def train(
    train_data: TrainingData,
    val_data: TrainingData,
    config: TrainConfig = TrainConfig(),
    *,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Train one decoder variant and select the best epoch on validation ``Fz`` MAE.

    Args:
        train_data: training split (normalization statistics come from it only).
        val_data: validation split (checkpoint selection).
        config: model and optimisation settings.
        progress: show a progress bar over steps.
        log: optional callback receiving one line per epoch.

    Returns:
        A :class:`TrainResult` holding the selected model.
    """
    import torch

    from zerotouch.nn import LossWeights, ZeroTouchDecoder, compute_normalization, decoder_losses

    t0 = time.perf_counter()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = ZeroTouchDecoder(config.decoder_config())
    stats = compute_normalization(
        train_data.gripper, train_data.wrench, train_data.fstar, train_data.deformation, fstar_mask=train_data.fstar_mask
    )
    model.set_normalization(stats)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    n = len(train_data)
    steps_per_epoch = max(1, n // config.batch_size)
    total = steps_per_epoch * config.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(k, total) / total)) if k >= 50 else (k + 1) / 50
    )
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"training {config.variant}", leave=False)
    weights = LossWeights()
    best: tuple[float, int, dict[str, Any] | None] = (np.inf, -1, None)
    history: list[dict[str, float]] = []
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    for epoch in range(config.epochs):
        model.train()
        perm = rng.permutation(n)
        sums: dict[str, float] = {}
        for k in range(steps_per_epoch):
            idx = np.sort(perm[k * config.batch_size : (k + 1) * config.batch_size])
            out = model(t(train_data.visual[idx].astype(np.float32)), t(train_data.gripper[idx]), t(train_data.gravity[idx]))
            fstar = np.nan_to_num(train_data.fstar[idx])
            loss, terms = decoder_losses(
                model, out, wrench=t(train_data.wrench[idx]), deformation=t(train_data.deformation[idx]),
                contact=t(train_data.contact[idx]), fstar=t(fstar), fstar_mask=t(train_data.fstar_mask[idx]), weights=weights,
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            for name, v in terms.items():
                sums[name] = sums.get(name, 0.0) + float(v)
            if bar is not None:
                bar.update(1)
        pred = predict_torch(model, val_data)
        val_fz = wrench_mae(pred["wrench"], val_data.wrench, val_data.episode_index)["Fz"]
        row = {"epoch": float(epoch), "val_fz_mae": val_fz, "seconds": time.perf_counter() - t0}
        row.update({f"train_{k}": v / steps_per_epoch for k, v in sums.items()})
        history.append(row)
        if log is not None:
            log(json.dumps({k: round(v, 4) for k, v in row.items()}))
        if val_fz < best[0]:
            best = (val_fz, epoch, copy.deepcopy(model.state_dict()))
    if bar is not None:
        bar.close()
    assert best[2] is not None
    model.load_state_dict(best[2])
    model.eval()
    return TrainResult(model=model, config=config, best_epoch=best[1], history=history, seconds=time.perf_counter() - t0)


def config_dict(config: TrainConfig) -> dict[str, Any]:
    """The run settings as a plain dict (for JSON reports)."""
    return asdict(config)

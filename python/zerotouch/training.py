"""Train, select and export ZeroTouch models on a grasp dataset (CPU-sized).

The recipe of the paper, at a size that trains on a 2-core CPU:

* inputs: the 64x64 wrist images, the gripper closure and the gravity direction in
  the gripper frame;
* a visual encoder of the DINOv2 architecture (``transformers.Dinov2Model``, patch 8,
  a few layers; :class:`EncoderConfig`) whose patch tokens feed the decoder; the
  images are preprocessed exactly as :meth:`zerotouch.VisualEncoder.encode` does at
  ``shortest_edge = crop_size = image_size`` (rescale by 1/255, ImageNet mean/std);
* targets: the recorded wrench, the tactile deformation/contact maps (tactile-map
  variants) and the episode's F* label (:func:`zerotouch.labels.extract_fstar` on the
  recorded ``Fz`` and gripper traces), supervising F* on the eligible pre-contact
  frames only (:func:`zerotouch.labels.precontact_mask`), which are the frames the
  termination controller reads F* from;
* normalization statistics from the training split only
  (:func:`zerotouch.nn.compute_normalization`);
* the losses of :func:`zerotouch.nn.decoder_losses`, AdamW with warm-up and a cosine
  schedule over a step budget and/or a wall-time budget;
* checkpoint selection on the validation split (:func:`selection_score`).

Two stages (``scripts/train_bundled_model.py``):

1. :func:`train_joint` trains the encoder and the ``full`` decoder end to end on the
   images;
2. the encoder is then frozen, its tokens cached (:func:`encode_images`), and
   :func:`train` trains each ablation variant on the cached tokens.

:func:`pretrain_encoder` is the alternative of the paper's frozen DINOv2: a
self-supervised masked-patch reconstruction on the simulated images only (no
force), after which the encoder is frozen.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zerotouch._checks import count, fraction, in_range
from zerotouch._core import MAX_TOKENS
from zerotouch.datasets.lerobot import GraspDataset
from zerotouch.errors import InvalidInputError

#: A frame is in contact when its recorded |Fz| exceeds this (N; the metrics' default).
CONTACT_THRESHOLD = 0.2
#: upper bound of the auxiliary loss weights of :class:`TrainConfig`
MAX_LOSS_WEIGHT = 100.0
#: upper bound of :attr:`TrainConfig.force_first`, steps
MAX_FORCE_FIRST = 1_000_000
#: upper bound of the wall-time budgets of :class:`TrainConfig`, seconds
MAX_TIME_BUDGET = 1e6

__all__ = [
    "EncoderConfig",
    "TrainConfig",
    "TrainResult",
    "TrainingData",
    "prepare",
    "train",
    "train_joint",
    "pretrain_encoder",
    "encode_images",
    "fstar_targets",
    "predict_torch",
    "selection_score",
    "calibrate_folder_fstar_scale",
    "closure_offset_width",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class EncoderConfig:
    """Size of the DINOv2-architecture visual encoder (``transformers.Dinov2Config``).

    Attributes:
        image_size: side of the (square) wrist image, pixels; also the position
            embedding grid (``image_size / patch_size`` squared).
        patch_size: patch side, pixels.
        hidden_size: token width (the decoder's ``visual_dim``).
        num_hidden_layers, num_attention_heads, mlp_ratio: transformer size.
        layerscale_value: initial layer-scale of each residual branch.
    """

    image_size: int = 64
    patch_size: int = 8
    hidden_size: int = 128
    num_hidden_layers: int = 3
    num_attention_heads: int = 4
    mlp_ratio: int = 4
    layerscale_value: float = 0.1

    def to_transformers(self) -> Any:
        """The ``transformers.Dinov2Config``."""
        from transformers import Dinov2Config

        if self.image_size % self.patch_size or self.hidden_size % self.num_attention_heads:
            raise ValueError(
                "image_size, hidden_size: expected multiples of patch_size and num_attention_heads, "
                f"found {self.image_size}, {self.hidden_size}"
            )
        return Dinov2Config(
            image_size=self.image_size, patch_size=self.patch_size, hidden_size=self.hidden_size,
            num_hidden_layers=self.num_hidden_layers, num_attention_heads=self.num_attention_heads,
            mlp_ratio=self.mlp_ratio, layerscale_value=self.layerscale_value, hidden_act="gelu",
        )

    def build(self, seed: int = 0) -> Any:
        """A freshly initialised ``transformers.Dinov2Model`` (seeded)."""
        import torch
        from transformers import Dinov2Model

        torch.manual_seed(seed)
        return Dinov2Model(self.to_transformers())


@dataclass(frozen=True)
class TrainConfig:
    """Decoder size and optimisation settings (defaults: fast enough for 2 CPU cores).

    Attributes:
        variant: decoder variant (``full``, ``tactile_map``, ``attention_film``,
            ``pooled_rgb``, ``state_only``).
        dim, depth, heads, mlp_ratio, state_hidden, latent_dim: decoder size
            (:class:`zerotouch.nn.DecoderConfig`).
        epochs: upper bound on passes over the training frames.
        batch_size: frames per step.
        lr: peak AdamW learning rate (warm-up, then cosine decay to ``lr_floor``).
        encoder_lr: peak learning rate of the encoder (joint training only).
        weight_decay: AdamW weight decay.
        lr_floor: in [0, 1]: the fraction of the peak learning rates (``lr``,
            ``encoder_lr``) the cosine decays to by the end of the run (1: constant
            after the warm-up, 0: to zero).
        fstar_weight: weight of the F* loss term.
        time_budget: wall-time limit of the optimisation in seconds, in (0, 10**6]
            (None: none);
            the schedule follows whichever of steps and time runs out first. With
            ``force_first``, the limit of its second phase.
        eval_every: validation passes per epoch (checkpoint selection candidates).
        augment: random brightness/contrast/colour jitter of the images (joint).
        gripper_jitter: half-width of a uniform random offset added to each training
            frame's gripper input, closure units (0: none; validation and prediction
            always read the true value). With it the closure alone no longer tells
            ``Fz`` to within about ``gripper_jitter * max_gap / 2 * pad_stiffness``
            (the sim: 0.08 -> +-4.4 N), so the model learns the force from what the
            image shows of the fingers (their deflection gauges) instead of memorising
            each training object's closure-to-force curve, which does not transfer to
            an unseen object.
        contact_jitter: half-width of the offset on the contact frames (recorded
            ``|Fz| > 0.2`` N) instead of ``gripper_jitter``, closure units (0: those
            frames get ``gripper_jitter`` too). A wide offset on the contact frames
            alone (0.25 -> +-14 N in the sim) hides the closure's force reading where
            there is force to read, while the approach frames, whose predictions the
            controller's latched F* reads, keep the closure as it is.
        contact_resample: fraction of the contact frames, in [0, 1], whose gripper
            input is replaced by the closure of a random contact frame of the training
            split (before the offsets; 0: none). Unlike an offset it keeps the input
            inside the closures the contact frames have, so the value itself never
            tells a contact frame, and at 1 the closure says nothing of the force
            there: the model must read it from the image.
        fstar_safety: asymmetry of the F* loss, in (0, 1) (0.5: the plain smooth L1;
            :func:`zerotouch.nn.fstar_loss`). Above 0.5 asking for too little
            compression costs more than asking for too much, so where the image
            cannot tell grasps apart the model asks for the force that holds a
            fraction ``fstar_safety`` of them, not their median. The F* label itself
            (SPEC's) does not change, and neither do the offline metrics.
        pooled_weight: ``full`` only, in [0, 1]: weight of the auxiliary loss on the
            pooled readout (:class:`zerotouch.nn.LossWeights` ``pooled``): the
            model's latent and heads also read the mean of the query tokens, as
            ``tactile_map`` does, and are trained to give the same wrench and F*
            from it. The exported model is SPEC's ``full`` (its wrench token
            predicts); 0: none.
        image_force_weight: joint training only, >= 0: weight of an auxiliary loss on
            an image-only force readout, a two-layer head on the mean of the
            encoder's patch tokens trained to give each frame's ``Fz`` (standardised
            by the training split) from the image alone, with no closure and no
            gravity input. It trains the encoder to carry the force its images show
            (the fingers' deflection), so the decoder has it to read on objects whose
            closure-to-force curve it never saw. The head is discarded after
            training: the exported encoder and decoder are unchanged in form; 0: none.
        ema_decay: in [0, 1): decay of an exponential moving average of the trained
            weights (e.g. 0.999); validation, checkpoint selection and the returned
            model use the average instead of the last step's weights (0: none).
        force_first: :func:`train` only (frozen tokens), steps in [0, 10**6]: length of a
            first phase that trains the whole decoder on the ``Fz`` component of the
            wrench loss alone (no other component and no maps; F* only at
            ``force_first_fstar_weight``), at the constant peak rate after the warm-up,
            and keeps its checkpoint of lowest validation ``Fz`` error. The second phase then freezes everything but the heads (the
            wrench head's other five rows, the F* head and the dense head) and fits
            them with every loss term over the usual schedule (``epochs``,
            ``time_budget``), so the force readout the first phase found is exported
            unchanged. 0: one phase, every loss from the start.
        force_first_budget: wall-time limit of the force-first phase in seconds, in
            (0, 10**6] (None: its steps only); ``time_budget`` is the second phase's.
        force_first_fstar_weight: >= 0: weight of the F* term (with ``fstar_safety``)
            in the force-first phase, so that the shared latent also carries what the
            F* head reads (0: ``Fz`` alone).
        force_swap: with ``force_first``, in [0, 1]: the fraction of each
            force-first step's contact frames (recorded ``|Fz| > 0.2`` N) whose visual
            tokens outside ``force_tokens`` are replaced by the same positions' tokens
            of a random contact frame of the training split. The ``Fz`` label stays the
            frame's own, so the readout the first phase trains (and the second keeps)
            reads the force from the tokens where the image shows it (the fingers'
            deflection gauges), not from what the object looks like, which does not
            carry over to an unseen object. The approach frames, which supervise F*,
            are never swapped. 0: none.
        force_tokens: the indices (row-major over the patch grid, in
            [0, ``MAX_TOKENS``)) of the visual tokens ``force_swap`` keeps (e.g.
            ``tuple(range(40, 48))``: row 5 of an 8 x 8 grid, where the bundled
            model's 64 px renders show the gauges).
        seed: torch / shuffling seed.
        threads: torch intra-op threads.
    """

    variant: str = "full"
    dim: int = 64
    depth: int = 2
    heads: int = 4
    mlp_ratio: int = 2
    state_hidden: int = 64
    latent_dim: int = 64
    epochs: int = 20
    batch_size: int = 64
    lr: float = 2e-3
    encoder_lr: float = 1e-3
    weight_decay: float = 1e-4
    lr_floor: float = 0.05
    fstar_weight: float = 2.0
    time_budget: float | None = None
    eval_every: int = 1
    augment: bool = True
    gripper_jitter: float = 0.0
    contact_jitter: float = 0.0
    contact_resample: float = 0.0
    fstar_safety: float = 0.5
    pooled_weight: float = 0.0
    image_force_weight: float = 0.0
    ema_decay: float = 0.0
    force_first: int = 0
    force_first_fstar_weight: float = 0.0
    force_first_budget: float | None = None
    force_swap: float = 0.0
    force_tokens: tuple[int, ...] = ()
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        fraction("lr_floor", self.lr_floor)
        fraction("gripper_jitter", self.gripper_jitter)
        fraction("contact_jitter", self.contact_jitter)
        fraction("contact_resample", self.contact_resample)
        fraction("fstar_safety", self.fstar_safety, open_interval=True)
        fraction("pooled_weight", self.pooled_weight)
        in_range("image_force_weight", self.image_force_weight, 0.0, MAX_LOSS_WEIGHT)
        in_range("ema_decay", self.ema_decay, 0.0, 1.0, open_high=True)
        count("force_first", self.force_first, 0, MAX_FORCE_FIRST)
        in_range("force_first_fstar_weight", self.force_first_fstar_weight, 0.0, MAX_LOSS_WEIGHT)
        for name in ("time_budget", "force_first_budget"):
            if getattr(self, name) is not None:
                in_range(name, getattr(self, name), 0.0, MAX_TIME_BUDGET, open_low=True)
        fraction("force_swap", self.force_swap)
        if not isinstance(self.force_tokens, (tuple, list)) or len(self.force_tokens) > MAX_TOKENS:
            raise InvalidInputError(f"force_tokens: expected a tuple of at most {MAX_TOKENS} token indices, found {self.force_tokens!r}")
        for i, t in enumerate(self.force_tokens):
            count(f"force_tokens[{i}]", t, 0, MAX_TOKENS - 1)
        if self.force_swap > 0 and (self.force_first == 0 or not self.force_tokens):
            raise InvalidInputError(
                f"force_swap: expected 0 without force_first and force_tokens (it acts in the force-first phase), found "
                f"{self.force_swap} with force_first={self.force_first}, force_tokens={tuple(self.force_tokens)!r}"
            )
        object.__setattr__(self, "force_tokens", tuple(int(t) for t in self.force_tokens))

    @property
    def pooled_readout(self) -> bool:
        """Whether training steps read the pooled readout (``pooled_weight`` on ``full``)."""
        return self.pooled_weight > 0 and self.variant == "full"

    def decoder_config(self, visual_dim: int) -> Any:
        """The :class:`zerotouch.nn.DecoderConfig` of this run."""
        from zerotouch.nn import DecoderConfig

        return DecoderConfig(
            variant=self.variant, visual_dim=visual_dim, dim=self.dim, depth=self.depth, heads=self.heads,
            mlp_ratio=self.mlp_ratio, state_hidden=self.state_hidden, latent_dim=self.latent_dim,
        )


@dataclass
class TrainingData:
    """Model-ready arrays of one split.

    Attributes:
        visual: (N, T, D) float16 visual tokens, or None (joint training reads ``images``).
        gripper, gravity, wrench, deformation, contact: per-frame inputs and targets.
        fstar: (N,) per-frame F* label of the frame's episode (NaN: none).
        fstar_mask: (N,) bool, the frames supervising F* (pre-contact, eligible).
        episode_index: (N,) int64.
        images: (N, H, W, 3) uint8 wrist images, or None.
    """

    visual: NDArray[np.float16] | None
    gripper: NDArray[np.float32]
    gravity: NDArray[np.float32]
    wrench: NDArray[np.float32]
    deformation: NDArray[np.float32]
    contact: NDArray[np.float32]
    fstar: NDArray[np.float32]
    fstar_mask: NDArray[np.bool_]
    episode_index: NDArray[np.int64]
    images: NDArray[np.uint8] | None = None

    def __len__(self) -> int:
        return int(self.gripper.shape[0])

    def take(self, index: NDArray[np.integer[Any]] | slice) -> TrainingData:
        """The frames at ``index`` (e.g. ``slice(None, None, 2)`` for every other frame)."""
        fields: dict[str, Any] = {f: None if getattr(self, f) is None else getattr(self, f)[index] for f in self.__dataclass_fields__}
        return TrainingData(**fields)

    def with_visual(self, visual: NDArray[Any]) -> TrainingData:
        """A copy holding ``visual`` tokens (and no images)."""
        return replace(self, visual=np.asarray(visual, dtype=np.float16), images=None)


@dataclass
class TrainResult:
    """What :func:`train` / :func:`train_joint` return.

    Attributes:
        model: the selected ``zerotouch.nn.ZeroTouchDecoder`` (eval mode).
        config: the run's :class:`TrainConfig`.
        best_epoch: index into ``history`` of the selected checkpoint (the 0-based
            epoch when ``eval_every == 1``).
        history: per-evaluation dicts (train loss terms, validation scores, seconds).
        seconds: wall time.
        encoder: the selected ``transformers.Dinov2Model`` (joint training) or None.
        steps: optimisation steps taken.
    """

    model: Any
    config: TrainConfig
    best_epoch: int
    history: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0
    encoder: Any = None
    steps: int = 0

    def export(self, path: str | Path, **kwargs: Any) -> Path:
        """Export the selected decoder (``ZeroTouchDecoder.export``) and return the path."""
        self.model.export(path, **kwargs)
        return Path(path)


# ----------------------------------------------------------------------------- data


def pixel_values(images: NDArray[np.uint8]) -> Any:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float32 torch tensor, DINOv2-normalised.

    The same values as ``zerotouch.VisualEncoder.preprocess`` at
    ``shortest_edge = crop_size = H`` for square ``H x H`` images.
    """
    import torch

    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


def _augment(images: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Per-image random brightness, contrast and colour gains (+-12 %)."""
    b = images.shape[0]
    x = images.astype(np.float32)
    gain = rng.uniform(0.88, 1.12, (b, 1, 1, 3)).astype(np.float32)
    contrast = rng.uniform(0.88, 1.12, (b, 1, 1, 1)).astype(np.float32)
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    x = (x - mean) * contrast + mean
    x = x * gain + rng.uniform(-10, 10, (b, 1, 1, 1)).astype(np.float32)
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def closure_offset_width(fz: NDArray[np.floating[Any]], config: TrainConfig) -> NDArray[np.float32]:
    """Per-frame half-width of the training offset on the gripper input, closure units.

    ``TrainConfig.contact_jitter`` on the contact frames (recorded
    ``|Fz| > CONTACT_THRESHOLD``) when it is set, ``TrainConfig.gripper_jitter`` elsewhere
    and on every frame when ``contact_jitter`` is 0.

    Args:
        fz: (N,) recorded ``Fz`` of the frames, N.
        config: the run's settings.

    Returns:
        (N,) float32 half-widths.
    """
    fz = np.asarray(fz)
    width = np.full(fz.shape, config.gripper_jitter, dtype=np.float32)
    if config.contact_jitter > 0.0:
        width[np.abs(fz) > CONTACT_THRESHOLD] = config.contact_jitter
    return width


def _gripper_input(data: TrainingData, idx: NDArray[np.int64], config: TrainConfig, rng: np.random.Generator) -> Any:
    """The training step's gripper input: ``data.gripper[idx]`` plus the configured noise.

    A fraction ``TrainConfig.contact_resample`` of the contact frames
    (``|Fz| > CONTACT_THRESHOLD``) first takes the closure of a random contact frame of
    ``data``; then uniform offsets of half-width ``TrainConfig.gripper_jitter``, or
    ``TrainConfig.contact_jitter`` (when set) on the contact frames.
    """
    import torch

    g = data.gripper[idx]
    contact = np.abs(data.wrench[idx, 2]) > CONTACT_THRESHOLD
    if config.contact_resample > 0.0:
        pool = data.gripper[np.abs(data.wrench[:, 2]) > CONTACT_THRESHOLD]
        swap = contact & (rng.random(g.shape) < config.contact_resample)
        if pool.size and swap.any():
            g = g.copy()
            g[swap] = pool[rng.integers(0, pool.size, int(swap.sum()))]
    width = closure_offset_width(data.wrench[idx, 2], config).reshape((-1,) + (1,) * (g.ndim - 1))
    if (width > 0.0).any():
        g = (g + width * rng.uniform(-1.0, 1.0, g.shape)).astype(np.float32)
    return torch.from_numpy(np.ascontiguousarray(g))


def encode_images(images: NDArray[np.uint8] | GraspDataset, encoder: Any = None, *, batch: int = 256) -> NDArray[np.float16]:
    """Visual tokens of many images with a frozen encoder (in chunks).

    Args:
        images: (N, H, W, 3) uint8 images, or a dataset (its wrist images).
        encoder: a ``transformers.Dinov2Model`` (patch tokens of
            ``last_hidden_state[:, 1:]``), or any callable ``images -> (B, T, D)``
            (e.g. :class:`zerotouch.encoders.ModelEncoder`); None: the bundled
            model's encoder (:func:`zerotouch.encoders.bundled_encoder`).
        batch: images per chunk.

    Returns:
        (N, T, D) float16 tokens.
    """
    if encoder is None:
        from zerotouch.encoders import bundled_encoder

        encoder = bundled_encoder()
    ds = images if isinstance(images, GraspDataset) else None
    n = len(ds) if ds is not None else int(np.asarray(images).shape[0])
    chunks = []
    torch_model = hasattr(encoder, "embeddings")
    if torch_model:
        import torch

        encoder.eval()
    for s in range(0, n, batch):
        idx = np.arange(s, min(n, s + batch))
        img = ds.images(idx) if ds is not None else np.asarray(images)[idx]  # type: ignore[index]
        if torch_model:
            with torch.no_grad():
                tok = encoder(pixel_values=pixel_values(img)).last_hidden_state[:, 1:].numpy()
        else:
            tok = np.asarray(encoder(img))
        chunks.append(tok.astype(np.float16))
    return np.concatenate(chunks, axis=0)


def fstar_targets(ds: GraspDataset) -> tuple[NDArray[np.float32], NDArray[np.bool_], Any]:
    """F* labels of a dataset's episodes, broadcast to frames.

    Uses :func:`zerotouch.labels.extract_fstar` on the recorded ``Fz`` and gripper
    traces (with :meth:`GraspDataset.fstar_success <zerotouch.datasets.lerobot.GraspDataset.fstar_success>`:
    the ``success`` column and-ed with ``demonstration``, when the dataset has them)
    and the pre-contact mask.

    Args:
        ds: the dataset.

    Returns:
        ``(fstar, mask, labels)``: (N,) per-frame F* (NaN for ineligible episodes),
        (N,) bool frames that supervise F* (pre-contact frames of eligible
        episodes), and the :class:`zerotouch.labels.FstarLabels`.
    """
    from zerotouch import labels as zl

    lab = zl.extract_fstar(ds.fz, ds.gripper, ds.episode_index, success=ds.fstar_success())
    fstar = np.asarray(lab.per_frame(ds.episode_index), dtype=np.float32)
    mask = np.asarray(zl.precontact_mask(ds.fz, ds.episode_index), dtype=bool) & np.isfinite(fstar)
    return fstar, mask, lab


def calibrate_folder_fstar_scale(
    folder: str | Path, ds: GraspDataset, *, coverage: float = 0.95, split_name: str = "validation", write: bool = True
) -> dict[str, Any]:
    """Calibrate a model folder's grip safety factor on held-out episodes and write it.

    Runs the folder's encoder and decoder in Rust on every frame of ``ds``, takes
    each F*-eligible episode's median F̂* over its pre-contact frames (what the
    controller latches, and SPEC's episode F̂*), and calibrates
    :func:`zerotouch.control.calibrate_fstar_scale` against the episodes' F* labels.

    Args:
        folder: the model folder (``encoder/``, ``decoder.safetensors``).
        ds: held-out episodes (e.g. the validation split; never the test split).
        coverage: see :func:`zerotouch.control.calibrate_fstar_scale`.
        split_name: what ``ds`` is, for the record.
        write: write the record to ``folder / controller.json``.

    Returns:
        The record: ``fstar_scale``, ``coverage`` and ``calibration`` (episodes,
        rank, the ratios' quantiles).
    """
    from zerotouch.control import CONTROLLER_FILE, _fstar_ratios, calibrate_fstar_scale
    from zerotouch.sim.estimator import load_model_dir

    model = load_model_dir(folder).model
    fstar, mask, _ = fstar_targets(ds)
    fs = np.empty(len(ds), np.float64)
    for s in range(0, len(ds), 512):
        idx = np.arange(s, min(len(ds), s + 512))
        fs[idx] = np.asarray(model.predict(ds.images(idx), ds.gripper[idx], ds.gravity[idx]).fstar)
    pred, ref = [], []
    for e in np.unique(ds.episode_index):
        m = (ds.episode_index == e) & mask
        if m.any():
            pred.append(float(np.median(fs[m])))
            ref.append(float(fstar[m][0]))
    scale = calibrate_fstar_scale(pred, ref, coverage=coverage)
    ratio = _fstar_ratios(np.asarray(pred), np.asarray(ref))
    record = {
        "fstar_scale": round(scale, 4),
        "coverage": coverage,
        "calibration": {
            "method": "split-conformal: the ceil((n+1)*coverage)-th smallest F* label / episode F̂* "
                      "(median over the pre-contact frames) of n held-out episodes",
            "split": split_name, "episodes": len(pred), "rank": int(np.ceil((len(pred) + 1) * coverage)),
            "ratio_quantiles": {str(q): round(float(np.quantile(ratio, q)), 4) for q in (0.5, 0.8, 0.9, 0.95, 1.0)},
        },
    }
    if write:
        (Path(folder) / CONTROLLER_FILE).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return record


def prepare(
    ds: GraspDataset, visual: NDArray[Any] | None = None, *, encoder: Any = "bundled", images: bool = False
) -> TrainingData:
    """Arrays for training/evaluation from a dataset.

    Args:
        ds: the dataset (one split).
        visual: precomputed (N, T, D) tokens, or None.
        encoder: encode the images with it when ``visual`` is None (see
            :func:`encode_images`; ``"bundled"``: the bundled model's encoder);
            None and no ``visual``: no tokens (e.g. for :func:`train_joint`).
        images: also keep the decoded (N, H, W, 3) uint8 images (joint training).

    Returns:
        A :class:`TrainingData`.
    """
    if ds.deformation is None or ds.contact is None:
        raise ValueError("ds: expected tactile deformation and contact features, found none")
    if visual is not None:
        vis: NDArray[np.float16] | None = np.asarray(visual, dtype=np.float16)
    elif encoder is not None:
        vis = encode_images(ds, None if isinstance(encoder, str) and encoder == "bundled" else encoder)
    else:
        vis = None
    fstar, mask, _ = fstar_targets(ds)
    return TrainingData(
        visual=vis, gripper=ds.gripper.astype(np.float32), gravity=ds.gravity.astype(np.float32),
        wrench=ds.wrench.astype(np.float32), deformation=ds.deformation.astype(np.float32),
        contact=ds.contact.astype(np.float32), fstar=fstar, fstar_mask=mask, episode_index=ds.episode_index,
        images=ds.images() if images else None,
    )


# ----------------------------------------------------------------------------- evaluation


def _episode_mae(pred: NDArray[Any], target: NDArray[Any], episode: NDArray[Any], mask: NDArray[Any] | None = None) -> float:
    """Mean over episodes of the per-episode mean absolute error (masked frames only)."""
    err = np.abs(np.asarray(pred, np.float64) - np.asarray(target, np.float64))
    ep = np.asarray(episode)
    if mask is not None:
        err, ep = err[mask], ep[mask]
    if err.size == 0:
        return math.nan
    ids, inv = np.unique(ep, return_inverse=True)
    return float(np.mean(np.bincount(inv, weights=err) / np.bincount(inv)))


def selection_score(pred: dict[str, NDArray[np.float32]], data: TrainingData, contact_threshold: float = CONTACT_THRESHOLD) -> dict[str, float]:
    """Validation scores used for checkpoint selection.

    ``fz_mae``: episode-averaged ``Fz`` MAE on the contact frames
    (``|Fz| > contact_threshold``); ``fstar_mae``: episode-averaged F* MAE on the
    F*-supervised (pre-contact) frames; ``score``: their sum, each divided by the
    split's mean ``|Fz|`` on contact frames and mean ``|F*|`` -- the two relative
    errors of the offline goals, weighted equally.
    """
    fz = data.wrench[:, 2]
    contact = np.abs(fz) > contact_threshold
    fz_mae = _episode_mae(pred["wrench"][:, 2], fz, data.episode_index, contact)
    fs_mae = _episode_mae(pred["fstar"], data.fstar, data.episode_index, data.fstar_mask)
    fz_scale = float(np.mean(np.abs(fz[contact]))) if contact.any() else 1.0
    fs_scale = float(np.mean(np.abs(data.fstar[data.fstar_mask]))) if data.fstar_mask.any() else 1.0
    score = fz_mae / fz_scale + (fs_mae / fs_scale if math.isfinite(fs_mae) else 0.0)
    return {"fz_mae": fz_mae, "fstar_mae": fs_mae, "fz_rel": fz_mae / fz_scale, "fstar_rel": fs_mae / fs_scale, "score": score}


def predict_torch(model: Any, data: TrainingData, *, batch: int = 256, encoder: Any = None) -> dict[str, NDArray[np.float32]]:
    """Run a PyTorch decoder (and encoder, for image data) over ``data`` (eval, no grad).

    Returns:
        ``wrench`` (N, 6), ``fstar`` (N,), ``latent`` (N, Dz) and, for dense
        variants, ``deformation`` (N, gh, gw, 3) in sensor units and ``contact``.
    """
    import torch

    model.eval()
    if encoder is not None:
        encoder.eval()
    out: dict[str, list[NDArray[np.float32]]] = {}
    with torch.no_grad():
        for s in range(0, len(data), batch):
            sl = slice(s, s + batch)
            if encoder is not None:
                assert data.images is not None
                vis = encoder(pixel_values=pixel_values(data.images[sl])).last_hidden_state[:, 1:]
            else:
                assert data.visual is not None
                vis = torch.from_numpy(data.visual[sl].astype(np.float32))
            o = model(vis, torch.from_numpy(data.gripper[sl]), torch.from_numpy(data.gravity[sl]))
            out.setdefault("wrench", []).append(o.wrench.numpy())
            out.setdefault("fstar", []).append(o.fstar.numpy())
            out.setdefault("latent", []).append(o.latent.numpy())
            if o.deformation is not None:
                out.setdefault("deformation", []).append((o.deformation * model.norm.deform_scale).numpy())
                out.setdefault("contact", []).append(o.contact.numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


# ----------------------------------------------------------------------------- optimisation


class _Schedule:
    """Warm-up then cosine to ``floor``, over whichever of the step and time budgets ends first."""

    def __init__(self, total_steps: int, budget: float | None, warmup: int = 50, floor: float = 0.05) -> None:
        self.total = max(1, total_steps)
        self.budget = budget
        self.warmup = warmup
        self.floor = floor
        self.t0 = time.perf_counter()
        self.step = 0

    def progress(self) -> float:
        p = self.step / self.total
        if self.budget is not None:
            p = max(p, (time.perf_counter() - self.t0) / self.budget)
        return min(1.0, p)

    def factor(self) -> float:
        if self.step < self.warmup:
            return (self.step + 1) / self.warmup
        return self.floor + (1.0 - self.floor) * 0.5 * (1 + math.cos(math.pi * self.progress()))


def _batches(n: int, batch: int, rng: np.random.Generator) -> Iterator[NDArray[np.int64]]:
    perm = rng.permutation(n)
    for k in range(max(1, n // batch)):
        yield np.sort(perm[k * batch : (k + 1) * batch])


class _WeightAverage:
    """Exponential moving average of parameters (``TrainConfig.ema_decay``).

    After each optimiser step ``avg = decay * avg + (1 - decay) * param`` (as
    ``avg + (1 - decay) * (param - avg)``, so a parameter that does not move keeps its
    average exactly); the average starts at the initial parameters. ``swapped()`` puts
    the averages into the parameters for the duration of a ``with`` block and restores the trained values
    after it.
    """

    def __init__(self, params: list[Any], decay: float) -> None:
        self.params = params
        self.decay = decay
        self.avg = [p.detach().clone() for p in params]

    def update(self) -> None:
        import torch

        with torch.no_grad():
            for a, p in zip(self.avg, self.params):
                a.lerp_(p.detach(), 1.0 - self.decay)

    @contextlib.contextmanager
    def swapped(self) -> Iterator[None]:
        import torch

        with torch.no_grad():
            kept = [p.detach().clone() for p in self.params]
            for p, a in zip(self.params, self.avg):
                p.copy_(a)
        try:
            yield
        finally:
            with torch.no_grad():
                for p, k in zip(self.params, kept):
                    p.copy_(k)


def _fit(
    step_fn: Callable[[NDArray[np.int64]], dict[str, float]],
    evaluate: Callable[[], dict[str, float]],
    snapshot: Callable[[], Any],
    params: list[Any],
    groups: list[dict[str, Any]],
    n: int,
    config: TrainConfig,
    desc: str,
    progress: bool,
    log: Callable[[str], None] | None,
    *,
    steps: int | None = None,
    extra: dict[str, float] | None = None,
) -> tuple[Any, int, list[dict[str, float]], int]:
    """The optimisation loop: AdamW over ``groups``, the schedule, evaluations, selection.

    The run ends after ``config.epochs`` epochs, or ``steps`` steps when given, or at
    ``config.time_budget``, whichever comes first. ``extra`` is added to every history
    row. Returns the snapshot of lowest validation ``score``, its index in the
    history, the history and the steps taken.
    """
    import torch

    rng = np.random.default_rng(config.seed)
    opt = torch.optim.AdamW(groups, weight_decay=config.weight_decay)
    base = [g["lr"] for g in opt.param_groups]
    steps_per_epoch = max(1, n // config.batch_size)
    sched = _Schedule(steps_per_epoch * config.epochs if steps is None else steps, config.time_budget, floor=config.lr_floor)
    evals_at = {int(round(steps_per_epoch * (j + 1) / max(1, config.eval_every))) for j in range(max(1, config.eval_every))}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        # in percent of the schedule (steps or wall time, whichever runs out first)
        bar = tqdm(total=100, desc=desc, leave=False, unit="%", bar_format="{l_bar}{bar}| {n:.0f}/100 % [{elapsed}<{remaining}]{postfix}")
    best: tuple[float, int, Any] = (math.inf, -1, None)
    history: list[dict[str, float]] = []
    ema = _WeightAverage(params, config.ema_decay) if config.ema_decay > 0 else None
    done = False
    epoch = 0
    while not done and (epoch < config.epochs or steps is not None):
        sums: dict[str, float] = {}
        count = 0
        for k, idx in enumerate(_batches(n, config.batch_size, rng)):
            f = sched.factor()
            for g, lr in zip(opt.param_groups, base):
                g["lr"] = lr * f
            opt.zero_grad(set_to_none=True)
            terms = step_fn(idx)
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            if ema is not None:
                ema.update()
            sched.step += 1
            count += 1
            for name, v in terms.items():
                sums[name] = sums.get(name, 0.0) + v
            done = sched.progress() >= 1.0
            if bar is not None:
                bar.update(round(100 * sched.progress()) - bar.n)
                bar.set_postfix(step=sched.step, refresh=False)
            if (k + 1) in evals_at or done:
                row: dict[str, float] = {"epoch": epoch + (k + 1) / steps_per_epoch, "step": float(sched.step)} | (extra or {})
                row.update({f"train_{name}": v / count for name, v in sums.items()})
                with ema.swapped() if ema is not None else contextlib.nullcontext():
                    # evaluated and kept: the averaged weights, when there are
                    row.update({f"val_{name}": v for name, v in evaluate().items()})
                    row["seconds"] = time.perf_counter() - sched.t0
                    history.append(row)
                    if log is not None:
                        log(json.dumps({key: round(v, 4) for key, v in row.items()}))
                    if best[2] is None or row["val_score"] < best[0]:
                        best = (row["val_score"], len(history) - 1, snapshot())
                sums, count = {}, 0
            if done:
                break
        epoch += 1
    if bar is not None:
        bar.close()
    return best[2], best[1], history, sched.step


def _loss_terms(model: Any, out: Any, data: TrainingData, idx: NDArray[np.int64], config: TrainConfig) -> tuple[Any, dict[str, float]]:
    import torch

    from zerotouch.nn import LossWeights, decoder_losses

    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    loss, terms = decoder_losses(
        model, out, wrench=t(data.wrench[idx]), deformation=t(data.deformation[idx]), contact=t(data.contact[idx]),
        fstar=t(np.nan_to_num(data.fstar[idx])), fstar_mask=t(data.fstar_mask[idx]),
        weights=LossWeights(fstar=config.fstar_weight, fstar_safety=config.fstar_safety, pooled=config.pooled_weight),
    )
    return loss, {k: float(v) for k, v in terms.items()}


def _force_loss_terms(
    model: Any, out: Any, data: TrainingData, idx: NDArray[np.int64], config: TrainConfig
) -> tuple[Any, dict[str, float]]:
    """``TrainConfig.force_first``'s loss: the wrench term with only its ``Fz`` component,
    plus ``force_first_fstar_weight`` times the F* term.

    The other five wrench components are weighted 0 and the mean still runs over all
    six, so the term has the scale it has in the full loss.
    """
    import torch

    from zerotouch.nn import LossWeights, fstar_loss, wrench_loss

    nrm = model.norm
    beta = LossWeights().beta
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    fz = slice(_FZ, _FZ + 1)
    loss = wrench_loss(out.wrench_norm[:, fz], t(data.wrench[idx, fz]), nrm.wrench_mean[fz], nrm.wrench_std[fz], beta=beta)
    loss = loss / out.wrench_norm.shape[1]
    terms = {"wrench_fz": float(loss)}
    if config.force_first_fstar_weight > 0:
        fs = fstar_loss(out.fstar_norm, t(np.nan_to_num(data.fstar[idx])), t(data.fstar_mask[idx]), nrm.fstar_mean, nrm.fstar_std,
                        beta=beta, safety=config.fstar_safety)
        terms["fstar"] = float(fs)
        loss = loss + config.force_first_fstar_weight * fs
    return loss, terms


class _ContextSwap:
    """``TrainConfig.force_swap``: a step's tokens with the contact frames' context swapped.

    For a random ``force_swap`` fraction of the batch's contact frames (recorded
    ``|Fz| > CONTACT_THRESHOLD``), every token outside ``force_tokens`` is taken from a
    random contact frame of the training split; ``force_tokens`` stay the frame's own.
    """

    def __init__(self, data: TrainingData, config: TrainConfig) -> None:
        assert data.visual is not None
        self.visual = data.visual
        self.contact = np.abs(data.wrench[:, _FZ]) > CONTACT_THRESHOLD
        self.pool = np.flatnonzero(self.contact)
        self.context = np.setdiff1d(np.arange(data.visual.shape[1]), np.asarray(config.force_tokens))
        self.fraction = config.force_swap

    def __call__(self, idx: NDArray[np.int64], rng: np.random.Generator) -> NDArray[Any]:
        tokens = self.visual[idx]
        rows = np.flatnonzero(self.contact[idx] & (rng.random(len(idx)) < self.fraction))
        if rows.size and self.pool.size:
            src = self.pool[rng.integers(0, self.pool.size, rows.size)]
            tokens[rows[:, None], self.context[None, :]] = self.visual[src[:, None], self.context[None, :]]
        return tokens


def _new_decoder(config: TrainConfig, visual_dim: int, data: TrainingData) -> Any:
    from zerotouch.nn import ZeroTouchDecoder, compute_normalization

    model = ZeroTouchDecoder(config.decoder_config(visual_dim))
    model.set_normalization(
        compute_normalization(data.gripper, data.wrench, data.fstar, data.deformation, fstar_mask=data.fstar_mask)
    )
    return model


def train(
    train_data: TrainingData,
    val_data: TrainingData,
    config: TrainConfig = TrainConfig(),
    *,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Train one decoder variant on frozen visual tokens; select on validation.

    Args:
        train_data: training split with ``visual`` tokens (normalization statistics
            come from it only).
        val_data: validation split (checkpoint selection by :func:`selection_score`).
        config: model and optimisation settings.
        progress: show a progress bar over steps.
        log: optional callback receiving one JSON line per evaluation.

    Returns:
        A :class:`TrainResult` holding the selected model.
    """
    import torch

    if train_data.visual is None or val_data.visual is None:
        raise ValueError("train_data, val_data: expected visual tokens (TrainingData.visual), found None")
    t0 = time.perf_counter()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    model = _new_decoder(config, int(train_data.visual.shape[-1]), train_data)
    vis = train_data.visual
    rng = np.random.default_rng(config.seed + 2)

    force_phase = [config.force_first > 0]
    if config.force_tokens and max(config.force_tokens) >= vis.shape[1]:
        raise InvalidInputError(f"config.force_tokens: expected indices below the {vis.shape[1]} visual tokens, found {max(config.force_tokens)}")
    swap = _ContextSwap(train_data, config) if config.force_swap > 0 else None

    def step(idx: NDArray[np.int64]) -> dict[str, float]:
        model.train()
        tokens = swap(idx, rng) if swap is not None and force_phase[0] else vis[idx]
        out = model(
            torch.from_numpy(tokens.astype(np.float32)), _gripper_input(train_data, idx, config, rng),
            torch.from_numpy(train_data.gravity[idx]), pooled_readout=config.pooled_readout,
        )
        if force_phase[0]:
            loss, terms = _force_loss_terms(model, out, train_data, idx, config)
        else:
            loss, terms = _loss_terms(model, out, train_data, idx, config)
        loss.backward()
        return terms

    def evaluate() -> dict[str, float]:
        scores = selection_score(predict_torch(model, val_data), val_data)
        # the force-first phase trains Fz alone and is selected on it
        return scores | {"score": scores["fz_rel"]} if force_phase[0] else scores

    def snapshot() -> Any:
        return copy.deepcopy(model.state_dict())

    params = list(model.parameters())
    history: list[dict[str, float]] = []
    steps = 0
    if config.force_first > 0:
        first = replace(config, lr_floor=1.0, time_budget=config.force_first_budget)
        best, _, history, steps = _fit(
            step, evaluate, snapshot, params, [{"params": params, "lr": config.lr}], len(train_data), first,
            f"training {config.variant} (Fz first)", progress, log, steps=config.force_first, extra={"phase": 1.0},
        )
        model.load_state_dict(best)
        force_phase[0] = False
    with _heads_only(model, config.lr) if config.force_first > 0 else contextlib.nullcontext(None) as heads:
        groups: list[dict[str, Any]] = heads if heads is not None else [{"params": params, "lr": config.lr}]
        best, best_epoch, later, more = _fit(
            step, evaluate, snapshot, [p for g in groups for p in g["params"]], groups, len(train_data), config,
            f"training {config.variant}", progress, log, extra={"phase": 2.0} if config.force_first > 0 else None,
        )
    model.load_state_dict(best)
    model.eval()
    return TrainResult(model=model, config=config, best_epoch=len(history) + best_epoch, history=history + later,
                       seconds=time.perf_counter() - t0, steps=steps + more)


#: the decoder's output heads (``TrainConfig.force_first``'s second phase trains only these)
_HEADS = ("wrench_head", "fstar_head", "dense_head")
#: the wrench component the force-first phase trains (Fx, Fy, Fz, Mx, My, Mz)
_FZ = 2


@contextlib.contextmanager
def _heads_only(model: Any, lr: float) -> Iterator[list[dict[str, Any]]]:
    """Freeze all but the heads, and the wrench head's ``Fz`` row; yield their optimiser groups.

    The ``Fz`` row's gradient is masked to zero and its group has no weight decay, so
    AdamW leaves it exactly as the force-first phase selected it. Undone on exit.
    """
    import torch

    named = list(model.named_parameters())
    kept = {n: p.requires_grad for n, p in named}
    for n, p in named:
        p.requires_grad_(n.split(".")[0] in _HEADS)
    head = model.wrench_head
    mask = torch.ones(head.weight.shape[0])
    mask[_FZ] = 0.0
    hooks = [head.weight.register_hook(lambda g: g * mask[:, None]), head.bias.register_hook(lambda g: g * mask)]
    others = [p for n, p in named if p.requires_grad and n.split(".")[0] != "wrench_head"]
    try:
        yield [{"params": [head.weight, head.bias], "lr": lr, "weight_decay": 0.0}, {"params": others, "lr": lr}]
    finally:
        for h in hooks:
            h.remove()
        for n, p in named:
            p.requires_grad_(kept[n])


class _ImageForceHead:
    """Training-only readout of ``Fz`` from the encoder's patch tokens alone.

    Two layers (``hidden -> hidden -> 1``, GELU) on the mean of the tokens, against
    each frame's recorded ``Fz`` standardised by the training split's mean and
    standard deviation, with the smooth L1 loss. ``TrainConfig.image_force_weight``.
    """

    def __init__(self, hidden: int, data: TrainingData) -> None:
        import torch

        fz = data.wrench[:, 2].astype(np.float64)
        self.target = torch.from_numpy(((fz - fz.mean()) / max(fz.std(), 1e-6)).astype(np.float32))
        self.net = torch.nn.Sequential(torch.nn.Linear(hidden, hidden), torch.nn.GELU(), torch.nn.Linear(hidden, 1))

    def parameters(self) -> Iterator[Any]:
        return self.net.parameters()

    def loss(self, tokens: Any, idx: NDArray[np.int64]) -> Any:
        import torch

        pred = self.net(tokens.mean(1)).squeeze(1)
        return torch.nn.functional.smooth_l1_loss(pred, self.target[torch.from_numpy(idx)])


def train_joint(
    train_data: TrainingData,
    val_data: TrainingData,
    config: TrainConfig = TrainConfig(),
    encoder_config: EncoderConfig = EncoderConfig(),
    *,
    encoder: Any = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Train the DINOv2-architecture encoder and a decoder end to end on the images.

    Args:
        train_data: training split with ``images``.
        val_data: validation split with ``images``.
        config: decoder and optimisation settings.
        encoder_config: the encoder's size (ignored when ``encoder`` is given).
        encoder: a ``Dinov2Model`` to start from (e.g. :func:`pretrain_encoder`'s).
        progress: show a progress bar over steps.
        log: optional callback receiving one JSON line per evaluation.

    Returns:
        A :class:`TrainResult` with the selected decoder and ``encoder``.
    """
    import torch

    if train_data.images is None or val_data.images is None:
        raise ValueError("train_data, val_data: expected images (prepare(..., images=True)), found None")
    if config.force_first:
        raise InvalidInputError(f"config.force_first: expected 0 for joint training (train() only), found {config.force_first}")
    t0 = time.perf_counter()
    torch.set_num_threads(config.threads)
    enc = encoder if encoder is not None else encoder_config.build(config.seed)
    torch.manual_seed(config.seed)
    model = _new_decoder(config, int(enc.config.hidden_size), train_data)
    rng = np.random.default_rng(config.seed + 1)
    images = train_data.images
    force_head = _ImageForceHead(int(enc.config.hidden_size), train_data) if config.image_force_weight > 0 else None

    def step(idx: NDArray[np.int64]) -> dict[str, float]:
        enc.train()
        model.train()
        img = _augment(images[idx], rng) if config.augment else images[idx]
        tokens = enc(pixel_values=pixel_values(img)).last_hidden_state[:, 1:]
        out = model(
            tokens, _gripper_input(train_data, idx, config, rng), torch.from_numpy(train_data.gravity[idx]),
            pooled_readout=config.pooled_readout,
        )
        loss, terms = _loss_terms(model, out, train_data, idx, config)
        if force_head is not None:
            aux = force_head.loss(tokens, idx)
            loss = loss + config.image_force_weight * aux
            terms["image_force"] = float(aux)
        loss.backward()
        return terms

    head_params = list(force_head.parameters()) if force_head is not None else []
    groups: list[dict[str, Any]] = [{"params": list(enc.parameters()), "lr": config.encoder_lr}, {"params": list(model.parameters()) + head_params, "lr": config.lr}]
    best, best_epoch, history, steps = _fit(
        step, lambda: selection_score(predict_torch(model, val_data, encoder=enc), val_data),
        lambda: (copy.deepcopy(enc.state_dict()), copy.deepcopy(model.state_dict())), [p for g in groups for p in g["params"]],
        groups, len(train_data), config, f"joint encoder + {config.variant}", progress, log,
    )
    enc.load_state_dict(best[0])
    model.load_state_dict(best[1])
    enc.eval()
    model.eval()
    return TrainResult(model=model, config=config, best_epoch=best_epoch, history=history, seconds=time.perf_counter() - t0, encoder=enc, steps=steps)


def pretrain_encoder(
    images: NDArray[np.uint8],
    encoder_config: EncoderConfig = EncoderConfig(),
    *,
    steps: int = 1000,
    batch_size: int = 64,
    mask_ratio: float = 0.5,
    lr: float = 1e-3,
    time_budget: float | None = None,
    seed: int = 0,
    threads: int = 2,
    progress: bool = True,
) -> tuple[Any, list[dict[str, float]]]:
    """Self-supervised pretraining on images only: masked-patch reconstruction.

    A random ``mask_ratio`` of the patches is replaced by the encoder's mask token
    (``Dinov2Model(bool_masked_pos=...)``); a linear head on the patch tokens
    regresses the normalised pixels of every masked patch (MSE). No force, touch
    or label is used, like a DINOv2 backbone pretrained on images alone.

    Returns:
        ``(encoder, history)``: the ``Dinov2Model`` (eval mode) and the loss history.
    """
    import torch

    torch.set_num_threads(threads)
    enc = encoder_config.build(seed)
    p = encoder_config.patch_size
    head = torch.nn.Linear(encoder_config.hidden_size, 3 * p * p)
    params = list(enc.parameters()) + list(head.parameters())
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
    sched = _Schedule(steps, time_budget)
    rng = np.random.default_rng(seed)
    g = encoder_config.image_size // p
    history: list[dict[str, float]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps if time_budget is None else None, desc="pretraining encoder (masked patches)", leave=False)
    running = 0.0
    while sched.progress() < 1.0:
        idx = rng.integers(0, images.shape[0], batch_size)
        x = pixel_values(_augment(images[idx], rng))
        target = x.unfold(2, p, p).unfold(3, p, p).permute(0, 2, 3, 1, 4, 5).reshape(batch_size, g * g, -1)
        mask = torch.from_numpy(rng.random((batch_size, g * g)) < mask_ratio)
        for grp in opt.param_groups:
            grp["lr"] = lr * sched.factor()
        out = head(enc(pixel_values=x, bool_masked_pos=mask).last_hidden_state[:, 1:])
        loss = ((out - target) ** 2).mean(-1)[mask].mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step += 1
        running += float(loss)
        if sched.step % 100 == 0:
            history.append({"step": float(sched.step), "loss": running / 100, "seconds": time.perf_counter() - sched.t0})
            running = 0.0
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    enc.eval()
    return enc, history


def config_dict(config: Any) -> dict[str, Any]:
    """The run settings as a plain dict (for JSON reports)."""
    return asdict(config)

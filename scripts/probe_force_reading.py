"""What a model folder reads the grasp force from: the image or the closure.

Two checks on a grasp dataset (``zerotouch generate``), per condition:

1. **Swap test** (Rust only). At the strongest contact frame of each demonstration, the
   model's ``F̂z`` from (a) that frame, (b) the image of the episode's first contact
   frame with the current closure, and (c) the current image with the closure of the
   first contact frame. A model that reads the force from the image keeps (a) in (c) and
   falls to the contact force in (b); one that reads it from the closure does the reverse.
2. **Image probe** (``--probe-minutes``, needs torch): a network trained for that long
   on the training split's images alone (no closure, no gravity) to predict ``Fz``,
   then evaluated on every split: how much of the force the image holds, whatever the
   model folder does with it. ``--probe cnn`` (default) is a three-layer convolutional
   network; ``--probe vit`` is the bundled encoder's architecture (a DINOv2 ViT,
   ``--probe-patch``, ``--probe-hidden``, ``--probe-layers``; the mean of its patch
   tokens through a small MLP).
3. **Token probe** (``--probe tokens`` or ``tokens-attention``, needs torch): the same,
   on the model folder's own encoder tokens, frozen (computed once in Rust): how much of
   the force the encoder hands the decoder. ``tokens`` reads every patch token (the
   tokens standardised and concatenated, then a three-layer MLP); ``tokens-attention``
   reads them as SPEC's decoder does, through one learned query of cross-attention
   (projection, LayerNorm, FiLM by the closure with the offsets the folder's
   ``training.json`` records, else the bundled model's; 4 heads), then an MLP. Both
   standardise their inputs by the training split. A model whose decoder reads
   far worse than these probes loses the force in its decoder, not in its encoder.

    python scripts/probe_force_reading.py --dataset grasp-data/ [--model DIR] [--probe-minutes 5]
    python scripts/probe_force_reading.py --dataset grasp-data/ --probe vit --probe-layers 1 --probe-minutes 5
    python scripts/probe_force_reading.py --dataset grasp-data/ --probe tokens --probe-minutes 1 [--model DIR]

Prints markdown tables (``--out FILE`` also writes them).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from zerotouch.datasets import load_lerobot
from zerotouch.training import closure_offset_width

CONTACT_N = 0.5
"""A frame is in contact when its true ``Fz`` is below ``-CONTACT_N`` (N)."""


def swap_table(model_dir: Path, ds, splits: tuple[str, ...]) -> str:
    """Markdown table of the swap test (means over each condition's demonstrations)."""
    import zerotouch
    from zerotouch.encoders import ModelEncoder

    enc = ModelEncoder(model_dir / "encoder")
    dec = zerotouch.ContactDecoder.load(str(model_dir / "decoder.safetensors"))
    eps = ds.episodes

    def swapped(first: int, strong: int) -> NDArray[np.float32]:
        """F̂z of (strong image, strong closure), (first image, strong closure), (strong image, first closure)."""
        tokens = enc(ds.images(np.array([strong, first])))
        p = dec.predict(tokens[[0, 1, 0]], ds.gripper[[strong, strong, first]], ds.gravity[[strong] * 3])
        return np.asarray(p.wrench)[:, 2]

    rows: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    for i in range(len(eps)):
        split, kind = str(eps["split"].iloc[i]), str(eps["kind"].iloc[i]) if "kind" in eps.columns else "demonstration"
        if split not in splits or kind != "demonstration":
            continue
        idx = np.flatnonzero(ds.episode_index == eps["episode_index"].iloc[i])
        contact = idx[ds.fz[idx] < -CONTACT_N]
        if len(contact) < 2:
            continue
        first, strong = int(contact[0]), int(contact[np.argmin(ds.fz[contact])])
        rows.setdefault((split, str(eps["condition"].iloc[i])), []).append(
            (ds.fz[strong], *swapped(first, strong), ds.fz[first]))
    lines = ["| split | condition | episodes | true Fz [N] | F̂z | F̂z, first-contact image | "
             "F̂z, first-contact closure | true Fz at first contact |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for (split, cond), vals in sorted(rows.items()):
        m = np.mean(np.asarray(vals), axis=0)
        lines.append(f"| {split} | {cond} | {len(vals)} | " + " | ".join(f"{v:.2f}" for v in m) + " |")
    return "\n".join(lines)


def _probe_network(kind: str, image_size: int, patch: int, hidden: int, layers: int):
    """The probe: ``uint8 (B, 3, H, W)`` images -> ``(B,)`` Fz."""
    import torch
    from torch import nn

    if kind == "cnn":
        cnn = nn.Sequential(
            nn.Conv2d(3, 32, 3, padding=1), nn.GELU(),
            nn.Conv2d(32, 32, 3, padding=1, stride=2), nn.GELU(),
            nn.Conv2d(32, 64, 3, padding=1, stride=2), nn.GELU(),
            nn.AdaptiveAvgPool2d((4, 4)), nn.Flatten(),
            nn.Linear(1024, 128), nn.GELU(), nn.Linear(128, 1))
        return lambda: cnn, lambda x: cnn(x.float() / 255.0).squeeze(1)
    from transformers import Dinov2Model

    from zerotouch.training import EncoderConfig

    config = EncoderConfig(image_size=image_size, patch_size=patch, hidden_size=hidden, num_hidden_layers=layers,
                           num_attention_heads=2 if hidden % 2 == 0 else 1)
    vit = nn.ModuleDict({"encoder": Dinov2Model(config.to_transformers()),
                         "head": nn.Sequential(nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, 1))})
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)

    def forward(x):
        tokens = vit["encoder"](pixel_values=(x.float() / 255.0 - mean) / std).last_hidden_state[:, 1:]
        return vit["head"](tokens.mean(1)).squeeze(1)

    return lambda: vit, forward


TOKEN_PROBES = ("tokens", "tokens-attention")
"""The probes that read a model folder's frozen encoder tokens instead of the images."""


def _training_config(model: Path) -> Any:
    """The :class:`zerotouch.training.TrainConfig` of the folder's stage-1 training.

    Read from the folder's ``training.json``; a folder without one gets the bundled
    model's (the training script's recipe).
    """
    import json
    from dataclasses import fields

    from zerotouch.data import bundled_model_dir
    from zerotouch.training import TrainConfig

    names = {f.name for f in fields(TrainConfig)}
    for record in (model / "training.json", bundled_model_dir() / "training.json"):
        try:
            config = json.loads(record.read_text())["stage1"]["config"]
            return TrainConfig(**{k: v for k, v in config.items() if k in names})
        except (OSError, KeyError, TypeError, ValueError):
            continue
    return TrainConfig()


def _token_probe_network(kind: str, tokens: Any, closure: Any, train: Any):
    """A probe on frozen ``(N, T, D)`` tokens: ``(index batch, closure batch) -> (B,)`` Fz.

    Its input standardisation comes from the ``train`` frames (indices) only.
    """
    import torch
    from torch import nn

    if kind == "tokens":
        flat = tokens.reshape(len(tokens), -1)
        mean, std = flat[train].mean(0), flat[train].std(0) + 1e-6
        mlp = nn.Sequential(nn.Linear(flat.shape[1], 128), nn.GELU(), nn.Linear(128, 128), nn.GELU(), nn.Linear(128, 1))
        return mlp, lambda b, g: mlp((flat[b] - mean) / std).squeeze(1)
    dim = 64
    gm, gs = float(closure[train].mean()), float(closure[train].std()) + 1e-6
    m = nn.ModuleDict({
        "proj": nn.Linear(tokens.shape[2], dim), "norm": nn.LayerNorm(dim),
        "film": nn.Sequential(nn.Linear(1, 64), nn.GELU(), nn.Linear(64, 2 * dim)),
        "attn": nn.MultiheadAttention(dim, 4, batch_first=True),
        "head": nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 128), nn.GELU(), nn.Linear(128, 1)),
    })
    query = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
    m.register_parameter("query", query)

    def forward(b, g):
        x = m["norm"](m["proj"](tokens[b]))
        gamma, beta = m["film"](((g - gm) / gs)[:, None]).chunk(2, -1)
        x = x * (1 + gamma[:, None]) + beta[:, None]
        out, _ = m["attn"](query.expand(len(x), -1, -1), x, x)
        return m["head"](out[:, 0]).squeeze(1)

    return m, forward


def probe_table(ds, minutes: float, seed: int, threads: int, *, kind: str = "cnn", patch: int = 8,
                hidden: int = 64, layers: int = 2, model: Path | None = None) -> str:
    """Markdown table of the probe's contact-frame errors per split and condition.

    ``kind`` ``cnn`` / ``vit`` train on the images alone; the :data:`TOKEN_PROBES` read
    ``model``'s encoder tokens, frozen (``tokens-attention`` also the closure, with the
    model's training offsets on the training frames, :func:`_training_config`).
    """
    import torch
    from torch import nn

    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    split = ds.episode_values("split")
    cond = ds.episode_values("condition")
    train = np.flatnonzero(split == "train")
    fz = torch.from_numpy(ds.fz.astype(np.float32))
    closure = torch.from_numpy(ds.gripper.astype(np.float32).reshape(len(ds), -1)[:, 0].copy())
    inputs: Callable[[Any, bool], tuple[Any, Any]]  # (frame indices, training?) -> the network's arguments
    if kind in TOKEN_PROBES:
        from zerotouch.encoders import ModelEncoder

        assert model is not None
        tokens = torch.from_numpy(ModelEncoder(model / "encoder", num_threads=threads)(ds.images(np.arange(len(ds)))))
        module, net = _token_probe_network(kind, tokens, closure, torch.from_numpy(train))
        batch = 32
        width = torch.zeros(len(ds))
        if kind == "tokens-attention":  # the closure offsets the model was trained with
            width = torch.from_numpy(closure_offset_width(ds.fz, _training_config(model)))
        inputs = lambda b, train: (b, closure[b] + (width[b] * (2 * torch.rand(len(b)) - 1) if train else 0.0))  # noqa: E731
    else:
        images = torch.from_numpy(np.ascontiguousarray(ds.images(np.arange(len(ds))))).permute(0, 3, 1, 2)
        module_fn, image_net = _probe_network(kind, int(images.shape[-1]), patch, hidden, layers)
        module, net = module_fn(), lambda x, _g: image_net(x)
        batch = 64 if kind == "cnn" else 32
        inputs = lambda b, train: (images[b], None)  # noqa: E731
    opt = torch.optim.AdamW(module.parameters(), lr=2e-3 if kind not in TOKEN_PROBES else 1e-3)
    t0, steps = time.monotonic(), 0
    while time.monotonic() - t0 < 60.0 * minutes:
        b = torch.from_numpy(rng.choice(train, batch))
        loss = nn.functional.smooth_l1_loss(net(*inputs(b, True)), fz[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
    module.eval()
    with torch.no_grad():
        pred = torch.cat([net(*inputs(torch.arange(s, min(s + 512, len(ds))), False)) for s in range(0, len(ds), 512)]).numpy()
    what = {"cnn": "Image-only CNN", "vit": f"Image-only DINOv2 ViT (patch {patch}, hidden {hidden}, {layers} layers)",
            "tokens": f"Frozen-token MLP ({model}/encoder, every patch token)",
            "tokens-attention": f"Frozen-token attention ({model}/encoder, one query, FiLM by the closure)"}[kind]
    lines = [f"{what} probe: {steps} steps of batch {batch} in {minutes:g} min "
             f"(contact frames, true Fz < -{CONTACT_N} N)",
             "", "| split | condition | frames | mean abs Fz [N] | MAE [N] | relative | signed [N] |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for s in ("train", "validation", "test"):
        for c in sorted(set(cond[split == s])):
            m = (split == s) & (cond == c) & (ds.fz < -CONTACT_N)
            if not m.any():
                continue
            err = pred[m] - ds.fz[m]
            mean = float(np.abs(ds.fz[m]).mean())
            lines.append(f"| {s} | {c} | {int(m.sum())} | {mean:.2f} | {np.abs(err).mean():.2f} | "
                         f"{100 * np.abs(err).mean() / mean:.1f} % | {err.mean():+.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", type=Path, required=True, help="LeRobot v3 grasp dataset (zerotouch generate)")
    parser.add_argument("--model", type=Path, default=None, help="model folder (default: the bundled one)")
    parser.add_argument("--splits", default="validation,test", help="splits of the swap test, comma-separated")
    parser.add_argument("--probe-minutes", type=float, default=0.0, help="train the probe this long (0: skip)")
    parser.add_argument("--probe", choices=("cnn", "vit", *TOKEN_PROBES), default="cnn",
                        help="the probe's network: on the images (cnn, vit) or on the model's frozen encoder tokens")
    parser.add_argument("--probe-patch", type=int, default=8, help="vit probe: patch side, pixels")
    parser.add_argument("--probe-hidden", type=int, default=64, help="vit probe: token width")
    parser.add_argument("--probe-layers", type=int, default=2, help="vit probe: transformer layers")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="also write the tables to this file")
    args = parser.parse_args(argv)
    if args.probe_minutes < 0 or args.probe_minutes > 600:
        parser.error(f"--probe-minutes: expected 0 to 600, found {args.probe_minutes}")
    for name in ("probe_patch", "probe_hidden", "probe_layers"):
        if not 1 <= getattr(args, name) <= 1024:
            parser.error(f"--{name.replace('_', '-')}: expected 1 to 1024, found {getattr(args, name)}")
    from zerotouch.data import bundled_model_dir

    model = args.model if args.model is not None else bundled_model_dir()
    ds = load_lerobot(args.dataset)
    parts = [f"Swap test, model {model}:", "", swap_table(model, ds, tuple(args.splits.split(",")))]
    if args.probe_minutes > 0:
        parts += ["", probe_table(ds, args.probe_minutes, args.seed, args.threads, kind=args.probe,
                                  patch=args.probe_patch, hidden=args.probe_hidden, layers=args.probe_layers, model=model)]
    text = "\n".join(parts)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""An independent numpy forward of the ZeroTouch decoder, written from SPEC section 2.

It reads a checkpoint file with ``safetensors.numpy`` (F32/F16; BF16 has no numpy
dtype, so BF16 files are read through :func:`load_bf16_as_f32`) and computes every
output in float64. It shares no code with ``zerotouch.nn``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import erf

ATTENTION = ("attention_film", "tactile_map", "full")
DENSE = ("tactile_map", "full")


@dataclass
class Reference:
    deformation: np.ndarray | None
    contact: np.ndarray | None
    wrench: np.ndarray
    fstar: np.ndarray
    latent: np.ndarray
    attention: np.ndarray | None


def load(path: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a checkpoint: (config dict, tensors widened to float64)."""
    from safetensors import safe_open

    with safe_open(path, framework="numpy") as f:
        config = json.loads(f.metadata()["zerotouch_config"])
        tensors = {k: f.get_tensor(k).astype(np.float64) for k in f.keys()}
    return config, tensors


def load_bf16_as_f32(path: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a BF16 checkpoint by parsing the safetensors header by hand."""
    raw = open(path, "rb").read()
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + n])
    body = raw[8 + n :]
    config = json.loads(header.pop("__metadata__")["zerotouch_config"])
    tensors = {}
    for name, info in header.items():
        start, end = info["data_offsets"]
        if info["dtype"] == "BF16":
            half = np.frombuffer(body[start:end], dtype="<u2").astype(np.uint32) << 16
            arr = half.view(np.float32)
        elif info["dtype"] == "F16":
            arr = np.frombuffer(body[start:end], dtype="<f2")
        else:
            arr = np.frombuffer(body[start:end], dtype="<f4")
        tensors[name] = arr.astype(np.float64).reshape(info["shape"])
    return config, tensors


def gelu(x: np.ndarray) -> np.ndarray:
    return 0.5 * x * (1.0 + erf(x / np.sqrt(2.0)))


def layer_norm(x: np.ndarray, w: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    mu = x.mean(axis=-1, keepdims=True)
    var = ((x - mu) ** 2).mean(axis=-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * w + b


def softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def mha(q: np.ndarray, k: np.ndarray, v: np.ndarray, heads: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-head loop: head h uses columns h*dh..(h+1)*dh-1. Returns out, (B,h,T,N) weights."""
    d = q.shape[-1]
    dh = d // heads
    outs, maps = [], []
    for h in range(heads):
        cols = slice(h * dh, (h + 1) * dh)
        scores = np.einsum("btd,bnd->btn", q[..., cols], k[..., cols]) / np.sqrt(dh)
        a = softmax(scores)
        maps.append(a)
        outs.append(np.einsum("btn,bnd->btd", a, v[..., cols]))
    return np.concatenate(outs, axis=-1), np.stack(maps, axis=1)


def forward(
    config: dict[str, Any],
    t: dict[str, np.ndarray],
    visual: np.ndarray,
    gripper: np.ndarray,
    gravity: np.ndarray,
) -> Reference:
    """SPEC section 2, line by line (float64)."""

    def lin(name: str, x: np.ndarray) -> np.ndarray:
        return x @ t[name + ".weight"].T + t[name + ".bias"]

    variant = config["variant"]
    d, heads, eps = config["dim"], config["heads"], config["layer_norm_eps"]
    gh, gw = config["grid"]
    cells = gh * gw
    visual = np.asarray(visual, np.float64)
    gripper = np.asarray(gripper, np.float64)
    if gripper.ndim == 1:
        gripper = gripper[:, None]
    gravity = np.asarray(gravity, np.float64)
    b = gripper.shape[0]

    g = gravity / np.linalg.norm(gravity, axis=-1, keepdims=True)
    state = (gripper - t["norm.state_mean"]) / t["norm.state_std"]
    s = gelu(lin("state_mlp.2", gelu(lin("state_mlp.0", np.concatenate([state, g], -1)))))

    deformation = contact = attention = None
    if variant in ATTENTION:
        m = layer_norm(lin("vis_proj", visual), t["vis_norm.weight"], t["vis_norm.bias"], eps)
        film = lin("film", s)
        gamma, beta = film[:, :d], film[:, d:]
        m = m * (1.0 + gamma[:, None]) + beta[:, None]
        tokens = t["queries"]
        if variant == "full":
            tokens = np.concatenate([tokens, t["wrench_token"]], 0)
        x = np.broadcast_to(tokens, (b, *tokens.shape)).copy()
        for i in range(config["depth"]):
            p = f"blocks.{i}."

            def ln(name: str, y: np.ndarray, p: str = p) -> np.ndarray:
                return layer_norm(y, t[p + name + ".weight"], t[p + name + ".bias"], eps)

            qkv = lin(p + "self_attn.qkv", ln("norm1", x))
            out, _ = mha(qkv[..., :d], qkv[..., d : 2 * d], qkv[..., 2 * d :], heads)
            x = x + lin(p + "self_attn.proj", out)
            q = lin(p + "cross_attn.q", ln("norm2", x))
            kv = lin(p + "cross_attn.kv", m)
            out, maps = mha(q, kv[..., :d], kv[..., d:], heads)
            x = x + lin(p + "cross_attn.proj", out)
            x = x + lin(p + "mlp.fc2", gelu(lin(p + "mlp.fc1", ln("norm3", x))))
            attention = maps.mean(axis=1)
        x = layer_norm(x, t["final_norm.weight"], t["final_norm.bias"], eps)
        if variant in DENSE:
            y = lin("dense_head.fc2", gelu(lin("dense_head.fc1", x[:, :cells])))
            y = y.reshape(b, gh, gw, 4)
            deformation = y[..., 0:3]
            contact = 1.0 / (1.0 + np.exp(-y[..., 3]))
        u = x[:, cells] if variant == "full" else x[:, :cells].mean(axis=1)
    elif variant == "pooled_rgb":
        u = np.concatenate([lin("vis_proj", visual).mean(axis=1), s], -1)
    else:
        u = s

    z = gelu(lin("latent", u))
    wrench = lin("wrench_head", z) * t["norm.wrench_std"] + t["norm.wrench_mean"]
    fstar = lin("fstar_head", z)[:, 0] * t["norm.fstar_std"][0] + t["norm.fstar_mean"][0]
    return Reference(deformation, contact, wrench, fstar, z, attention)

"""Encoder benchmark: Rust zerotouch.VisualEncoder vs transformers eager vs ONNX
Runtime vs OpenVINO fp32, DINOv2 ViT-S/14 at 224x224, in one run.

All runtimes use the same random-weight ViT-S/14 (transformers Dinov2Model,
image_size 518 as facebook/dinov2-small, so the position embedding is
interpolated to 16x16 at 224), the same thread count T, and the same input. ONNX
Runtime and OpenVINO (INFERENCE_PRECISION_HINT=f32) run the transformers model
exported with torch.onnx.export. Calls are interleaved round-robin so machine
noise hits every runtime alike; medians per image are reported, with ratios. It
also times ZeroTouch.predict (uint8 224x224 image -> Prediction) at batch 1 with
the default decoder.

    python benches/encoder.py [--threads 2] [--repeats 10] [--batches 1,8]

Build the extension in release mode first (``maturin develop --release``).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np


def make_model(folder: Path) -> Any:
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    config = Dinov2Config(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, image_size=518, patch_size=14)
    config._attn_implementation = "eager"
    model = Dinov2Model(config).eval()
    model.save_pretrained(folder, safe_serialization=True)
    return model


def export_onnx(model: Any, path: Path) -> None:
    import torch

    class Tokens(torch.nn.Module):
        def __init__(self, m: Any) -> None:
            super().__init__()
            self.m = m

        def forward(self, pixel_values: Any) -> Any:
            return self.m(pixel_values=pixel_values).last_hidden_state[:, 1:]

    warnings.filterwarnings("ignore")
    torch.onnx.export(
        Tokens(model),
        (torch.zeros(1, 3, 224, 224),),
        str(path),
        input_names=["pixel_values"],
        output_names=["tokens"],
        dynamic_axes={"pixel_values": {0: "batch"}, "tokens": {0: "batch"}},
        opset_version=17,
        dynamo=False,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--batches", default="1,8")
    args = parser.parse_args()
    threads = args.threads

    import onnxruntime as ort
    import openvino as ov
    import torch

    import zerotouch

    torch.set_num_threads(threads)
    tmp = Path(tempfile.mkdtemp(prefix="zt-encoder-bench-"))
    model = make_model(tmp / "vits14")
    export_onnx(model, tmp / "vits14.onnx")

    encoder = zerotouch.VisualEncoder.load(tmp / "vits14", num_threads=threads)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    session = ort.InferenceSession(str(tmp / "vits14.onnx"), opts, providers=["CPUExecutionProvider"])
    core = ov.Core()
    compiled = core.compile_model(
        str(tmp / "vits14.onnx"),
        "CPU",
        {"INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": "f32", "PERFORMANCE_HINT": "LATENCY"},
    )

    rng = np.random.default_rng(0)
    runtimes: dict[str, Callable[[np.ndarray], Any]] = {
        "zerotouch (Rust)": encoder.encode_pixels,
        "transformers eager": lambda x: model(pixel_values=torch.from_numpy(x)).last_hidden_state,
        "ONNX Runtime": lambda x: session.run(None, {"pixel_values": x})[0],
        "OpenVINO fp32": lambda x: compiled(x)[0],
    }
    # Correctness first: every runtime agrees with transformers.
    x = rng.standard_normal((1, 3, 224, 224)).astype(np.float32)
    with torch.no_grad():
        ref = model(pixel_values=torch.from_numpy(x)).last_hidden_state[:, 1:].numpy()
        for name, fn in runtimes.items():
            out = np.asarray(fn(x))
            out = out[:, 1:] if out.shape[1] == ref.shape[1] + 1 else out
            print(f"{name}: max |diff| vs transformers {np.abs(out - ref).max():.2e}")

    results: dict[tuple[str, int], list[float]] = {}
    batches = [int(b) for b in args.batches.split(",")]
    with torch.no_grad():
        for b in batches:
            xb = rng.standard_normal((b, 3, 224, 224)).astype(np.float32)
            for fn in runtimes.values():
                fn(xb)  # warm up
            for _ in range(args.repeats):
                for name, fn in runtimes.items():
                    t0 = time.perf_counter()
                    fn(xb)
                    results.setdefault((name, b), []).append((time.perf_counter() - t0) / b * 1e3)

    # ZeroTouch.predict end to end at batch 1 (preprocessing + encoder + decoder).
    from zerotouch.nn import DecoderConfig, ZeroTouchDecoder

    decoder_path = tmp / "decoder.safetensors"
    ZeroTouchDecoder(DecoderConfig()).eval().export(decoder_path)
    zt = zerotouch.ZeroTouch(encoder, zerotouch.ContactDecoder.load(decoder_path, num_threads=threads))
    image = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
    zt.predict(image, 0.5, np.array([0, 0, -1], np.float32))
    e2e = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        zt.predict(image, 0.5, np.array([0, 0, -1], np.float32))
        e2e.append((time.perf_counter() - t0) * 1e3)

    print(f"\nDINOv2 ViT-S/14 at 224x224, fp32, {threads} threads, median ms per image ({args.repeats} interleaved runs)\n")
    head = "| runtime | " + " | ".join(f"batch {b}" for b in batches) + " | " + " | ".join(f"Rust speed-up b{b}" for b in batches) + " |"
    print(head)
    print("|---|" + "---:|" * (2 * len(batches)))
    rust = {b: statistics.median(results[("zerotouch (Rust)", b)]) for b in batches}
    for name in runtimes:
        med = [statistics.median(results[(name, b)]) for b in batches]
        ratio = [m / rust[b] for m, b in zip(med, batches)]
        print(f"| {name} | " + " | ".join(f"{m:.1f}" for m in med) + " | " + " | ".join(f"{r:.2f}x" for r in ratio) + " |")
    print(f"\nZeroTouch.predict, one uint8 224x224 image to Prediction (default decoder): median {statistics.median(e2e):.1f} ms")


if __name__ == "__main__":
    main()

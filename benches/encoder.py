"""Encoder benchmark: Rust zerotouch.VisualEncoder (fp32 and bf16) against
transformers eager, ONNX Runtime and OpenVINO (fp32 and bf16), DINOv2 ViT-S/14
at 224x224, in one run.

All runtimes use the same random-weight ViT-S/14 (transformers Dinov2Model,
image_size 518 as facebook/dinov2-small, so the position embedding is
interpolated to 16x16 at 224), the same thread count T (``torch.set_num_threads``,
ORT ``intra_op_num_threads``, OpenVINO ``INFERENCE_NUM_THREADS``) and the same
input. ONNX Runtime and OpenVINO (``INFERENCE_PRECISION_HINT`` f32 or bf16) run
the transformers model exported with torch.onnx.export. Calls are interleaved
round-robin, repeat by repeat, so that load on a shared machine hits every
runtime alike; medians per image are reported, with ratios against zerotouch.
ZeroTouch.predict (one uint8 224x224 frame -> Prediction, preprocessing
included, the default decoder) is timed in the same rounds at batch 1, fp32 and
bf16 (``ZeroTouch.load(..., precision=)`` sets both models).

Peak memory: each runtime in its own subprocess loads the model and encodes one
batch of 8; its peak RSS (VmHWM, interpreter and imports included) is reported
(``--no-memory`` skips it).

    python benches/encoder.py [--threads 2] [--repeats 10] [--batches 1,8] [--no-memory]
                              [--runtimes NAME ...]

``--runtimes`` times a subset (transformers still runs once, as the accuracy
reference). On a CPU without AVX512-BF16 or AMX-BF16, OpenVINO emulates bf16 at a
small fraction of its f32 speed and zerotouch bf16 falls back to fp32, so without
``--runtimes`` both bf16 rows are left out there (with a note).

Build the extension in release mode first (``maturin develop --release``).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from _cpu import default_runtimes

RUNTIMES = (
    "transformers eager",
    "ONNX Runtime",
    "OpenVINO fp32",
    "OpenVINO bf16",
    "zerotouch fp32",
    "zerotouch bf16",
)


def make_model(folder: Path) -> Any:
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    config = Dinov2Config(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, image_size=518, patch_size=14)
    config._attn_implementation = "eager"
    model = Dinov2Model(config).eval()
    model.save_pretrained(folder, safe_serialization=True)
    return model


def load_hf(folder: Path) -> Any:
    from transformers import Dinov2Model

    return Dinov2Model.from_pretrained(folder, attn_implementation="eager").eval()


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


def build(name: str, tmp: Path, threads: int, model: Any = None) -> Callable[[np.ndarray], Any]:
    """The encode function of runtime `name` (pixel values -> tokens)."""
    if name == "transformers eager":
        import torch

        torch.set_num_threads(threads)
        m = model if model is not None else load_hf(tmp / "vits14")

        def run_hf(x: np.ndarray) -> Any:
            with torch.no_grad():
                return m(pixel_values=torch.from_numpy(x)).last_hidden_state[:, 1:].numpy()

        return run_hf
    if name == "ONNX Runtime":
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        session = ort.InferenceSession(str(tmp / "vits14.onnx"), opts, providers=["CPUExecutionProvider"])
        return lambda x: session.run(None, {"pixel_values": x})[0]
    if name.startswith("OpenVINO"):
        import openvino as ov

        hint = "bf16" if name.endswith("bf16") else "f32"
        compiled = ov.Core().compile_model(
            str(tmp / "vits14.onnx"),
            "CPU",
            {"INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": hint, "PERFORMANCE_HINT": "LATENCY"},
        )
        return lambda x: compiled(x)[0]
    if name.startswith("zerotouch"):
        import zerotouch

        precision = name.split()[-1]
        encoder = zerotouch.VisualEncoder.load(tmp / "vits14", num_threads=threads, precision=precision)
        return encoder.encode_pixels
    raise ValueError(name)


def peak_rss_mb() -> float:
    """This process's peak resident set (VmHWM; ``ru_maxrss`` would carry the
    parent's peak over fork and exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child(name: str, tmp: Path, threads: int) -> None:
    """Subprocess entry: load one runtime, encode a batch of 8, print peak RSS."""
    fn = build(name, tmp, threads)
    fn(np.random.default_rng(0).standard_normal((8, 3, 224, 224)).astype(np.float32))
    print(json.dumps({"peak_rss_mb": peak_rss_mb()}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--batches", default="1,8")
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--runtimes", nargs="+", default=None, choices=RUNTIMES,
                        help="default: all (without the bf16 ones on CPUs without bf16)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--dir", help=argparse.SUPPRESS)
    args = parser.parse_args()
    threads = args.threads
    if args.child:
        child(args.child, Path(args.dir), threads)
        return

    import torch

    import zerotouch

    torch.set_num_threads(threads)
    tmp = Path(tempfile.mkdtemp(prefix="zt-encoder-bench-"))
    model = make_model(tmp / "vits14")
    export_onnx(model, tmp / "vits14.onnx")
    wanted = args.runtimes or default_runtimes(RUNTIMES, lambda r: r.endswith("bf16"))
    names = [name for name in RUNTIMES if name in wanted]
    runtimes = {name: build(name, tmp, threads, model) for name in names}
    ours = [name for name in names if name.startswith("zerotouch")]
    rng = np.random.default_rng(0)

    # Accuracy against transformers, relative Frobenius norm per image (max over images).
    x = rng.standard_normal((2, 3, 224, 224)).astype(np.float32)
    reference = runtimes.get("transformers eager") or build("transformers eager", tmp, threads, model)
    ref = reference(x)
    print(f"CPU kernels: zerotouch bf16 on {zerotouch.VisualEncoder.load(tmp / 'vits14', precision='bf16').kernel}")
    print("accuracy against transformers (tokens, max over 2 images):")
    for name, fn in runtimes.items():
        out = np.asarray(fn(x))
        rel = max(np.linalg.norm(out[i] - ref[i]) / np.linalg.norm(ref[i]) for i in range(len(x)))
        print(f"  {name:20s} max |diff| {np.abs(out - ref).max():.2e}   ||diff||/||ref|| {rel:.2e}")

    # ZeroTouch.predict end to end at batch 1 (preprocessing + encoder + decoder).
    from zerotouch.nn import DecoderConfig, ZeroTouchDecoder

    decoder_path = tmp / "decoder.safetensors"
    torch.manual_seed(0)
    ZeroTouchDecoder(DecoderConfig()).eval().export(decoder_path)
    image = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
    gravity = np.array([0, 0, -1], np.float32)
    e2e: dict[str, Callable[[], Any]] = {}
    for precision in [name.split()[-1] for name in ours]:
        zt = zerotouch.ZeroTouch.load(
            tmp / "vits14", decoder_path, num_threads=threads, precision=precision
        )
        e2e[f"ZeroTouch.predict {precision}"] = lambda zt=zt: zt.predict(image, 0.5, gravity)
        print(f"ZeroTouch {precision}: encoder {zt.encoder.kernel}, decoder {zt.decoder.kernel}")

    results: dict[tuple[str, int], list[float]] = {}
    batches = [int(b) for b in args.batches.split(",")]
    for b in batches:
        xb = rng.standard_normal((b, 3, 224, 224)).astype(np.float32)
        for fn in runtimes.values():
            fn(xb)  # warm up
        for f in e2e.values():
            f()
        for _ in range(args.repeats):
            for name, fn in runtimes.items():
                t0 = time.perf_counter()
                fn(xb)
                results.setdefault((name, b), []).append((time.perf_counter() - t0) / b * 1e3)
            if b == 1:
                for name, f in e2e.items():
                    t0 = time.perf_counter()
                    f()
                    results.setdefault((name, 1), []).append((time.perf_counter() - t0) * 1e3)

    med = {key: statistics.median(v) for key, v in results.items()}
    print(
        f"\nDINOv2 ViT-S/14 at 224x224, {threads} thread(s), median ms per image "
        f"({args.repeats} interleaved rounds)\n"
    )
    cols = [f"batch {b}" for b in batches]
    cols += [f"zt {zt.split()[-1]} speed-up b{b}" for zt in ours for b in batches]
    print("| runtime | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for name in names + list(e2e):
        times = [med.get((name, b)) for b in batches]
        cells = [f"{t:.1f}" if t is not None else "" for t in times]
        for zt in ours:
            for b, t in zip(batches, times):
                cells.append(f"{t / med[(zt, b)]:.2f}x" if t is not None and not name.startswith("ZeroTouch") else "")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\n(speed-up = the row's time / zerotouch's time: above 1, zerotouch is faster; "
          "ZeroTouch.predict rows: one uint8 frame to Prediction, batch 1)")

    if not args.no_memory:
        print(f"\nPeak RSS, one process per runtime: load + one batch of 8, {threads} thread(s)\n")
        print("| runtime | peak RSS (MB) |\n|---|---:|")
        for name in names:
            out = subprocess.run(
                [sys.executable, __file__, "--child", name, "--dir", str(tmp), "--threads", str(threads)],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            rss = json.loads(out.strip().splitlines()[-1])["peak_rss_mb"]
            print(f"| {name} | {rss:.0f} |")


if __name__ == "__main__":
    main()

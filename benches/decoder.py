"""Decoder benchmark: Rust zerotouch.ContactDecoder vs its peers.

zerotouch runs in fp32 (``zerotouch-fp32``), in bf16 on the fastest path
(``zerotouch-bf16``: AMX where the CPU and OS allow) and, when the CPU has it, in
bf16 forced onto the AVX512-BF16 path (``zerotouch-avx512-bf16``). Peers: eager PyTorch (the ``zerotouch.nn`` twin: fused projections and
``F.scaled_dot_product_attention``), ONNX Runtime and OpenVINO (fp32 and bf16
``INFERENCE_PRECISION_HINT``), the last two on the ONNX export of the twin. All run
the same random-weight default model (variant "full", dim 256, depth 4, heads 8,
18x24 queries + wrench token, N visual tokens of dim 384) with the same thread
count T (``torch.set_num_threads``, ORT ``intra_op_num_threads``, OpenVINO
``INFERENCE_NUM_THREADS``), in one run, the runtimes interleaved repeat by repeat
so that load on a shared machine hits them alike. Prints Markdown tables: median
latency per batch size and ratios, effective GFLOPS against the machine's fp32
peak, checkpoint load time, and peak memory at batch 64 (each runtime in its own
subprocess; ``--no-memory`` skips that part).

    python benches/decoder.py [--threads T] [--tokens 256] [--repeats 30] [--no-memory]
        [--runtimes zerotouch-bf16 openvino-bf16 ...]

Without ``--runtimes``, a CPU without AVX512-BF16 or AMX-BF16 leaves out the bf16
rows (OpenVINO would emulate bf16, zerotouch would run fp32), with a note.

Build the extension in release mode first (``maturin develop --release``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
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

from _cpu import bf16_flags, default_runtimes

RUNTIMES = ("zerotouch-fp32", "zerotouch-bf16", "zerotouch-avx512-bf16", "torch", "onnxruntime",
            "openvino-fp32", "openvino-bf16")
#: zerotouch runtimes: ContactDecoder.load keywords.
ZEROTOUCH = {
    "zerotouch-fp32": {"precision": "fp32"},
    "zerotouch-bf16": {"precision": "bf16"},
    "zerotouch-avx512-bf16": {"precision": "bf16", "kernel": "avx512-bf16"},
}


# ----------------------------------------------------------------------------- model
def make_model(path_ckpt: Path, path_onnx: Path, tokens: int) -> Any:
    """Random-weight default decoder, exported as safetensors and ONNX."""
    import warnings

    import torch

    from zerotouch.nn import DecoderConfig, ZeroTouchDecoder

    warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
    torch.manual_seed(0)
    model = ZeroTouchDecoder(DecoderConfig()).eval()
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if name.startswith("norm."):
                continue
            fan_in = t.shape[-1] if t.ndim == 2 else 1
            t.copy_(torch.randn(t.shape) / fan_in**0.5)
    model.export(path_ckpt)

    class Graph(torch.nn.Module):
        def __init__(self, m: Any) -> None:
            super().__init__()
            self.m = m

        def forward(self, visual: Any, gripper: Any, gravity: Any) -> tuple:
            o = self.m.forward_unchecked(visual, gripper, gravity)
            return o.deformation, o.contact, o.wrench, o.fstar, o.latent

    visual, gripper, gravity = inputs(2, tokens)
    batch = {0: "batch"}
    torch.onnx.export(
        Graph(model),
        (torch.from_numpy(visual), torch.from_numpy(gripper), torch.from_numpy(gravity)),
        str(path_onnx),
        input_names=["visual", "gripper", "gravity"],
        output_names=["deformation", "contact", "wrench", "fstar", "latent"],
        dynamic_axes={"visual": {0: "batch", 1: "tokens"}, "gripper": batch, "gravity": batch,
                      "deformation": batch, "contact": batch, "wrench": batch, "fstar": batch,
                      "latent": batch},
        opset_version=17,
        dynamo=False,
    )
    return model


def inputs(b: int, tokens: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (
        rng.standard_normal((b, tokens, 384)).astype(np.float32),
        rng.uniform(0.0, 0.08, (b, 1)).astype(np.float32),
        rng.standard_normal((b, 3)).astype(np.float32),
    )


def flops(b: int, n: int, dv: int = 384, d: int = 256, depth: int = 4, grid: int = 432,
          r: int = 1024, h: int = 128, s: int = 1, dz: int = 256) -> float:
    """Analytic FLOPs of one full-variant forward (2 per multiply-add; GEMMs only)."""
    t = grid + 1
    total = 2 * b * ((s + 3) * h + h * h + h * 2 * d)  # state MLP + FiLM
    total += 2 * b * n * dv * d  # vis_proj
    per_block = (
        2 * t * d * 3 * d  # qkv
        + 2 * 2 * t * t * d  # self-attention scores + weighted values
        + 2 * t * d * d  # self proj
        + 2 * t * d * d  # cross q
        + 2 * n * d * 2 * d  # cross kv (visual memory)
        + 2 * 2 * t * n * d  # cross scores + values
        + 2 * t * d * d  # cross proj
        + 2 * 2 * t * d * r  # MLP
    )
    total += b * depth * per_block
    total += 2 * b * grid * (d * (d // 2) + (d // 2) * 4)  # dense head
    total += 2 * b * (d * dz + dz * 7)  # latent + heads
    return float(total)


# ----------------------------------------------------------------------------- runtimes
def load_runtime(name: str, ckpt: Path, onnx_path: Path, threads: int) -> Callable:
    """Return predict(visual, gripper, gravity) for one runtime, threads fixed to T."""
    if name in ZEROTOUCH:
        import zerotouch

        dec = zerotouch.ContactDecoder.load(str(ckpt), num_threads=threads, **ZEROTOUCH[name])
        return lambda v, g, gr: dec.predict(v, g, gr)
    if name == "torch":
        import torch

        from zerotouch.nn import from_checkpoint

        torch.set_num_threads(threads)
        model = from_checkpoint(ckpt).eval()

        def run_torch(v: np.ndarray, g: np.ndarray, gr: np.ndarray) -> Any:
            with torch.inference_mode():
                return model(torch.from_numpy(v), torch.from_numpy(g), torch.from_numpy(gr))

        return run_torch
    if name.startswith("openvino"):
        import openvino as ov

        core = ov.Core()
        precision = "bf16" if name.endswith("bf16") else "f32"
        compiled = core.compile_model(
            core.read_model(str(onnx_path)),
            "CPU",
            {"INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": precision,
             "NUM_STREAMS": 1, "PERFORMANCE_HINT": "LATENCY"},
        )
        request = compiled.create_infer_request()
        outputs = [compiled.output(n) for n in ("deformation", "contact", "wrench", "fstar", "latent")]

        def run_openvino(v: np.ndarray, g: np.ndarray, gr: np.ndarray) -> list:
            res = request.infer({"visual": v, "gripper": g, "gravity": gr})
            return [res[o] for o in outputs]

        return run_openvino
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
    return lambda v, g, gr: sess.run(None, {"visual": v, "gripper": g, "gravity": gr})


def available_runtimes(zerotouch: Any, wanted: list[str]) -> tuple[list[str], dict[str, str]]:
    """The runtimes of ``wanted`` this build and CPU can run, and the kernel path
    of each zerotouch runtime."""
    kernels: dict[str, str] = {}
    out = []
    for r in wanted:
        if r in ZEROTOUCH:
            if not hasattr(zerotouch, "ContactDecoder"):
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("error", RuntimeWarning)  # no bf16: skip the row
                    dec = zerotouch.ContactDecoder.load(_CKPT, num_threads=1, **ZEROTOUCH[r])
            except (zerotouch.InvalidInputError, RuntimeWarning):
                continue
            kernels[r] = dec.kernel
        out.append(r)
    return out, kernels


_CKPT = ""


def median_ms(fn: Callable, args: tuple, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn(*args)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def load_time_ms(name: str, ckpt: Path, onnx_path: Path, threads: int, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        load_runtime(name, ckpt, onnx_path, threads)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _status_mib(field: str) -> float | None:
    """VmRSS / VmHWM of this process from /proc (Linux), in MiB."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _reset_peak() -> bool:
    """Reset the kernel's peak-RSS mark to the current RSS (Linux clear_refs)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def memory_child(name: str, ckpt: Path, onnx_path: Path, threads: int, batch: int,
                 tokens: int) -> None:
    """Run in a subprocess: peak RSS (MiB) of load and of a batch forward.

    ru_maxrss of a spawned child starts at the parent's RSS (fork copies the mark),
    so the peaks come from /proc/self/status VmHWM, reset after loading; the
    ru_maxrss delta is the fallback off Linux.
    """
    visual, gripper, gravity = inputs(batch, tokens)
    fn = load_runtime(name, ckpt, onnx_path, threads)
    loaded_rss = _status_mib("VmRSS")
    if loaded_rss is not None and _reset_peak():
        fn(visual, gripper, gravity)
        fn(visual, gripper, gravity)
        peak = _status_mib("VmHWM") or 0.0
        print(json.dumps({"base": loaded_rss, "peak": peak}))
        return
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    fn(visual, gripper, gravity)
    fn(visual, gripper, gravity)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"base": base, "peak": peak}))


# ----------------------------------------------------------------------------- peak
def _wrench(out: Any) -> np.ndarray:
    w = out[2] if isinstance(out, list) else out.wrench
    return w.numpy() if hasattr(w, "numpy") else np.asarray(w)


def cpu_peak_gflops(threads: int) -> tuple[float, str]:
    """Theoretical fp32 FMA peak from lscpu, with its formula.

    Lanes: 16 fp32 with AVX-512F, 8 with AVX2 or on AMD Zen 4 (whose two FMA
    units are 256 bits wide; bf16 ``vdpbf16ps`` doubles the rate). The clock is lscpu's max MHz, or
    derived from BogoMIPS on virtual machines (a rough estimate: the practical
    GEMM peak measured in the same run is the more useful yardstick).
    """
    ghz = None
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    except OSError:
        text = ""
    m = re.search(r"CPU max MHz:\s*([\d.]+)", text)
    if m:
        ghz = float(m.group(1)) / 1000
    else:
        m = re.search(r"@\s*([\d.]+)GHz", text) or re.search(r"BogoMIPS:\s*([\d.]+)", text)
        if m:
            ghz = float(m.group(1)) if "GHz" in m.group(0) else float(m.group(1)) / 2000
    ghz = ghz or 2.0
    flags = re.search(r"Flags:(.*)", text)
    avx512 = bool(flags and " avx512f" in flags.group(1))
    lanes, isa = (16, "AVX-512") if avx512 else (8, "AVX2")
    # AMD Zen 4 (family 25) runs 512-bit FMAs on its two 256-bit units: one per cycle.
    amd = re.search(r"Vendor ID:\s*AuthenticAMD", text) and re.search(r"CPU family:\s*25\b", text)
    if avx512 and amd:
        lanes, isa = 8, "AVX-512 on 256-bit units, Zen 4"
    peak = threads * ghz * 2 * lanes * 2
    return peak, f"{threads} cores x {ghz:.2f} GHz x 2 FMA units x {lanes} fp32 lanes ({isa}) x 2"


def gemm_gflops(threads: int, size: int = 2048, repeats: int = 5) -> float:
    """Practical peak: a large fp32 GEMM in PyTorch with T threads."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(size, size), torch.randn(size, size)
    ms = median_ms(lambda: a @ b, (), repeats, 2)
    return 2 * size**3 / (ms * 1e-3) / 1e9


# ----------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--tokens", type=int, default=256)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--memory-batch", type=int, default=64)
    ap.add_argument("--no-memory", action="store_true", help="skip load time and memory")
    ap.add_argument("--runtimes", nargs="+", default=None, choices=RUNTIMES,
                    help="default: all (without the bf16 ones on CPUs without bf16)")
    ap.add_argument("--_memory-child", dest="memory_child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_ckpt", dest="ckpt", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_onnx", dest="onnx", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    t = args.threads
    if args.memory_child:
        memory_child(args.memory_child, Path(args.ckpt), Path(args.onnx), t,
                     args.memory_batch, args.tokens)
        return

    import torch

    import zerotouch

    tmp = Path(tempfile.mkdtemp(prefix="zt-bench-"))
    ckpt, onnx_path = tmp / "decoder.safetensors", tmp / "decoder.onnx"
    make_model(ckpt, onnx_path, args.tokens)
    global _CKPT
    _CKPT = str(ckpt)
    wanted = args.runtimes or default_runtimes(RUNTIMES, lambda r: r.endswith("bf16"))
    runtimes, kernels = available_runtimes(zerotouch, wanted)
    if not kernels:
        print("zerotouch.ContactDecoder is not available: benchmarking the peers only.\n")
    print(f"threads T = {t}, visual tokens N = {args.tokens}, default config (variant full), "
          f"torch {torch.__version__}, repeats {args.repeats} (median)")
    print("zerotouch kernel paths: " + ", ".join(f"{r} = {k}" for r, k in kernels.items()))
    print(f"CPU bf16 flags: {bf16_flags()}\n")

    fns = {r: load_runtime(r, ckpt, onnx_path, t) for r in runtimes}
    # outputs agree (sanity: same model everywhere)
    v, g, gr = inputs(2, args.tokens, seed=3)
    fp32 = [r for r in runtimes if not r.endswith("bf16")]
    ref_name = "torch" if "torch" in fns else (fp32 or runtimes)[0]
    ref = _wrench(fns[ref_name](v, g, gr))
    errors: dict[str, float] = {}
    for r in runtimes:
        errors[r] = float(np.max(np.abs(_wrench(fns[r](v, g, gr)) - ref)))
        if not r.endswith("bf16") and not ref_name.endswith("bf16"):
            assert errors[r] < 1e-3, f"{r} disagrees with {ref_name} by {errors[r]}"
    print(f"max |wrench - {ref_name} wrench| (N, batch 2): "
          + ", ".join(f"{r} {e:.2g}" for r, e in errors.items()) + "\n")

    lat: dict[tuple[str, int], float] = {}
    for b in args.batches:
        x = inputs(b, args.tokens)
        reps = max(5, args.repeats // max(1, b // 4))
        for r in runtimes:
            for _ in range(args.warmup):
                fns[r](*x)
        times: dict[str, list[float]] = {r: [] for r in runtimes}
        for _ in range(reps):  # interleaved: one call of each runtime per round
            for r in runtimes:
                t0 = time.perf_counter()
                fns[r](*x)
                times[r].append(time.perf_counter() - t0)
        for r in runtimes:
            lat[(r, b)] = 1e3 * statistics.median(times[r])

    peak, formula = cpu_peak_gflops(t)
    gemm = gemm_gflops(t)
    peers = [p for p in ("torch", "onnxruntime", "openvino-fp32", "openvino-bf16") if p in runtimes]
    print("| runtime | batch | median ms | ms / sample | GFLOPS | % FMA peak | % GEMM peak | "
          + " | ".join(f"speed-up vs {p}" for p in peers) + " |")
    print("|---|---:|---:|---:|---:|---:|---:|" + "---:|" * len(peers))
    for b in args.batches:
        f = flops(b, args.tokens)
        for r in runtimes:
            ms = lat[(r, b)]
            gf = f / (ms * 1e-3) / 1e9
            ratios = " | ".join(f"{lat[(p, b)] / ms:.2f}x" for p in peers)
            print(f"| {r} | {b} | {ms:.2f} | {ms / b:.2f} | {gf:.1f} | {100 * gf / peak:.0f}% | "
                  f"{100 * gf / gemm:.0f}% | {ratios} |")
    goals = [("zerotouch-bf16", "openvino-bf16", 1.2), ("zerotouch-avx512-bf16", "zerotouch-fp32", 1.0),
             ("zerotouch-fp32", "openvino-fp32", 1.2), ("zerotouch-fp32", "torch", 1.5),
             ("zerotouch-fp32", "onnxruntime", 1.0), ("zerotouch-bf16", "onnxruntime", 1.0)]
    print("\n| goal | " + " | ".join(f"batch {b}" for b in args.batches) + " |")
    print("|---|" + "---:|" * len(args.batches))
    for a, p, want in goals:
        if a in runtimes and p in runtimes:
            cells = []
            for b in args.batches:
                x = lat[(p, b)] / lat[(a, b)]
                cells.append(f"{x:.2f}x {'ok' if x >= want else 'MISSED'}")
            print(f"| {a} >= {want}x {p} | " + " | ".join(cells) + " |")
    print(f"\nFLOPs per sample (analytic, GEMMs): {flops(1, args.tokens) / 1e9:.2f} GFLOP. "
          f"fp32 FMA peak {peak:.0f} GFLOPS = {formula}; practical peak "
          f"(2048^3 torch GEMM, T threads) {gemm:.0f} GFLOPS.\n")

    if args.no_memory:
        return
    print("| runtime | load ms | peak RSS MiB (batch %d forward) | growth over loaded model MiB |"
          % args.memory_batch)
    print("|---|---:|---:|---:|")
    for r in runtimes:
        lt = load_time_ms(r, ckpt, onnx_path, t)
        cmd = [sys.executable, __file__, "--threads", str(t), "--tokens", str(args.tokens),
               "--memory-batch", str(args.memory_batch), "--_memory-child", r,
               "--_ckpt", str(ckpt), "--_onnx", str(onnx_path)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        mem = json.loads(out.strip().splitlines()[-1])
        print(f"| {r} | {lt:.1f} | {mem['peak']:.0f} | {mem['peak'] - mem['base']:.0f} |")
    print("\nload: safetensors for rust/torch (torch includes module construction), "
          ".onnx session creation for onnxruntime, read + compile for OpenVINO.")


if __name__ == "__main__":
    main()

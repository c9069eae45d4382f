#!/usr/bin/env bash
# A bounded libFuzzer run of the checkpoint loader (fuzz/fuzz_targets/checkpoint.rs).
#
# Works on the stable toolchain: RUSTC_BOOTSTRAP=1 lets cargo-fuzz pass its
# -Z flags (AddressSanitizer included) to stable rustc. The corpus is seeded with
# small valid checkpoints so mutations reach the tensor checks.
# Usage: .ci/fuzz.sh [seconds]   (default 20)
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_BUDGET="${1:-20}"

if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi

export RUSTC_BOOTSTRAP=1
corpus=fuzz/corpus/checkpoint
mkdir -p "$corpus"
python3 - "$corpus" <<'PY'
import json, struct, sys, pathlib
out = pathlib.Path(sys.argv[1])
config = {"format": "zerotouch-decoder", "version": 1, "variant": "state_only", "visual_dim": 2,
          "state_dim": 1, "dim": 2, "depth": 1, "heads": 1, "mlp_ratio": 1, "state_hidden": 2,
          "latent_dim": 2, "grid": [1, 1], "layer_norm_eps": 1e-5}
shapes = {"norm.state_mean": [1], "norm.state_std": [1], "norm.wrench_mean": [6], "norm.wrench_std": [6],
          "norm.fstar_mean": [1], "norm.fstar_std": [1], "norm.deform_scale": [3],
          "state_mlp.0.weight": [2, 4], "state_mlp.0.bias": [2], "state_mlp.2.weight": [2, 2],
          "state_mlp.2.bias": [2], "latent.weight": [2, 2], "latent.bias": [2],
          "wrench_head.weight": [6, 2], "wrench_head.bias": [6], "fstar_head.weight": [1, 2], "fstar_head.bias": [1]}
for dtype, width in (("F32", 4), ("F16", 2)):
    header, offset = {"__metadata__": {"zerotouch_config": json.dumps(config)}}, 0
    for name, shape in shapes.items():
        n = width * eval("*".join(map(str, shape)))
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + n]}
        offset += n
    text = json.dumps(header).encode()
    blob = struct.pack("<Q", len(text)) + text + (b"\x00\x3c" * (offset // 2))
    (out / f"seed_{dtype}.safetensors").write_bytes(blob)
PY
cd fuzz
cargo fuzz run checkpoint "corpus/checkpoint" -- -max_total_time="$SECONDS_BUDGET" -max_len=4096 -rss_limit_mb=2048

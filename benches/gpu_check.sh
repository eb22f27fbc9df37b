#!/usr/bin/env bash
# The GPU check for any machine with a GPU: takes a prebuilt release binary, prints the
# adapter (`deepavo gpu`), then runs `deepavo bench --json` on the GPU backend at 1226x370
# (all entries: pose network, PWC-Net with random weights of the official shapes, the
# weight-free flows (the dis default, TV-L1), the full pipeline) and the pose network on the
# shipped model, and writes one JSON file and one Markdown table. It needs no network and nothing but the binary and
# this repository's weights/. Where PyTorch with CUDA is installed, the pose network's PyTorch-eager
# reference (benches/scripts/torch_reference.py: checked against the engine, then timed on
# CUDA side by side with `deepavo bench --backend gpu`) is added to both.
#
#   benches/gpu_check.sh [BINARY] [OUT_DIR]      # defaults: target/release/deepavo, gpu_check/
#   DEEPAVO_CHECK_SIZE=614x186 DEEPAVO_CHECK_FRAMES=5 benches/gpu_check.sh   # a quick run
#   (the size is the bench's; the PyTorch reference always runs the shipped 614x186 model and
#   a random 1226x370 one)
#
# On an H100-class card it takes well under 5 minutes (PWC-Net is timed on 3 frames).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${1:-target/release/deepavo}"
OUT="${2:-gpu_check}"
SIZE="${DEEPAVO_CHECK_SIZE:-1226x370}"
FRAMES="${DEEPAVO_CHECK_FRAMES:-30}"
SLOW="${DEEPAVO_CHECK_SLOW_FRAMES:-3}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
if [ ! -x "$BIN" ]; then
    echo "gpu_check: no executable deepavo binary at $BIN (cargo build --release first)" >&2
    exit 2
fi
mkdir -p "$OUT"
"$BIN" gpu | tee "$OUT/adapter.txt"
"$BIN" bench --backend gpu --size "$SIZE" --frames "$FRAMES" --slow-frames "$SLOW" \
    --only pose,flow,pipeline,tvl1,tvl1-accurate,pwc --json >"$OUT/bench.json"
"$BIN" bench --backend gpu --weights weights/deepavo-synth.safetensors --only pose --frames "$FRAMES" --json \
    >"$OUT/bench_shipped_pose.json"
# The PyTorch-eager reference (always at 614x186 and 1226x370): on CUDA only, since the
# peer of the GPU backend is PyTorch on the same GPU. A failed reference run is reported
# and the summary still written; the script then exits non-zero.
rm -f "$OUT/torch.json" "$OUT/torch.txt"
torch_failed=0
if python3 -c "import numpy, torch, sys; sys.exit(0 if torch.cuda.is_available() else 3)" 2>/dev/null; then
    if ! python3 benches/scripts/torch_reference.py --bin "$BIN" --backend gpu --device cuda --runs "$FRAMES" \
        --json "$OUT/torch.json" 2>&1 | tee "$OUT/torch.txt"; then
        echo "gpu_check: torch_reference.py failed (its output: $OUT/torch.txt)" >&2
        rm -f "$OUT/torch.json"
        torch_failed=1
    fi
else
    echo "gpu_check: no PyTorch with CUDA here (pip install torch numpy): no PyTorch-eager reference timings"
fi
python3 - "$OUT" <<'PY'
import json, os, sys
out = sys.argv[1]
runs = [json.load(open(os.path.join(out, f))) for f in ("bench.json", "bench_shipped_pose.json")]
torch_path = os.path.join(out, "torch.json")
torch_run = json.load(open(torch_path)) if os.path.exists(torch_path) else None
lines = [f"adapter: {runs[0]['adapter']} ({runs[0]['device_type']})", "",
         "| entry | size | wall p50 ms | p95 ms | GPU ms | dispatches | GFLOP/s |", "|---|---|---|---|---|---|---|"]
for r in runs:
    for t in r["timings"]:
        gpu = t.get("gpu_ms")
        flops = t.get("flops")
        rate = f"{flops / (gpu * 1e6):.1f}" if flops and gpu else "-"
        lines.append(f"| {t['name']} | {r['width']}x{r['height']} | {t['wall_ms_p50']:.3f} | {t['wall_ms_p95']:.3f} | "
                     f"{gpu:.3f} | {t['dispatches']} | {rate} |" if gpu is not None else
                     f"| {t['name']} | {r['width']}x{r['height']} | {t['wall_ms_p50']:.3f} | {t['wall_ms_p95']:.3f} | - | {t['dispatches']} | - |")
if torch_run:
    lines += ["", f"PyTorch {torch_run['torch']} eager on {torch_run['device']} against `deepavo bench --only pose`, "
              f"medians of {torch_run['runs']} frames:", "",
              "| model | size | PyTorch ms | PyTorch default precision (TF32) ms | deepavo wall ms | deepavo GPU ms | deepavo / PyTorch |",
              "|---|---|---|---|---|---|---|"]
    for r in torch_run["rows"]:
        tf32 = f"{r['torch_tf32_ms']:.3f}" if "torch_tf32_ms" in r else "-"
        gpu = f"{r['deepavo_gpu_ms']:.3f}" if r.get("deepavo_gpu_ms") is not None else "-"
        lines.append(f"| {r['model']} | {r['size']} | {r['torch_ms']:.3f} | {tf32} | {r['deepavo_ms']:.3f} | {gpu} | "
                     f"{r['deepavo_ms'] / r['torch_ms']:.2f}x |")
json.dump({"bench": runs[0], "shipped_pose": runs[1], "torch": torch_run}, open(os.path.join(out, "gpu_check.json"), "w"),
          indent=1)
open(os.path.join(out, "gpu_check.md"), "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
echo "gpu_check: wrote $OUT/gpu_check.json and $OUT/gpu_check.md"
exit "$torch_failed"

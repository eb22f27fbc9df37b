#!/usr/bin/env bash
# The GPU check for any machine with a GPU: takes a prebuilt release binary, prints the
# adapter (`deepavo gpu`), then runs `deepavo bench --json` on the GPU backend at 1226x370
# (all entries: pose network, PWC-Net with random weights of the official shapes, the
# weight-free flows (the dis default, TV-L1), the full pipeline) and the pose network on the
# shipped model, and writes one JSON file and one Markdown table. It needs no network and nothing but the binary and
# this repository's weights/. (A PyTorch-eager reference, benches/scripts/torch_reference.py,
# does not exist yet.)
#
#   benches/gpu_check.sh [BINARY] [OUT_DIR]      # defaults: target/release/deepavo, gpu_check/
#   DEEPAVO_CHECK_SIZE=614x186 DEEPAVO_CHECK_FRAMES=5 benches/gpu_check.sh   # a quick run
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
python3 - "$OUT" <<'PY'
import json, os, sys
out = sys.argv[1]
runs = [json.load(open(os.path.join(out, f))) for f in ("bench.json", "bench_shipped_pose.json")]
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
json.dump({"bench": runs[0], "shipped_pose": runs[1]}, open(os.path.join(out, "gpu_check.json"), "w"), indent=1)
open(os.path.join(out, "gpu_check.md"), "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
echo "gpu_check: wrote $OUT/gpu_check.json and $OUT/gpu_check.md"
echo "gpu_check: no PyTorch-eager timings: benches/scripts/torch_reference.py is not written yet"

#!/usr/bin/env bash
# Endurance check of `deepavo run`: 10,000 frames at a small size, the process's resident
# memory sampled once a second together with the frames done (the lines of OUT.partial).
# Memory must be flat after warm-up: the growth between the sample at frame 1000 and the
# last one is reported, and the script fails when it exceeds 2 MiB. (`run` keeps every pose
# and latency for its closing evaluation: about 100 bytes per frame, 1 MiB at 10,000 frames.) A benchmark, not a test:
# it takes a few minutes and must run on a quiet machine.
#
#   benches/scripts/soak.sh [--backend cpu|gpu] [--frames 10000]
# Run from the repository root after `cargo build --release`.
set -euo pipefail
cd "$(dirname "$0")/../.."
BACKEND=cpu
FRAMES=10000
while [ $# -gt 0 ]; do
    case "$1" in
        --backend) BACKEND="$2"; shift 2 ;;
        --frames) FRAMES="$2"; shift 2 ;;
        *) echo "soak: unknown argument $1" >&2; exit 2 ;;
    esac
done
BIN=target/release/deepavo
WEIGHTS=tests/data/pose_golden_cbam.safetensors # 128x64 input
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

# 200 rendered frames, repeated (through links) up to FRAMES: the memory question does not
# depend on the motion.
"$BIN" synth --out "$WORK/synth" --sequences 1 --frames 200 --seed 77 --width 128 --height 64 >/dev/null 2>&1
SRC=$(ls -d "$WORK"/synth/sequences/*/image_2)
SEQ="$WORK/seq"
mkdir -p "$SEQ/image_2"
src_frames=("$SRC"/*.png)
for ((k = 0; k < FRAMES; k++)); do
    ln -s "${src_frames[$((k % ${#src_frames[@]}))]}" "$SEQ/image_2/$(printf %06d $k).png"
done

OUT="$WORK/poses.txt"
"$BIN" run "$SEQ" --weights "$WEIGHTS" --backend "$BACKEND" --out "$OUT" --quiet >"$WORK/run.log" 2>&1 &
PID=$!
SAMPLES="$WORK/samples.txt"
while kill -0 "$PID" 2>/dev/null; do
    rss=$(awk '/VmRSS/ {print $2}' "/proc/$PID/status" 2>/dev/null || true)
    done_frames=$( (wc -l <"$OUT.partial") 2>/dev/null || echo 0)
    [ -n "$rss" ] && echo "$done_frames $rss" >>"$SAMPLES"
    sleep 1
done
wait "$PID" || { cat "$WORK/run.log"; exit 1; }
python3 - "$SAMPLES" "$FRAMES" "$BACKEND" <<'PY'
import sys
rows = [tuple(map(int, l.split())) for l in open(sys.argv[1]) if l.strip()]
frames, backend = int(sys.argv[2]), sys.argv[3]
warm = [r for r in rows if r[0] >= min(1000, frames // 10)]
if len(warm) < 2:
    sys.exit(f"soak: too few samples after warm-up ({len(rows)} in all)")
first, last = warm[0], warm[-1]
peak = max(r[1] for r in warm)
growth = (last[1] - first[1]) / 1024
print(f"soak ({backend} backend, {frames} frames of 128x64): RSS {first[1] / 1024:.1f} MiB at frame {first[0]}, "
      f"{last[1] / 1024:.1f} MiB at frame {last[0]}, peak {peak / 1024:.1f} MiB; growth {growth:+.2f} MiB "
      f"over {len(warm)} samples")
for f, r in rows[:: max(1, len(rows) // 10)]:
    print(f"  frame {f:>6}: {r / 1024:7.1f} MiB")
sys.exit(0 if growth <= 2.0 else "soak: memory grew by more than 2 MiB after warm-up")
PY
grep -h "latency" "$WORK/run.log" || true

#!/usr/bin/env bash
# Regenerates the README's pictures from `deepavo demo` (seed 4106, 300 frames, the shipped
# model): the trajectory plot against the ground truth and the flow colour image with its
# key. Run from anywhere; builds the release binary if needed.
#
#   docs/images/make.sh [--backend cpu|gpu|auto]
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --quiet
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
target/release/deepavo demo --out "$tmp/demo" "$@" | tee "$tmp/demo.txt"
cp "$tmp/demo/trajectory_00.png" docs/images/demo_trajectory.png
flow="$(ls "$tmp"/demo/flow_*.png)"
cp "$flow" docs/images/demo_flow.png
echo "wrote docs/images/demo_trajectory.png and docs/images/demo_flow.png"

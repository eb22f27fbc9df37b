"""Trajectory check of a trained file on `deepavo features` exports: the JAX model runs on
the exported quadrants (seconds instead of the minutes `deepavo run` needs to recompute the
flow), the steps are integrated exactly as the engine does (src/odometry.rs) and written in
KITTI format, and `deepavo eval` computes the official metric. The exported quadrants are
the flow the network sees, so this is `deepavo run --backend cpu`'s result up to float
rounding when the export used the model's flow configuration and the CPU backend
(`deepavo features`' default); a GPU flow can differ slightly. Ground truth is looked up as
GT_DIR/NAME.txt, so evaluate full-rate exports (not the XX_s2 ones). The published figures
still come from `deepavo run`.

    python3 -m deepavo_train.evaluate --weights W --data DIR --sequences 00,01 \
        --gt-dir GT/poses --out RESULTS [--deepavo ../target/release/deepavo]
(run from training/)."""

import argparse
import os
import subprocess
import sys

import numpy as np

import jax.numpy as jnp
from safetensors import safe_open
from safetensors.numpy import load_file

from . import data, model


def load_model(path):
    """(params, state, height, width, attention, metadata) from a deepavo-pose file. Files
    this JAX model cannot run exactly (another batch-norm epsilon, a batch norm in the
    spatial gate) are refused rather than evaluated wrongly."""
    try:
        with safe_open(path, "np") as f:
            meta = f.metadata() or {}
        tensors = load_file(path)
    except Exception as e:  # safetensors raises its own error types for malformed files
        raise SystemExit(f"error: {path}: cannot read a safetensors file ({e})")
    if meta.get("format") != "deepavo-pose":
        raise SystemExit(f"error: {path}: metadata format is {meta.get('format')!r}, expected 'deepavo-pose'")
    try:
        height, width = int(meta["input_height"]), int(meta["input_width"])
        attention = meta["attention"]
    except KeyError as e:
        raise SystemExit(f"error: {path}: metadata has no {e.args[0]!r}")
    if float(meta.get("bn_eps", "1e-5")) != 1e-5:
        raise SystemExit(f"error: {path}: bn_eps = {meta['bn_eps']}; this evaluator's model uses 1e-5 "
                         "(use `deepavo run` for this file)")
    if any(".spatial.bn." in name for name in tensors):
        raise SystemExit(f"error: {path}: has a batch norm in the spatial gate, which this evaluator's model "
                         "does not implement (use `deepavo run` for this file)")
    params, state = {}, {}
    for name, t in tensors.items():
        target = state if name.endswith(("running_mean", "running_var")) else params
        target[name] = jnp.asarray(t.astype(np.float32))
    for name in [n for n in params if n.endswith(".weight")]:
        bias = name[: -len("weight")] + "bias"
        if bias not in params:  # optional biases are zeros (weights_format/README.md)
            params[bias] = jnp.zeros(params[name].shape[0], jnp.float32)
    return params, state, height, width, attention, meta


def predict(params, state, pooled, height, width, attention, batch=256):
    out = []
    for i in range(0, len(pooled), batch):
        y, _ = model.forward(params, state, jnp.asarray(pooled[i:i + batch]), height, width, attention)
        out.append(np.asarray(y, np.float64))
    return np.concatenate(out) if out else np.zeros((0, 2))


def integrate(steps):
    """KITTI rows (3x4 poses) from (delta_p, delta_phi) steps, as src/odometry.rs integrates."""
    phi = x = z = 0.0
    rows = [[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]]
    for dp, dphi in steps:
        phi += dphi
        s, c = np.sin(phi), np.cos(phi)
        x -= dp * s
        z += dp * c
        rows.append([c, 0.0, -s, x, 0.0, 1.0, 0.0, 0.0, s, 0.0, c, z])
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description="Trajectory metric of a trained file on exported features.")
    ap.add_argument("--weights", required=True)
    ap.add_argument("--data", required=True, help="folder of `deepavo features` exports")
    ap.add_argument("--sequences", required=True, help="comma-separated sequence names")
    ap.add_argument("--gt-dir", required=True, help="folder of the ground truth poses (XX.txt)")
    ap.add_argument("--out", required=True, help="folder for the estimated trajectories")
    ap.add_argument("--deepavo", default=os.path.join("..", "target", "release", "deepavo"))
    ap.add_argument("--use-true", choices=["distance", "yaw"], default=None,
                    help="error decomposition: replace the predicted distance (or yaw) with the ground truth")
    ap.add_argument("--blocks", type=int, default=0,
                    help="also print the true and predicted mean step per block of this many frames")
    args = ap.parse_args(argv)
    params, state, height, width, attention, meta = load_model(args.weights)
    os.makedirs(args.out, exist_ok=True)
    names = [n for n in args.sequences.split(",") if n]
    if not os.path.exists(args.deepavo):
        raise SystemExit(f"error: {args.deepavo}: no deepavo binary (cargo build --release, or pass --deepavo)")
    for name in names:
        try:
            pooled, targets, seq_meta, _, _ = data.load_sequences(args.data, [name])
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(f"error: {e}")
        if (seq_meta["input_height"], seq_meta["input_width"]) != (height, width):
            raise SystemExit(f"error: {args.data}/{name}: exported at {seq_meta['input_width']}x"
                             f"{seq_meta['input_height']}, the model takes {width}x{height}")
        if "flow" in meta and meta["flow"] != seq_meta["flow"]:
            print(f"warning: {name}: exported with flow {seq_meta['flow']!r}, the model was trained on "
                  f"{meta['flow']!r}", file=sys.stderr)
        steps = predict(params, state, pooled, height, width, attention)
        err = steps - targets
        for a in range(0, len(steps), args.blocks) if args.blocks > 0 else []:
            t, p = targets[a:a + args.blocks].mean(0), steps[a:a + args.blocks].mean(0)
            print(f"  frames {a}-{a + len(targets[a:a + args.blocks])}: dphi true {t[1]:+.5f} predicted {p[1]:+.5f} rad, "
                  f"dp true {t[0]:.3f} predicted {p[0]:.3f} m")
        if args.use_true:
            col = 0 if args.use_true == "distance" else 1
            steps[:, col] = targets[:, col]
        lag1 = np.corrcoef(err[1:, 1], err[:-1, 1])[0, 1] if len(err) > 2 else float("nan")
        print(f"{name}: {len(steps)} steps, dp bias {err[:, 0].mean():+.4f} m rms {np.sqrt((err[:, 0] ** 2).mean()):.4f}, "
              f"dphi bias {err[:, 1].mean():+.2e} rad rms {np.sqrt((err[:, 1] ** 2).mean()):.2e} "
              f"(frame-to-frame correlation of the yaw error {lag1:.2f})", flush=True)
        with open(os.path.join(args.out, f"{name}.txt"), "w") as f:
            for r in integrate(steps):
                f.write(" ".join(f"{v:.9e}" for v in r) + "\n")
    cmd = [args.deepavo, "eval", "--gt-dir", args.gt_dir, "--est-dir", args.out, "--sequences", ",".join(names)]
    return subprocess.call(cmd)


if __name__ == "__main__":
    sys.exit(main())

"""Probe of a guided last upsampling for the weight-free flow: what the flow's error would
be if the step from level 1 (half resolution) to full resolution chose each pixel's vector
by the images instead of interpolating it bilinearly. An accuracy probe in NumPy, not an
implementation: it measures what the idea gives, not what it costs (a stage built on it
was timed and not kept: `docs/flow.md`, "What is left").

`deepavo flow` (the default dense inverse search) gives the full-resolution flow; its even
pixels hold twice the level-1 flow exactly (`cpu::flow_upsample` samples level 1 at half
the coordinates), so the level-1 flow is read back from them. Each full-resolution pixel
then scores candidate vectors: the bilinear one (today's output) and twice the level-1
vectors of the `--candidates` x `--candidates` level-1 pixels around it (4: the two on
either side of its position in each direction; 3: the nearest and its neighbours). The
score is the sum of absolute differences over a (2 `--radius` + 1)^2 window between frame
0 and frame 1 sampled bilinearly at the window's pixels plus the candidate, with the
window's mean difference taken out unless `--no-zero-mean` (so a change of exposure
between the frames costs nothing). A level-1 candidate replaces the bilinear vector only
where its score is lower by more than `--margin` grey levels a window pixel; the lowest
such score wins. `--cost ssd` scores by the root of the window's sum of squared (zero-mean)
differences times the window's size instead, which keeps the margin's units and can be
taken from box sums of the differences and their squares; `--warped-bilinear` scores the
bilinear vector on the residual warped by each window pixel's own bilinear vector (one
sample a pixel) instead of by the centre pixel's vector; `--min-difference D` leaves out
the level-1 vectors within D px (either component) of the pixel's bilinear one; `--set
KEY=VALUE` changes the flow it starts from as `deepavo flow --set` does.

Reports the mean end-point error on Middlebury RubberWhale and, per speed bucket, on the
synthetic driving pairs of `synth_flow_eval.py` (the same render, every `--every`th pair),
for the default's output and the guided one, against OpenCV's DIS MEDIUM on the same pairs.
The frames are taken as OpenCV's grey, which rounds differently from deepavo's.

OpenCV is a benchmark-only dependency (never a dependency of the project):
    pip install opencv-python-headless
    python3 benches/scripts/guided_upsample_probe.py [--radius 2] [--margin 0.25] [--candidates 4]
        [--no-zero-mean] [--cost sad|ssd] [--warped-bilinear] [--min-difference 0]
        [--set KEY=VALUE ...] [--frames 400] [--every 10] [--seed 9100] [--size 614x186]
Run from the repository root after `cargo build --release`.
"""

import argparse
import collections
import os
import subprocess
import tempfile

import cv2
import numpy as np

from flow_vs_dis import EXE, RW, read_flo


def grey(path):
    image = cv2.imread(path)
    if image is None:
        raise SystemExit(f"{path}: not an image OpenCV can read")
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)


def deepavo_flow(a, b, out, env, settings):
    flags = [f for kv in settings for f in ("--set", kv)]
    subprocess.run([EXE, "flow", a, b, "--out", out, "--backend", "cpu", *flags], check=True, capture_output=True,
                   env=env)
    return read_flo(out)


def guided(flow, i0, i1, radius, margin, candidates, zero_mean, cost, warped_bilinear, min_difference):
    """The full-resolution flow with each pixel's vector chosen as the module describes."""
    H, W = i0.shape
    level1 = flow[::2, ::2] / 2
    h, w = level1.shape[:2]
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    if candidates == 4:
        cx, cy, span = np.floor(xx / 2).astype(int), np.floor(yy / 2).astype(int), (-1, 0, 1, 2)
    else:
        cx, cy, span = np.rint(xx / 2).astype(int), np.rint(yy / 2).astype(int), (-1, 0, 1)
    offsets = [(ox, oy) for oy in range(-radius, radius + 1) for ox in range(-radius, radius + 1)]
    frame0 = [cv2.remap(i0, xx + ox, yy + oy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
              for ox, oy in offsets]

    def window_score(d):
        """The score of the window's differences `d` (one plane per window offset)."""
        if zero_mean:
            d = d - d.mean(0)
        return np.abs(d).sum(0) if cost == "sad" else np.sqrt((d * d).sum(0) * len(offsets))

    def score(vec):
        return window_score(np.stack([cv2.remap(i1, xx + ox + vec[..., 0], yy + oy + vec[..., 1], cv2.INTER_LINEAR,
                                                borderMode=cv2.BORDER_REPLICATE) - f0
                                      for (ox, oy), f0 in zip(offsets, frame0)]))

    best = flow.copy()
    if warped_bilinear:
        # Each window pixel warped by its own bilinear vector: one sample a pixel.
        residual = cv2.remap(i1, xx + flow[..., 0], yy + flow[..., 1], cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE) - i0
        own = window_score(np.stack([cv2.remap(residual, xx + ox, yy + oy, cv2.INTER_NEAREST,
                                               borderMode=cv2.BORDER_REPLICATE) for ox, oy in offsets]))
    else:
        own = score(flow)
    best_score = own - margin * len(offsets)
    for dy in span:
        for dx in span:
            vec = 2 * level1[np.clip(cy + dy, 0, h - 1), np.clip(cx + dx, 0, w - 1)]
            s = score(vec)
            better = s < best_score
            if min_difference > 0:
                better &= np.abs(vec - flow).max(-1) >= min_difference
            best[better] = vec[better]
            best_score[better] = s[better]
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--radius", type=int, default=2, help="the score's window is 2 R + 1 pixels square")
    ap.add_argument("--margin", type=float, default=0.25, help="grey levels a window pixel a level-1 candidate must win by")
    ap.add_argument("--candidates", type=int, choices=(3, 4), default=4, help="level-1 pixels a side")
    ap.add_argument("--no-zero-mean", action="store_true", help="score raw differences")
    ap.add_argument("--warped-bilinear", action="store_true",
                    help="score the bilinear vector on the residual warped by each window pixel's own vector")
    ap.add_argument("--min-difference", type=float, default=0.0,
                    help="a level-1 vector nearer the bilinear one than this (px, either component) is no candidate")
    ap.add_argument("--cost", choices=("sad", "ssd"), default="sad",
                    help="sum of absolute differences, or the root of the sum of squares times the window's size")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a `deepavo flow --set` of the flow the probe starts from (repeatable)")
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--seed", type=int, default=9100)
    ap.add_argument("--size", default="614x186", help="frame size WxH of the synthetic driving")
    args = ap.parse_args()
    if not os.path.exists(EXE):
        raise SystemExit(f"{EXE}: not built; run `cargo build --release` first")
    probe = dict(radius=args.radius, margin=args.margin, candidates=args.candidates, zero_mean=not args.no_zero_mean,
                 cost=args.cost, warped_bilinear=args.warped_bilinear,
                 min_difference=args.min_difference)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    width, height = (int(v) for v in args.size.split("x"))
    names = ["default", "guided", "OpenCV DIS MEDIUM"]
    print(f"guided last upsampling: radius {args.radius}, margin {args.margin}, {args.candidates}x{args.candidates} "
          f"candidates, {'raw' if args.no_zero_mean else 'zero-mean'} {args.cost.upper()}"
          f"{', bilinear scored warped' if args.warped_bilinear else ''}; flow {' '.join(args.set) or 'default'}")
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "est.flo")
        a, b = os.path.join(RW, "frame10.png"), os.path.join(RW, "frame11.png")
        if os.path.exists(a):
            gt = read_flo(os.path.join(RW, "flow10.flo"))
            valid = (np.abs(gt) < 1e9).all(-1)
            flow = deepavo_flow(a, b, out, env, args.set)
            i0, i1 = grey(a), grey(b)
            flows = [flow, guided(flow, i0, i1, **probe), dis.calc(i0.astype(np.uint8), i1.astype(np.uint8), None)]
            print("RubberWhale mean EPE px: " + ", ".join(
                f"{n} {np.linalg.norm(f - gt, axis=-1)[valid].mean():.4f}" for n, f in zip(names, flows)))
        else:
            print(f"RubberWhale: {RW} not found, skipped")
        data = os.path.join(tmp, "synth")
        subprocess.run([EXE, "synth", "--out", data, "--sequences", "1", "--frames", str(args.frames),
                        "--seed", str(args.seed), "--width", str(width), "--height", str(height), "--gt-flow"],
                       check=True, capture_output=True, env=env)
        poses = np.loadtxt(os.path.join(data, "poses", "00.txt")).reshape(-1, 3, 4)
        speed = np.linalg.norm(np.diff(poses[:, :, 3], axis=0), axis=1) * 10.0  # 10 Hz
        errors = collections.defaultdict(list)
        for f in range(0, len(speed), args.every):
            a, b = (os.path.join(data, "sequences", "00", "image_2", f"{k:06d}.png") for k in (f, f + 1))
            gt = read_flo(os.path.join(data, "flow", "00", f"{f:06d}.flo"))
            valid = (np.abs(gt) < 1e9).all(-1)
            flow = deepavo_flow(a, b, out, env, args.set)
            i0, i1 = grey(a), grey(b)
            flows = [flow, guided(flow, i0, i1, **probe), dis.calc(i0.astype(np.uint8), i1.astype(np.uint8), None)]
            bucket = min(int(speed[f] // 5), 3)
            for n, fl in zip(names, flows):
                e = np.linalg.norm(fl - gt, axis=-1)[valid].mean()
                errors[(n, bucket)].append(e)
                errors[(n, None)].append(e)
    print(f"synthetic driving {args.size}, seed {args.seed}, every {args.every}th pair: mean EPE px / ratio to DIS MEDIUM")
    labels = {0: "0-5", 1: "5-10", 2: "10-15", 3: ">= 15", None: "all"}
    print("setting | " + " | ".join(f"{labels[k]} m/s ({len(errors[(names[0], k)])})" if k is not None else "all"
                                    for k in labels if errors[(names[0], k)]))
    for n in names:
        cells = [f"{np.mean(errors[(n, k)]):.3f} / {np.mean(errors[(n, k)]) / np.mean(errors[(names[2], k)]):.3f}"
                 for k in labels if errors[(n, k)]]
        print(f"{n} | " + " | ".join(cells))


if __name__ == "__main__":
    main()

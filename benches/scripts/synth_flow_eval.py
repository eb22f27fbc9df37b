"""Accuracy of the weight-free flow on synthetic driving against the exact ground truth,
per speed bucket: mean end-point error and the share of pixels above 3 px.

Renders one sequence with `deepavo synth --gt-flow` (614x186 by default, the shipped
model's input size; `--size 1226x370` for KITTI's), runs `deepavo flow` on every
`--every`-th pair with each setting below, and prints one table row per (setting, speed
bucket). Only numpy is needed; with OpenCV installed (`pip install opencv-python-headless`,
a benchmark-only dependency) the same pairs also go through OpenCV's DIS optical flow
(presets MEDIUM and FAST) for comparison, and the last column is the ratio of each mean
EPE to DIS MEDIUM's in the same bucket.
    python3 benches/scripts/synth_flow_eval.py [--frames 400] [--every 10] [--seed 9100] [--size 614x186]
        [--settings dis (default),tvl1 odometry] [--setting 'NAME=FLAGS' ...] [--by-motion]
        [--speeds LO-HI] [--opencv-without-propagation] [--by-region] [--maps DIR]
`--by-motion` adds a second table: the pixels grouped by the length of their true motion,
each group's share of the pixels and each setting's mean EPE there and its part of the
mean EPE over all pixels (where the error is). `--speeds 5-15` keeps only the pairs driven
at 5 to 15 m/s (both tables). `--opencv-without-propagation` adds DIS MEDIUM with its spatial
propagation turned off (`setUseSpatialPropagation(False)`), to see what the propagation does.
`--by-region` adds a table of the pixels by the kind of place they are in: on a motion
boundary (a known pixel within 2 px of one whose true flow differs from its own by more than
1 px plus a tenth of its length, or of an unknown one: occluded or gone out of the frame),
else textureless (frame 0's grey varies by less than 4 levels, standard deviation over 9x9),
else the rest. `--maps DIR` writes one PNG a pair: frame 0, the true motion's length (0-60
px, jet), each setting's end-point error (0-8 px, jet), stacked; the pair's mean EPEs are
printed as they are written. Both read the frames with OpenCV.
Run from the repository root after `cargo build --release`.
"""

import argparse
import collections
import json
import os
import subprocess
import tempfile

import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
EXE = os.path.join(ROOT, "target", "release", "deepavo")

# The CLI flags of each setting: `deepavo flow`'s default (dense inverse search) and the
# two TV-L1 presets.
SETTINGS = {
    "dis (default)": [],
    "tvl1 odometry": ["--method", "tvl1", "--preset", "odometry"],
    "tvl1 accurate": ["--method", "tvl1", "--preset", "accurate"],
}


def read_flo(path):
    b = open(path, "rb").read()
    w, h = np.frombuffer(b[4:12], np.int32)
    return np.frombuffer(b[12:], np.float32).reshape(h, w, 2)


REGIONS = ["motion boundary", "textureless", "the rest"]


def read_grey(cv2, path):
    """Frame 0 as grey levels 0-255 (the PNG's RGB averaged with Rec. 601 weights)."""
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise SystemExit(f"{path}: could not be read")
    return img[..., ::-1].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)


def window_reduce(x, radius, op, fill):
    """op (np.maximum or np.minimum) of x over the (2 radius + 1)^2 square around each pixel."""
    h, w = x.shape
    padded = np.pad(x, radius, constant_values=fill)
    out = np.full_like(x, fill)
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            out = op(out, padded[dy:dy + h, dx:dx + w])
    return out


def box_mean(x, radius):
    """Mean of x over the (2 radius + 1)^2 square around each pixel, edges replicated."""
    k = 2 * radius + 1
    c = np.pad(x, radius, mode="edge").cumsum(0).cumsum(1)
    c = np.pad(c, ((1, 0), (1, 0)))
    return (c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]) / (k * k)


def regions(gt, valid, grey):
    """Each pixel's index into REGIONS (see the module's docstring for the rules)."""
    boundary = window_reduce((~valid).astype(np.float32), 2, np.maximum, 0.0) > 0
    flow = np.where(valid[..., None], gt, 0)
    tolerance = 1.0 + 0.1 * np.linalg.norm(flow, axis=-1)
    for c in range(2):
        hi = window_reduce(np.where(valid, flow[..., c], -np.inf), 2, np.maximum, -np.inf)
        lo = window_reduce(np.where(valid, flow[..., c], np.inf), 2, np.minimum, np.inf)
        boundary |= (np.maximum(hi - flow[..., c], flow[..., c] - lo) > tolerance)
    grey = grey.astype(np.float64)
    spread = np.sqrt(np.maximum(box_mean(grey * grey, 4) - box_mean(grey, 4) ** 2, 0))
    return np.where(boundary, 0, np.where(spread < 4, 1, 2))


def write_map(cv2, path, panels):
    """The panels stacked top to bottom: frame 0 in grey, the rest (0-1) in jet."""
    rows = [cv2.cvtColor(np.clip(panels[0], 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)]
    rows += [cv2.applyColorMap((255 * p).astype(np.uint8), cv2.COLORMAP_JET) for p in panels[1:]]
    if not cv2.imwrite(path, np.vstack(rows)):
        raise SystemExit(f"{path}: could not be written")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--seed", type=int, default=9100)
    ap.add_argument("--size", default="614x186", help="frame size WxH")
    ap.add_argument("--settings", default=",".join(SETTINGS), help="comma-separated subset of: " + ", ".join(SETTINGS))
    ap.add_argument("--setting", action="append", default=[], metavar="NAME=FLAGS",
                    help="one more row: `deepavo flow` with these flags, e.g. 'stride 2=--set patch_stride=2'")
    ap.add_argument("--by-motion", action="store_true",
                    help="also tabulate the error by the length of the true motion")
    ap.add_argument("--speeds", metavar="LO-HI", help="only the pairs driven at LO to HI m/s, e.g. 5-15")
    ap.add_argument("--opencv-without-propagation", action="store_true",
                    help="also OpenCV DIS MEDIUM without its spatial propagation")
    ap.add_argument("--by-region", action="store_true",
                    help="also tabulate the error on motion boundaries, textureless places and the rest")
    ap.add_argument("--maps", metavar="DIR", help="write an error map (PNG) of every pair into DIR")
    args = ap.parse_args()
    speed_range = (0.0, np.inf)
    if args.speeds:
        try:
            speed_range = tuple(float(v) for v in args.speeds.split("-"))
            assert len(speed_range) == 2 and speed_range[0] < speed_range[1]
        except (ValueError, AssertionError):
            ap.error(f"--speeds '{args.speeds}': expected LO-HI in m/s with LO < HI, e.g. 5-15")
    for extra in args.setting:
        name, _, flags = extra.partition("=")
        SETTINGS[name] = flags.split()
        args.settings += "," + name
    width, height = (int(v) for v in args.size.split("x"))
    names = args.settings.split(",")
    opencv = {}
    try:
        import cv2
        opencv = {"OpenCV DIS MEDIUM": cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM),
                  "OpenCV DIS FAST": cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_FAST)}
        if args.opencv_without_propagation:
            plain = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
            plain.setUseSpatialPropagation(False)
            opencv["OpenCV DIS MEDIUM, no propagation"] = plain
        names += list(opencv)
    except ImportError:
        cv2 = None
    if (args.maps or args.by_region) and cv2 is None:
        ap.error("--by-region and --maps read and write PNGs with OpenCV: pip install opencv-python-headless")
    if args.maps:
        os.makedirs(args.maps, exist_ok=True)
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "synth")
        subprocess.run([EXE, "synth", "--out", data, "--sequences", "1", "--frames", str(args.frames),
                        "--seed", str(args.seed), "--width", str(width), "--height", str(height), "--gt-flow"],
                       check=True, capture_output=True, env=env)
        version = json.load(open(os.path.join(data, "meta.json")))["version"]
        poses = np.loadtxt(os.path.join(data, "poses", "00.txt")).reshape(-1, 3, 4)
        speed = np.linalg.norm(np.diff(poses[:, :, 3], axis=0), axis=1) * 10.0  # 10 Hz
        rows = collections.defaultdict(list)
        # Per (setting, motion group): summed error, over every pair's mean (each pair
        # weighs as in the mean EPE); and each group's summed share of the pixels.
        motion_groups = [0, 2, 5, 10, 20, 30, 60, np.inf]
        by_motion = collections.defaultdict(float)
        shares = collections.defaultdict(float)
        by_region = collections.defaultdict(float)
        region_shares = collections.defaultdict(float)
        pairs = 0
        out = os.path.join(tmp, "est.flo")
        for f in range(0, len(speed), args.every):
            if not speed_range[0] <= speed[f] < speed_range[1]:
                continue
            a = os.path.join(data, "sequences", "00", "image_2", f"{f:06d}.png")
            b = os.path.join(data, "sequences", "00", "image_2", f"{f + 1:06d}.png")
            gt = read_flo(os.path.join(data, "flow", "00", f"{f:06d}.flo"))
            valid = (np.abs(gt) < 1e9).all(-1)
            length = np.linalg.norm(np.where(valid[..., None], gt, 0), axis=-1)
            group = np.digitize(length, motion_groups[1:-1])
            pairs += 1
            for g in range(len(motion_groups) - 1):
                shares[g] += ((group == g) & valid).sum() / valid.sum()
            if args.by_region or args.maps:
                frame0 = read_grey(cv2, a)
                region = regions(gt, valid, frame0)
                for r in range(len(REGIONS)):
                    region_shares[r] += ((region == r) & valid).sum() / valid.sum()
                panels = [frame0, np.clip(length / 60, 0, 1)]
            for name in names:
                if name in SETTINGS:
                    run = subprocess.run([EXE, "flow", a, b, "--out", out, *SETTINGS[name]],
                                         capture_output=True, text=True, env=env)
                    if run.returncode != 0:
                        raise SystemExit(f"setting {name!r} on {a}: deepavo flow failed: {run.stderr.strip()}")
                    est = read_flo(out)
                else:
                    grey = [cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2GRAY) for p in (a, b)]
                    est = opencv[name].calc(grey[0], grey[1], None)
                full = np.linalg.norm(est - gt, axis=-1)
                err = full[valid]
                rows[(name, min(int(speed[f] // 5), 4))].append((err.mean(), (err > 3).mean()))
                for g in range(len(motion_groups) - 1):
                    by_motion[(name, g)] += full[(group == g) & valid].sum() / valid.sum()
                if args.by_region or args.maps:
                    for r in range(len(REGIONS)):
                        by_region[(name, r)] += full[(region == r) & valid].sum() / valid.sum()
                    panels.append(np.where(valid, np.clip(full / 8, 0, 1), 0))
            if args.maps:
                write_map(cv2, os.path.join(args.maps, f"pair_{f:06d}.png"), panels)
                epes = ", ".join(f"{n} {rows[(n, min(int(speed[f] // 5), 4))][-1][0]:.2f}" for n in names)
                print(f"pair {f:06d} ({speed[f]:.1f} m/s): {epes} px")
    print(f"synthetic driving {width}x{height}, seed {args.seed}, generator version {version}, "
          f"every {args.every}th pair" + (f", driven at {args.speeds} m/s" if args.speeds else ""))
    print("setting | speed m/s | pairs | mean EPE px | > 3 px % | EPE / DIS MEDIUM")
    peer = "OpenCV DIS MEDIUM"

    def mean_epe(name, bucket):
        v = [r for (n, b), rs in rows.items() if n == name and bucket in (None, b) for r in rs]
        return np.array(v)

    for name in names:
        for bucket in list(range(5)) + [None]:
            v = mean_epe(name, bucket)
            if not len(v):
                continue
            if bucket is None:
                label = "all"
            else:
                lo = 5 * bucket
                label = f"{lo}-{lo + 5}" if bucket < 4 else f">= {lo}"
            ref = mean_epe(peer, bucket) if peer in names else np.zeros((0, 2))
            ratio = f"{v[:, 0].mean() / ref[:, 0].mean():.2f}" if len(ref) else "-"
            print(f"{name} | {label} | {len(v)} | {v[:, 0].mean():.2f} | {100 * v[:, 1].mean():.1f} | {ratio}")
    if args.by_motion:
        print()
        print("true motion px | share of pixels % | " + " | ".join(f"{n}: EPE there / part of the mean EPE" for n in names))
        for g in range(len(motion_groups) - 1):
            lo, hi = motion_groups[g], motion_groups[g + 1]
            label = f"{lo}-{hi}" if np.isfinite(hi) else f">= {lo}"
            share = shares[g] / pairs
            cells = [f"{by_motion[(n, g)] / pairs / share:.2f} / {by_motion[(n, g)] / pairs:.3f}" if share else "-"
                     for n in names]
            print(f"{label} | {100 * share:.1f} | " + " | ".join(cells))
    if args.by_region:
        print()
        print("region | share of pixels % | " + " | ".join(f"{n}: EPE there / part of the mean EPE" for n in names))
        for r, label in enumerate(REGIONS):
            share = region_shares[r] / pairs
            cells = [f"{by_region[(n, r)] / pairs / share:.2f} / {by_region[(n, r)] / pairs:.3f}" if share else "-"
                     for n in names]
            print(f"{label} | {100 * share:.1f} | " + " | ".join(cells))


if __name__ == "__main__":
    main()

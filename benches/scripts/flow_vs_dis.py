"""Side-by-side flow benchmark: deepavo's weight-free flows (`deepavo flow --backend B`: the
default dense inverse search, the same without its full-resolution Lucas-Kanade step (`--set
lk_steps=0`) and the TV-L1 presets) vs OpenCV's DIS optical flow (presets MEDIUM and FAST, and Farneback) on the same
machine in one run. Accuracy on Middlebury RubberWhale (frame10 -> frame11, unknown pixels
excluded) and the per-frame time (the flow time `deepavo flow` reports, without file I/O)
on the RubberWhale pair and on synthetic driving pairs at 614x186 and 1226x370 (KITTI's
size, rendered by `deepavo synth`; the accurate TV-L1 preset is left out at the driving
sizes unless `--accurate-at-driving-sizes`). deepavo's time is what `deepavo flow --repeat
RUNS` reports: the median of RUNS repeats after a first, untimed one (both frames' pyramids
and the pair's flow each time), as OpenCV's is the median of RUNS calls after a first. The
methods take turns in `--rounds` rounds and each row is the median of its rounds' medians,
so a change in the machine's speed during the run hits every row alike.

OpenCV is a benchmark-only dependency (never a dependency of the project):
    pip install opencv-python-headless
    python3 benches/scripts/flow_vs_dis.py [--runs 10] [--rounds 3] [--backend cpu|gpu] [--setting 'NAME=FLAGS' ...]
Run from the repository root after `cargo build --release`.
"""

import argparse
import collections
import os
import re
import statistics
import subprocess
import tempfile
import time

import cv2
import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
EXE = os.path.join(ROOT, "target", "release", "deepavo")
RW = os.path.join(ROOT, "..", "shared", "data", "middlebury", "RubberWhale")


def read_flo(path):
    b = open(path, "rb").read()
    w, h = np.frombuffer(b[4:12], np.int32)
    return np.frombuffer(b[12:], np.float32).reshape(h, w, 2)


def epe(est, gt):
    valid = (np.abs(gt) < 1e9).all(-1)
    return float(np.linalg.norm(est - gt, axis=-1)[valid].mean())


def deepavo_flow(a, b, out, runs, extra=()):
    """Runs `deepavo flow --repeat RUNS` and returns (flow, the median ms it reports, the device)."""
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    res = subprocess.run([EXE, "flow", a, b, "--out", out, "--repeat", str(runs), *extra],
                         capture_output=True, text=True, check=True, env=env)
    ms = float(re.search(r"\(([\d.]+) ms on", res.stdout).group(1))
    return read_flo(out), ms, re.search(r"ms on (.*?)(, median|\))", res.stdout).group(1)


def timed(fn, runs):
    """fn's result and the median ms of `runs` calls after a first, untimed one."""
    out = fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t) * 1e3)
    return out, statistics.median(times)


def in_rounds(methods, rounds):
    """Runs each (name, fn) in turn, `rounds` times; fn returns (result, ms). Returns
    {name: (the first result, the median of the rounds' ms)}."""
    results, times = {}, collections.defaultdict(list)
    for _ in range(rounds):
        for name, fn in methods:
            out, ms = fn()
            results.setdefault(name, out)
            times[name].append(ms)
    return {name: (results[name], statistics.median(times[name])) for name, _ in methods}


# deepavo settings: the default flow, the same without its Lucas-Kanade step and the two
# TV-L1 presets.
SETTINGS = [("deepavo dis (default)", ()),
            ("deepavo dis lk_steps=0", ("--set", "lk_steps=0")),
            ("deepavo tvl1 (accurate)", ("--method", "tvl1", "--preset", "accurate")),
            ("deepavo tvl1 (odometry)", ("--method", "tvl1", "--preset", "odometry"))]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=10, help="timed runs per round and method")
    ap.add_argument("--rounds", type=int, default=3, help="rounds the methods take turns in")
    ap.add_argument("--accurate-at-driving-sizes", action="store_true")
    ap.add_argument("--backend", choices=["cpu", "gpu"], default="cpu")
    ap.add_argument("--setting", action="append", default=[], metavar="NAME=FLAGS",
                    help="one more row: `deepavo flow` with these flags, e.g. 'stride 2=--set patch_stride=2'")
    args = ap.parse_args()
    for extra in args.setting:
        name, _, flags = extra.partition("=")
        SETTINGS.append((f"deepavo {name}", tuple(flags.split())))
    backend = ("--backend", args.backend)
    tmp = tempfile.mkdtemp()
    a, b = os.path.join(RW, "frame10.png"), os.path.join(RW, "frame11.png")
    gt = read_flo(os.path.join(RW, "flow10.flo"))
    ga = cv2.cvtColor(cv2.imread(a), cv2.COLOR_BGR2GRAY)
    gb = cv2.cvtColor(cv2.imread(b), cv2.COLOR_BGR2GRAY)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    dis_fast = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
    out = os.path.join(tmp, "f.flo")
    device = "?"

    def methods(a, b, ga, gb, driving):
        rows = [("OpenCV DIS MEDIUM", lambda: timed(lambda: dis.calc(ga, gb, None), args.runs)),
                ("OpenCV DIS FAST", lambda: timed(lambda: dis_fast.calc(ga, gb, None), args.runs))]
        if not driving:
            rows.append(("OpenCV Farneback", lambda: timed(
                lambda: cv2.calcOpticalFlowFarneback(ga, gb, None, 0.5, 5, 15, 5, 7, 1.5, 0), args.runs)))
        for name, extra in SETTINGS:
            if driving and "accurate" in name and not args.accurate_at_driving_sizes:
                continue

            def run(extra=extra):
                nonlocal device
                flow, ms, device = deepavo_flow(a, b, out, args.runs, extra + backend)
                return flow, ms
            rows.append((name, run))
        return rows

    ga = cv2.cvtColor(cv2.imread(a), cv2.COLOR_BGR2GRAY)
    gb = cv2.cvtColor(cv2.imread(b), cv2.COLOR_BGR2GRAY)
    res = in_rounds(methods(a, b, ga, gb, False), args.rounds)
    dis_ms = res["OpenCV DIS MEDIUM"][1]
    print(f"RubberWhale 584x388, median of {args.rounds} rounds of {args.runs} runs; deepavo on {device}, "
          "OpenCV on the CPU")
    print(f"{'method':<40} {'EPE px':>8} {'ms/frame':>10} {'ms / DIS ms':>12}")
    for name, (flow, ms) in res.items():
        print(f"{name:<40} {epe(flow, gt):>8.4f} {ms:>10.1f} {ms / dis_ms:>12.2f}")

    # Speed on synthetic driving pairs at the shipped model's size and at KITTI's.
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    for width, height in ((614, 186), (1226, 370)):
        data = os.path.join(tmp, f"driving_{width}")
        subprocess.run([EXE, "synth", "--out", data, "--sequences", "1", "--frames", "2", "--seed", "4242",
                        "--width", str(width), "--height", str(height)], check=True, capture_output=True, env=env)
        a, b = (os.path.join(data, "sequences", "00", "image_2", f"{i:06d}.png") for i in (0, 1))
        ga = cv2.cvtColor(cv2.imread(a), cv2.COLOR_BGR2GRAY)
        gb = cv2.cvtColor(cv2.imread(b), cv2.COLOR_BGR2GRAY)
        res = in_rounds(methods(a, b, ga, gb, True), args.rounds)
        dis_ms = res["OpenCV DIS MEDIUM"][1]
        print(f"\nsynthetic driving pair {width}x{height}, median of {args.rounds} rounds of {args.runs} runs; "
              f"deepavo on {device}, OpenCV on the CPU")
        print(f"{'method':<40} {'ms/frame':>10} {'ms / DIS ms':>12}")
        for name, (_, ms) in res.items():
            print(f"{name:<40} {ms:>10.1f} {ms / dis_ms:>12.2f}")

if __name__ == "__main__":
    main()

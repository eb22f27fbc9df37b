"""The full CPU pipeline against its peers in one run: `deepavo bench --backend cpu --only
flow,pipeline` (the default flow and the whole frame: grey, pyramid, flow, pose network)
against OpenCV's DIS MEDIUM on a synthetic driving pair plus ONNX Runtime's pose network
(the shipped model as an ONNX graph, built and checked by `pose_vs_ort.py`'s code), on the
same two cores, medians. deepavo's entries run on `deepavo bench`'s two generated frames,
OpenCV on a pair rendered by `deepavo synth` (seed 4242) of the same size. The three take
turns in `--rounds` rounds (ONNX Runtime, OpenCV, deepavo, each `--runs` runs a round) and
each figure is the median of its rounds' medians, so a change in the machine's speed
during the run hits every row alike.

Benchmark-only dependencies (never dependencies of the project):
    pip install opencv-python-headless onnx onnxruntime
    python3 benches/scripts/pipeline_vs_peers.py [--size 614x186] [--runs 30] [--rounds 3]
Run from the repository root after `cargo build --release`, on a quiet machine.
"""

import argparse
import importlib.util
import os
import statistics
import subprocess
import tempfile
import time

import cv2

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("pose_vs_ort", os.path.join(HERE, "pose_vs_ort.py"))
pose_vs_ort = importlib.util.module_from_spec(spec)
spec.loader.exec_module(pose_vs_ort)
EXE, SHIPPED = pose_vs_ort.EXE, pose_vs_ort.SHIPPED
from pose_file import read_safetensors, smooth_flow  # noqa: E402 (beside this script, as pose_vs_ort's import)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="614x186", help="WxH; the shipped model's size unless --weights")
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3, help="the peers and deepavo take turns this many times")
    ap.add_argument("--weights", default=SHIPPED)
    args = ap.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    tensors, meta = read_safetensors(args.weights)
    if (int(meta["input_width"]), int(meta["input_height"])) != (width, height):
        raise SystemExit(f"{args.weights} takes {meta['input_width']}x{meta['input_height']}, not {args.size}")
    model, h, w = pose_vs_ort.build_onnx(tensors, meta)
    sess = pose_vs_ort.session(model)
    flow = smooth_flow(h, w)

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
        subprocess.run([EXE, "synth", "--out", tmp, "--sequences", "1", "--frames", "2", "--seed", "4242",
                        "--width", str(width), "--height", str(height)], check=True, capture_output=True, env=env)
        grey = [cv2.cvtColor(cv2.imread(os.path.join(tmp, "sequences", "00", "image_2", f"{i:06d}.png")),
                             cv2.COLOR_BGR2GRAY) for i in (0, 1)]
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    for _ in range(3):
        dis.calc(grey[0], grey[1], None)

    def time_dis():
        times = []
        for _ in range(args.runs):
            t = time.perf_counter()
            dis.calc(grey[0], grey[1], None)
            times.append((time.perf_counter() - t) * 1e3)
        return statistics.median(times)

    rounds = []
    for _ in range(max(1, args.rounds)):
        ort_ms = pose_vs_ort.time_ort(sess, {"flow": flow[None]}, args.runs)
        dis_ms = time_dis()
        report = pose_vs_ort.bench(["--backend", "cpu", "--weights", args.weights, "--only", "flow,pipeline,tvl1",
                                    "--frames", str(args.runs), "--slow-frames", "1"])
        entries = {t["name"]: t["wall_ms_p50"] for t in report["timings"]}
        entries["default flow"] = next(t["wall_ms_p50"] for t in report["timings"] if t["default"])
        rounds.append((ort_ms, dis_ms, entries))
    ort_ms = statistics.median(r[0] for r in rounds)
    dis_ms = statistics.median(r[1] for r in rounds)
    entries = {name: statistics.median(r[2][name] for r in rounds) for name in rounds[0][2]}
    flow_ms = entries.pop("default flow")
    pipeline_ms = entries["full pipeline (default flow + pose)"]
    peers = dis_ms + ort_ms
    print(f"{width}x{height}, medians of {len(rounds)} rounds of {args.runs} runs; deepavo on {report['adapter']}, OpenCV {cv2.__version__} and "
          f"ONNX Runtime {pose_vs_ort.ort.__version__} ({pose_vs_ort.THREADS} threads) on the same cores")
    print("| entry | deepavo ms | peer | peer ms | ratio |")
    print("|---|---|---|---|---|")
    print(f"| default flow (dis), pyramid of one frame + pair | {flow_ms:.2f} | OpenCV DIS MEDIUM | {dis_ms:.2f} | "
          f"{flow_ms / dis_ms:.2f}x |")
    for name, ms in entries.items():
        if name.startswith("tvl1"):
            print(f"| {name} | {ms:.2f} | OpenCV DIS MEDIUM | {dis_ms:.2f} | {ms / dis_ms:.2f}x |")
    print(f"| full pipeline (grey, pyramid, flow, pose) | {pipeline_ms:.2f} | DIS MEDIUM + ORT pose | {peers:.2f} | "
          f"{pipeline_ms / peers:.2f}x |")


if __name__ == "__main__":
    main()

"""The pose network against ONNX Runtime on the same cores, in one run.

1. Builds an ONNX graph from a deepavo-pose safetensors file (any attention variant, batch
   norm folded exactly as the engine's loader folds it) and checks that ONNX Runtime and the
   engine's CPU backend (`deepavo pose --backend cpu`) agree on a random smooth flow
   (1e-4 relative on each output).
2. Times ONNX Runtime (2 intra-op threads) and `deepavo bench --only pose` on the CPU backend
   and on the GPU adapter, one after the other, medians: at 614x186 with the shipped
   model and at 1226x370 with a random CBAM + batch-norm model (head 256-64).
3. A per-layer table: a one-Conv ONNX model against `deepavo bench --conv` (both backends)
   for the pose convs and the five costliest PWC-Net convs (1280x384 internal size).

ONNX Runtime is a benchmark-only dependency (never a dependency of the project):
    pip install onnx onnxruntime
    python3 benches/scripts/pose_vs_ort.py [--runs 50] [--skip-gpu] [--skip-layers]
Run from the repository root after `cargo build --release`, on a quiet machine.
"""

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from pose_file import fold_conv_bn, random_pose_file, read_safetensors, smooth_flow, write_flo

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
EXE = os.path.join(ROOT, "target", "release", "deepavo")
SHIPPED = os.path.join(ROOT, "weights", "deepavo-synth.safetensors")
THREADS = 2


# ---------------------------------------------------------------- the ONNX graph
def build_onnx(tensors, meta):
    h, w = int(meta["input_height"]), int(meta["input_width"])
    eps = float(meta.get("bn_eps", "1e-5"))
    nodes, inits = [], []
    counter = [0]

    def name(base):
        counter[0] += 1
        return f"{base}_{counter[0]}"

    def const(arr, base):
        n = name(base)
        inits.append(numpy_helper.from_array(np.asarray(arr), n))
        return n

    def op(kind, inputs, base, **attrs):
        out = name(base)
        nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def conv(x, prefix_conv, prefix_bn, k, s, p):
        wt, b = fold_conv_bn(tensors, prefix_conv, prefix_bn, eps)
        return op("Conv", [x, const(wt, "w"), const(b, "b")], "conv", kernel_shape=[k, k], strides=[s, s], pads=[p] * 4)

    def pool(x, k, s, p):
        return op("AveragePool", [x], "pool", kernel_shape=[k, k], strides=[s, s], pads=[p] * 4, count_include_pad=1)

    def gemm(x, prefix):
        return op("Gemm", [x, const(tensors[f"{prefix}.weight"], "w"), const(tensors[f"{prefix}.bias"], "b")], "fc", transB=1)

    def attend(x, prefix, c):
        if f"{prefix}.channel.fc1.weight" in tensors:
            descriptors = []
            for reduce in ("ReduceMean", "ReduceMax"):
                d = op("Flatten", [op(reduce, [x], "r", axes=[2, 3], keepdims=1)], "flat", axis=1)
                descriptors.append(gemm(op("Relu", [gemm(d, f"{prefix}.channel.fc1")], "relu"), f"{prefix}.channel.fc2"))
            g = op("Sigmoid", [op("Add", descriptors, "add")], "sig")
            g = op("Reshape", [g, const(np.array([1, c, 1, 1], np.int64), "shape")], "reshape")
            x = op("Mul", [x, g], "mul")
        if f"{prefix}.spatial.conv.weight" in tensors:
            m = op("ReduceMean", [x], "r", axes=[1], keepdims=1)
            mx = op("ReduceMax", [x], "r", axes=[1], keepdims=1)
            cat = op("Concat", [m, mx], "cat", axis=1)
            g = op("Sigmoid", [conv(cat, f"{prefix}.spatial.conv", f"{prefix}.spatial.bn", 7, 1, 3)], "sig")
            x = op("Mul", [x, g], "mul")
        return x

    h2, w2 = h // 2, w // 2
    quads = [(0, h2, 0, w2), (0, h2, w2, w), (h2, h, 0, w2), (h2, h, w2, w)]
    flats = []
    for q, (r0, r1, c0, c1) in enumerate(quads):
        starts, ends = const(np.array([r0, c0], np.int64), "st"), const(np.array([r1, c1], np.int64), "en")
        x = op("Slice", ["flow", starts, ends, const(np.array([2, 3], np.int64), "ax")], "slice")
        x = pool(x, 4, 4, 2)
        x = op("Relu", [conv(x, f"branch{q}.conv1", f"branch{q}.bn1", 9, 2, 4)], "relu")
        fe1 = pool(attend(x, f"branch{q}.att1", 64), 4, 4, 2)
        y = op("Relu", [conv(fe1, f"branch{q}.conv2", f"branch{q}.bn2", 3, 2, 1)], "relu")
        fe2 = pool(attend(y, f"branch{q}.att2", 20), 2, 2, 1)
        flats += [op("Flatten", [fe1], "flat", axis=1), op("Flatten", [fe2], "flat", axis=1)]
    x = op("Concat", flats, "features", axis=1)
    layers = sorted(int(k[len("head.fc") :].split(".")[0]) for k in tensors if k.startswith("head.fc") and k.endswith(".weight"))
    for i in layers:
        x = gemm(x, f"head.fc{i}")
        if i != layers[-1]:
            x = op("Relu", [x], "relu")
    nodes.append(helper.make_node("Identity", [x], ["pose"]))
    graph = helper.make_graph(
        nodes,
        "deepavo_pose",
        [helper.make_tensor_value_info("flow", TensorProto.FLOAT, [1, 2, h, w])],
        [helper.make_tensor_value_info("pose", TensorProto.FLOAT, [1, 2])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    return model, h, w


def session(model):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = THREADS
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])


def time_ort(sess, feed, runs):
    for _ in range(5):
        sess.run(None, feed)
    ms = []
    for _ in range(runs):
        t = time.perf_counter()
        sess.run(None, feed)
        ms.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ms)


def bench(args_list):
    out = subprocess.run([EXE, "bench", "--json", *args_list], check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def check_and_time(path, label, runs, skip_gpu, tmp):
    tensors, meta = read_safetensors(path)
    model, h, w = build_onnx(tensors, meta)
    sess = session(model)
    flow = smooth_flow(h, w)
    flo = os.path.join(tmp, "check.flo")
    write_flo(flo, flow)
    engine = json.loads(
        subprocess.run([EXE, "pose", "--weights", path, "--flow", flo, "--json", "--backend", "cpu"], check=True, capture_output=True, text=True).stdout
    )
    got = np.array([engine["delta_p_m"], engine["delta_phi_rad"]])
    want = sess.run(None, {"flow": flow[None]})[0][0].astype(np.float64)
    rel = np.abs(got - want) / np.maximum(np.abs(want), 1e-6)
    ok = bool((rel <= 1e-4).all())
    print(f"{label}: ONNX Runtime {want} vs deepavo CPU {got}: max rel diff {rel.max():.2e} ({'agree' if ok else 'DISAGREE'} at 1e-4)")
    if not ok:
        raise SystemExit(1)
    row = {"model": label, "size": f"{w}x{h}", "ort_ms": time_ort(sess, {"flow": flow[None]}, runs)}
    for backend in ["cpu"] + ([] if skip_gpu else ["gpu"]):
        rep = bench(["--backend", backend, "--weights", path, "--only", "pose", "--frames", str(runs)])
        t = rep["timings"][0]
        row[f"{backend}_ms"] = t["wall_ms_p50"]
        row[f"{backend}_dispatches"] = t["dispatches"]
        row[f"{backend}_adapter"] = rep["adapter"]
    return row


def conv_row(label, ic, h, w, oc, k, s, p, d, runs, skip_gpu):
    x = np.random.default_rng(1).uniform(-1, 1, (1, ic, h, w)).astype(np.float32)
    wt = np.random.default_rng(2).uniform(-0.1, 0.1, (oc, ic, k, k)).astype(np.float32)
    b = np.zeros(oc, np.float32)
    node = helper.make_node("Conv", ["x", "w", "b"], ["c"], kernel_shape=[k, k], strides=[s, s], pads=[p] * 4, dilations=[d, d])
    leaky = helper.make_node("LeakyRelu", ["c"], ["y"], alpha=0.1)
    oh, ow = (h + 2 * p - d * (k - 1) - 1) // s + 1, (w + 2 * p - d * (k - 1) - 1) // s + 1
    graph = helper.make_graph(
        [node, leaky],
        "conv",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, ic, h, w])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, oc, oh, ow])],
        [numpy_helper.from_array(wt, "w"), numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    flops = 2 * oc * oh * ow * ic * k * k
    ort_ms = time_ort(session(model), {"x": x}, runs)
    spec = f"{ic},{h},{w},{oc},{k},{s},{p},{d}"
    row = {"layer": label, "spec": spec, "gflop": flops / 1e9, "ort_gflops": flops / (ort_ms * 1e6)}
    for backend in ["cpu"] + ([] if skip_gpu else ["gpu"]):
        n = runs if backend == "cpu" or flops < 1e9 else 1
        t = bench(["--backend", backend, "--conv", spec, "--frames", str(n)])["timings"][0]
        ms = t["gpu_ms"] if t.get("gpu_ms") else t["wall_ms_p50"]
        row[f"{backend}_gflops"] = flops / (ms * 1e6)
    return row


# The pose convs at 1226x370, and the five costliest PWC-Net convs at its 1280x384
# internal size (level 2 = 96x320; weights_format/pwcnet.md gives the channel counts).
LAYERS = [
    ("pose conv1 9x9/2 (1226x370)", 2, 47, 154, 64, 9, 2, 4, 1),
    ("pose conv2 3x3/2 (1226x370)", 64, 7, 20, 20, 3, 2, 1, 1),
    ("pwc refiner conv1 565->128", 565, 96, 320, 128, 3, 1, 1, 1),
    ("pwc dec2 conv3 373->96", 373, 96, 320, 96, 3, 1, 1, 1),
    ("pwc dec2 conv2 245->128", 245, 96, 320, 128, 3, 1, 1, 1),
    ("pwc dec2 conv4 469->64", 469, 96, 320, 64, 3, 1, 1, 1),
    ("pwc dec2 conv5 533->32", 533, 96, 320, 32, 3, 1, 1, 1),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--skip-gpu", action="store_true", help="time only the CPU backend")
    ap.add_argument("--skip-layers", action="store_true", help="leave out the per-layer table")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rnd = os.path.join(tmp, "random_cbam_bn_1226x370.safetensors")
        random_pose_file(rnd, 370, 1226)
        rows = [
            check_and_time(SHIPPED, "shipped (cbam)", args.runs, args.skip_gpu, tmp),
            check_and_time(rnd, "random cbam + bn", args.runs, args.skip_gpu, tmp),
        ]
    print(f"\nONNX Runtime {ort.__version__}, {THREADS} threads; deepavo `bench --only pose`; medians of {args.runs} frames")
    print("| model | size | ORT ms | deepavo CPU ms | ratio | deepavo GPU ms | ratio | GPU dispatches |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        gpu = f"{r['gpu_ms']:.2f} | {r['gpu_ms'] / r['ort_ms']:.1f}x | {r['gpu_dispatches']}" if "gpu_ms" in r else "- | - | -"
        print(f"| {r['model']} | {r['size']} | {r['ort_ms']:.2f} | {r['cpu_ms']:.2f} | {r['cpu_ms'] / r['ort_ms']:.2f}x | {gpu} |")
    if "gpu_adapter" in rows[0]:
        print(f"GPU adapter: {rows[0]['gpu_adapter']}")
    if args.skip_layers:
        return
    print("\n| layer | IC,H,W,OC,K,S,P,D | GFLOP | ORT GFLOP/s | deepavo CPU GFLOP/s | CPU/ORT | deepavo GPU GFLOP/s | GPU/ORT |")
    print("|---|---|---|---|---|---|---|---|")
    for spec in LAYERS:
        r = conv_row(*spec, runs=max(3, args.runs // 10), skip_gpu=args.skip_gpu)
        gpu = f"{r['gpu_gflops']:.1f} | {r['gpu_gflops'] / r['ort_gflops']:.0%}" if "gpu_gflops" in r else "- | -"
        print(
            f"| {r['layer']} | {r['spec']} | {r['gflop']:.2f} | {r['ort_gflops']:.1f} | {r['cpu_gflops']:.1f} | "
            f"{r['cpu_gflops'] / r['ort_gflops']:.0%} | {gpu} |",
            flush=True,
        )


if __name__ == "__main__":
    main()

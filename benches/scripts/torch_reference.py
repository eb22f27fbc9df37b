"""The pose network in PyTorch eager mode: the peer of the GPU check.

1. Builds the pose network of a deepavo-pose safetensors file as PyTorch modules (any
   attention variant, batch norm folded as the engine's loader folds it) and checks it
   against the engine's CPU backend (`deepavo pose --backend cpu`) on a smooth test flow,
   1e-4 relative on each output (TF32 off, so both compute in float32).
2. Times it on `--device` (CUDA when there is one), eager, one frame at a time as the
   engine runs it: the flow already on the device, the two outputs read back, medians; and
   `deepavo bench --only pose` on `--backend` in the same run, for the ratio. At 614x186
   with the shipped model and at 1226x370 with a random CBAM + batch-norm model (head
   256-64), as `pose_vs_ort.py` does on the CPU. On CUDA a second column times PyTorch's
   default precision (TF32 convolutions, float32 matrix products) and prints how far its
   outputs are from the float32 ones.

PyTorch is a benchmark-only dependency (never a dependency of the project, and not in CI):
    pip install torch numpy
    python3 benches/scripts/torch_reference.py [--runs 50] [--device auto|cuda|cpu]
        [--backend gpu|cpu] [--threads 2] [--bin target/release/deepavo] [--json OUT.json]
`--threads` sets PyTorch's CPU threads and the engine's (RAYON_NUM_THREADS), so a CPU
comparison runs both on the same cores.
Run from the repository root after `cargo build --release`, on a quiet machine.
`benches/gpu_check.sh` runs it where PyTorch is installed.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

try:
    import numpy as np
    import torch
    import torch.nn.functional as F
except ImportError as missing:
    sys.exit(f"torch_reference.py: cannot import {missing.name or 'a module'} ({missing}); "
             "pip install torch numpy (benchmark-only dependencies)")

from pose_file import fold_conv_bn, random_pose_file, read_safetensors, smooth_flow, write_flo

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SHIPPED = os.path.join(ROOT, "weights", "deepavo-synth.safetensors")


class Attention(torch.nn.Module):
    """CBAM's channel then spatial attention, either part absent when the file has none."""

    def __init__(self, tensors, prefix, eps):
        super().__init__()
        t = lambda k: torch.from_numpy(np.ascontiguousarray(tensors[k]))  # noqa: E731
        self.channel = f"{prefix}.channel.fc1.weight" in tensors
        if self.channel:
            for k in ("fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias"):
                self.register_buffer(k.replace(".", "_"), t(f"{prefix}.channel.{k}"))
        self.spatial = f"{prefix}.spatial.conv.weight" in tensors
        if self.spatial:
            w, b = fold_conv_bn(tensors, f"{prefix}.spatial.conv", f"{prefix}.spatial.bn", eps)
            self.register_buffer("spatial_w", torch.from_numpy(w))
            self.register_buffer("spatial_b", torch.from_numpy(b))

    def forward(self, x):
        if self.channel:
            mlp = lambda d: F.linear(F.relu(F.linear(d, self.fc1_weight, self.fc1_bias)), self.fc2_weight, self.fc2_bias)  # noqa: E731
            gate = torch.sigmoid(mlp(x.mean(dim=(2, 3))) + mlp(x.amax(dim=(2, 3))))
            x = x * gate[:, :, None, None]
        if self.spatial:
            pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
            x = x * torch.sigmoid(F.conv2d(pooled, self.spatial_w, self.spatial_b, padding=3))
        return x


class PoseNet(torch.nn.Module):
    """DeepAVO's four-quadrant pose network (`../shared/reference/deepavo.md`), the layers of
    `pose_vs_ort.py`'s ONNX graph: per quadrant a 4x4 average pool, conv 9x9/2 + ReLU, attention,
    pool 4x4, conv 3x3/2 + ReLU, attention, pool 2x2; the pooled features of both stages of
    all quadrants concatenated into the fully connected head."""

    def __init__(self, tensors, meta):
        super().__init__()
        self.h, self.w = int(meta["input_height"]), int(meta["input_width"])
        eps = float(meta.get("bn_eps", "1e-5"))
        for q in range(4):
            for i in (1, 2):
                w, b = fold_conv_bn(tensors, f"branch{q}.conv{i}", f"branch{q}.bn{i}", eps)
                self.register_buffer(f"conv{q}{i}_w", torch.from_numpy(w))
                self.register_buffer(f"conv{q}{i}_b", torch.from_numpy(b))
                setattr(self, f"att{q}{i}", Attention(tensors, f"branch{q}.att{i}", eps))
        self.layers = sorted(
            int(k[len("head.fc") :].split(".")[0]) for k in tensors if k.startswith("head.fc") and k.endswith(".weight")
        )
        for i in self.layers:
            self.register_buffer(f"fc{i}_w", torch.from_numpy(np.ascontiguousarray(tensors[f"head.fc{i}.weight"])))
            self.register_buffer(f"fc{i}_b", torch.from_numpy(np.ascontiguousarray(tensors[f"head.fc{i}.bias"])))

    def forward(self, flow):
        h2, w2 = self.h // 2, self.w // 2
        quads = [flow[:, :, :h2, :w2], flow[:, :, :h2, w2:], flow[:, :, h2:, :w2], flow[:, :, h2:, w2:]]
        flats = []
        for q, x in enumerate(quads):
            # The engine's pools (and ONNX's count_include_pad=1): the padding counts.
            x = F.avg_pool2d(x, 4, 4, 2, ceil_mode=False, count_include_pad=True)
            x = F.relu(F.conv2d(x, getattr(self, f"conv{q}1_w"), getattr(self, f"conv{q}1_b"), stride=2, padding=4))
            fe1 = F.avg_pool2d(getattr(self, f"att{q}1")(x), 4, 4, 2, ceil_mode=False, count_include_pad=True)
            y = F.relu(F.conv2d(fe1, getattr(self, f"conv{q}2_w"), getattr(self, f"conv{q}2_b"), stride=2, padding=1))
            fe2 = F.avg_pool2d(getattr(self, f"att{q}2")(y), 2, 2, 1, ceil_mode=False, count_include_pad=True)
            flats += [fe1.flatten(1), fe2.flatten(1)]
        x = torch.cat(flats, dim=1)
        for i in self.layers:
            x = F.linear(x, getattr(self, f"fc{i}_w"), getattr(self, f"fc{i}_b"))
            if i != self.layers[-1]:
                x = F.relu(x)
        return x


def set_precision(convs_tf32, matmul_tf32):
    torch.backends.cudnn.allow_tf32 = convs_tf32
    torch.backends.cuda.matmul.allow_tf32 = matmul_tf32


def time_torch(net, flow, runs):
    """Median ms of one frame: the forward pass and the two outputs read back (which waits
    for the device)."""
    with torch.inference_mode():
        for _ in range(10):
            net(flow).cpu()
        ms = []
        for _ in range(runs):
            t = time.perf_counter()
            net(flow).cpu()
            ms.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ms)


def engine(args, env):
    """stdout of `deepavo ARGS`; its error message on failure."""
    run = subprocess.run(args, capture_output=True, text=True, env=env)
    if run.returncode != 0:
        sys.exit(f"torch_reference.py: `{' '.join(args)}` failed ({run.returncode}):\n{run.stderr.strip()}")
    return run.stdout


def engine_pose(exe, path, flo, env):
    out = json.loads(engine([exe, "pose", "--weights", path, "--flow", flo, "--json", "--backend", "cpu"], env))
    return np.array([out["delta_p_m"], out["delta_phi_rad"]])


def engine_bench(exe, path, backend, runs, env):
    rep = json.loads(engine([exe, "bench", "--json", "--backend", backend, "--weights", path, "--only", "pose",
                             "--frames", str(runs)], env))
    t = rep["timings"][0]
    return t["wall_ms_p50"], t.get("gpu_ms"), rep["adapter"]


def relative(got, want):
    """Each output's difference relative to its size (outputs below 1e-2 count as 1e-2, so a
    near-zero angle does not ask for more than float32 gives)."""
    return np.abs(got - want) / np.maximum(np.abs(want), 1e-2)


def check_and_time(exe, path, label, device, backend, runs, tmp, env):
    tensors, meta = read_safetensors(path)
    net = PoseNet(tensors, meta).to(device).eval()
    flow = smooth_flow(net.h, net.w)
    flo = os.path.join(tmp, "check.flo")
    write_flo(flo, flow)
    x = torch.from_numpy(flow[None]).to(device)
    default_precision = (torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32)
    set_precision(False, False)
    with torch.inference_mode():
        want = net(x)[0].double().cpu().numpy()
    got = engine_pose(exe, path, flo, env)
    rel = relative(got, want)
    ok = bool((rel <= 1e-4).all())
    print(f"{label}: PyTorch ({device.type}, float32) {want} vs deepavo CPU {got}: max rel diff {rel.max():.2e} "
          f"({'agree' if ok else 'DISAGREE'} at 1e-4)", flush=True)
    if not ok:
        sys.exit(1)
    row = {"model": label, "size": f"{net.w}x{net.h}", "torch_ms": time_torch(net, x, runs)}
    if device.type == "cuda":
        set_precision(*default_precision)
        with torch.inference_mode():
            fast = net(x)[0].double().cpu().numpy()
        row["torch_default_precision_rel_diff"] = float(relative(fast, want).max())
        print(f"{label}: PyTorch's default precision (TF32 convolutions) {fast}: max rel diff "
              f"{row['torch_default_precision_rel_diff']:.2e} from float32", flush=True)
        row["torch_tf32_ms"] = time_torch(net, x, runs)
    set_precision(*default_precision)
    row["deepavo_ms"], row["deepavo_gpu_ms"], row["adapter"] = engine_bench(exe, path, backend, runs, env)
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50, help="timed frames per entry")
    ap.add_argument("--device", choices=["auto", "cuda", "cpu"], default="auto",
                    help="where PyTorch runs (auto: CUDA when there is one)")
    ap.add_argument("--backend", choices=["gpu", "cpu"], default="gpu", help="deepavo's backend for the timings")
    ap.add_argument("--threads", type=int, default=2,
                    help="PyTorch's CPU threads, and the engine's when given (RAYON_NUM_THREADS)")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "deepavo"), help="the deepavo binary")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    if args.threads < 1:
        ap.error("--threads must be at least 1")
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    if any(a == "--threads" or a.startswith("--threads=") for a in sys.argv[1:]):
        env["RAYON_NUM_THREADS"] = str(args.threads)
    if not os.access(args.bin, os.X_OK):
        sys.exit(f"torch_reference.py: no executable deepavo binary at {args.bin} (cargo build --release first)")
    if args.device == "cuda" and not torch.cuda.is_available():
        sys.exit("torch_reference.py: --device cuda, but PyTorch sees no CUDA device")
    device = torch.device("cuda" if args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available()) else "cpu")
    torch.set_num_threads(args.threads)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    with tempfile.TemporaryDirectory() as tmp:
        rnd = os.path.join(tmp, "random_cbam_bn_1226x370.safetensors")
        random_pose_file(rnd, 370, 1226)
        rows = [check_and_time(args.bin, SHIPPED, "shipped (cbam)", device, args.backend, args.runs, tmp, env),
                check_and_time(args.bin, rnd, "random cbam + bn", device, args.backend, args.runs, tmp, env)]
    print(f"\nPyTorch {torch.__version__} eager on {name}; deepavo `bench --only pose --backend {args.backend}` "
          f"on {rows[0]['adapter']}; medians of {args.runs} frames")
    tf32 = "torch_tf32_ms" in rows[0]
    print("| model | size | PyTorch ms | " + ("PyTorch default precision (TF32) ms | " if tf32 else "")
          + "deepavo ms | deepavo GPU ms | deepavo / PyTorch |")
    print("|---|---|---|" + ("---|" if tf32 else "") + "---|---|---|")
    for r in rows:
        gpu = f"{r['deepavo_gpu_ms']:.3f}" if r["deepavo_gpu_ms"] is not None else "-"
        cells = [r["model"], r["size"], f"{r['torch_ms']:.3f}"] + ([f"{r['torch_tf32_ms']:.3f}"] if tf32 else [])
        cells += [f"{r['deepavo_ms']:.3f}", gpu, f"{r['deepavo_ms'] / r['torch_ms']:.2f}x"]
        print("| " + " | ".join(cells) + " |")
    if args.json:
        with open(args.json, "w") as f:
            tf32_env = {k: os.environ[k] for k in ("NVIDIA_TF32_OVERRIDE", "TORCH_ALLOW_TF32_CUBLAS_OVERRIDE")
                        if k in os.environ}
            json.dump({"torch": torch.__version__, "device": name, "backend": args.backend, "runs": args.runs,
                       "threads": args.threads, "tf32_environment": tf32_env, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()

"""A deepavo-pose safetensors file for the benchmark scripts (numpy only): reading and
writing it, a random CBAM + batch-norm model of any size (its head's width from
`weights_format/export_pose.py`'s feature length), the batch-norm folding of the
engine's loader, a smooth test flow and its .flo file. Used by `pose_vs_ort.py`,
`pipeline_vs_peers.py` and `torch_reference.py`.
"""

import json
import os
import struct
import sys

import numpy as np

# The feature length of an input size: the one definition, beside the pose file's writer.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "weights_format"))
from export_pose import feature_length  # noqa: E402


# ---------------------------------------------------------------- safetensors in and out
def read_safetensors(path):
    raw = open(path, "rb").read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    data = raw[8 + n :]
    tensors = {}
    for name, t in header.items():
        a, b = t["data_offsets"]
        buf = data[a:b]
        if t["dtype"] == "F32":
            arr = np.frombuffer(buf, np.float32)
        elif t["dtype"] == "F16":
            arr = np.frombuffer(buf, np.float16).astype(np.float32)
        elif t["dtype"] == "BF16":
            arr = (np.frombuffer(buf, np.uint16).astype(np.uint32) << 16).view(np.float32)
        else:
            raise SystemExit(f"{path}: tensor {name} has dtype {t['dtype']}")
        tensors[name] = arr.reshape(t["shape"]).astype(np.float32)
    return tensors, meta


def write_safetensors(path, tensors, meta):
    header, blobs, offset = {"__metadata__": meta}, [], 0
    for name, arr in tensors.items():
        b = np.ascontiguousarray(arr, np.float32).tobytes()
        header[name] = {"dtype": "F32", "shape": list(arr.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def write_flo(path, flow):  # flow: 2 x H x W
    _, h, w = flow.shape
    with open(path, "wb") as f:
        f.write(b"PIEH" + struct.pack("<ii", w, h) + np.ascontiguousarray(flow.transpose(1, 2, 0), np.float32).tobytes())


def random_pose_file(path, h, w, hidden=(256, 64), seed=7):
    """A random CBAM model with batch norm everywhere (the paper's r = 16)."""
    rng = np.random.default_rng(seed)
    t = {}

    def u(shape, fan_in):
        a = np.sqrt(3.0 / fan_in)
        return rng.uniform(-a, a, shape).astype(np.float32)

    def bn(prefix, c):
        t[f"{prefix}.weight"] = rng.uniform(0.5, 1.5, c).astype(np.float32)
        t[f"{prefix}.bias"] = rng.uniform(-0.1, 0.1, c).astype(np.float32)
        t[f"{prefix}.running_mean"] = rng.uniform(-0.1, 0.1, c).astype(np.float32)
        t[f"{prefix}.running_var"] = rng.uniform(0.5, 1.5, c).astype(np.float32)

    for q in range(4):
        for i, (c, cin, k, r) in enumerate([(64, 2, 9, 4), (20, 64, 3, 1)], start=1):
            p = f"branch{q}"
            t[f"{p}.conv{i}.weight"] = u((c, cin, k, k), cin * k * k)
            t[f"{p}.conv{i}.bias"] = u((c,), cin * k * k)
            bn(f"{p}.bn{i}", c)
            t[f"{p}.att{i}.channel.fc1.weight"] = u((r, c), c)
            t[f"{p}.att{i}.channel.fc1.bias"] = u((r,), c)
            t[f"{p}.att{i}.channel.fc2.weight"] = u((c, r), r)
            t[f"{p}.att{i}.channel.fc2.bias"] = u((c,), r)
            t[f"{p}.att{i}.spatial.conv.weight"] = u((1, 2, 7, 7), 98)
            t[f"{p}.att{i}.spatial.conv.bias"] = u((1,), 98)
            bn(f"{p}.att{i}.spatial.bn", 1)
    widths = [feature_length(h, w), *hidden, 2]
    for i in range(len(widths) - 1):
        t[f"head.fc{i}.weight"] = u((widths[i + 1], widths[i]), widths[i])
        t[f"head.fc{i}.bias"] = u((widths[i + 1],), widths[i])
    meta = {
        "format": "deepavo-pose",
        "format_version": "1",
        "input_height": str(h),
        "input_width": str(w),
        "attention": "cbam",
        "output": "planar",
    }
    write_safetensors(path, t, meta)


# ---------------------------------------------------------------- batch norm, test flow
def fold_conv_bn(tensors, prefix_conv, prefix_bn, eps):
    """A conv's weight and bias with the batch norm after it folded in, as the engine's
    loader folds it (here in float64, the engine in float32: within 1e-7); the conv alone
    where the file has no such batch norm."""
    wt = tensors[f"{prefix_conv}.weight"].astype(np.float64)
    b = tensors.get(f"{prefix_conv}.bias", np.zeros(wt.shape[0])).astype(np.float64)
    if f"{prefix_bn}.weight" in tensors:
        s = tensors[f"{prefix_bn}.weight"] / np.sqrt(tensors[f"{prefix_bn}.running_var"].astype(np.float64) + eps)
        wt = wt * s[:, None, None, None]
        b = (b - tensors[f"{prefix_bn}.running_mean"]) * s + tensors[f"{prefix_bn}.bias"]
    return wt.astype(np.float32), b.astype(np.float32)


def smooth_flow(h, w, seed=3):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    u = 3.0 * np.sin(x / 37.0 + rng.uniform(0, 6)) + (x - w / 2) * 0.02 + rng.normal(0, 0.2, (h, w))
    v = 2.0 * np.cos(y / 23.0 + rng.uniform(0, 6)) + (y - h / 2) * 0.01 + rng.normal(0, 0.2, (h, w))
    return np.stack([u, v]).astype(np.float32)

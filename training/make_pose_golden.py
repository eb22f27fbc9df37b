"""Writes the cross-implementation golden files of the pose network into tests/data/:
a small CBAM model with batch-norm tensors (f16 storage), a driving-like flow, and the
output of the independent numpy reference (float64). Run from the repository root:

    python3 training/make_pose_golden.py
"""

import json
import os
import sys

import numpy as np
from safetensors.numpy import save_file

sys.path.insert(0, os.path.dirname(__file__))
from deepavo_train.reference_numpy import forward, write_flo  # noqa: E402

H, W = 64, 128
OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "data")


def main():
    rng = np.random.default_rng(20261213)

    def u(shape, fan_in, gain=np.sqrt(6.0)):
        return rng.uniform(-1, 1, shape) * gain / np.sqrt(fan_in)

    t = {}
    for q in range(4):
        for s, (o, i, k, r) in enumerate([(64, 2, 9, 4), (20, 64, 3, 1)], start=1):
            t[f"branch{q}.conv{s}.weight"] = u((o, i, k, k), i * k * k)
            t[f"branch{q}.conv{s}.bias"] = rng.uniform(-0.05, 0.05, o)
            t[f"branch{q}.bn{s}.weight"] = rng.uniform(0.5, 1.5, o)
            t[f"branch{q}.bn{s}.bias"] = rng.uniform(-0.2, 0.2, o)
            t[f"branch{q}.bn{s}.running_mean"] = rng.uniform(-0.5, 0.5, o)
            t[f"branch{q}.bn{s}.running_var"] = rng.uniform(0.5, 2.0, o)
            a = f"branch{q}.att{s}"
            t[f"{a}.channel.fc1.weight"] = u((r, o), o)
            t[f"{a}.channel.fc1.bias"] = rng.uniform(-0.05, 0.05, r)
            t[f"{a}.channel.fc2.weight"] = u((o, r), r)
            t[f"{a}.channel.fc2.bias"] = rng.uniform(-0.05, 0.05, o)
            t[f"{a}.spatial.conv.weight"] = u((1, 2, 7, 7), 98)
            t[f"{a}.spatial.bn.weight"] = rng.uniform(0.5, 1.5, 1)
            t[f"{a}.spatial.bn.bias"] = rng.uniform(-0.2, 0.2, 1)
            t[f"{a}.spatial.bn.running_mean"] = rng.uniform(-0.5, 0.5, 1)
            t[f"{a}.spatial.bn.running_var"] = rng.uniform(0.5, 2.0, 1)
    features = 4 * (64 * 2 * 3 + 20 * 1 * 2)  # 64x128 input: 1696
    t["head.fc0.weight"] = u((24, features), features)
    t["head.fc0.bias"] = rng.uniform(-0.05, 0.05, 24)
    t["head.fc1.weight"] = u((2, 24), 24, gain=1.0)
    t["head.fc1.bias"] = rng.uniform(-0.05, 0.05, 2)
    # Stored as f16: the reference computes from exactly the stored values.
    t = {k: v.astype(np.float16) for k, v in t.items()}
    meta = {
        "format": "deepavo-pose",
        "format_version": "1",
        "input_height": str(H),
        "input_width": str(W),
        "attention": "cbam",
        "output": "planar",
        "bn_eps": "1e-5",
        "provenance": "training/make_pose_golden.py (random weights)",
    }
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    flow = np.stack([(xs - 0.47 * W) * 0.06 + 2.0 + 0.3 * np.sin(ys / 3.0), (ys - 0.55 * H) * 0.06 + 0.2 * np.cos(xs / 5.0)])
    flow = flow.astype(np.float32)
    dp, dphi = forward({k: v.astype(np.float64) for k, v in t.items()}, meta, flow.astype(np.float64))
    os.makedirs(OUT, exist_ok=True)
    save_file(t, os.path.join(OUT, "pose_golden_cbam.safetensors"), metadata=meta)
    write_flo(os.path.join(OUT, "pose_golden_flow.flo"), flow)
    with open(os.path.join(OUT, "pose_golden_expected.json"), "w") as f:
        json.dump({"delta_p_m": dp, "delta_phi_rad": dphi, "generator": "training/make_pose_golden.py"}, f, indent=2)
        f.write("\n")
    print(f"delta_p = {dp:.9g}, delta_phi = {dphi:.9g}")


if __name__ == "__main__":
    main()

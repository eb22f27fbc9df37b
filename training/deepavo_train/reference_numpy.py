"""An independent numpy implementation of the DeepAVO pose network, written from
`weights_format/README.md` (not from the Rust code). It reads the tensors of a pose file
*unfolded* (batch norm applied as a layer), computes in float64, and serves as the
cross-implementation oracle for the Rust CPU and GPU paths (tests/pose_golden.rs)."""

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

QUADRANTS = ("tl", "tr", "bl", "br")


def _windows(x, k, stride, pad):
    """(C, H, W) -> (C, H', W', k, k) zero-padded windows at the given stride."""
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad)))
    return sliding_window_view(xp, (k, k), axis=(1, 2))[:, ::stride, ::stride]


def conv2d(x, w, b, stride, pad):
    k = w.shape[-1]
    out = np.einsum("chwij,ocij->ohw", _windows(x, k, stride, pad), w)
    return out + (b[:, None, None] if b is not None else 0.0)


def avg_pool(x, k, stride, pad):
    """Divisor k*k: zero padding counts (PyTorch count_include_pad=True)."""
    return _windows(x, k, stride, pad).sum(axis=(-1, -2)) / (k * k)


def batch_norm(x, t, prefix, eps):
    if prefix + ".weight" not in t:
        return x
    g, b = t[prefix + ".weight"], t[prefix + ".bias"]
    m, v = t[prefix + ".running_mean"], t[prefix + ".running_var"]
    return (x - m[:, None, None]) / np.sqrt(v[:, None, None] + eps) * g[:, None, None] + b[:, None, None]


def sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def channel_gate(x, t, prefix):
    def mlp(v):
        h = np.maximum(t[prefix + ".fc1.weight"] @ v + t[prefix + ".fc1.bias"], 0.0)
        return t[prefix + ".fc2.weight"] @ h + t[prefix + ".fc2.bias"]

    g = sigmoid(mlp(x.mean(axis=(1, 2))) + mlp(x.max(axis=(1, 2))))
    return x * g[:, None, None]


def spatial_gate(x, t, prefix, eps):
    pooled = np.stack([x.mean(axis=0), x.max(axis=0)])  # [mean, max]
    z = conv2d(pooled, t[prefix + ".conv.weight"], t.get(prefix + ".conv.bias"), 1, 3)
    z = batch_norm(z, t, prefix + ".bn", eps)
    return x * sigmoid(z)


def quadrants(flow):
    h2, w2 = flow.shape[1] // 2, flow.shape[2] // 2
    return [flow[:, :h2, :w2], flow[:, :h2, w2:], flow[:, h2:, :w2], flow[:, h2:, w2:]]


def forward(tensors, metadata, flow):
    """tensors: name -> float array; metadata: the file's __metadata__; flow: (2, H, W).
    Returns (delta_p, delta_phi) as float64."""
    t = {k: np.asarray(v, dtype=np.float64) for k, v in tensors.items()}
    attention = metadata["attention"]
    eps = float(metadata.get("bn_eps", 1e-5))
    assert flow.shape == (2, int(metadata["input_height"]), int(metadata["input_width"]))
    features = []
    for q, quad in enumerate(quadrants(np.asarray(flow, dtype=np.float64))):
        x = avg_pool(quad, 4, 4, 2)
        for stage, (k, s, p, pk, ps, pp) in enumerate([(9, 2, 4, 4, 4, 2), (3, 2, 1, 2, 2, 1)], start=1):
            pre = f"branch{q}"
            x = conv2d(x, t[f"{pre}.conv{stage}.weight"], t.get(f"{pre}.conv{stage}.bias"), s, p)
            x = np.maximum(batch_norm(x, t, f"{pre}.bn{stage}", eps), 0.0)
            if attention in ("cbam", "se"):
                x = channel_gate(x, t, f"{pre}.att{stage}.channel")
            if attention == "cbam":
                x = spatial_gate(x, t, f"{pre}.att{stage}.spatial", eps)
            x = avg_pool(x, pk, ps, pp)
            features.append(x.reshape(-1))  # Vec in (C, H, W) order
    v = np.concatenate(features)
    layers = sorted(int(k.split(".")[1][2:]) for k in t if k.startswith("head.fc") and k.endswith(".weight"))
    for i in layers:
        v = t[f"head.fc{i}.weight"] @ v + t[f"head.fc{i}.bias"]
        if i != layers[-1]:
            v = np.maximum(v, 0.0)
    return float(v[0]), float(v[1])


def write_flo(path, flow):
    """Middlebury .flo: 'PIEH', width, height, interleaved (u, v) float32."""
    _, h, w = flow.shape
    with open(path, "wb") as f:
        f.write(np.float32(202021.25).tobytes())
        f.write(np.int32(w).tobytes())
        f.write(np.int32(h).tobytes())
        f.write(np.ascontiguousarray(flow.transpose(1, 2, 0), dtype="<f4").tobytes())

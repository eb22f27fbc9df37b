"""The DeepAVO pose network in JAX, exactly as weights_format/README.md defines it, taking
the GAP-pooled quadrants the engine exports (`deepavo features`). Parameters use the file's
tensor names, so export is a rename-free write (see export.py)."""

import numpy as np

import jax
import jax.numpy as jnp
from jax import lax

C1, C2 = 64, 20


def pool_out(n, k, s, p):
    return (n + 2 * p - k) // s + 1


def geometry(height, width):
    """Per quadrant (gap_h, gap_w, fe1 (c, h, w), fe2 (c, h, w)), offsets in the pooled vector."""
    out, offset = [], 0
    for rows in (height // 2, height - height // 2):
        for cols in (width // 2, width - width // 2):
            gh, gw = pool_out(rows, 4, 4, 2), pool_out(cols, 4, 4, 2)
            h1, w1 = pool_out(gh, 9, 2, 4), pool_out(gw, 9, 2, 4)
            p1 = (pool_out(h1, 4, 4, 2), pool_out(w1, 4, 4, 2))
            h2, w2 = pool_out(p1[0], 3, 2, 1), pool_out(p1[1], 3, 2, 1)
            p2 = (pool_out(h2, 2, 2, 1), pool_out(w2, 2, 2, 1))
            out.append({"gap": (gh, gw), "offset": offset, "fe1": (C1,) + p1, "fe2": (C2,) + p2})
            offset += 2 * gh * gw
    # Branch order TL, TR, BL, BR = the order above (rows outer, cols inner).
    return out


def feature_length(height, width):
    return sum(int(np.prod(g["fe1"]) + np.prod(g["fe2"])) for g in geometry(height, width))


def glorot(key, shape, fan_in, fan_out):
    limit = np.sqrt(6.0 / (fan_in + fan_out))
    return jax.random.uniform(key, shape, jnp.float32, -limit, limit)


def init_params(key, height, width, attention="cbam", hidden=(256, 64)):
    """Xavier (Glorot uniform) weights, zero biases, identity batch norm."""
    params, state = {}, {}
    keys = iter(jax.random.split(key, 64))
    for q in range(4):
        for s, (o, i, k) in enumerate([(C1, 2, 9), (C2, C1, 3)], start=1):
            p = f"branch{q}"
            params[f"{p}.conv{s}.weight"] = glorot(next(keys), (o, i, k, k), i * k * k, o * k * k)
            params[f"{p}.conv{s}.bias"] = jnp.zeros(o)
            params[f"{p}.bn{s}.weight"] = jnp.ones(o)
            params[f"{p}.bn{s}.bias"] = jnp.zeros(o)
            state[f"{p}.bn{s}.running_mean"] = jnp.zeros(o)
            state[f"{p}.bn{s}.running_var"] = jnp.ones(o)
            r = max(1, o // 16)
            a = f"{p}.att{s}"
            if attention in ("cbam", "se"):
                params[f"{a}.channel.fc1.weight"] = glorot(next(keys), (r, o), o, r)
                params[f"{a}.channel.fc1.bias"] = jnp.zeros(r)
                params[f"{a}.channel.fc2.weight"] = glorot(next(keys), (o, r), r, o)
                params[f"{a}.channel.fc2.bias"] = jnp.zeros(o)
            if attention == "cbam":
                params[f"{a}.spatial.conv.weight"] = glorot(next(keys), (1, 2, 7, 7), 98, 49)
                params[f"{a}.spatial.conv.bias"] = jnp.zeros(1)
    sizes = [feature_length(height, width), *hidden, 2]
    for i in range(len(sizes) - 1):
        params[f"head.fc{i}.weight"] = glorot(next(keys), (sizes[i + 1], sizes[i]), sizes[i], sizes[i + 1])
        params[f"head.fc{i}.bias"] = jnp.zeros(sizes[i + 1])
    return params, state


def conv(x, w, b, stride, pad):
    y = lax.conv_general_dilated(x, w, (stride, stride), [(pad, pad), (pad, pad)],
                                 dimension_numbers=("NCHW", "OIHW", "NCHW"))
    return y + b[None, :, None, None]


def avg_pool(x, k, s, p):
    """count_include_pad: zero padding counts in the k*k divisor."""
    y = lax.reduce_window(x, 0.0, lax.add, (1, 1, k, k), (1, 1, s, s), [(0, 0), (0, 0), (p, p), (p, p)])
    return y / (k * k)


def channel_gate(x, params, a):
    def mlp(v):
        h = jax.nn.relu(v @ params[f"{a}.fc1.weight"].T + params[f"{a}.fc1.bias"])
        return h @ params[f"{a}.fc2.weight"].T + params[f"{a}.fc2.bias"]

    g = jax.nn.sigmoid(mlp(x.mean(axis=(2, 3))) + mlp(x.max(axis=(2, 3))))
    return x * g[:, :, None, None]


def spatial_gate(x, params, a):
    pooled = jnp.stack([x.mean(axis=1), x.max(axis=1)], axis=1)  # [mean, max]
    z = conv(pooled, params[f"{a}.conv.weight"], params[f"{a}.conv.bias"], 1, 3)
    return x * jax.nn.sigmoid(z)


def batch_norm(x, params, state, prefix, train, momentum=0.1, eps=1e-5):
    """Training: batch statistics (and the updated running ones); eval: running statistics."""
    if train:
        mean = x.mean(axis=(0, 2, 3))
        var = x.var(axis=(0, 2, 3))
        n = x.shape[0] * x.shape[2] * x.shape[3]
        new = {
            f"{prefix}.running_mean": (1 - momentum) * state[f"{prefix}.running_mean"] + momentum * mean,
            f"{prefix}.running_var": (1 - momentum) * state[f"{prefix}.running_var"] + momentum * var * n / max(n - 1, 1),
        }
    else:
        mean, var, new = state[f"{prefix}.running_mean"], state[f"{prefix}.running_var"], {}
    y = (x - mean[None, :, None, None]) / jnp.sqrt(var[None, :, None, None] + eps)
    return y * params[f"{prefix}.weight"][None, :, None, None] + params[f"{prefix}.bias"][None, :, None, None], new


def forward(params, state, pooled, height, width, attention="cbam", train=False, dropout=0.0, key=None,
            batch_stats=None):
    """pooled: [B, gap_len] (the engine's quadrant layout). Returns ([B, 2], new bn state).
    batch_stats: batch norm on batch statistics (default: when training); False keeps the
    running statistics fixed while training."""
    h, new_state = trunk(params, state, pooled, height, width, attention, train if batch_stats is None else batch_stats)
    return head(params, h, train, dropout, key), new_state


def fe1_offsets(height, width):
    """Per quadrant, where its fe1 block starts in the trunk's feature vector (fe2 follows it)."""
    out, offset = [], 0
    for g in geometry(height, width):
        out.append(offset)
        offset += int(np.prod(g["fe1"]) + np.prod(g["fe2"]))
    return out


def head_layers(params):
    """Indices i of the head's head.fc{i} layers, in order."""
    return sorted(int(k[len("head.fc"):].split(".")[0]) for k in params if k.startswith("head.fc") and k.endswith("weight"))


def trunk(params, state, pooled, height, width, attention="cbam", train=False):
    """The four branches: [B, feature_length] (fe1, fe2 of TL, then of TR, BL, BR, each in
    (C, H, W) order) and the new bn state."""
    geo = geometry(height, width)
    feats, new_state = [], {}
    for q, g in enumerate(geo):
        gh, gw = g["gap"]
        x = pooled[:, g["offset"]:g["offset"] + 2 * gh * gw].reshape(-1, 2, gh, gw)
        for s, (stride, pad, pk, ps, pp) in enumerate([(2, 4, 4, 4, 2), (2, 1, 2, 2, 1)], start=1):
            p = f"branch{q}"
            x = conv(x, params[f"{p}.conv{s}.weight"], params[f"{p}.conv{s}.bias"], stride, pad)
            if f"{p}.bn{s}.weight" in params:
                x, upd = batch_norm(x, params, state, f"{p}.bn{s}", train)
                new_state.update(upd)
            x = jax.nn.relu(x)
            if attention in ("cbam", "se"):
                x = channel_gate(x, params, f"{p}.att{s}.channel")
            if attention == "cbam":
                x = spatial_gate(x, params, f"{p}.att{s}.spatial")
            x = avg_pool(x, pk, ps, pp)
            feats.append(x.reshape(x.shape[0], -1))  # (C, H, W) order
    return jnp.concatenate(feats, axis=1), new_state


def head(params, h, train=False, dropout=0.0, key=None):
    layers = head_layers(params)
    for i in layers:
        h = h @ params[f"head.fc{i}.weight"].T + params[f"head.fc{i}.bias"]
        if i != layers[-1]:
            h = jax.nn.relu(h)
            if train and dropout > 0:
                key, sub = jax.random.split(key)
                keep = jax.random.bernoulli(sub, 1 - dropout, h.shape)
                h = jnp.where(keep, h / (1 - dropout), 0.0)
    return h

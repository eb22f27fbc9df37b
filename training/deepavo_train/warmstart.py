"""Least-squares warm start of the pose network (`train.py --warm-start linear`).

Trained from Xavier initialisation with the paper's recipe, the network reads the yaw of
gentle bends as almost straight, while a ridge regression on box-averaged flow gets them
(training/README.md, "The yaw is in the flow"). This puts that regression inside the network itself, in
the file format's own layers, so training starts from it:

- conv1 channels 0-3 of every branch are +u, -u, +v, -v averaged over the centre 3x3 taps,
  with identity batch norm. ReLU(z) - ReLU(-z) = z, so the pooled fe1 cells of a +/- pair
  carry the (normalised) mean flow of their region, and their sum the mean of |z|, the
  batch-normalised deviation from the channel mean. Their channel-attention gate
  is made constant (fc2 rows 0 with a large bias) and the spatial gate too (conv weights 0);
  the other 60 channels and all of conv2 keep their random initialisation.
- A ridge regression (one lambda per output, chosen on the validation split) from the fe1
  cells of these channels (4 x 40 per branch at 614x186) to the normalised targets.
- The head carries it through its ReLU layers in +/- pairs: an eighth of each hidden layer's
  units per output sign; the other units stay random, and the read-out ignores them (zero
  weights) until fine-tuning uses them.

The network's own forward then computes exactly the regression (checked here against it)."""

import numpy as np

import jax
import jax.numpy as jnp

from . import model

PAIRS = ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0))  # conv1 channels 0-3: (flow channel, sign)
CHANNEL_GATE_BIAS = 5.0  # sigmoid(2 x 5) = 0.99995 for the +/- channels
SPATIAL_GATE_BIAS = 3.0  # a constant spatial gate sigmoid(3) = 0.95 that still passes gradients
LAMBDAS = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)  # per pair, on standardised columns


def design_first_stage(params, attention):
    """Copy of `params` whose conv1 channels 0-3 are the +/- box filters of u and v."""
    p = {k: np.array(v, np.float32) for k, v in params.items()}
    for q in range(4):
        w, b = p[f"branch{q}.conv1.weight"], p[f"branch{q}.conv1.bias"]
        k = w.shape[-1] // 2
        w[:len(PAIRS)] = 0.0
        b[:len(PAIRS)] = 0.0
        for c, (src, sign) in enumerate(PAIRS):
            w[c, src, k - 1:k + 2, k - 1:k + 2] = sign / 9.0
        if f"branch{q}.bn1.weight" in p:
            p[f"branch{q}.bn1.weight"][:len(PAIRS)] = 1.0
            p[f"branch{q}.bn1.bias"][:len(PAIRS)] = 0.0
        a = f"branch{q}.att1"
        if attention in ("cbam", "se"):
            p[f"{a}.channel.fc2.weight"][:len(PAIRS)] = 0.0
            p[f"{a}.channel.fc2.bias"][:len(PAIRS)] = CHANNEL_GATE_BIAS
        if attention == "cbam":
            p[f"{a}.spatial.conv.weight"][:] = 0.0
            p[f"{a}.spatial.conv.bias"][:] = SPATIAL_GATE_BIAS
    return {k: jnp.asarray(v) for k, v in p.items()}


def linear_columns(height, width):
    """Trunk feature columns of conv1 channels 0-3 (their fe1 cells), all quadrants."""
    cols = []
    for g, off1 in zip(model.geometry(height, width), model.fe1_offsets(height, width)):
        cols.extend(range(off1, off1 + len(PAIRS) * g["fe1"][1] * g["fe1"][2]))
    return np.array(cols)


def ridge(z, y, lam):
    """Ridge on standardised columns with an unpenalised intercept: (weights on raw z, intercept)."""
    mu, sd = z.mean(0), z.std(0) + 1e-9
    zs = (z - mu) / sd
    a = zs.T @ zs + lam * len(z) * np.eye(z.shape[1])
    beta = np.linalg.solve(a, zs.T @ (y - y.mean()))
    w = beta / sd
    return w, y.mean() - mu @ w


def fit(params, state, x_tr, yn_tr, x_va, yn_va, height, width, attention, input_scale, log=print):
    """The warm-started (params, state): `params` with the designed first stage and the
    regression in the head. yn_*: normalised targets; x_*: pooled flow (not yet scaled)."""
    params = design_first_stage(params, attention)
    refresh = jax.jit(lambda p, s, xb: {**s, **model.trunk(p, s, xb / input_scale, height, width, attention,
                                                            train=True)[1]})
    rng = np.random.default_rng(0)
    for _ in range(40):  # batch-norm statistics for the new first stage (0.9^40 = 1.5 % of the old remain)
        state = refresh(params, state, jnp.asarray(x_tr[rng.integers(0, len(x_tr), 256)]))
    cols = linear_columns(height, width)
    features = jax.jit(lambda p, s, xb: model.trunk(p, s, xb / input_scale, height, width, attention)[0])

    def cells(x):
        out = []
        for i in range(0, len(x), 512):
            f = np.asarray(features(params, state, jnp.asarray(x[i:i + 512])), np.float64)
            out.append(f[:, cols])
        return np.concatenate(out)

    z_tr, z_va = cells(x_tr), cells(x_va)
    weights, intercepts = [], []
    for o, name in enumerate(("delta_p", "delta_phi")):
        best = None
        for lam in LAMBDAS:
            w, c = ridge(z_tr, yn_tr[:, o], lam)
            mse = float(np.mean((z_va @ w + c - yn_va[:, o]) ** 2))
            if best is None or mse < best[0]:
                best = (mse, lam, w, c)
        log(f"warm start: {name} ridge lambda {best[1]:g}, validation rms {np.sqrt(best[0]):.4f} (normalised)")
        weights.append(best[2])
        intercepts.append(best[3])
    params = write_head(params, cols, np.stack(weights), np.array(intercepts))
    # The network's own forward must now be the regression.
    got, _ = model.forward(params, state, jnp.asarray(x_va[:256]) / input_scale, height, width, attention)
    want = z_va[:256] @ np.stack(weights).T + np.array(intercepts)
    got = np.asarray(got, np.float64)
    if not np.allclose(got, want, rtol=1e-3, atol=1e-3 * (np.abs(want).max() + 1e-6)):
        raise RuntimeError(f"warm start: the network's forward does not reproduce the regression (largest "
                           f"difference {np.abs(got - want).max():.3g} on targets up to {np.abs(want).max():.3g})")
    return params, state


def require_head(hidden):
    """The read-out needs hidden layers with room for 2 outputs x 2 signs x (width // 8) units."""
    if not hidden or min(hidden) < 8:
        raise SystemExit(f"error: --warm-start linear needs hidden layers of at least 8 units, got {list(hidden)}")


def write_head(params, cols, weights, intercepts):
    """Head layers carrying z_o = weights[o] . features[cols] + intercepts[o] in +/- pairs."""
    p = {k: np.array(v, np.float32) for k, v in params.items()}
    layers = model.head_layers(p)
    require_head([p[f"head.fc{i}.weight"].shape[0] for i in layers[:-1]])
    prev = None  # per output o: (plus units, minus units) of the previous layer
    for i in layers:
        w, b = p[f"head.fc{i}.weight"], p[f"head.fc{i}.bias"]
        if i == layers[-1]:
            w[:] = 0.0
            b[:] = 0.0
            for o, (plus, minus) in enumerate(prev):
                w[o, plus], w[o, minus] = 1.0 / len(plus), -1.0 / len(plus)
            break
        pairs = w.shape[0] // 8
        units = []
        for o in range(2):
            plus = np.arange(2 * o * pairs, (2 * o + 1) * pairs)
            minus = plus + pairs
            for sign, rows in ((1.0, plus), (-1.0, minus)):
                w[rows] = 0.0
                if prev is None:
                    w[np.ix_(rows, cols)] = sign * weights[o]
                    b[rows] = sign * intercepts[o]
                else:
                    pp, pm = prev[o]
                    w[np.ix_(rows, pp)] = sign / len(pp)
                    w[np.ix_(rows, pm)] = -sign / len(pp)
                    b[rows] = 0.0
            units.append((plus, minus))
        prev = units
    return {k: jnp.asarray(v) for k, v in p.items()}

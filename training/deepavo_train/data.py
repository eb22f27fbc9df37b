"""Training data: the `deepavo features` export of KITTI-layout sequences (pooled flow
quadrants and (delta_p, delta_phi) targets per frame pair)."""

import glob
import json
import os

import numpy as np


def load_sequences(folder, names=None):
    """Returns (pooled [N, gap] f32, targets [N, 2] f64, meta of the first sequence, names,
    pairs per sequence), the sequences concatenated in frame order."""
    metas = sorted(glob.glob(os.path.join(folder, "*.json")))
    if names:
        wanted = set(names)
        missing = sorted(wanted - {os.path.basename(m)[:-5] for m in metas})
        if missing:
            raise FileNotFoundError(f"{folder}: no exported sequence named {', '.join(missing)} (no XX.json)")
        metas = [m for m in metas if os.path.basename(m)[:-5] in wanted]
    if not metas:
        raise FileNotFoundError(f"no exported sequences (*.json) in {folder}" + (f" named {names}" if names else ""))
    xs, ys, used, first = [], [], [], None
    for m in metas:
        with open(m) as f:
            meta = json.load(f)
        stem = m[:-5]
        if not meta["has_targets"]:
            raise ValueError(f"{m}: the sequence has no ground truth poses, cannot train on it")
        if first is None:
            first = meta
        # The camera (fx,fy,cx,cy at the input size, from the sequence's calib.txt) is absent
        # from exports of sequences without one.
        for key in ("input_height", "input_width", "flow", "camera"):
            if meta.get(key) != first.get(key):
                raise ValueError(f"{m}: {key} = {meta.get(key)!r}, but {first.get(key)!r} in the other sequences")
        xs.append(np.load(stem + ".quadrants.npy"))
        ys.append(np.load(stem + ".targets.npy"))
        used.append(os.path.basename(stem))
    return np.concatenate(xs), np.concatenate(ys), first, used, [len(y) for y in ys]


def window_starts(lengths, k, step=1):
    """First indices of the windows of k consecutive pairs that lie inside one sequence
    (sequences concatenated in the order of `lengths`), every `step`-th start."""
    starts, offset = [], 0
    for n in lengths:
        starts.append(offset + np.arange(0, n - k + 1, step))
        offset += n
    return np.concatenate(starts) if starts else np.zeros(0, np.int64)


def mirror(pooled, targets, geo):
    """Approximate horizontal mirror in pooled space (TL<->TR, BL<->BR, columns reversed,
    u negated, delta_phi negated): flow augmentation for left/right balance."""
    out = np.empty_like(pooled)
    for q, p in ((0, 1), (1, 0), (2, 3), (3, 2)):
        src, dst = geo[q], geo[p]
        gh, gw = src["gap"]
        block = pooled[:, src["offset"]:src["offset"] + 2 * gh * gw].reshape(-1, 2, gh, gw)[:, :, :, ::-1].copy()
        block[:, 0] *= -1.0
        dh, dw = dst["gap"]
        if (dh, dw) != (gh, gw):  # odd sizes: crop or pad the mirrored grid
            fixed = np.zeros((block.shape[0], 2, dh, dw), block.dtype)
            fixed[:, :, :min(dh, gh), :min(dw, gw)] = block[:, :, :min(dh, gh), :min(dw, gw)]
            block = fixed
        out[:, dst["offset"]:dst["offset"] + 2 * dh * dw] = block.reshape(block.shape[0], -1)
    t = targets.copy()
    t[:, 1] *= -1.0
    return out, t

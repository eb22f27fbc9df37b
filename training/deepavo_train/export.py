"""Export trained JAX parameters as a deepavo-pose safetensors file, folding the training
normalisation into the first conv of every branch (input scale) and the last layer
(target mean and scale), so the engine applies no extra constants."""

import os
import sys

import jax.numpy as jnp
import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "weights_format"))
from export_pose import write_pose_file  # noqa: E402

from . import model  # noqa: E402


def _rescale(t, input_scale, target_mean, target_std, inverse=False):
    """Folds (or, inverse, unfolds) the normalisation in the float64 tensors `t`, in place."""
    std, mean = np.asarray(target_std, np.float64), np.asarray(target_mean, np.float64)
    last = model.head_layers(t)[-1]
    w, b = f"head.fc{last}.weight", f"head.fc{last}.bias"
    for q in range(4):
        c = f"branch{q}.conv1.weight"
        t[c] = t[c] * input_scale if inverse else t[c] / input_scale
    if inverse:
        t[w], t[b] = t[w] / std[:, None], (t[b] - mean) / std
    else:
        t[w], t[b] = t[w] * std[:, None], t[b] * std + mean
    return t


def fold_normalisation(params, state, input_scale, target_mean, target_std):
    """The network was trained on pooled/input_scale and predicts (y - mean)/std."""
    t = {k: np.asarray(v, dtype=np.float64) for k, v in {**params, **state}.items()}
    return _rescale(t, input_scale, target_mean, target_std)


def unfold_normalisation(path, params, state, input_scale, target_mean, target_std):
    """The inverse of fold_normalisation for fine-tuning: the file's tensors as training
    parameters (names and shapes must match `params` / `state`)."""
    from safetensors.numpy import load_file

    t = {k: np.asarray(v, np.float64) for k, v in load_file(path).items()}
    missing = sorted((set(params) | set(state)) - set(t))
    extra = sorted(set(t) - set(params) - set(state))
    if missing or extra:
        raise SystemExit(f"error: {path}: does not match the model being trained "
                         f"(missing {missing[:4]}, unexpected {extra[:4]})")
    for name, ref in {**params, **state}.items():
        if t[name].shape != tuple(ref.shape):
            raise SystemExit(f"error: {path}: {name} has shape {t[name].shape}, the model needs {tuple(ref.shape)}")
    _rescale(t, input_scale, target_mean, target_std, inverse=True)
    return ({k: jnp.asarray(t[k], jnp.float32) for k in params}, {k: jnp.asarray(t[k], jnp.float32) for k in state})


def export(path, params, state, height, width, attention, input_scale, target_mean, target_std,
           metadata=None, dtype="f16"):
    tensors = fold_normalisation(params, state, input_scale, target_mean, target_std)
    write_pose_file(tensors, path, height, width, attention=attention, dtype=dtype, metadata=metadata, bn_eps=1e-5)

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


def fold_normalisation(params, state, input_scale, target_mean, target_std):
    """The network was trained on pooled/input_scale and predicts (y - mean)/std."""
    t = {k: np.asarray(v, dtype=np.float64) for k, v in params.items()}
    t.update({k: np.asarray(v, dtype=np.float64) for k, v in state.items()})
    for q in range(4):
        t[f"branch{q}.conv1.weight"] = t[f"branch{q}.conv1.weight"] / input_scale
    last = max(int(k[len("head.fc"):].split(".")[0]) for k in t if k.startswith("head.fc"))
    std, mean = np.asarray(target_std, np.float64), np.asarray(target_mean, np.float64)
    t[f"head.fc{last}.weight"] = t[f"head.fc{last}.weight"] * std[:, None]
    t[f"head.fc{last}.bias"] = t[f"head.fc{last}.bias"] * std + mean
    return t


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
    for q in range(4):
        t[f"branch{q}.conv1.weight"] = t[f"branch{q}.conv1.weight"] * input_scale
    last = max(int(k[len("head.fc"):].split(".")[0]) for k in t if k.startswith("head.fc"))
    std, mean = np.asarray(target_std, np.float64), np.asarray(target_mean, np.float64)
    t[f"head.fc{last}.weight"] = t[f"head.fc{last}.weight"] / std[:, None]
    t[f"head.fc{last}.bias"] = (t[f"head.fc{last}.bias"] - mean) / std
    for name, ref in list(params.items()) + list(state.items()):
        if t[name].shape != tuple(ref.shape):
            raise SystemExit(f"error: {path}: {name} has shape {t[name].shape}, the model needs {tuple(ref.shape)}")
    cast = lambda names: {k: jnp.asarray(t[k], jnp.float32) for k in names}  # noqa: E731
    return cast(params), cast(state)


def export(path, params, state, height, width, attention, input_scale, target_mean, target_std,
           metadata=None, dtype="f16"):
    tensors = fold_normalisation(params, state, input_scale, target_mean, target_std)
    write_pose_file(tensors, path, height, width, attention=attention, dtype=dtype, metadata=metadata, bn_eps=1e-5)

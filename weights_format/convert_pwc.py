"""Convert the public PWC-Net weights into a deepavo-pwcnet safetensors file.

The inputs are the PyTorch state_dicts of sniklaus/pytorch-pwc: `network-default.pytorch`
(the official Caffe model) or `network-chairs-things.pytorch`. Their keys use the old
prefix `module` (`moduleExtractor.moduleOne.0.weight`); the engine, like the port's current
`run.py`, uses `net` (`netExtractor.netOne.0.weight`). The conversion renames every
`module` to `net`, checks the key set and every shape against pwcnet_manifest.json (all
126 tensors, nothing else), and writes safetensors in f32 or f16 (weights_format/pwcnet.md):

    python3 weights_format/convert_pwc.py network-default.pytorch pwcnet.safetensors [--dtype f16]

torch is only needed to read a .pytorch file (it is imported there and nowhere else); an
.npz of name -> array is read with numpy alone.
"""

import argparse
import json
import os

import numpy as np

MANIFEST = os.path.join(os.path.dirname(os.path.abspath(__file__)), "pwcnet_manifest.json")
FORMAT = "deepavo-pwcnet"
FORMAT_VERSION = "1"
DTYPES = {"f32": np.float32, "f16": np.float16}
LISTED = 8  # offending names listed per problem


class ConvertError(ValueError):
    pass


def manifest():
    """[(name, shape)] of every tensor, in state_dict order."""
    with open(MANIFEST) as f:
        m = json.load(f)
    return [(t["name"], tuple(t["shape"])) for t in m["tensors"]]


def rename_key(key):
    """`module` -> `net` everywhere (the port's rule); a DataParallel `module.` prefix is dropped first."""
    if key.startswith("module."):
        key = key[len("module."):]
    return key.replace("module", "net")


def to_numpy(value):
    """A torch tensor, numpy array or nested list as a numpy array."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().float().numpy()
    return np.asarray(value)


def rename(state):
    """The state_dict under the engine's names, values as numpy arrays."""
    out = {}
    for key, value in state.items():
        new = rename_key(key)
        if new in out:
            raise ConvertError(f"two keys become '{new}' after renaming (one of them is '{key}')")
        out[new] = to_numpy(value)
    return out


def _names(names):
    names = list(names)
    shown = ", ".join(f"'{n}'" for n in names[:LISTED])
    return shown + (f" and {len(names) - LISTED} more" if len(names) > LISTED else "")


def check(tensors):
    """Raises ConvertError naming every missing, unexpected, mis-shaped or non-finite tensor."""
    expected = manifest()
    shapes = dict(expected)
    problems = []
    unexpected = sorted(n for n in tensors if n not in shapes)
    if unexpected:
        hint = " (old 'module' names: rename them first)" if any(n.startswith("module") for n in unexpected) else ""
        problems.append(f"unexpected tensor{'s' if len(unexpected) > 1 else ''} {_names(unexpected)}{hint}")
    missing = [n for n, _ in expected if n not in tensors]
    if missing:
        problems.append(f"missing tensor{'s' if len(missing) > 1 else ''} {_names(missing)} "
                        f"({len(missing)} of {len(expected)})")
    for name, shape in expected:
        if name in tensors:
            found = tuple(np.shape(tensors[name]))
            if found != shape:
                problems.append(f"tensor '{name}': shape {list(found)}, expected {list(shape)}")
            elif not np.all(np.isfinite(np.asarray(tensors[name], dtype=np.float64))):
                problems.append(f"tensor '{name}': non-finite values")
    if problems:
        raise ConvertError("not a PWC-Net state_dict of the official layout: " + "; ".join(problems))


def convert(state, dtype="f32"):
    """Renamed, checked tensors in manifest order, as contiguous arrays of `dtype`."""
    if dtype not in DTYPES:
        raise ConvertError(f"dtype '{dtype}', expected one of {sorted(DTYPES)}")
    tensors = rename(state)
    check(tensors)
    return {name: np.ascontiguousarray(tensors[name].astype(DTYPES[dtype])) for name, _ in manifest()}


def write(state, path, dtype="f32", metadata=None):
    """Converts `state` and writes the safetensors file (through a temporary file)."""
    from safetensors.numpy import save_file

    tensors = convert(state, dtype)
    meta = {str(k): str(v) for k, v in (metadata or {}).items()}
    meta.update({"format": FORMAT, "format_version": FORMAT_VERSION})
    tmp = path + ".tmp"
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, path)
    return tensors


def load_state_dict(path):
    """name -> numpy array from a .pytorch / .pth state_dict (needs torch) or an .npz."""
    if path.endswith(".npz"):
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    import torch  # only here: the rest of this module works without torch

    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except TypeError:  # torch < 1.13 has no weights_only
        obj = torch.load(path, map_location="cpu")
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ConvertError(f"{path}: expected a state_dict (dict of tensors), got {type(obj).__name__}")
    return {k: to_numpy(v) for k, v in obj.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", help="network-default.pytorch, network-chairs-things.pytorch, or an .npz")
    ap.add_argument("out", help="output .safetensors")
    ap.add_argument("--dtype", default="f32", choices=sorted(DTYPES))
    ap.add_argument("--source", help="provenance kept in the metadata (default: the input's file name)")
    args = ap.parse_args(argv)
    try:
        state = load_state_dict(args.weights)
        write(state, args.out, args.dtype, {
            "source": args.source or os.path.basename(args.weights),
            "converter": "weights_format/convert_pwc.py",
        })
    except ConvertError as e:
        raise SystemExit(f"error: {e}")
    print(f"wrote {args.out} ({len(manifest())} tensors, {args.dtype})")


if __name__ == "__main__":
    main()

"""Write a deepavo-pose safetensors file (weights_format/README.md) from a mapping of
tensor names to arrays (numpy, JAX, or PyTorch tensors converted with .numpy()).

The names and shapes are checked against pose_manifest.json before anything is written,
so a mistake is reported with the tensor's name instead of producing a file the engine
rejects. Usable as a library (`write_pose_file`) or from the command line on an .npz:

    python3 weights_format/export_pose.py params.npz out.safetensors --height 370 --width 1226
"""

import argparse
import json
import os
import re

import numpy as np

MANIFEST = os.path.join(os.path.dirname(os.path.abspath(__file__)), "pose_manifest.json")
DTYPES = {"f32": np.float32, "f16": np.float16}


class ExportError(ValueError):
    pass


def feature_length(height, width):
    """Length of the concatenated branch features for a height x width flow."""

    def pool(n, k, s, p):
        return (n + 2 * p - k) // s + 1

    def conv(n, k, s, p):
        return (n + 2 * p - k) // s + 1

    total = 0
    for rows in (height // 2, height - height // 2):
        for cols in (width // 2, width - width // 2):
            h, w = pool(rows, 4, 4, 2), pool(cols, 4, 4, 2)
            h, w = conv(h, 9, 2, 4), conv(w, 9, 2, 4)
            h1, w1 = pool(h, 4, 4, 2), pool(w, 4, 4, 2)
            h, w = conv(h1, 3, 2, 1), conv(w1, 3, 2, 1)
            h2, w2 = pool(h, 2, 2, 1), pool(w, 2, 2, 1)
            total += 64 * h1 * w1 + 20 * h2 * w2
    return total


def expected_tensors(attention, head_layers):
    """name -> (shape with symbols, optional, group), from the manifest."""
    with open(MANIFEST) as f:
        manifest = json.load(f)
    out = {}
    for t in manifest["tensors"]:
        if "attention" in t and attention not in t["attention"]:
            continue
        qs = range(4) if "{q}" in t["name"] else [None]
        is_ = range(head_layers) if "{i}" in t["name"] else [None]
        for q in qs:
            for i in is_:
                def sub(s):
                    s = s.replace("{q}", str(q)) if q is not None else s
                    if i is not None:
                        s = s.replace("{i+1}", str(i + 1)).replace("{i}", str(i))
                    return s

                shape = [sub(d) if isinstance(d, str) else d for d in t["shape"]]
                group = sub(t["group"]) if "group" in t else None
                out[sub(t["name"])] = (shape, t.get("optional", False), group)
    return out


def check(tensors, input_height, input_width, attention):
    """Raises ExportError naming the first bad tensor; returns nothing when all is well."""
    head_layers = 0
    while f"head.fc{head_layers}.weight" in tensors:
        head_layers += 1
    if head_layers == 0:
        raise ExportError("missing tensor 'head.fc0.weight'")
    expected = expected_tensors(attention, head_layers)
    for name in tensors:
        if name not in expected:
            raise ExportError(f"unexpected tensor '{name}' for attention '{attention}'")
    groups = {g for n, (_, _, g) in expected.items() if g and n in tensors}
    symbols = {"N0": feature_length(input_height, input_width), f"N{head_layers}": 2}
    for name, (shape, optional, group) in expected.items():
        required = (group in groups) if group else not optional
        if name not in tensors:
            if required:
                raise ExportError(f"missing tensor '{name}'")
            continue
        found = list(np.shape(tensors[name]))
        if len(found) != len(shape):
            raise ExportError(f"tensor '{name}': shape {found}, expected {shape}")
        for want, got in zip(shape, found):
            if isinstance(want, int):
                if want != got:
                    raise ExportError(f"tensor '{name}': shape {found}, expected {shape}")
            elif symbols.setdefault(want, got) != got:
                raise ExportError(f"tensor '{name}': shape {found}, but {want} = {symbols[want]} elsewhere")
        if not np.all(np.isfinite(np.asarray(tensors[name], dtype=np.float64))):
            raise ExportError(f"tensor '{name}': non-finite values")


def swap_spatial_order(tensors):
    """Official CBAM feeds the 7x7 conv [max, mean]; the format is [mean, max]."""
    out = dict(tensors)
    for name in tensors:
        if re.fullmatch(r"branch\d\.att\d\.spatial\.conv\.weight", name):
            out[name] = np.asarray(tensors[name])[:, ::-1].copy()
    return out


def write_pose_file(tensors, path, input_height, input_width, attention="cbam", dtype="f32",
                    official_cbam_order=False, metadata=None, bn_eps=None):
    from safetensors.numpy import save_file

    if attention not in ("cbam", "se", "none"):
        raise ExportError(f"attention '{attention}', expected cbam, se or none")
    if dtype not in DTYPES:
        raise ExportError(f"dtype '{dtype}', expected one of {sorted(DTYPES)}")
    tensors = {k: np.asarray(v, dtype=np.float32) for k, v in tensors.items()}
    if official_cbam_order:
        tensors = swap_spatial_order(tensors)
    check(tensors, input_height, input_width, attention)
    meta = {str(k): str(v) for k, v in (metadata or {}).items()}
    meta.update({
        "format": "deepavo-pose",
        "format_version": "1",
        "input_height": str(input_height),
        "input_width": str(input_width),
        "attention": attention,
        "output": "planar",
    })
    if bn_eps is not None:
        meta["bn_eps"] = repr(float(bn_eps))
    data = {k: np.ascontiguousarray(v.astype(DTYPES[dtype])) for k, v in tensors.items()}
    tmp = path + ".tmp"
    save_file(data, tmp, metadata=meta)
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("npz", help=".npz of name -> array")
    ap.add_argument("out", help="output .safetensors")
    ap.add_argument("--height", type=int, default=370)
    ap.add_argument("--width", type=int, default=1226)
    ap.add_argument("--attention", default="cbam", choices=["cbam", "se", "none"])
    ap.add_argument("--dtype", default="f32", choices=sorted(DTYPES))
    ap.add_argument("--official-cbam-order", action="store_true",
                    help="the spatial conv weights take [max, mean] (official CBAM code): swap them")
    args = ap.parse_args()
    with np.load(args.npz) as z:
        tensors = {k: z[k] for k in z.files}
    try:
        write_pose_file(tensors, args.out, args.height, args.width, args.attention, args.dtype,
                        args.official_cbam_order)
    except ExportError as e:
        raise SystemExit(f"error: {e}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

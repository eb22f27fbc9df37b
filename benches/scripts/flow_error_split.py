"""Where a flow's error is: its mean end-point error against a ground truth, split at the
motion boundaries, and the floor a half-resolution solver starts from.

    python3 benches/scripts/flow_error_split.py GT.flo [EST.flo ...] [--dis FRAME0 FRAME1]
        [--boundary 0.5] [--reach 2]

A pixel is on a motion boundary when the true flow within `--reach` px of it (a square
window) differs from its own by more than `--boundary` px; unknown pixels (components
above 1e9, Middlebury's marker) are left out everywhere. For each estimate it prints the
mean EPE over all known pixels, on the boundaries and elsewhere, each with its part of
the overall mean. The first line is the floor: the ground truth kept at the even pixels,
halved and upsampled bilinearly as `cpu::flow_upsample` does (the flow of a solver that
stops at half resolution and is exact there). `--dis FRAME0 FRAME1` adds a row for OpenCV's
DIS MEDIUM on the two frames (`pip install opencv-python-headless`, a benchmark-only
dependency); otherwise only numpy is needed.
"""

import argparse

import numpy as np

FLO_MAGIC = 202021.25


def read_flo(path):
    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12 or np.frombuffer(head[:4], np.float32)[0] != FLO_MAGIC:
            raise SystemExit(f"{path}: not a .flo file (no 202021.25 tag)")
        w, h = (int(v) for v in np.frombuffer(head[4:12], np.int32))
        data = np.frombuffer(f.read(), np.float32)
    if w <= 0 or h <= 0 or data.size != w * h * 2:
        raise SystemExit(f"{path}: a {w}x{h} header with {data.size} floats, expected {w * h * 2}")
    return data.reshape(h, w, 2)


def upsample(flow, out_h, out_w, factor):
    """Bilinear at (x / factor, y / factor), clamped, times factor (cpu::flow_upsample)."""
    h, w, _ = flow.shape
    ys = np.clip(np.arange(out_h) / factor, 0, h - 1)
    xs = np.clip(np.arange(out_w) / factor, 0, w - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    ay, ax = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    top = flow[y0][:, x0] * (1 - ax) + flow[y0][:, x1] * ax
    bottom = flow[y1][:, x0] * (1 - ax) + flow[y1][:, x1] * ax
    return (top * (1 - ay) + bottom * ay) * factor


def opencv_dis(frame0, frame1):
    import cv2

    grey = []
    for path in (frame0, frame1):
        image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise SystemExit(f"{path}: OpenCV cannot read it as an image")
        grey.append(image)
    return cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(grey[0], grey[1], None)


def boundary_mask(gt, known, reach, threshold):
    flow = np.where(known[..., None], gt, 0)
    padded = np.pad(flow, ((reach, reach), (reach, reach), (0, 0)), mode="edge")
    h, w, _ = flow.shape
    largest = np.zeros((h, w))
    for dy in range(2 * reach + 1):
        for dx in range(2 * reach + 1):
            diff = np.linalg.norm(padded[dy:dy + h, dx:dx + w] - flow, axis=-1)
            largest = np.maximum(largest, diff)
    return largest > threshold


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("gt")
    ap.add_argument("estimates", nargs="*")
    ap.add_argument("--dis", nargs=2, metavar=("FRAME0", "FRAME1"), help="add OpenCV DIS MEDIUM's flow of these frames")
    ap.add_argument("--boundary", type=float, default=0.5, help="px of change that makes a boundary")
    ap.add_argument("--reach", type=int, default=2, help="px around a pixel that are looked at")
    args = ap.parse_args()
    if not args.estimates and not args.dis:
        ap.error("name at least one estimate (EST.flo or --dis FRAME0 FRAME1)")
    gt = read_flo(args.gt)
    known = (np.abs(gt) < 1e9).all(-1)
    if not known.any():
        raise SystemExit(f"{args.gt}: no known pixel")
    boundary = boundary_mask(gt, known, args.reach, args.boundary)
    h, w, _ = gt.shape
    n = known.sum()
    print(f"{args.gt}: {w}x{h}, {n} known pixels, {100 * boundary[known].mean():.1f} % on motion boundaries "
          f"(> {args.boundary} px within {args.reach} px)")
    half = np.where(known[..., None], gt, 0)[::2, ::2] / 2
    floor = np.linalg.norm(upsample(half, h, w, 2.0) - gt, axis=-1)[known].mean()
    print(f"floor of a half-resolution solver (the truth at the even pixels, upsampled): {floor:.4f} px")
    print("estimate | mean EPE px | boundaries: EPE / part | elsewhere: EPE / part")
    rows = [(path, lambda path=path: read_flo(path)) for path in args.estimates]
    if args.dis:
        rows.append(("OpenCV DIS MEDIUM", lambda: opencv_dis(*args.dis)))
    for path, load in rows:
        est = load()
        if est.shape != gt.shape:
            raise SystemExit(f"{path}: {est.shape[1]}x{est.shape[0]}, the ground truth is {w}x{h}")
        err = np.linalg.norm(est - gt, axis=-1)
        on, off = known & boundary, known & ~boundary
        cells = [f"{err[m].mean():.3f} / {err[m].sum() / n:.4f}" if m.any() else "-" for m in (on, off)]
        print(f"{path} | {err[known].mean():.4f} | {cells[0]} | {cells[1]}")


if __name__ == "__main__":
    main()

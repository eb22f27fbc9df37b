"""Splits an odometry estimate's error into bias and scatter, frame to frame: the ratio of
estimated to true path length, the per-frame distance error (mean and standard deviation),
and the per-frame yaw error on straight road (|true yaw change| <= 0.01 rad) and in turns.
Poses in KITTI format (3x4 row-major per line), planar motion in the camera x-z plane.
    python3 benches/scripts/pose_bias.py GT.txt EST.txt
Only numpy is needed.
"""

import argparse

import numpy as np


def steps(poses):
    """Per frame pair: (distance m, yaw change rad) in the first frame's camera axes."""
    r, t = poses[:, :, :3], poses[:, :, 3]
    rel_r = np.einsum("nji,njk->nik", r[:-1], r[1:])
    rel_t = np.einsum("nji,nj->ni", r[:-1], t[1:] - t[:-1])
    return np.linalg.norm(rel_t, axis=1), np.arctan2(rel_r[:, 0, 2], rel_r[:, 2, 2])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("gt")
    ap.add_argument("est")
    args = ap.parse_args()
    gt = np.loadtxt(args.gt).reshape(-1, 3, 4)
    est = np.loadtxt(args.est).reshape(-1, 3, 4)
    if gt.shape != est.shape:
        raise SystemExit(f"{args.est}: {len(est)} poses, {args.gt} has {len(gt)}")
    (dg, yg), (de, ye) = steps(gt), steps(est)
    straight = np.abs(yg) <= 0.01
    print(f"{len(dg)} frame pairs, {dg.sum():.1f} m")
    print(f"path length ratio (estimate / truth): {de.sum() / dg.sum():.4f}")
    print(f"distance error per frame: mean {np.mean(de - dg):+.4f} m, std {np.std(de - dg):.4f} m")
    for name, m in (("straight", straight), ("turning", ~straight)):
        if m.any():
            e = (ye - yg)[m]
            print(f"yaw error per frame, {name} ({m.sum()} pairs): mean {e.mean():+.2e} rad, std {e.std():.2e} rad")


if __name__ == "__main__":
    main()

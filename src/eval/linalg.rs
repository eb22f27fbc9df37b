//! The few f64 matrix routines the evaluation needs, written out so that every step of the
//! metric is visible and runs in double precision: 4x4 products and a general (pivoting)
//! inverse, as the KITTI devkit uses, and a 3x3 SVD for the Umeyama alignment.

use crate::io::kitti::Pose;

pub type Mat4 = [[f64; 4]; 4];
pub type Mat3 = [[f64; 3]; 3];
pub type Vec3 = [f64; 3];

pub const IDENTITY3: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub fn mul4(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut c = [[0.0; 4]; 4];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// General 4x4 inverse by Gauss-Jordan elimination with partial pivoting. The devkit
/// inverts poses this way rather than with the SE(3) transpose, which matters for
/// estimates whose rotations are not exactly orthonormal (printed with few digits).
/// Returns `None` for a singular (or non-finite) matrix.
pub fn inverse4(m: &Mat4) -> Option<Mat4> {
    let mut a = *m;
    let mut inv = [[0.0; 4]; 4];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for col in 0..4 {
        let pivot_row = (col..4).max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs()))?;
        let pivot = a[pivot_row][col];
        if pivot == 0.0 || !pivot.is_finite() {
            return None;
        }
        a.swap(col, pivot_row);
        inv.swap(col, pivot_row);
        let scale = 1.0 / pivot;
        for k in 0..4 {
            a[col][k] *= scale;
            inv[col][k] *= scale;
        }
        for r in 0..4 {
            if r == col {
                continue;
            }
            let f = a[r][col];
            if f != 0.0 {
                for k in 0..4 {
                    a[r][k] -= f * a[col][k];
                    inv[r][k] -= f * inv[col][k];
                }
            }
        }
    }
    inv.iter().flatten().all(|v| v.is_finite()).then_some(inv)
}

/// Rotation angle (rad) of the upper-left 3x3 block, `acos(clamp((trace - 1) / 2))` as
/// the devkit computes it (so a slightly non-orthonormal block is not an error).
pub fn rotation_angle(m: &Mat4) -> f64 {
    let d = 0.5 * (m[0][0] + m[1][1] + m[2][2] - 1.0);
    d.clamp(-1.0, 1.0).acos()
}

/// Length of the translation column.
pub fn translation_norm(m: &Mat4) -> f64 {
    norm3(&[m[0][3], m[1][3], m[2][3]])
}

pub fn pose_rotation(p: &Pose) -> Mat3 {
    [[p.at(0, 0), p.at(0, 1), p.at(0, 2)], [p.at(1, 0), p.at(1, 1), p.at(1, 2)], [p.at(2, 0), p.at(2, 1), p.at(2, 2)]]
}

pub fn pose_from_parts(r: &Mat3, t: &Vec3) -> Pose {
    Pose([r[0][0], r[0][1], r[0][2], t[0], r[1][0], r[1][1], r[1][2], t[1], r[2][0], r[2][1], r[2][2], t[2]])
}

pub fn mul3(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

pub fn transpose3(a: &Mat3) -> Mat3 {
    let mut t = [[0.0; 3]; 3];
    for (i, row) in a.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            t[j][i] = *v;
        }
    }
    t
}

pub fn det3(a: &Mat3) -> f64 {
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

pub fn mat_vec3(a: &Mat3, v: &Vec3) -> Vec3 {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

pub fn dot3(a: &Vec3, b: &Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn norm3(a: &Vec3) -> f64 {
    dot3(a, a).sqrt()
}

pub fn sub3(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn cross3(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn column(m: &Mat3, j: usize) -> Vec3 {
    [m[0][j], m[1][j], m[2][j]]
}

fn set_column(m: &mut Mat3, j: usize, v: &Vec3) {
    for (row, x) in m.iter_mut().zip(v) {
        row[j] = *x;
    }
}

/// A unit vector orthogonal to the unit vector `u`: Gram-Schmidt on the axis that `u` is
/// least aligned with, so the result is well conditioned.
fn orthogonal_unit(u: &Vec3) -> Vec3 {
    let k = (0..3).min_by(|&a, &b| u[a].abs().total_cmp(&u[b].abs())).unwrap_or(0);
    let mut e = [0.0; 3];
    e[k] = 1.0;
    let d = dot3(u, &e);
    let v = [e[0] - d * u[0], e[1] - d * u[1], e[2] - d * u[2]];
    let n = norm3(&v);
    [v[0] / n, v[1] / n, v[2] / n]
}

/// Singular value decomposition `a = u diag(s) v^T` of a 3x3 matrix by one-sided
/// (Hestenes) Jacobi rotations, which is accurate to machine precision and simple enough
/// to verify by eye. Singular values come sorted in decreasing order; `u` and `v` are
/// orthogonal (their determinants may be -1, which the Umeyama sign correction handles).
/// For a rank-deficient `a` the missing columns of `u` are completed to an orthonormal
/// basis, so planar or straight trajectories still align.
pub fn svd3(a: &Mat3) -> (Mat3, Vec3, Mat3) {
    let mut b = *a;
    let mut v = IDENTITY3;
    for _sweep in 0..64 {
        let mut rotated = false;
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            let bp = column(&b, p);
            let bq = column(&b, q);
            let alpha = dot3(&bp, &bp);
            let beta = dot3(&bq, &bq);
            let gamma = dot3(&bp, &bq);
            if gamma == 0.0 || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt() {
                continue;
            }
            rotated = true;
            let zeta = (beta - alpha) / (2.0 * gamma);
            let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
            let c = 1.0 / (1.0 + t * t).sqrt();
            let s = c * t;
            for m in [&mut b, &mut v] {
                for row in m.iter_mut() {
                    let (xp, xq) = (row[p], row[q]);
                    row[p] = c * xp - s * xq;
                    row[q] = s * xp + c * xq;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let norms = [norm3(&column(&b, 0)), norm3(&column(&b, 1)), norm3(&column(&b, 2))];
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| norms[j].total_cmp(&norms[i]));
    let mut u = [[0.0; 3]; 3];
    let mut v_sorted = [[0.0; 3]; 3];
    let mut s = [0.0; 3];
    for (k, &j) in order.iter().enumerate() {
        s[k] = norms[j];
        set_column(&mut v_sorted, k, &column(&v, j));
    }
    let tol = s[0] * 1e-13;
    let mut basis: Vec<Vec3> = Vec::with_capacity(3);
    for (k, &j) in order.iter().enumerate() {
        if s[k] > tol && s[k] > 0.0 {
            let c = column(&b, j);
            basis.push([c[0] / s[k], c[1] / s[k], c[2] / s[k]]);
        }
    }
    if basis.is_empty() {
        basis.push([1.0, 0.0, 0.0]);
    }
    if basis.len() == 1 {
        basis.push(orthogonal_unit(&basis[0]));
    }
    if basis.len() == 2 {
        basis.push(cross3(&basis[0], &basis[1]));
    }
    for (k, col) in basis.iter().enumerate() {
        set_column(&mut u, k, col);
    }
    (u, s, v_sorted)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Mat3, b: &Mat3, tol: f64) -> bool {
        a.iter().flatten().zip(b.iter().flatten()).all(|(x, y)| (x - y).abs() <= tol)
    }

    fn reconstruct(u: &Mat3, s: &Vec3, v: &Mat3) -> Mat3 {
        let d = [[s[0], 0.0, 0.0], [0.0, s[1], 0.0], [0.0, 0.0, s[2]]];
        mul3(&mul3(u, &d), &transpose3(v))
    }

    #[test]
    fn svd_reconstructs_general_and_rank_deficient_matrices() {
        let cases: [Mat3; 4] = [
            [[2.0, -1.0, 0.5], [0.3, 4.0, 1.0], [-2.0, 0.1, 3.0]],
            [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [1.0, 0.0, 1.0]], // rank 2
            [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [3.0, 6.0, 9.0]], // rank 1
            [[0.0; 3]; 3],
        ];
        for a in cases {
            let (u, s, v) = svd3(&a);
            assert!(s[0] >= s[1] && s[1] >= s[2] && s[2] >= 0.0, "{s:?}");
            assert!(close(&reconstruct(&u, &s, &v), &a, 1e-12), "{a:?}");
            assert!(close(&mul3(&transpose3(&u), &u), &IDENTITY3, 1e-12));
            assert!(close(&mul3(&transpose3(&v), &v), &IDENTITY3, 1e-12));
        }
    }

    #[test]
    fn inverse_of_a_general_matrix() {
        let m: Mat4 = [[0.0, 2.0, 1.0, 3.0], [1.0, 0.5, 0.0, -1.0], [2.0, 1.0, 3.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let inv = inverse4(&m).unwrap();
        let p = mul4(&m, &inv);
        for (i, row) in p.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-14);
            }
        }
        assert!(inverse4(&[[0.0; 4]; 4]).is_none());
    }
}

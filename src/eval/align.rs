//! Trajectory-level errors beside the KITTI metric: absolute trajectory error (ATE) after
//! an optional Umeyama alignment, and the relative pose error (RPE) between consecutive
//! frames. These are what evo and kitti-odom-eval report, so results can be compared
//! with papers that quote them.

use serde::Serialize;

use super::linalg::{
    det3, dot3, inverse4, mat_vec3, mul3, mul4, norm3, pose_from_parts, pose_rotation, rotation_angle, sub3, svd3,
    translation_norm, transpose3, Mat3, Vec3, IDENTITY3,
};
use super::metric::check_lengths;
use crate::error::{Error, Result};
use crate::io::kitti::Pose;

/// How the estimated positions are aligned to the ground truth before the ATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Align {
    /// Compare raw positions: both trajectories start at the identity in KITTI.
    #[default]
    None,
    /// Best rigid motion (rotation + translation), Umeyama without scale.
    Se3,
    /// Best similarity (rotation + translation + scale), for scale-ambiguous monocular
    /// estimates.
    Sim3,
}

impl std::fmt::Display for Align {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Align::None => "none",
            Align::Se3 => "se3",
            Align::Sim3 => "sim3",
        })
    }
}

/// `x -> scale * rotation * x + translation`, mapping estimate coordinates onto ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Similarity {
    pub rotation: Mat3,
    pub translation: Vec3,
    pub scale: f64,
}

impl Similarity {
    pub const IDENTITY: Similarity = Similarity { rotation: IDENTITY3, translation: [0.0; 3], scale: 1.0 };

    pub fn apply(&self, x: &Vec3) -> Vec3 {
        let r = mat_vec3(&self.rotation, x);
        [
            self.scale * r[0] + self.translation[0],
            self.scale * r[1] + self.translation[1],
            self.scale * r[2] + self.translation[2],
        ]
    }

    /// The pose of the camera in the aligned frame: rotated, and its position mapped; the
    /// scale acts on positions only, so the rotation block stays a rotation.
    pub fn apply_to_pose(&self, p: &Pose) -> Pose {
        let r = mul3(&self.rotation, &pose_rotation(p));
        pose_from_parts(&r, &self.apply(&p.translation()))
    }
}

/// Least-squares similarity (Umeyama 1991) taking `src` points onto `dst` points; with
/// `with_scale == false` the scale is fixed to 1 (the SE(3) case).
pub fn umeyama(src: &[Vec3], dst: &[Vec3], with_scale: bool) -> Result<Similarity> {
    if src.len() != dst.len() || src.is_empty() {
        return Err(Error::Invalid(format!(
            "alignment needs two equally long, non-empty point sets, got {} and {}",
            src.len(),
            dst.len()
        )));
    }
    let n = src.len() as f64;
    let mean = |pts: &[Vec3]| {
        let mut m = [0.0; 3];
        for p in pts {
            for k in 0..3 {
                m[k] += p[k];
            }
        }
        m.map(|v| v / n)
    };
    let mu_src = mean(src);
    let mu_dst = mean(dst);
    let mut cov = [[0.0; 3]; 3];
    let mut var_src = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let xs = sub3(s, &mu_src);
        let xd = sub3(d, &mu_dst);
        var_src += dot3(&xs, &xs);
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += xd[i] * xs[j];
            }
        }
    }
    var_src /= n;
    let cov = cov.map(|row| row.map(|v| v / n));
    let (u, d, v) = svd3(&cov);
    // Reflection guard: flip the weakest direction when U V^T would be a reflection.
    let sign = if det3(&u) * det3(&v) < 0.0 { -1.0 } else { 1.0 };
    let s_diag = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, sign]];
    let rotation = mul3(&mul3(&u, &s_diag), &transpose3(&v));
    let scale = if with_scale {
        if var_src <= 0.0 || !var_src.is_finite() {
            return Err(Error::Invalid("Sim(3) alignment needs an estimate whose positions are not all equal".into()));
        }
        (d[0] + d[1] + sign * d[2]) / var_src
    } else {
        1.0
    };
    let r_mu = mat_vec3(&rotation, &mu_src);
    let translation = [mu_dst[0] - scale * r_mu[0], mu_dst[1] - scale * r_mu[1], mu_dst[2] - scale * r_mu[2]];
    Ok(Similarity { rotation, translation, scale })
}

/// The alignment `align` asks for, estimated from all positions of the two trajectories.
pub fn alignment(gt: &[Pose], est: &[Pose], align: Align) -> Result<Similarity> {
    check_lengths(gt, est)?;
    let src: Vec<Vec3> = est.iter().map(Pose::translation).collect();
    let dst: Vec<Vec3> = gt.iter().map(Pose::translation).collect();
    match align {
        Align::None => Ok(Similarity::IDENTITY),
        Align::Se3 => umeyama(&src, &dst, false),
        Align::Sim3 => umeyama(&src, &dst, true),
    }
}

/// The estimate moved into the ground-truth frame by `align` (for plots).
pub fn align_poses(gt: &[Pose], est: &[Pose], align: Align) -> Result<Vec<Pose>> {
    let sim = alignment(gt, est, align)?;
    Ok(est.iter().map(|p| sim.apply_to_pose(p)).collect())
}

/// Summary statistics of a list of non-negative errors (zeros when the list is empty).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ErrorStats {
    pub count: usize,
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub max: f64,
}

impl ErrorStats {
    pub fn from_values(values: &[f64]) -> ErrorStats {
        if values.is_empty() {
            return ErrorStats::default();
        }
        let n = values.len() as f64;
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 { sorted[mid] } else { 0.5 * (sorted[mid - 1] + sorted[mid]) };
        ErrorStats {
            count: values.len(),
            rmse: (values.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
            mean: values.iter().sum::<f64>() / n,
            median,
            max: sorted[sorted.len() - 1],
        }
    }
}

/// Absolute trajectory error: distances between ground-truth and aligned estimated positions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AteReport {
    pub align: Align,
    /// Scale of the alignment (1 for none and se3); absent for pooled figures, where each
    /// sequence has its own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// Position errors in metres.
    pub error_m: ErrorStats,
    /// The transform that was applied (per sequence; identity for pooled figures).
    #[serde(skip)]
    pub transform: Similarity,
    /// Per-frame position errors (m), kept so that several sequences can be pooled exactly.
    #[serde(skip)]
    pub errors: Vec<f64>,
}

/// ATE of `est` against `gt` after the alignment `align`.
pub fn ate(gt: &[Pose], est: &[Pose], align: Align) -> Result<AteReport> {
    let transform = alignment(gt, est, align)?;
    let errors: Vec<f64> =
        gt.iter().zip(est).map(|(g, e)| norm3(&sub3(&g.translation(), &transform.apply(&e.translation())))).collect();
    Ok(AteReport { align, scale: Some(transform.scale), error_m: ErrorStats::from_values(&errors), transform, errors })
}

/// Relative pose error between consecutive frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RpeReport {
    /// Scale applied to the estimated translations first (the Sim(3) scale, else 1);
    /// rotations and rigid offsets do not change relative motion.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    pub translation_m: ErrorStats,
    pub rotation_deg: ErrorStats,
    #[serde(skip)]
    pub translation_errors: Vec<f64>,
    #[serde(skip)]
    pub rotation_errors: Vec<f64>,
}

/// RPE over frame pairs (i, i+1): `Err = inv(inv(E_i) E_i+1) inv(G_i) G_i+1`, with the
/// estimated positions multiplied by `scale`; translation |Err_t| in m, rotation angle in deg.
pub fn rpe(gt: &[Pose], est: &[Pose], scale: f64) -> Result<RpeReport> {
    check_lengths(gt, est)?;
    let singular = |what: &str, i: usize| Error::Invalid(format!("{what} pose of frame {i} is singular"));
    let scaled = |p: &Pose| {
        let mut m = p.to_4x4();
        for row in m.iter_mut().take(3) {
            row[3] *= scale;
        }
        m
    };
    let mut translation_errors = Vec::with_capacity(gt.len().saturating_sub(1));
    let mut rotation_errors = Vec::with_capacity(gt.len().saturating_sub(1));
    for i in 0..gt.len().saturating_sub(1) {
        let inv_g = inverse4(&gt[i].to_4x4()).ok_or_else(|| singular("ground-truth", i))?;
        let inv_e = inverse4(&scaled(&est[i])).ok_or_else(|| singular("estimated", i))?;
        let delta_gt = mul4(&inv_g, &gt[i + 1].to_4x4());
        let delta_est = mul4(&inv_e, &scaled(&est[i + 1]));
        let inv_delta_est = inverse4(&delta_est).ok_or_else(|| singular("estimated", i + 1))?;
        let err = mul4(&inv_delta_est, &delta_gt);
        translation_errors.push(translation_norm(&err));
        rotation_errors.push(rotation_angle(&err).to_degrees());
    }
    Ok(RpeReport {
        scale: Some(scale),
        translation_m: ErrorStats::from_values(&translation_errors),
        rotation_deg: ErrorStats::from_values(&rotation_errors),
        translation_errors,
        rotation_errors,
    })
}

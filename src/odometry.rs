//! DeepAVO's planar odometry: training targets from KITTI poses (paper Eq. 16-17) and the
//! integration of (Δp, Δφ) into a trajectory (Eq. 20-21 in KITTI camera axes, as
//! `../shared/reference/deepavo.md` fixes them).

use crate::io::kitti::Pose;

/// One frame-to-frame step: distance travelled (m) and yaw change (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub delta_p: f64,
    pub delta_phi: f64,
}

/// Yaw of a KITTI pose: φ = atan2(-R[0][2], R[0][0]).
pub fn yaw(p: &Pose) -> f64 {
    (-p.at(0, 2)).atan2(p.at(0, 0))
}

/// Wraps an angle to (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut w = a % two_pi;
    if w <= -std::f64::consts::PI {
        w += two_pi;
    } else if w > std::f64::consts::PI {
        w -= two_pi;
    }
    w
}

/// Targets for frames 1..n: Δp_t = |T_t - T_{t-1}|, Δφ_t = wrap(φ_t - φ_{t-1}).
pub fn targets_from_poses(poses: &[Pose]) -> Vec<Step> {
    poses
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0].translation(), w[1].translation());
            let delta_p = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
            Step { delta_p, delta_phi: wrap_angle(yaw(&w[1]) - yaw(&w[0])) }
        })
        .collect()
}

/// Integrates a trajectory from the identity, appending one pose per step.
#[derive(Debug, Clone)]
pub struct Integrator {
    phi: f64,
    x: f64,
    z: f64,
}

impl Default for Integrator {
    fn default() -> Self {
        Self::new()
    }
}

impl Integrator {
    pub fn new() -> Self {
        Integrator { phi: 0.0, x: 0.0, z: 0.0 }
    }

    /// φ_t = φ_{t-1} + Δφ_t; X_t = X_{t-1} - Δp_t sin φ_t; Z_t = Z_{t-1} + Δp_t cos φ_t.
    pub fn step(&mut self, s: Step) -> Pose {
        self.phi += s.delta_phi;
        let (sin, cos) = self.phi.sin_cos();
        self.x -= s.delta_p * sin;
        self.z += s.delta_p * cos;
        self.pose()
    }

    /// The current pose [[cos φ, 0, -sin φ, X], [0, 1, 0, 0], [sin φ, 0, cos φ, Z]].
    pub fn pose(&self) -> Pose {
        let (sin, cos) = self.phi.sin_cos();
        Pose([cos, 0.0, -sin, self.x, 0.0, 1.0, 0.0, 0.0, sin, 0.0, cos, self.z])
    }
}

/// The whole trajectory for `steps`, starting with the identity (n + 1 poses).
pub fn integrate(steps: &[Step]) -> Vec<Pose> {
    let mut integrator = Integrator::new();
    let mut poses = vec![integrator.pose()];
    poses.extend(steps.iter().map(|&s| integrator.step(s)));
    poses
}

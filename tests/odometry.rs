//! Odometry: KITTI 00 ground truth -> (Δp, Δφ) targets -> planar integration reproduces the
//! trajectory whose official metric the reference doc states (t_rel 1.261302e-02,
//! r_rel 1.460268e-04 rad/m over 3283 segments: the floor of the planar 2-DoF model).

use std::path::Path;

use deepavo::eval::metric::{segment_errors, summarize};
use deepavo::io::kitti::{read_poses, Pose};
use deepavo::odometry::{integrate, targets_from_poses, wrap_angle, yaw, Integrator, Step};

fn gt00() -> Vec<Pose> {
    read_poses(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti_odometry/00_gt.txt")).unwrap()
}

#[test]
fn kitti00_round_trip_gives_the_reference_metric() {
    let gt = gt00();
    let steps = targets_from_poses(&gt);
    assert_eq!(steps.len(), gt.len() - 1);
    let est = integrate(&steps);
    assert_eq!(est.len(), gt.len());
    let s = summarize(&segment_errors(&gt, &est).unwrap());
    assert_eq!(s.segments, 3283);
    let t_rel = s.t_err_m_per_m;
    let r_rel = s.r_err_rad_per_m;
    assert!((t_rel / 1.261302e-02 - 1.0).abs() < 1e-5, "t_rel {t_rel:e}, reference 1.261302e-02");
    assert!((r_rel / 1.460268e-04 - 1.0).abs() < 1e-4, "r_rel {r_rel:e}, reference 1.460268e-04");
}

#[test]
fn targets_match_the_definitions() {
    let gt = gt00();
    let steps = targets_from_poses(&gt);
    for (i, s) in steps.iter().enumerate().step_by(97) {
        let (a, b) = (gt[i].translation(), gt[i + 1].translation());
        let d = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
        assert!((s.delta_p - d).abs() < 1e-12);
        assert!(s.delta_phi > -std::f64::consts::PI && s.delta_phi <= std::f64::consts::PI);
    }
    // Integrated yaw equals the ground-truth yaw (up to wrapping).
    let est = integrate(&steps);
    for i in (0..gt.len()).step_by(311) {
        assert!(wrap_angle(yaw(&est[i]) - yaw(&gt[i])).abs() < 1e-9, "frame {i}");
    }
}

#[test]
fn integration_follows_kitti_axes() {
    // Straight ahead is +z; after a yaw φ the forward axis is (-sin φ, 0, cos φ), the
    // exact form of the reference doc.
    let mut it = Integrator::new();
    let p = it.step(Step { delta_p: 1.0, delta_phi: 0.0 });
    assert_eq!(p.translation(), [0.0, 0.0, 1.0]);
    let phi = 0.3f64;
    let p = it.step(Step { delta_p: 2.0, delta_phi: phi });
    let t = p.translation();
    assert!((t[0] + 2.0 * phi.sin()).abs() < 1e-12 && (t[2] - (1.0 + 2.0 * phi.cos())).abs() < 1e-12);
    assert!((p.at(0, 0) - phi.cos()).abs() < 1e-12 && (p.at(0, 2) + phi.sin()).abs() < 1e-12);
    assert!((yaw(&p) - phi).abs() < 1e-12);
    assert!((wrap_angle(3.5 * std::f64::consts::PI) - (-0.5 * std::f64::consts::PI)).abs() < 1e-12);
    assert!((wrap_angle(std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
}

//! Trajectory evaluation against ground truth: absolute trajectory error (raw, i.e. anchored
//! at the shared initial pose, and after a rigid Umeyama alignment as evo's `-a`), per-axis
//! mean and σ, relative pose error per metre travelled, and TUM formatting for `evo`.

use nalgebra::{Isometry3, Matrix3, Vector3};
use serde::Serialize;

use crate::error::VoError;

/// Mean and σ of the position error along x, y, z (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AxisStats {
    /// Mean error per axis (estimate − truth).
    pub mean: [f64; 3],
    /// Standard deviation per axis.
    pub sd: [f64; 3],
}

/// Accuracy of one estimated trajectory.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrajectoryReport {
    /// Frames compared.
    pub frames: usize,
    /// Frames flagged lost.
    pub lost: usize,
    /// Ground-truth path length (m).
    pub path_m: f64,
    /// Position RMSE with no alignment: the odometry starts at the true initial pose.
    pub ate_raw_m: f64,
    /// Position RMSE after the best rigid alignment (evo `ape -a`).
    pub ate_aligned_m: f64,
    /// Per-axis error, no alignment.
    pub raw: AxisStats,
    /// Per-axis error after alignment (the mean is ≈ 0 by construction; σ is what is left).
    pub aligned: AxisStats,
    /// Mean translational drift over 1 m segments, metres per metre.
    pub rpe_per_m: f64,
}

fn stats(err: &[Vector3<f64>]) -> AxisStats {
    let n = err.len() as f64;
    let mean = err.iter().fold(Vector3::zeros(), |a, e| a + e) / n;
    let var = err.iter().fold(Vector3::zeros(), |a, e| {
        a + (e - mean).component_mul(&(e - mean))
    }) / n;
    AxisStats {
        mean: [mean.x, mean.y, mean.z],
        sd: [var.x.sqrt(), var.y.sqrt(), var.z.sqrt()],
    }
}

fn rmse(err: &[Vector3<f64>]) -> f64 {
    (err.iter().map(|e| e.norm_squared()).sum::<f64>() / err.len() as f64).sqrt()
}

/// Rigid (no scale) Umeyama alignment of `est` onto `gt` positions.
fn align(
    est: &[Vector3<f64>],
    gt: &[Vector3<f64>],
) -> Result<(Matrix3<f64>, Vector3<f64>), VoError> {
    let n = est.len() as f64;
    let me = est.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let mg = gt.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let mut h = Matrix3::zeros();
    for (e, g) in est.iter().zip(gt) {
        h += (g - mg) * (e - me).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => (u, vt),
        _ => return Err(VoError::Degenerate("alignment SVD failed".into())),
    };
    let mut s = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * vt;
    Ok((r, mg - r * me))
}

/// Compares an estimated trajectory with the truth, frame by frame (same length).
pub fn evaluate_trajectory(
    gt: &[Isometry3<f64>],
    est: &[Isometry3<f64>],
    lost: &[bool],
) -> Result<TrajectoryReport, VoError> {
    if gt.len() != est.len() || gt.len() != lost.len() {
        return Err(VoError::Param {
            what: "trajectory lengths",
            value: est.len() as f64,
            expected: "as many estimates and lost flags as ground-truth poses",
        });
    }
    if gt.len() < 3 {
        return Err(VoError::Degenerate(format!(
            "{} poses: at least 3 are needed",
            gt.len()
        )));
    }
    let finite = |p: &Isometry3<f64>| {
        p.translation
            .vector
            .iter()
            .chain(p.rotation.coords.iter())
            .all(|v| v.is_finite())
    };
    if !est.iter().chain(gt).all(finite) {
        return Err(VoError::Param {
            what: "trajectory pose",
            value: f64::NAN,
            expected: "finite",
        });
    }
    let pe: Vec<Vector3<f64>> = est.iter().map(|p| p.translation.vector).collect();
    let pg: Vec<Vector3<f64>> = gt.iter().map(|p| p.translation.vector).collect();
    let raw: Vec<Vector3<f64>> = pe.iter().zip(&pg).map(|(e, g)| e - g).collect();
    let (r, t) = align(&pe, &pg)?;
    let al: Vec<Vector3<f64>> = pe.iter().zip(&pg).map(|(e, g)| r * e + t - g).collect();
    let mut cum = vec![0.0; pg.len()];
    for i in 1..pg.len() {
        cum[i] = cum[i - 1] + (pg[i] - pg[i - 1]).norm();
    }
    let mut drift = Vec::new();
    let mut j = 0;
    for i in 0..gt.len() {
        j = j.max(i + 1);
        while j < gt.len() && cum[j] - cum[i] < 1.0 {
            j += 1;
        }
        if j >= gt.len() {
            break;
        }
        let rel_gt = gt[i].inverse() * gt[j];
        let rel_est = est[i].inverse() * est[j];
        drift.push((rel_gt.inverse() * rel_est).translation.vector.norm() / (cum[j] - cum[i]));
    }
    Ok(TrajectoryReport {
        frames: gt.len(),
        lost: lost.iter().filter(|&&l| l).count(),
        path_m: cum[cum.len() - 1],
        ate_raw_m: rmse(&raw),
        ate_aligned_m: rmse(&al),
        raw: stats(&raw),
        aligned: stats(&al),
        rpe_per_m: if drift.is_empty() {
            f64::NAN
        } else {
            drift.iter().sum::<f64>() / drift.len() as f64
        },
    })
}

/// TUM trajectory text (`t tx ty tz qx qy qz qw`, one pose per line), as `evo` reads it.
pub fn to_tum(poses: &[(f64, Isometry3<f64>)]) -> String {
    let mut s = String::new();
    for (t, p) in poses {
        let v = p.translation.vector;
        let q = p.rotation.coords; // (i, j, k, w)
        s.push_str(&format!(
            "{t:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
            v.x, v.y, v.z, q.x, q.y, q.z, q.w
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn path(n: usize) -> Vec<Isometry3<f64>> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.1;
                Isometry3::from_parts(
                    Translation3::new(t, (t * 0.5).sin(), 0.2 * t),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1 * t),
                )
            })
            .collect()
    }

    #[test]
    fn a_rigidly_moved_copy_aligns_to_zero_but_not_raw() {
        let gt = path(100);
        let shift = Isometry3::from_parts(
            Translation3::new(0.5, -0.2, 0.1),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2),
        );
        let est: Vec<_> = gt.iter().map(|p| shift * p).collect();
        let r = evaluate_trajectory(&gt, &est, &[false; 100]).expect("report");
        assert!(r.ate_aligned_m < 1e-9, "{}", r.ate_aligned_m);
        assert!(r.ate_raw_m > 0.3);
        // The relative motion is unchanged by a rigid transform of the whole trajectory.
        assert!(r.rpe_per_m < 1e-9);
    }

    #[test]
    fn a_constant_offset_shows_in_the_raw_mean() {
        let gt = path(50);
        let est: Vec<_> = gt
            .iter()
            .map(|p| Translation3::new(0.1, 0.0, -0.05) * p)
            .collect();
        let mut lost = [false; 50];
        lost[3] = true;
        let r = evaluate_trajectory(&gt, &est, &lost).expect("report");
        assert!((r.raw.mean[0] - 0.1).abs() < 1e-9 && (r.raw.mean[2] + 0.05).abs() < 1e-9);
        assert!(r.raw.sd.iter().all(|s| *s < 1e-9));
        assert_eq!(r.lost, 1);
    }

    #[test]
    fn mismatched_or_nan_input_is_refused() {
        let gt = path(10);
        assert!(evaluate_trajectory(&gt, &gt[..9], &[false; 10]).is_err());
        let mut bad = gt.clone();
        bad[4].translation.x = f64::NAN;
        assert!(evaluate_trajectory(&gt, &bad, &[false; 10]).is_err());
    }

    #[test]
    fn tum_lines_have_eight_fields() {
        let text = to_tum(&[(0.05, Isometry3::translation(1.0, 2.0, 3.0))]);
        let f: Vec<f64> = text
            .split_whitespace()
            .map(|x| x.parse().expect("number"))
            .collect();
        assert_eq!(f, vec![0.05, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0]);
    }
}

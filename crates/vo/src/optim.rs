//! Motion-only bundle adjustment: the camera pose that best reprojects known 3-D points,
//! Gauss-Newton/Levenberg-Marquardt on SE(3) with a Huber kernel and ORB-SLAM2's four rounds
//! of outlier classification (χ² 95 % gates: 5.991 for (u, v), 7.815 for (u, v, u_right)).

use nalgebra::{
    Isometry3, Matrix3, Matrix6, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6,
};

use crate::stereo::StereoRig;

/// χ² gate, 2 degrees of freedom, 95 %.
const CHI2_MONO: f64 = 5.991;
/// χ² gate, 3 degrees of freedom, 95 %.
const CHI2_STEREO: f64 = 7.815;

/// One observation of a known world point.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Obs {
    /// The point (world frame).
    pub p_w: Vector3<f64>,
    /// Left-image column and row (px).
    pub u: f64,
    /// Row.
    pub v: f64,
    /// Right-image column (px) when the keypoint has a stereo match.
    pub ur: Option<f64>,
    /// 1 / σ² of the pixel error: σ = the keypoint's pyramid scale.
    pub inv_sigma2: f64,
}

/// Result of a pose optimisation.
#[derive(Debug, Clone)]
pub(crate) struct PoseFit {
    /// Inlier flag per observation.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
    /// Gauss-Newton information (6×6, left perturbation [ω, v] of T_cw) at the optimum.
    pub information: Matrix6<f64>,
}

fn residual(
    t_cw: &Isometry3<f64>,
    o: &Obs,
    rig: &StereoRig,
) -> Option<(SMatrix<f64, 3, 1>, usize, Vector3<f64>)> {
    let p = t_cw * nalgebra::Point3::from(o.p_w);
    if p.z <= 1e-3 {
        return None;
    }
    let iz = 1.0 / p.z;
    let u = rig.fx * p.x * iz + rig.cx;
    let v = rig.fy * p.y * iz + rig.cy;
    match o.ur {
        Some(ur) => Some((
            SMatrix::<f64, 3, 1>::new(o.u - u, o.v - v, ur - (u - rig.bf() * iz)),
            3,
            p.coords,
        )),
        None => Some((
            SMatrix::<f64, 3, 1>::new(o.u - u, o.v - v, 0.0),
            2,
            p.coords,
        )),
    }
}

/// Jacobian of the residual (obs − projection) w.r.t. the left perturbation [ω, v].
fn jacobian(p: &Vector3<f64>, rig: &StereoRig, stereo: bool) -> SMatrix<f64, 3, 6> {
    let (x, y, z) = (p.x, p.y, p.z);
    let iz = 1.0 / z;
    let iz2 = iz * iz;
    let mut dproj = SMatrix::<f64, 3, 3>::zeros();
    dproj[(0, 0)] = rig.fx * iz;
    dproj[(0, 2)] = -rig.fx * x * iz2;
    dproj[(1, 1)] = rig.fy * iz;
    dproj[(1, 2)] = -rig.fy * y * iz2;
    if stereo {
        dproj[(2, 0)] = rig.fx * iz;
        dproj[(2, 2)] = -(rig.fx * x - rig.bf()) * iz2;
    }
    // dp/dω = −[p]×, dp/dv = I.
    let skew = Matrix3::new(0.0, -z, y, z, 0.0, -x, -y, x, 0.0);
    let mut dp = SMatrix::<f64, 3, 6>::zeros();
    dp.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew));
    dp.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    -(dproj * dp)
}

/// Applies the left perturbation exp([ω, v]) to T_cw.
fn retract(t_cw: &Isometry3<f64>, d: &Vector6<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
    renormalized(Isometry3::from_parts(Translation3::new(d[3], d[4], d[5]), rot) * t_cw)
}

/// The same pose with its quaternion back on the unit sphere.
///
/// nalgebra's unit quaternions are not renormalised by products, and the inverse is the
/// conjugate: a norm error of 1e-16 grows threefold per frame through the constant-velocity
/// model (v = T_k·T_{k−1}⁻¹, T̂ = v·T_k) and reached 3 % after 35 frames before this.
pub(crate) fn renormalized(mut p: Isometry3<f64>) -> Isometry3<f64> {
    p.rotation.renormalize();
    p
}

/// Optional prior on the camera centre's height (world z): (expected z, 1/σ²).
pub(crate) type HeightPrior = Option<(f64, f64)>;

/// Cost, gradient and Gauss-Newton matrix of the inlier set at a pose.
fn build(
    t_cw: &Isometry3<f64>,
    obs: &[Obs],
    active: &[bool],
    rig: &StereoRig,
    robust: bool,
    prior: HeightPrior,
) -> (f64, Vector6<f64>, Matrix6<f64>) {
    let mut cost = 0.0;
    let mut g = Vector6::zeros();
    let mut h = Matrix6::zeros();
    for (o, &on) in obs.iter().zip(active) {
        if !on {
            continue;
        }
        let Some((e, dof, p)) = residual(t_cw, o, rig) else {
            continue;
        };
        let e2 = e.norm_squared() * o.inv_sigma2;
        let delta2 = if dof == 3 { CHI2_STEREO } else { CHI2_MONO };
        let (w, rho) = if robust && e2 > delta2 {
            let r = e2.sqrt();
            let d = delta2.sqrt();
            (d / r, 2.0 * d * r - delta2)
        } else {
            (1.0, e2)
        };
        cost += rho;
        let j = jacobian(&p, rig, dof == 3);
        let wj = w * o.inv_sigma2;
        g += j.transpose() * e * wj;
        h += j.transpose() * j * wj;
    }
    if let Some((z, info)) = prior {
        // Camera centre C = −Rᵀt; under the left perturbation dC/dv = −Rᵀ, dC/dω = 0.
        let c = t_cw.inverse().translation.vector;
        let e = z - c.z;
        let r = t_cw.rotation.to_rotation_matrix();
        let mut j = Vector6::zeros();
        for k in 0..3 {
            j[3 + k] = r[(k, 2)];
        }
        cost += e * e * info;
        g += j * e * info;
        h += j * j.transpose() * info;
    }
    (cost, g, h)
}

/// Optimises T_cw in place from `obs` (and an optional height prior).
pub(crate) fn optimize_pose(
    t_cw: &mut Isometry3<f64>,
    obs: &[Obs],
    rig: &StereoRig,
    prior: HeightPrior,
) -> PoseFit {
    let mut inliers = vec![true; obs.len()];
    let mut information = Matrix6::zeros();
    for round in 0..4 {
        let robust = round < 3;
        let mut lambda = 1e-3;
        let (mut cost, mut g, mut h) = build(t_cw, obs, &inliers, rig, robust, prior);
        for _ in 0..10 {
            let mut hd = h;
            for k in 0..6 {
                hd[(k, k)] += lambda * h[(k, k)].max(1e-9);
            }
            let Some(step) = hd.cholesky().map(|c| c.solve(&(-g))) else {
                break;
            };
            let cand = retract(t_cw, &step);
            let (c2, g2, h2) = build(&cand, obs, &inliers, rig, robust, prior);
            if c2 <= cost {
                *t_cw = cand;
                (cost, g, h) = (c2, g2, h2);
                lambda = (lambda * 0.3).max(1e-7);
                if step.norm() < 1e-8 {
                    break;
                }
            } else {
                lambda *= 10.0;
            }
        }
        information = h;
        // Reclassify every observation, outliers included: a bad initial pose may have
        // rejected good points.
        for (o, inl) in obs.iter().zip(inliers.iter_mut()) {
            *inl = match residual(t_cw, o, rig) {
                Some((e, dof, _)) => {
                    e.norm_squared() * o.inv_sigma2
                        <= if dof == 3 { CHI2_STEREO } else { CHI2_MONO }
                }
                None => false,
            };
        }
        if inliers.iter().filter(|&&b| b).count() < 10 {
            break;
        }
    }
    let n_inliers = inliers.iter().filter(|&&b| b).count();
    PoseFit {
        inliers,
        n_inliers,
        information,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> StereoRig {
        StereoRig {
            width: 640,
            height: 480,
            fx: 400.0,
            fy: 400.0,
            cx: 320.0,
            cy: 240.0,
            baseline: 0.1,
        }
    }

    #[test]
    fn recovers_a_pose_with_outliers() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.2, -0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.05, -0.03, 0.1),
        );
        let r = rig();
        let mut obs = Vec::new();
        for i in 0..80 {
            let f = i as f64;
            let p_w = Vector3::new(
                (f * 0.37).sin() * 2.0,
                (f * 0.71).cos() * 1.5,
                4.0 + (f * 0.13).sin(),
            );
            let p_c = truth * nalgebra::Point3::from(p_w);
            let u = r.fx * p_c.x / p_c.z + r.cx;
            let v = r.fy * p_c.y / p_c.z + r.cy;
            let mut o = Obs {
                p_w,
                u,
                v,
                ur: (i % 2 == 0).then(|| u - r.bf() / p_c.z),
                inv_sigma2: 1.0,
            };
            if i % 10 == 0 {
                o.u += 40.0; // gross outlier
            }
            obs.push(o);
        }
        let mut t = Isometry3::identity();
        let fit = optimize_pose(&mut t, &obs, &r, None);
        let err = (t.translation.vector - truth.translation.vector).norm();
        assert!(err < 1e-6, "translation error {err}");
        assert!(t.rotation.angle_to(&truth.rotation) < 1e-6);
        assert_eq!(fit.n_inliers, 72);
        assert!((0..80).all(|i| fit.inliers[i] == (i % 10 != 0)));
    }

    #[test]
    fn planar_points_and_a_height_prior_converge_from_half_a_metre_off() {
        let r = rig();
        let truth = Isometry3::<f64>::identity();
        let obs: Vec<Obs> = (0..12)
            .map(|i| {
                let p_w =
                    Vector3::new(-1.0 + 0.2 * i as f64, ((i * 7) % 5) as f64 * 0.3 - 0.6, 5.0);
                Obs {
                    p_w,
                    u: r.fx * p_w.x / 5.0 + r.cx,
                    v: r.fy * p_w.y / 5.0 + r.cy,
                    ur: None,
                    inv_sigma2: 1.0,
                }
            })
            .collect();
        let mut t = Isometry3::translation(0.0, 0.0, 0.5);
        let fit = optimize_pose(&mut t, &obs, &r, Some((0.0, 1e4)));
        assert_eq!(fit.n_inliers, 12);
        assert!(
            (t.translation.vector - truth.translation.vector).norm() < 1e-3,
            "{:?}",
            t.translation
        );
    }
}

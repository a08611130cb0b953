//! Constant-velocity Kalman filter on the ground plane and the EMA output stage.
//!
//! State `[x, y, vx, vy]` in the world ENU frame (metres, metres per second). The process model is
//! continuous white-noise acceleration with spectral density `q` (m²/s³) on each axis, discretised
//! exactly, so predicting in several small steps gives the same covariance as one large step.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4};
use serde::{Deserialize, Serialize};

use crate::error::TrackingError;

/// Largest accepted |time| in seconds (well past any Unix time in f64 seconds).
pub const TIME_LIMIT_S: f64 = 1.0e12;
/// Largest accepted |coordinate| in metres (a mission frame is local; this is 10 000 km).
pub const POSITION_LIMIT_M: f64 = 1.0e7;
/// Largest accepted measurement variance or covariance entry in m².
pub const COVARIANCE_LIMIT_M2: f64 = 1.0e10;

/// Checks a time stamp is finite and in range.
pub fn check_time(t: f64) -> Result<(), TrackingError> {
    if t.is_finite() && t.abs() <= TIME_LIMIT_S {
        Ok(())
    } else {
        Err(TrackingError::BadTime {
            t,
            limit: TIME_LIMIT_S,
        })
    }
}

/// Checks a ground position is finite and in range.
pub fn check_position(p: &Vector2<f64>) -> Result<(), TrackingError> {
    if p.iter()
        .all(|v| v.is_finite() && v.abs() <= POSITION_LIMIT_M)
    {
        Ok(())
    } else {
        Err(TrackingError::BadPosition {
            x: p.x,
            y: p.y,
            limit: POSITION_LIMIT_M,
        })
    }
}

/// Checks a 2×2 measurement covariance is finite, symmetric and positive definite.
///
/// Positive *definite*, not merely semi-definite: a zero variance would let one measurement collapse
/// the track covariance to a singular matrix that no later measurement can correct.
pub fn check_covariance(r: &Matrix2<f64>) -> Result<(), TrackingError> {
    let (c00, c01, c10, c11) = (r[(0, 0)], r[(0, 1)], r[(1, 0)], r[(1, 1)]);
    if !r
        .iter()
        .all(|v| v.is_finite() && v.abs() <= COVARIANCE_LIMIT_M2)
    {
        return Err(TrackingError::CovarianceNotFinite {
            c00,
            c01,
            c10,
            c11,
            limit: COVARIANCE_LIMIT_M2,
        });
    }
    let scale = c00.abs().max(c11.abs()).max(f64::MIN_POSITIVE);
    if (c01 - c10).abs() > 1e-9 * scale {
        return Err(TrackingError::CovarianceNotSymmetric { c01, c10 });
    }
    let det = c00 * c11 - c01 * c10;
    // The determinant test is relative so that a badly conditioned (numerically singular) matrix is
    // rejected too, not only an exactly singular one.
    if c00 <= 0.0 || c11 <= 0.0 || det <= 1e-12 * c00 * c11 {
        return Err(TrackingError::CovarianceNotPositiveDefinite { c00, det });
    }
    Ok(())
}

/// Chi-square gate for a 2-dof innovation: the squared Mahalanobis distance below which a
/// measurement of a correctly modelled target falls with probability `p`.
///
/// For 2 dof the chi-square CDF is `1 - exp(-x/2)`, so the quantile is exact: `-2 ln(1 - p)`.
pub fn chi2_gate_2dof(p: f64) -> Result<f64, TrackingError> {
    if p.is_finite() && p > 0.0 && p < 1.0 {
        Ok(-2.0 * (1.0 - p).ln())
    } else {
        Err(TrackingError::InvalidConfig {
            field: "gate_probability",
            value: p.to_string(),
            reason: "must be in (0, 1)",
        })
    }
}

/// Innovation of a measurement against a predicted state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation {
    /// Measurement minus predicted position (m).
    pub residual: Vector2<f64>,
    /// Innovation covariance `H P Hᵀ + R` (m²).
    pub covariance: Matrix2<f64>,
    /// Squared Mahalanobis distance `yᵀ S⁻¹ y`.
    pub mahalanobis2: f64,
}

/// Linear constant-velocity Kalman filter with Joseph-form update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CvKalman {
    t: f64,
    x: Vector4<f64>,
    p: Matrix4<f64>,
}

fn symmetrize(p: &Matrix4<f64>) -> Matrix4<f64> {
    (p + p.transpose()) * 0.5
}

impl CvKalman {
    /// Starts a filter at time `t` from a position measurement with covariance `r`; the velocity is
    /// unknown: zero mean with standard deviation `velocity_std` (m/s) on each axis.
    pub fn new(
        t: f64,
        position: Vector2<f64>,
        r: &Matrix2<f64>,
        velocity_std: f64,
    ) -> Result<Self, TrackingError> {
        check_time(t)?;
        check_position(&position)?;
        check_covariance(r)?;
        if !(velocity_std.is_finite() && velocity_std > 0.0) {
            return Err(TrackingError::InvalidConfig {
                field: "initial_velocity_std",
                value: velocity_std.to_string(),
                reason: "must be finite and > 0",
            });
        }
        let mut p = Matrix4::zeros();
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        p[(2, 2)] = velocity_std * velocity_std;
        p[(3, 3)] = velocity_std * velocity_std;
        Ok(Self {
            t,
            x: Vector4::new(position.x, position.y, 0.0, 0.0),
            p,
        })
    }

    /// Time of the current state (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// State `[x, y, vx, vy]`.
    pub fn state(&self) -> &Vector4<f64> {
        &self.x
    }

    /// State covariance (4×4, order x, y, vx, vy).
    pub fn covariance(&self) -> &Matrix4<f64> {
        &self.p
    }

    /// Position estimate (m).
    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.x[0], self.x[1])
    }

    /// Velocity estimate (m/s).
    pub fn velocity(&self) -> Vector2<f64> {
        Vector2::new(self.x[2], self.x[3])
    }

    /// Position covariance (m²).
    pub fn position_covariance(&self) -> Matrix2<f64> {
        self.p.fixed_view::<2, 2>(0, 0).into_owned()
    }

    /// Predicts the state to time `t` under white-acceleration noise of spectral density `q` (m²/s³).
    /// The state is unchanged when the step fails.
    pub fn predict_to(&mut self, t: f64, q: f64) -> Result<(), TrackingError> {
        check_time(t)?;
        let dt = t - self.t;
        if dt < 0.0 {
            return Err(TrackingError::TimeReversal {
                from: self.t,
                to: t,
            });
        }
        if dt == 0.0 {
            return Ok(());
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let (a, b, c) = (q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt);
        let qm = Matrix4::new(
            a, 0.0, b, 0.0, //
            0.0, a, 0.0, b, //
            b, 0.0, c, 0.0, //
            0.0, b, 0.0, c,
        );
        let x = f * self.x;
        let p = symmetrize(&(f * self.p * f.transpose() + qm));
        if !x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            return Err(TrackingError::Numerical {
                t,
                what: "prediction overflowed",
            });
        }
        self.t = t;
        self.x = x;
        self.p = p;
        Ok(())
    }

    /// Innovation of position measurement `z` with covariance `r` against the current state.
    pub fn innovation(&self, z: &Vector2<f64>, r: &Matrix2<f64>) -> Innovation {
        let residual = z - self.position();
        let s = self.position_covariance() + r;
        let mahalanobis2 = match s.try_inverse() {
            Some(si) => (residual.transpose() * si * residual)[(0, 0)],
            None => f64::INFINITY,
        };
        Innovation {
            residual,
            covariance: s,
            mahalanobis2,
        }
    }

    /// Updates with position measurement `z` (covariance `r`) using the Joseph form, which keeps the
    /// covariance symmetric positive definite under rounding. The state is unchanged when it fails.
    pub fn update(
        &mut self,
        z: &Vector2<f64>,
        r: &Matrix2<f64>,
    ) -> Result<Innovation, TrackingError> {
        check_position(z)?;
        check_covariance(r)?;
        let inn = self.innovation(z, r);
        let Some(s_inv) = inn.covariance.try_inverse() else {
            return Err(TrackingError::Numerical {
                t: self.t,
                what: "innovation covariance singular",
            });
        };
        let ph: Matrix4x2<f64> = self.p.fixed_view::<4, 2>(0, 0).into_owned();
        let k: Matrix4x2<f64> = ph * s_inv;
        let h = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let ikh = Matrix4::identity() - k * h;
        let p = symmetrize(&(ikh * self.p * ikh.transpose() + k * r * k.transpose()));
        let x = self.x + k * inn.residual;
        if !x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            return Err(TrackingError::Numerical {
                t: self.t,
                what: "update produced non-finite values",
            });
        }
        if p.cholesky().is_none() {
            return Err(TrackingError::Numerical {
                t: self.t,
                what: "updated covariance not positive definite",
            });
        }
        self.x = x;
        self.p = p;
        Ok(inn)
    }
}

/// Exponential moving average of the filtered position: `s ← α·x + (1 − α)·s`, started at the first
/// value. `α = 1` passes the filter output through unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ema {
    alpha: f64,
    value: Option<Vector2<f64>>,
}

impl Ema {
    /// New smoother with weight `alpha` in (0, 1] on the newest value.
    pub fn new(alpha: f64) -> Result<Self, TrackingError> {
        if alpha.is_finite() && alpha > 0.0 && alpha <= 1.0 {
            Ok(Self { alpha, value: None })
        } else {
            Err(TrackingError::InvalidConfig {
                field: "ema_alpha",
                value: alpha.to_string(),
                reason: "must be in (0, 1]",
            })
        }
    }

    /// Feeds one value and returns the smoothed one.
    pub fn push(&mut self, v: Vector2<f64>) -> Vector2<f64> {
        let s = match self.value {
            None => v,
            Some(prev) => prev + (v - prev) * self.alpha,
        };
        self.value = Some(s);
        s
    }

    /// Current smoothed value, if any value was fed.
    pub fn value(&self) -> Option<Vector2<f64>> {
        self.value
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iso(s: f64) -> Matrix2<f64> {
        Matrix2::identity() * s
    }

    #[test]
    fn covariance_validation_rejects_bad_matrices() {
        assert!(check_covariance(&iso(0.01)).is_ok());
        assert!(matches!(
            check_covariance(&Matrix2::new(1.0, 0.0, 0.0, f64::NAN)),
            Err(TrackingError::CovarianceNotFinite { .. })
        ));
        assert!(matches!(
            check_covariance(&Matrix2::new(1.0, 0.5, 0.4, 1.0)),
            Err(TrackingError::CovarianceNotSymmetric { .. })
        ));
        assert!(matches!(
            check_covariance(&Matrix2::new(1.0, 2.0, 2.0, 1.0)),
            Err(TrackingError::CovarianceNotPositiveDefinite { .. })
        ));
        assert!(matches!(
            check_covariance(&Matrix2::new(1.0, 1.0, 1.0, 1.0)),
            Err(TrackingError::CovarianceNotPositiveDefinite { .. })
        ));
        assert!(check_covariance(&iso(-1.0)).is_err());
    }

    #[test]
    fn gate_matches_chi_square_quantile() {
        // 3-sigma probability for 2 dof: the textbook 11.83.
        assert!((chi2_gate_2dof(0.9973).unwrap() - 11.829).abs() < 1e-3);
        // 1 - exp(-x/2) at the gate returns the probability.
        let g = chi2_gate_2dof(0.95).unwrap();
        assert!((1.0 - (-g / 2.0).exp() - 0.95).abs() < 1e-12);
        assert!(chi2_gate_2dof(1.0).is_err());
        assert!(chi2_gate_2dof(f64::NAN).is_err());
    }

    #[test]
    fn static_target_converges() {
        let r = iso(0.04);
        let truth = Vector2::new(2.0, -1.0);
        let mut kf = CvKalman::new(0.0, Vector2::new(2.3, -0.7), &r, 1.0).unwrap();
        // Deterministic symmetric noise pattern so the test does not depend on a generator.
        let offsets = [(0.2, -0.1), (-0.2, 0.1), (0.1, 0.2), (-0.1, -0.2)];
        for k in 1..=400 {
            let t = f64::from(k) * 0.05;
            kf.predict_to(t, 0.001).unwrap();
            let (dx, dy) = offsets[(k as usize) % offsets.len()];
            kf.update(&(truth + Vector2::new(dx, dy)), &r).unwrap();
        }
        assert!((kf.position() - truth).norm() < 0.03, "{:?}", kf.position());
        assert!(kf.velocity().norm() < 0.05);
        // Far below the single-measurement variance.
        assert!(
            kf.position_covariance()[(0, 0)] < 0.04 / 5.0,
            "{}",
            kf.position_covariance()[(0, 0)]
        );
    }

    #[test]
    fn coasting_grows_covariance_and_matches_one_step() {
        let r = iso(0.01);
        let mut kf = CvKalman::new(0.0, Vector2::new(0.0, 0.0), &r, 0.5).unwrap();
        let mut one = kf.clone();
        let mut last = kf.position_covariance()[(0, 0)];
        for k in 1..=30 {
            kf.predict_to(f64::from(k) * 0.1, 0.5).unwrap();
            let now = kf.position_covariance()[(0, 0)];
            assert!(now > last);
            last = now;
        }
        one.predict_to(3.0, 0.5).unwrap();
        assert!((one.covariance() - kf.covariance()).abs().max() < 1e-9);
        // Analytic: var = r + T² σv² + q T³ / 3 for a filter that started with no x–v correlation.
        let expect = 0.01 + 9.0 * 0.25 + 0.5 * 27.0 / 3.0;
        assert!((last - expect).abs() < 1e-9, "{last} vs {expect}");
    }

    #[test]
    fn update_keeps_state_on_bad_input_and_rejects_reversal() {
        let r = iso(0.01);
        let mut kf = CvKalman::new(1.0, Vector2::new(1.0, 1.0), &r, 0.5).unwrap();
        let before = kf.clone();
        assert!(kf.update(&Vector2::new(f64::NAN, 0.0), &r).is_err());
        assert!(
            kf.update(&Vector2::new(0.0, 0.0), &Matrix2::zeros())
                .is_err()
        );
        assert!(matches!(
            kf.predict_to(0.5, 0.1),
            Err(TrackingError::TimeReversal { .. })
        ));
        assert_eq!(kf, before);
    }

    #[test]
    fn ema_weights_newest_by_alpha() {
        let mut e = Ema::new(0.25).unwrap();
        assert_eq!(e.push(Vector2::new(4.0, 0.0)), Vector2::new(4.0, 0.0));
        assert_eq!(e.push(Vector2::new(0.0, 8.0)), Vector2::new(3.0, 2.0));
        assert!(Ema::new(0.0).is_err());
        assert!(Ema::new(1.5).is_err());
        let mut pass = Ema::new(1.0).unwrap();
        pass.push(Vector2::new(1.0, 1.0));
        assert_eq!(pass.push(Vector2::new(5.0, 6.0)), Vector2::new(5.0, 6.0));
    }
}

//! Temporal filter for per-frame altitude estimates: constant-velocity Kalman filter on height
//! with an innovation gate, giving the pose source its height, vertical speed and covariance.
//!
//! Averaging over frames only beats the per-frame error floor set by real car widths when
//! the frames see *different* cars (the drone moves); hovering over the same cars repeats the
//! same width errors, which the filter cannot know. Its sigma assumes independent frames.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::altitude::AltitudeEstimate;

/// Filter errors.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AltitudeFilterError {
    /// A measurement older than the filter state.
    #[error("altitude measurement at t={t_s} s is older than the filter state at t={last_s} s")]
    OutOfOrder {
        /// Measurement time.
        t_s: f64,
        /// Filter time.
        last_s: f64,
    },
    /// Non-finite or non-positive inputs.
    #[error("invalid altitude measurement: t={t_s} s, height {height_m} m, sigma {sigma_m} m")]
    Invalid {
        /// Time.
        t_s: f64,
        /// Height.
        height_m: f64,
        /// Sigma.
        sigma_m: f64,
    },
}

/// Filter settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AltitudeFilterConfig {
    /// White vertical-acceleration spectral density (m²/s³): how fast the height may change.
    pub accel_psd: f64,
    /// Innovation gate in sigmas; measurements outside are rejected.
    pub gate_sigma: f64,
    /// After this many consecutive rejections the filter restarts from the measurement
    /// (a real climb the model was too stiff to follow, or a lost filter).
    pub reset_after_rejects: usize,
    /// Initial vertical-speed sigma (m/s).
    pub initial_speed_sigma: f64,
}

impl Default for AltitudeFilterConfig {
    fn default() -> Self {
        Self {
            accel_psd: 1.0,
            gate_sigma: 3.0,
            reset_after_rejects: 3,
            initial_speed_sigma: 3.0,
        }
    }
}

/// Filter output at one time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FilteredAltitude {
    /// Time (s, caller clock).
    pub t_s: f64,
    /// Height above ground (m).
    pub height_m: f64,
    /// 1-sigma of the height (m).
    pub sigma_m: f64,
    /// Vertical speed, up positive (m/s).
    pub vertical_speed_mps: f64,
    /// Covariance of [height, vertical speed].
    pub covariance: Matrix2<f64>,
    /// Whether the last measurement was accepted by the gate.
    pub accepted: bool,
}

/// Constant-velocity Kalman filter on the drone's height above ground.
#[derive(Debug, Clone)]
pub struct AltitudeFilter {
    cfg: AltitudeFilterConfig,
    state: Option<(f64, Vector2<f64>, Matrix2<f64>)>,
    rejects: usize,
}

impl AltitudeFilter {
    /// A filter with the given settings.
    pub fn new(cfg: AltitudeFilterConfig) -> Self {
        Self {
            cfg,
            state: None,
            rejects: 0,
        }
    }

    /// Fold in one per-frame estimate taken at `t_s`.
    pub fn update(
        &mut self,
        t_s: f64,
        est: &AltitudeEstimate,
    ) -> Result<FilteredAltitude, AltitudeFilterError> {
        let (z, r) = (est.height_m, est.sigma_m);
        if !(t_s.is_finite() && z.is_finite() && r.is_finite() && r > 0.0) {
            return Err(AltitudeFilterError::Invalid {
                t_s,
                height_m: z,
                sigma_m: r,
            });
        }
        let Some((t0, x, p)) = self.state else {
            return Ok(self.reset(t_s, z, r));
        };
        if t_s < t0 {
            return Err(AltitudeFilterError::OutOfOrder { t_s, last_s: t0 });
        }
        let (x, p) = self.propagate(x, p, t_s - t0);
        let s = p[(0, 0)] + r * r;
        let y = z - x[0];
        if y * y > self.cfg.gate_sigma.powi(2) * s {
            self.rejects += 1;
            if self.rejects >= self.cfg.reset_after_rejects.max(1) {
                return Ok(self.reset(t_s, z, r));
            }
            self.state = Some((t_s, x, p));
            return Ok(output(t_s, &x, &p, false));
        }
        self.rejects = 0;
        let k = Vector2::new(p[(0, 0)], p[(1, 0)]) / s;
        let x = x + k * y;
        // Joseph form keeps P symmetric positive semi-definite.
        let i_kh = Matrix2::new(1.0 - k[0], 0.0, -k[1], 1.0);
        let p = i_kh * p * i_kh.transpose() + k * k.transpose() * (r * r);
        self.state = Some((t_s, x, p));
        Ok(output(t_s, &x, &p, true))
    }

    /// The filter's prediction at `t_s` (not before its last update), without a measurement.
    pub fn predict(&self, t_s: f64) -> Option<FilteredAltitude> {
        let (t0, x, p) = self.state?;
        if !(t_s.is_finite() && t_s >= t0) {
            return None;
        }
        let (x, p) = self.propagate(x, p, t_s - t0);
        Some(output(t_s, &x, &p, false))
    }

    fn propagate(&self, x: Vector2<f64>, p: Matrix2<f64>, dt: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let f = Matrix2::new(1.0, dt, 0.0, 1.0);
        let q =
            self.cfg.accel_psd * Matrix2::new(dt.powi(3) / 3.0, dt * dt / 2.0, dt * dt / 2.0, dt);
        (f * x, f * p * f.transpose() + q)
    }

    fn reset(&mut self, t_s: f64, z: f64, r: f64) -> FilteredAltitude {
        let x = Vector2::new(z, 0.0);
        let p = Matrix2::new(r * r, 0.0, 0.0, self.cfg.initial_speed_sigma.powi(2));
        self.state = Some((t_s, x, p));
        self.rejects = 0;
        output(t_s, &x, &p, true)
    }
}

impl Default for AltitudeFilter {
    fn default() -> Self {
        Self::new(AltitudeFilterConfig::default())
    }
}

fn output(t_s: f64, x: &Vector2<f64>, p: &Matrix2<f64>, accepted: bool) -> FilteredAltitude {
    FilteredAltitude {
        t_s,
        height_m: x[0],
        sigma_m: p[(0, 0)].max(0.0).sqrt(),
        vertical_speed_mps: x[1],
        covariance: *p,
        accepted,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn est(h: f64, s: f64) -> AltitudeEstimate {
        AltitudeEstimate {
            height_m: h,
            sigma_m: s,
            used: 5,
            rejected: 0,
            filtered: 0,
            ..AltitudeEstimate::default()
        }
    }

    #[test]
    fn averages_independent_frames_and_tracks_a_climb() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut f = AltitudeFilter::default();
        let mut last = None;
        // 10 Hz for 20 s, climbing at 1 m/s from 30 m; per-frame sigma 0.6 m.
        for k in 0..200 {
            let t = f64::from(k) * 0.1;
            let truth = 30.0 + t;
            let n: f64 = StandardNormal.sample(&mut rng);
            last = Some((truth, f.update(t, &est(truth + 0.6 * n, 0.6)).unwrap()));
        }
        let (truth, out) = last.unwrap();
        // Better than one frame (0.6 m), and consistent with the truth.
        assert!(out.sigma_m < 0.7 * 0.6, "{out:?}");
        assert!(
            (out.height_m - truth).abs() < 3.0 * out.sigma_m,
            "{out:?} vs {truth}"
        );
        let speed_sigma = out.covariance[(1, 1)].sqrt();
        assert!(
            (out.vertical_speed_mps - 1.0).abs() < 3.0 * speed_sigma,
            "{out:?}"
        );
    }

    #[test]
    fn gate_rejects_outlier_then_resets_on_persistent_jump() {
        let mut f = AltitudeFilter::default();
        for k in 0..20 {
            f.update(f64::from(k) * 0.1, &est(40.0, 0.5)).unwrap();
        }
        let out = f.update(2.0, &est(20.0, 0.5)).unwrap();
        assert!(!out.accepted && (out.height_m - 40.0).abs() < 0.5);
        f.update(2.1, &est(20.0, 0.5)).unwrap();
        let out = f.update(2.2, &est(20.0, 0.5)).unwrap();
        assert!(
            out.accepted && (out.height_m - 20.0).abs() < 1e-9,
            "{out:?}"
        );
    }

    #[test]
    fn prediction_uncertainty_grows_and_bad_input_rejected() {
        let mut f = AltitudeFilter::default();
        assert!(f.predict(0.0).is_none());
        f.update(0.0, &est(50.0, 1.0)).unwrap();
        let a = f.predict(1.0).unwrap().sigma_m;
        let b = f.predict(5.0).unwrap().sigma_m;
        assert!(b > a && a > 1.0);
        assert!(matches!(
            f.update(-1.0, &est(50.0, 1.0)),
            Err(AltitudeFilterError::OutOfOrder { .. })
        ));
        assert!(f.update(1.0, &est(f64::NAN, 1.0)).is_err());
        assert!(f.update(1.0, &est(50.0, 0.0)).is_err());
    }
}

//! GPS and VO together: fixes correct the odometry's drift, the odometry bridges dropouts.
//!
//! A translation offset world ← VO, updated by a per-axis Kalman step at each fix; between
//! fixes the position variance grows by what the odometry's own covariance gained since the
//! last fix (distance travelled, re-initialisations). Attitude is the odometry's (GPS has none).
//! Positions are the camera's; the caller applies the camera → body lever arm.

use nalgebra::{Isometry3, Matrix6, Translation3, Vector3};

use crate::error::VoError;
use crate::tracker::{TrackingState, VoEstimate};

/// Fixes further than this many σ from the prediction are refused (while VO tracks).
const GATE_SIGMA: f64 = 5.0;

/// A pose in the world frame from VO anchored by GPS.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchoredPose {
    /// Camera → world.
    pub pose: Isometry3<f64>,
    /// Covariance of [x, y, z, roll, pitch, yaw] (m², rad²).
    pub covariance: Matrix6<f64>,
    /// The odometry's state for this frame (`Lost` frames keep their flag).
    pub state: TrackingState,
    /// Whether a GPS fix has corrected the trajectory yet.
    pub gps_anchored: bool,
}

/// VO trajectory anchored to GPS fixes.
#[derive(Debug, Clone, Default)]
pub struct GpsAnchor {
    offset: Vector3<f64>,
    /// Position variance (per axis, m²) just after the last fix; None before any fix.
    var_at_fix: Option<[f64; 3]>,
    /// The odometry's own variance (per axis) at the last fix.
    vo_var_at_fix: [f64; 3],
    last: Option<VoEstimate>,
}

impl GpsAnchor {
    /// No fix yet: poses are the odometry's own.
    pub fn new() -> Self {
        Self::default()
    }

    fn variance(&self, est: &VoEstimate) -> [f64; 3] {
        std::array::from_fn(|k| {
            let vo = est.covariance[(k, k)];
            match self.var_at_fix {
                Some(v) => v[k] + (vo - self.vo_var_at_fix[k]).max(0.0),
                None => vo,
            }
        })
    }

    /// Places one odometry estimate in the world.
    pub fn on_vo(&mut self, est: &VoEstimate) -> AnchoredPose {
        let var = self.variance(est);
        let mut covariance = est.covariance;
        for (k, v) in var.iter().enumerate() {
            covariance[(k, k)] = *v;
        }
        self.last = Some(est.clone());
        AnchoredPose {
            pose: Translation3::from(self.offset) * est.pose,
            covariance,
            state: est.state,
            gps_anchored: self.var_at_fix.is_some(),
        }
    }

    /// A GPS position of the camera (world ENU, m) with its σ per axis (m), at the time of the
    /// last odometry estimate. Ok(false): refused by the gate (a jump while VO tracks).
    pub fn on_gps(&mut self, position: Vector3<f64>, sigma_m: f64) -> Result<bool, VoError> {
        self.on_gps_axes(position, [sigma_m; 3])
    }

    /// Like [`GpsAnchor::on_gps`] with a σ for each axis (m): GPS is typically twice as
    /// uncertain vertically as horizontally.
    pub fn on_gps_axes(
        &mut self,
        position: Vector3<f64>,
        sigma_m: [f64; 3],
    ) -> Result<bool, VoError> {
        if !position.iter().all(|v| v.is_finite()) {
            return Err(VoError::Param {
                what: "GPS position",
                value: f64::NAN,
                expected: "finite",
            });
        }
        for s in sigma_m {
            crate::error::positive("GPS sigma", s)?;
        }
        let last = self
            .last
            .clone()
            .ok_or_else(|| VoError::Degenerate("a GPS fix before any odometry estimate".into()))?;
        let p = self.offset + last.pose.translation.vector;
        let var = self.variance(&last);
        let r: [f64; 3] = std::array::from_fn(|k| sigma_m[k] * sigma_m[k]);
        let first = self.var_at_fix.is_none();
        let gated = !first && last.state == TrackingState::Tracking;
        if gated
            && (0..3).any(|k| (position[k] - p[k]).powi(2) > GATE_SIGMA.powi(2) * (var[k] + r[k]))
        {
            return Ok(false);
        }
        let mut after = [0.0; 3];
        for k in 0..3 {
            // The first fix places the trajectory outright (VO's start is arbitrary in world).
            let gain = if first { 1.0 } else { var[k] / (var[k] + r[k]) };
            self.offset[k] += gain * (position[k] - p[k]);
            after[k] = if first { r[k] } else { (1.0 - gain) * var[k] };
        }
        self.var_at_fix = Some(after);
        self.vo_var_at_fix = std::array::from_fn(|k| last.covariance[(k, k)]);
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est(x: f64, distance: f64, state: TrackingState) -> VoEstimate {
        let var = 0.01f64.powi(2) + (0.02 * distance).powi(2);
        VoEstimate {
            timestamp: 0.0,
            pose: Isometry3::translation(x, 0.0, 1.0),
            state,
            covariance: Matrix6::from_diagonal_element(var),
            inliers: 100,
            keyframe: false,
            distance_m: distance,
        }
    }

    #[test]
    fn fixes_pull_a_drifting_trajectory_back_and_dropouts_grow_the_variance() {
        let mut a = GpsAnchor::new();
        // VO drifts 5 %: at true x = 10 it says 10.5. GPS says 10 (σ 0.5), then 20.
        a.on_vo(&est(0.0, 0.0, TrackingState::Tracking));
        assert!(a.on_gps(Vector3::new(0.0, 0.0, 1.0), 0.5).expect("fix"));
        let before = a.on_vo(&est(10.5, 10.0, TrackingState::Tracking));
        assert!(a.on_gps(Vector3::new(10.0, 0.0, 1.0), 0.5).expect("fix"));
        let after = a.on_vo(&est(10.5, 10.0, TrackingState::Tracking));
        assert!(
            after.pose.translation.x < before.pose.translation.x - 0.1,
            "{}",
            after.pose.translation.x
        );
        assert!(after.covariance[(0, 0)] < before.covariance[(0, 0)]);
        // A dropout: 10 m more without fixes, σ² grows by what the odometry admits.
        let later = a.on_vo(&est(21.0, 20.0, TrackingState::Tracking));
        let grown = later.covariance[(0, 0)] - after.covariance[(0, 0)];
        let vo_growth = (0.02f64 * 20.0).powi(2) - (0.02f64 * 10.0).powi(2);
        assert!((grown - vo_growth).abs() < 1e-9, "{grown} vs {vo_growth}");
        assert!(later.gps_anchored);
    }

    #[test]
    fn a_gps_jump_is_refused_while_tracking_but_accepted_after_a_loss() {
        let mut a = GpsAnchor::new();
        a.on_vo(&est(0.0, 0.0, TrackingState::Tracking));
        assert!(a.on_gps(Vector3::new(0.0, 0.0, 1.0), 0.5).expect("fix"));
        a.on_vo(&est(1.0, 1.0, TrackingState::Tracking));
        assert!(!a.on_gps(Vector3::new(60.0, 0.0, 1.0), 0.5).expect("gated"));
        let lost = a.on_vo(&est(1.0, 1.0, TrackingState::Lost));
        assert_eq!(
            lost.state,
            TrackingState::Lost,
            "the flag survives the anchoring"
        );
        assert!(
            a.on_gps(Vector3::new(60.0, 0.0, 1.0), 0.5)
                .expect("after a loss")
        );
    }

    #[test]
    fn per_axis_sigmas_weigh_each_axis() {
        let mut a = GpsAnchor::new();
        a.on_vo(&est(0.0, 0.0, TrackingState::Tracking));
        assert!(a.on_gps(Vector3::new(0.0, 0.0, 1.0), 0.5).expect("fix"));
        a.on_vo(&est(10.0, 10.0, TrackingState::Tracking));
        // 0.3 m off in x and z alike; z's fix is ten times less certain, so it pulls less.
        assert!(
            a.on_gps_axes(Vector3::new(9.7, 0.0, 0.7), [0.5, 0.5, 5.0])
                .expect("fix")
        );
        let p = a.on_vo(&est(10.0, 10.0, TrackingState::Tracking));
        let dx = 10.0 - p.pose.translation.x;
        let dz = 1.0 - p.pose.translation.z;
        assert!(dx > 0.05 && dz > 0.0 && dz < 0.1 * dx, "dx {dx} dz {dz}");
        assert!(p.covariance[(2, 2)] > p.covariance[(0, 0)]);
        assert!(a.on_gps_axes(Vector3::zeros(), [0.5, 0.0, 1.0]).is_err());
    }

    #[test]
    fn bad_fixes_are_refused() {
        let mut a = GpsAnchor::new();
        assert!(a.on_gps(Vector3::zeros(), 1.0).is_err(), "no odometry yet");
        a.on_vo(&est(0.0, 0.0, TrackingState::Tracking));
        assert!(a.on_gps(Vector3::new(f64::NAN, 0.0, 0.0), 1.0).is_err());
        assert!(a.on_gps(Vector3::zeros(), 0.0).is_err());
    }
}

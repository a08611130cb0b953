//! Measurements, track snapshots, events, counters and configuration.

use std::collections::BTreeMap;
use std::fmt;

use nalgebra::{Matrix2, Matrix4, Vector2};
use serde::{Deserialize, Serialize};

use crate::error::TrackingError;
use crate::kalman::{check_covariance, check_position, check_time, chi2_gate_2dof};

/// Identifies the robot (or camera) a measurement came from.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SourceId(pub String);

impl From<&str> for SourceId {
    fn from(s: &str) -> Self {
        Self(s.to_owned())
    }
}

impl From<String> for SourceId {
    fn from(s: String) -> Self {
        Self(s)
    }
}

impl fmt::Display for SourceId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Stable track identifier, assigned monotonically from 1 and never reused within a tracker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TrackId(pub u64);

impl fmt::Display for TrackId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// One localized detection on the ground plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// Capture time in seconds (any epoch, the same for all sources).
    pub t: f64,
    /// Robot or camera that produced it.
    pub source: SourceId,
    /// Position in the world ENU frame (m).
    pub position: Vector2<f64>,
    /// Position covariance (m²), symmetric positive definite; this is where per-robot noise comes in.
    pub covariance: Matrix2<f64>,
    /// Detector class label.
    pub class: String,
    /// Detector confidence.
    pub score: f32,
    /// Caller's reference (for example a detection row id), carried to the track snapshot.
    pub meta: Option<u64>,
}

impl Measurement {
    /// Checks time, position, covariance and score.
    pub fn validate(&self) -> Result<(), TrackingError> {
        check_time(self.t)?;
        check_position(&self.position)?;
        check_covariance(&self.covariance)?;
        if !self.score.is_finite() {
            return Err(TrackingError::BadScore { score: self.score });
        }
        Ok(())
    }
}

/// Life-cycle state of a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrackStatus {
    /// Born from an unassociated measurement; not yet trusted, never reported as a victim.
    Tentative,
    /// Passed the M-of-N confirmation test.
    Confirmed,
}

/// Why a track was deleted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DeleteReason {
    /// Every source that saw the track missed it too often in its recent scans (M-of-N).
    Misses,
    /// No measurement for longer than the coasting limit.
    Coasted,
    /// The filter failed numerically (overflow from absurd input).
    Numerical,
}

/// Snapshot of one track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Track {
    /// Stable id.
    pub id: TrackId,
    /// Tentative or confirmed.
    pub status: TrackStatus,
    /// Time of the state below (s): the last update or the last release horizon while coasting.
    pub t: f64,
    /// Filtered position (m).
    pub position: Vector2<f64>,
    /// Filtered velocity (m/s).
    pub velocity: Vector2<f64>,
    /// State covariance, order x, y, vx, vy.
    pub covariance: Matrix4<f64>,
    /// EMA of the filtered position, updated at each measurement update (m).
    pub smoothed_position: Vector2<f64>,
    /// Capture time of the first measurement (s).
    pub first_seen: f64,
    /// Capture time of the last associated measurement (s).
    pub last_seen: f64,
    /// Number of associated measurements.
    pub hits: u64,
    /// Associated measurements per source.
    pub sources: BTreeMap<SourceId, u64>,
    /// Majority class label (ties: alphabetically first).
    pub class: String,
    /// Highest detector score seen.
    pub max_score: f32,
    /// Mean detector score of associated measurements.
    pub mean_score: f32,
    /// `meta` of the last associated measurement.
    pub last_meta: Option<u64>,
    /// Bounded history of filtered positions `(t, x, y)` at each update, oldest first. A
    /// persistent vector: copies of a track (a snapshot of the map) share its chunks.
    pub history: imbl::Vector<(f64, f64, f64)>,
}

impl Track {
    /// Constant-velocity extrapolation of the filtered position to time `t`.
    pub fn position_at(&self, t: f64) -> Vector2<f64> {
        self.position + self.velocity * (t - self.t)
    }

    /// Whether the track is confirmed.
    pub fn is_confirmed(&self) -> bool {
        self.status == TrackStatus::Confirmed
    }
}

/// What happened to tracks during one `advance_to`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum TrackEvent {
    /// A tentative track was started.
    Born {
        /// Track id.
        id: TrackId,
        /// Capture time (s).
        t: f64,
        /// Initial position (m).
        position: Vector2<f64>,
    },
    /// A tentative track passed confirmation.
    Confirmed {
        /// Track id.
        id: TrackId,
        /// Capture time (s).
        t: f64,
    },
    /// A confirmed track took a measurement.
    Updated {
        /// Track id.
        id: TrackId,
        /// Capture time (s).
        t: f64,
        /// Source of the measurement.
        source: SourceId,
        /// Filtered position (m).
        position: Vector2<f64>,
        /// EMA-smoothed position (m).
        smoothed_position: Vector2<f64>,
        /// Filtered velocity (m/s).
        velocity: Vector2<f64>,
    },
    /// A track was removed.
    Deleted {
        /// Track id.
        id: TrackId,
        /// Time of deletion (s).
        t: f64,
        /// Why.
        reason: DeleteReason,
        /// Whether it had been confirmed.
        was_confirmed: bool,
    },
    /// Two confirmed tracks turned out to be one target seen twice (see
    /// [`TrackerConfig::merge_after_scans`]): `id` was folded into `into` and no longer exists.
    Merged {
        /// The track that is gone.
        id: TrackId,
        /// The track that carries on with both records.
        into: TrackId,
        /// Capture time of the scan that decided it (s).
        t: f64,
    },
}

/// Running counters, never reset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Measurements accepted into the reordering buffer.
    pub accepted: u64,
    /// Measurements rejected as invalid (NaN, bad covariance, ...).
    pub invalid: u64,
    /// Measurements older than the release horizon.
    pub late: u64,
    /// Measurements already received (same source and capture time).
    pub duplicate: u64,
    /// Measurements dropped because the buffer was full.
    pub buffer_full: u64,
    /// Scans processed (one source, one capture time).
    pub scans: u64,
    /// Measurements processed out of the buffer.
    pub processed: u64,
    /// Measurements assigned to a track.
    pub associated: u64,
    /// Measurements outside the gate of every track.
    pub gated_out: u64,
    /// Unassigned measurements inside some track's gate, not allowed to start a track.
    pub suppressed_births: u64,
    /// Tracks born.
    pub births: u64,
    /// Tracks confirmed.
    pub confirmations: u64,
    /// Tracks deleted.
    pub deletions: u64,
    /// Filter steps that failed numerically.
    pub numerical_failures: u64,
    /// Measurements applied to a track already ahead of them (released behind a newer scan of
    /// the same track); applied at the track's time, an error of about speed × delay.
    pub out_of_sequence: u64,
    /// Confirmed tracks folded into another as duplicates of one target.
    #[serde(default)]
    pub merges: u64,
}

/// Tracker parameters; see docs/tracking.md for why each default is what it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// Reordering window (s): measurements are held at most this long past the newest
    /// `advance_to` time (less once every live source has delivered past them).
    pub reorder_window_s: f64,
    /// A source not heard from for this long (s) is no longer waited for by the reordering.
    pub source_timeout_s: f64,
    /// Scans wait only for sources whose recent measurements (over `source_timeout_s`) came
    /// within this distance (m) of theirs: far-apart robots do not hold each other back.
    pub independence_margin_m: f64,
    /// White-acceleration spectral density per axis (m²/s³).
    pub process_noise_psd: f64,
    /// Prior velocity standard deviation of a new track per axis (m/s).
    pub initial_velocity_std: f64,
    /// EMA weight on the newest filtered position, in (0, 1].
    pub ema_alpha: f64,
    /// Gate probability for the chi-square test on the innovation (2 dof).
    pub gate_probability: f64,
    /// A measurement further than this from a track's predicted position (m) is never
    /// associated with it, whatever the covariances say; 0 = no limit. A track coasting for
    /// seconds has a gate many metres wide, and without this bound it took in clutter far away.
    pub max_gate_distance_m: f64,
    /// Confirmation: hits needed (M) ...
    pub confirm_hits: u32,
    /// ... within the last N scans of one source.
    pub confirm_window: u32,
    /// Deletion of a confirmed track: fewer than this many hits ...
    pub delete_min_hits: u32,
    /// ... within the last N scans of every source that saw it.
    pub delete_window: u32,
    /// A confirmed track with no measurement for this long (s) is deleted.
    pub max_coast_s: f64,
    /// A tentative track with no measurement for this long (s) is deleted.
    pub tentative_max_coast_s: f64,
    /// Two confirmed tracks are one target seen twice after this many scans in which a
    /// measurement inside both gates went to one and the other got nothing, with no scan in
    /// between that updated both; the younger is then merged into the older. Two real people
    /// side by side give two detections per frame and keep both tracks updated; one person seen
    /// by robots with different biases, or a track split by an outlier, makes the tracks take
    /// turns. 0 disables.
    pub merge_after_scans: u32,
    /// Positions kept in each track's history.
    pub history_len: usize,
    /// Capacity of the reordering buffer (measurements).
    pub max_buffered: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            reorder_window_s: 0.3,
            source_timeout_s: 2.0,
            independence_margin_m: 5.0,
            process_noise_psd: 0.5,
            initial_velocity_std: 1.0,
            ema_alpha: 0.5,
            gate_probability: 0.9973,
            max_gate_distance_m: 3.0,
            confirm_hits: 4,
            confirm_window: 6,
            delete_min_hits: 1,
            delete_window: 90,
            max_coast_s: 5.0,
            tentative_max_coast_s: 1.0,
            merge_after_scans: 8,
            history_len: 512,
            max_buffered: 100_000,
        }
    }
}

fn bad(field: &'static str, value: impl fmt::Display, reason: &'static str) -> TrackingError {
    TrackingError::InvalidConfig {
        field,
        value: value.to_string(),
        reason,
    }
}

/// Longest hit/miss window a track keeps per source.
pub const MAX_WINDOW: u32 = 128;

impl TrackerConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), TrackingError> {
        let nonneg = |field, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, v, "must be finite and >= 0"))
            }
        };
        let pos = |field, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, v, "must be finite and > 0"))
            }
        };
        nonneg("reorder_window_s", self.reorder_window_s)?;
        pos("source_timeout_s", self.source_timeout_s)?;
        nonneg("independence_margin_m", self.independence_margin_m)?;
        nonneg("process_noise_psd", self.process_noise_psd)?;
        nonneg("max_gate_distance_m", self.max_gate_distance_m)?;
        pos("initial_velocity_std", self.initial_velocity_std)?;
        pos("max_coast_s", self.max_coast_s)?;
        pos("tentative_max_coast_s", self.tentative_max_coast_s)?;
        if !(self.ema_alpha.is_finite() && self.ema_alpha > 0.0 && self.ema_alpha <= 1.0) {
            return Err(bad("ema_alpha", self.ema_alpha, "must be in (0, 1]"));
        }
        chi2_gate_2dof(self.gate_probability)?;
        if self.confirm_window == 0 || self.confirm_window > MAX_WINDOW {
            return Err(bad(
                "confirm_window",
                self.confirm_window,
                "must be in 1..=128",
            ));
        }
        if self.confirm_hits == 0 || self.confirm_hits > self.confirm_window {
            return Err(bad(
                "confirm_hits",
                self.confirm_hits,
                "must be in 1..=confirm_window",
            ));
        }
        if self.delete_window == 0 || self.delete_window > MAX_WINDOW {
            return Err(bad(
                "delete_window",
                self.delete_window,
                "must be in 1..=128",
            ));
        }
        if self.delete_min_hits == 0 || self.delete_min_hits > self.delete_window {
            return Err(bad(
                "delete_min_hits",
                self.delete_min_hits,
                "must be in 1..=delete_window",
            ));
        }
        if self.history_len == 0 {
            return Err(bad("history_len", self.history_len, "must be >= 1"));
        }
        if self.max_buffered == 0 {
            return Err(bad("max_buffered", self.max_buffered, "must be >= 1"));
        }
        Ok(())
    }
}

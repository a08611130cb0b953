//! Errors of the tracking crate.

use thiserror::Error;

/// Everything that can go wrong in the tracker; each variant carries the offending values.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrackingError {
    /// A time stamp is NaN, infinite or beyond the supported range.
    #[error("time {t} s is not finite or beyond ±{limit} s")]
    BadTime {
        /// The offending time in seconds.
        t: f64,
        /// The supported magnitude.
        limit: f64,
    },
    /// A position is NaN, infinite or beyond the supported range.
    #[error("position ({x}, {y}) m is not finite or beyond ±{limit} m")]
    BadPosition {
        /// East coordinate in metres.
        x: f64,
        /// North coordinate in metres.
        y: f64,
        /// The supported magnitude.
        limit: f64,
    },
    /// A measurement covariance holds NaN/inf or absurdly large entries.
    #[error(
        "covariance [[{c00}, {c01}], [{c10}, {c11}]] m² has non-finite or out-of-range entries (limit {limit} m²)"
    )]
    CovarianceNotFinite {
        /// Entry (0,0).
        c00: f64,
        /// Entry (0,1).
        c01: f64,
        /// Entry (1,0).
        c10: f64,
        /// Entry (1,1).
        c11: f64,
        /// The supported magnitude.
        limit: f64,
    },
    /// A measurement covariance is not symmetric.
    #[error("covariance is not symmetric: c01 = {c01}, c10 = {c10}")]
    CovarianceNotSymmetric {
        /// Entry (0,1).
        c01: f64,
        /// Entry (1,0).
        c10: f64,
    },
    /// A measurement covariance is not positive definite.
    #[error("covariance is not positive definite: c00 = {c00}, determinant = {det}")]
    CovarianceNotPositiveDefinite {
        /// Entry (0,0).
        c00: f64,
        /// Determinant.
        det: f64,
    },
    /// A detection score is NaN or infinite.
    #[error("score {score} is not finite")]
    BadScore {
        /// The offending score.
        score: f32,
    },
    /// A configuration value is out of its valid range.
    #[error("config field `{field}` = {value} is invalid: {reason}")]
    InvalidConfig {
        /// Field name.
        field: &'static str,
        /// Value as text.
        value: String,
        /// What is expected.
        reason: &'static str,
    },
    /// A filter step produced non-finite or non-positive-definite numbers; the state was left as it was.
    #[error("filter step at t = {t} s failed numerically: {what}")]
    Numerical {
        /// Time of the failed step.
        t: f64,
        /// What failed.
        what: &'static str,
    },
    /// A filter was asked to predict backwards in time.
    #[error("cannot predict from t = {from} s back to t = {to} s")]
    TimeReversal {
        /// Filter time.
        from: f64,
        /// Requested time.
        to: f64,
    },
    /// A measurement arrived after its capture time was already released (older than the reordering window).
    #[error("measurement from `{source_id}` at t = {t} s is late: release horizon is {horizon} s")]
    Late {
        /// Source of the measurement.
        source_id: String,
        /// Capture time.
        t: f64,
        /// Current release horizon.
        horizon: f64,
    },
    /// The same measurement (same source and capture time) was already received.
    #[error("duplicate measurement from `{source_id}` at t = {t} s")]
    Duplicate {
        /// Source of the measurement.
        source_id: String,
        /// Capture time.
        t: f64,
    },
    /// The reordering buffer is full; `advance_to` has not been called often enough.
    #[error("reordering buffer full ({capacity} measurements); call advance_to more often")]
    BufferFull {
        /// Configured capacity.
        capacity: usize,
    },
}

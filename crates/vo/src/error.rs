//! Errors of the VO crate.

/// What went wrong, with the value or size that was refused.
#[derive(Debug, thiserror::Error)]
pub enum VoError {
    /// An image whose size or buffer does not fit what was configured.
    #[error("image: {0}")]
    Image(String),
    /// A non-finite or out-of-range parameter.
    #[error("invalid {what}: {value} (expected {expected})")]
    Param {
        /// The parameter.
        what: &'static str,
        /// Its value.
        value: f64,
        /// The accepted range.
        expected: &'static str,
    },
    /// A calibration that could not be read or is degenerate.
    #[error("calibration: {0}")]
    Calibration(String),
    /// Geometry that cannot give an answer (too few points, singular system).
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
}

/// Refuses a non-finite or non-positive value.
pub(crate) fn positive(what: &'static str, value: f64) -> Result<f64, VoError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(VoError::Param {
            what,
            value,
            expected: "a finite value > 0",
        })
    }
}

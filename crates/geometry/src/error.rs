//! The one error type of the crate.

use thiserror::Error;

/// Everything that can go wrong in a geometry computation; each variant carries the offending values.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeometryError {
    /// An input value was NaN or infinite.
    #[error("non-finite input for {what}: {value}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The value seen.
        value: f64,
    },
    /// A scalar parameter lies outside its valid range.
    #[error("{what} = {value} is out of range ({expected})")]
    OutOfRange {
        /// Which parameter.
        what: &'static str,
        /// The value seen.
        value: f64,
        /// The valid range, in words.
        expected: &'static str,
    },
    /// Image size with a zero dimension.
    #[error("invalid image size {width}x{height}")]
    InvalidImageSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// Focal lengths must be positive and finite.
    #[error("invalid focal length fx={fx}, fy={fy}")]
    InvalidFocalLength {
        /// Horizontal focal length in pixels.
        fx: f64,
        /// Vertical focal length in pixels.
        fy: f64,
    },
    /// Iterative undistortion did not converge (the pixel lies outside the distortion model's valid region).
    #[error(
        "undistortion of pixel ({x}, {y}) did not converge after {iterations} iterations (residual {residual_px} px)"
    )]
    UndistortDiverged {
        /// Pixel x.
        x: f64,
        /// Pixel y.
        y: f64,
        /// Iterations run.
        iterations: usize,
        /// Remaining reprojection residual in pixels.
        residual_px: f64,
    },
    /// Too few point correspondences for the estimation.
    #[error("need at least {needed} point correspondences, got {got}")]
    TooFewPoints {
        /// Minimum required.
        needed: usize,
        /// Number supplied.
        got: usize,
    },
    /// Source and destination point lists differ in length.
    #[error("correspondence lists differ in length: {src} source vs {dst} destination points")]
    LengthMismatch {
        /// Number of source points.
        src: usize,
        /// Number of destination points.
        dst: usize,
    },
    /// Point configuration does not determine a homography (collinear, duplicated or clustered points).
    #[error("degenerate point configuration: {reason}")]
    DegenerateConfiguration {
        /// What is wrong with the points.
        reason: String,
    },
    /// A matrix that must be invertible is (numerically) singular.
    #[error("singular {what} (condition estimate {condition:e})")]
    Singular {
        /// Which matrix.
        what: &'static str,
        /// Ratio of largest to smallest singular value (infinite if exactly singular).
        condition: f64,
    },
    /// A point maps to infinity under a projective transform (lies on the vanishing line).
    #[error("point ({x}, {y}) maps to infinity (w = {w:e})")]
    PointAtInfinity {
        /// Point x.
        x: f64,
        /// Point y.
        y: f64,
        /// Homogeneous scale after mapping.
        w: f64,
    },
    /// A point lies on the far side of a homography's vanishing line (w < 0): for a
    /// pixel -> ground homography, above the horizon or behind the camera.
    #[error("point ({x}, {y}) is beyond the horizon of this homography (w = {w:e})")]
    BeyondHorizon {
        /// Point x.
        x: f64,
        /// Point y.
        y: f64,
        /// Homogeneous scale after mapping.
        w: f64,
    },
    /// Invalid estimator parameter (threshold, iteration count).
    #[error("invalid parameter {what} = {value} ({expected})")]
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// The value seen.
        value: f64,
        /// What is allowed.
        expected: &'static str,
    },
    /// A ray is (nearly) parallel to the ground plane.
    #[error("ray is parallel to the ground plane (world ray z-component {dz:e})")]
    RayParallel {
        /// Vertical component of the world-frame ray direction.
        dz: f64,
    },
    /// The ray meets the ground plane behind the camera.
    #[error("ground plane is behind the camera along this ray (parameter t = {t})")]
    BehindCamera {
        /// Ray parameter at the intersection (negative = behind).
        t: f64,
    },
    /// A point lies behind the camera (z <= 0 in the optical frame).
    #[error("point is behind the camera (optical z = {z})")]
    PointBehindCamera {
        /// Optical-frame depth.
        z: f64,
    },
    /// A covariance matrix is not symmetric positive semi-definite.
    #[error("invalid covariance: {reason}")]
    InvalidCovariance {
        /// Why it was rejected.
        reason: String,
    },
    /// RANSAC could not find a model with enough inliers.
    #[error(
        "RANSAC found no consensus: best {best_inliers} inliers of {total} (threshold {threshold})"
    )]
    NoConsensus {
        /// Largest inlier set found.
        best_inliers: usize,
        /// Number of correspondences.
        total: usize,
        /// Inlier threshold used (destination units).
        threshold: f64,
    },
    /// A calibration file could not be parsed.
    #[error("calibration parse error: {0}")]
    CalibrationParse(String),
}

/// Returns `Err(NonFinite)` when `value` is NaN or infinite.
pub(crate) fn finite(what: &'static str, value: f64) -> Result<f64, GeometryError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(GeometryError::NonFinite { what, value })
    }
}

//! Errors of the terrain crate.

use thiserror::Error;

/// Everything that can go wrong when estimating marker elevation or building the map.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TerrainError {
    /// An input number is NaN or infinite.
    #[error("{what} is not finite ({value})")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// An input that must be strictly positive is not.
    #[error("{what} must be > 0, got {value}")]
    NotPositive {
        /// Which input.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// An input that must be non-negative is negative.
    #[error("{what} must be >= 0, got {value}")]
    Negative {
        /// Which input.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A pixel box has no width (or is inverted).
    #[error("marker box has non-positive width: x_min {x_min} >= x_max {x_max}")]
    BoxWidth {
        /// Left edge, px.
        x_min: f64,
        /// Right edge, px.
        x_max: f64,
    },
    /// A pixel box has no height (or is inverted).
    #[error("marker box has non-positive height: y_min {y_min} >= y_max {y_max}")]
    BoxHeight {
        /// Top edge, px.
        y_min: f64,
        /// Bottom edge, px.
        y_max: f64,
    },
    /// Opposite edge rays coincide, so the marker has no angular size.
    #[error("edge rays coincide: angular width {width_rad} rad")]
    ZeroWidth {
        /// Angle between the two edge rays, rad.
        width_rad: f64,
    },
    /// A ray (or the fitted marker direction) points away from the scene.
    #[error("marker is behind the camera: ray z = {z_cam} in the camera optical frame")]
    BehindCamera {
        /// z component of the unit ray in the camera optical frame.
        z_cam: f64,
    },
    /// Not enough silhouette rays to measure the angular size.
    #[error(
        "silhouette needs left+right or top+bottom edge rays (left {left}, right {right}, top {top}, bottom {bottom})"
    )]
    MissingEdges {
        /// Left edge present.
        left: bool,
        /// Right edge present.
        right: bool,
        /// Top edge present.
        top: bool,
        /// Bottom edge present.
        bottom: bool,
    },
    /// The silhouette rays do not describe a circular cone.
    #[error("silhouette rays do not fit a cone around the marker (|w| = {norm})")]
    DegenerateSilhouette {
        /// Norm of the fitted cone vector; a real cone has |w| > 1.
        norm: f64,
    },
    /// The marker subtends a half-angle too large for the camera to be outside it.
    #[error("marker half-angle {half_angle_rad} rad: camera inside or touching the marker")]
    TooClose {
        /// Fitted angular radius, rad.
        half_angle_rad: f64,
    },
    /// The centre ray is (nearly) vertical, so a horizontal range fixes nothing.
    #[error("centre ray horizontal component {horizontal} too small for a horizontal range")]
    RayVertical {
        /// Norm of the horizontal part of the unit centre ray in the world frame.
        horizontal: f64,
    },
    /// Neither an angular size nor a drone range is available.
    #[error("no range: no usable marker width and no drone distance")]
    NoRange,
    /// The caller's pixel-to-ray function failed.
    #[error("pixel_to_ray failed for pixel ({x}, {y}): {reason}")]
    PixelToRay {
        /// Pixel x.
        x: f64,
        /// Pixel y.
        y: f64,
        /// The caller's error, as text.
        reason: String,
    },
    /// A grid is configured with an unusable shape.
    #[error("grid {what} invalid: {value}")]
    GridConfig {
        /// Which setting.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A measurement lies outside the grid.
    #[error("point ({x}, {y}) lies outside the elevation grid")]
    OutsideGrid {
        /// World x, metres.
        x: f64,
        /// World y, metres.
        y: f64,
    },
    /// A snapshot's arrays do not match its rows x cols.
    #[error("snapshot {what} has {len} entries, expected rows*cols = {expected}")]
    SnapshotShape {
        /// Which array.
        what: &'static str,
        /// Its length.
        len: usize,
        /// rows * cols.
        expected: usize,
    },
    /// The Gaussian-process system could not be factorised.
    #[error(
        "Gaussian-process solve failed with {n} data cells (kernel matrix not positive definite)"
    )]
    GpSolve {
        /// Number of data cells in the system.
        n: usize,
    },
    /// An evaluation option is out of range.
    #[error("evaluation option {what} invalid: {value}")]
    EvalOption {
        /// Which option.
        what: &'static str,
        /// Its value.
        value: f64,
    },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, TerrainError>;

pub(crate) fn finite(what: &'static str, value: f64) -> Result<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(TerrainError::NonFinite { what, value })
    }
}

pub(crate) fn positive(what: &'static str, value: f64) -> Result<f64> {
    finite(what, value)?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err(TerrainError::NotPositive { what, value })
    }
}

pub(crate) fn non_negative(what: &'static str, value: f64) -> Result<f64> {
    finite(what, value)?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err(TerrainError::Negative { what, value })
    }
}

//! Errors of the body crate.

use thiserror::Error;

/// Everything that can go wrong in this crate; each variant carries the offending values.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum BodyError {
    /// A keypoint coordinate or confidence was NaN or infinite.
    #[error("keypoint {joint} has a non-finite value: x={x}, y={y}, conf={conf}")]
    NonFinite {
        /// Joint name.
        joint: &'static str,
        /// Offending x.
        x: f64,
        /// Offending y.
        y: f64,
        /// Offending confidence.
        conf: f64,
    },
    /// A COCO keypoint array had the wrong length.
    #[error("annotation {id}: expected 51 keypoint values (17 x [x, y, v]), got {len}")]
    KeypointArrayLength {
        /// Annotation id.
        id: u64,
        /// Length found.
        len: usize,
    },
    /// The COCO JSON could not be parsed.
    #[error("COCO annotations JSON: {0}")]
    Json(String),
    /// A rule table line could not be parsed.
    #[error("rule table line {line}: {reason}: `{text}`")]
    RuleTable {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
        /// The line.
        text: String,
    },
    /// Not enough data to fit a model.
    #[error("cannot fit {what}: {have} usable samples, need at least {need}")]
    NotEnoughData {
        /// Model being fitted.
        what: &'static str,
        /// Samples available.
        have: usize,
        /// Samples needed.
        need: usize,
    },
    /// An evaluation half holds fewer usable persons than the evaluation needs.
    #[error(
        "keypoint evaluation needs at least {need} usable persons with {half} annotation ids \
         (>= {min_labelled} labelled points and all four torso points), found {have}"
    )]
    TooFewPersons {
        /// Which half: "even" (fitting) or "odd" (evaluated).
        half: &'static str,
        /// Usable persons found.
        have: usize,
        /// Usable persons needed.
        need: usize,
        /// Labelled points a person needs to count.
        min_labelled: usize,
    },
    /// A fitted model is malformed (wrong dimensions, non-finite or non-positive-definite values).
    #[error("invalid shape model: {0}")]
    InvalidModel(String),
    /// A camera or size parameter is out of range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Value given.
        value: f64,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// The keypoints a distance measure needs are not located.
    #[error("distance by {measure}: keypoints {missing:?} are not located")]
    MeasureUnavailable {
        /// Measure tried.
        measure: &'static str,
        /// Missing joints.
        missing: Vec<&'static str>,
    },
    /// The image size of a measure is too small to give a distance.
    #[error("distance by {measure}: image size {size_px} px is below the minimum {min_px} px")]
    MeasureTooSmall {
        /// Measure tried.
        measure: &'static str,
        /// Size in pixels.
        size_px: f64,
        /// Minimum accepted.
        min_px: f64,
    },
}

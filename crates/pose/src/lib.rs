//! Human pose: COCO-17 keypoint completion, pose classes and distance from body proportions.
//!
//! Pure crate (no I/O): COCO annotations are parsed from a `&str`.
//! Pixels: origin top-left corner of the top-left pixel, x right, y down. Keypoints given to
//! [`distance`] must be undistorted (ideal pinhole) pixels.

pub mod body3d;
pub mod classify;
pub mod coco;
pub mod distance;
mod error;
pub mod eval;
pub mod gaussian;
mod linalg;
mod rng;
pub mod rules;
pub mod skeleton;

pub use classify::{PoseClass, PoseEstimate, View, classify};
pub use coco::{Annotation, parse_annotations};
pub use distance::{BodySizes, DistanceEstimate, Measure, distance};
pub use error::PoseError;
pub use eval::{EvalOptions, MIN_PERSONS_PER_HALF, Regime, Report, evaluate};
pub use gaussian::{FitOptions, GaussianCompleter, ShapeModel};
pub use rng::SplitMix64;
pub use rules::{RuleCompleter, RuleTable};
pub use skeleton::{Joint, Keypoint, NUM_JOINTS, PointStatus, Skeleton};

/// A keypoint completer: fills missing points it can locate, keeps observed points unchanged,
/// and leaves the rest `Missing`. Never panics on any skeleton.
pub trait Completer: Send + Sync {
    /// Name for reports.
    fn name(&self) -> &str;
    /// Completed copy of the skeleton.
    fn complete(&self, skeleton: &Skeleton) -> Skeleton;
}

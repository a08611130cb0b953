//! Human body: COCO-17 keypoint completion, posture classes and distance from body proportions.
//!
//! Pure crate (no I/O): COCO annotations are parsed from a `&str`.
//! Pixels: origin top-left corner of the top-left pixel, x right, y down. Keypoints given to
//! [`distance`] must be undistorted (ideal pinhole) pixels.

mod body3d;
mod classify;
mod coco;
mod distance;
mod error;
mod eval;
mod gaussian;
mod linalg;
mod rng;
mod rules;
mod skeleton;

pub use body3d::{
    Articulation, BodyJoints, BodyModel, Pinhole, Posture, SyntheticView, body_joints,
    body_to_world, look_at, project_joints, synthetic_view, to_world,
};
pub use classify::{
    PostureClass, PostureEstimate, SyntheticReport, View, classify, evaluate_synthetic,
};
pub use coco::{Annotation, parse_annotations};
pub use distance::{
    BodySizes, CHAIN_FRACTION_OF_STATURE, DistanceEstimate, MIN_SIZE_PX, Measure, distance,
};
pub use error::BodyError;
pub use eval::{
    EvalOptions, MIN_PERSONS_PER_HALF, Regime, RegimeReport, Report, Stats, build_completers,
    evaluate, evaluate_annotations, fit_split,
};
pub use gaussian::{
    Component, FitOptions, GaussianCompleter, PatternCache, ShapeModel, torso_frame,
};
pub use rng::SplitMix64;
pub use rules::{
    AFFINE_RULE_SETS, AFFINE_RULES, PUBLISHED_RULES, Rule, RuleCompleter, RuleKind, RuleTable,
};
pub use skeleton::{
    JOINT_NAMES, Joint, Keypoint, NUM_JOINTS, PointStatus, Skeleton, SkeletonWire, WirePoint,
};

/// A keypoint completer: fills missing points it can locate, keeps observed points unchanged,
/// and leaves the rest `Missing`. Never panics on any skeleton.
pub trait Completer: Send + Sync {
    /// Name for reports.
    fn name(&self) -> &str;
    /// Completed copy of the skeleton.
    fn complete(&self, skeleton: &Skeleton) -> Skeleton;
}

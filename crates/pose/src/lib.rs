//! Human pose: COCO-17 keypoint completion, pose classes and distance from body proportions.
//!
//! Pure crate (no I/O): COCO annotations are parsed from a `&str`.
//! Pixels: origin top-left corner of the top-left pixel, x right, y down. Keypoints given to
//! [`distance`] must be undistorted (ideal pinhole) pixels.

mod error;
pub mod skeleton;

pub use error::PoseError;
pub use skeleton::{Joint, Keypoint, NUM_JOINTS, PointStatus, Skeleton};

//! Lightweight visual odometry for GPS-denied robots, after ORB-SLAM2 kept small: ORB
//! features, rectified stereo matching, frame-to-frame and local-map tracking, motion-only
//! bundle adjustment, no loop closing. Stereo first; monocular over a plane with metric scale
//! from height readings. Also renders textured scenes with exact ground truth and evaluates
//! trajectories on them (ATE, RPE), so accuracy claims come from a command anyone can run.
//!
//! Pure: no I/O, no async, no clock. Frames: world = ENU (z up); camera = optical (x right,
//! y down, z forward); poses are camera → world. Pixel centres on integer coordinates.

mod anchor;
mod error;
mod eval;
mod image;
mod optim;
mod orb;
mod render;
mod stereo;
mod tracker;

pub use anchor::{AnchoredPose, GpsAnchor};
pub use error::VoError;
pub use eval::{AxisStats, TrajectoryReport, evaluate_trajectory, to_tum};
pub use image::GrayImage;
pub use orb::{Descriptor, Features, KeyPoint, OrbConfig, Pyramid, extract, hamming};
pub use render::{Scene, Sequence, SequenceKind, render_frame, sequence};
pub use stereo::{CalibratedCamera, Rectifier, StereoConfig, StereoRig, match_stereo};
pub use tracker::{TrackingState, Vo, VoConfig, VoEstimate};

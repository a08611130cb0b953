//! Camera and ground geometry: pinhole with distortion, homography, ray casting, uncertainty, WGS84 geodesy.
//!
//! Frames (project-wide): world = local ENU mission frame in metres (x east, y north, z up);
//! camera = optical frame (x right, y down, z forward); body = FLU. Poses are
//! `Isometry3<f64>` mapping child-frame points into the parent frame (camera -> world).
//! Pixels: origin at the top-left corner of the top-left pixel, x right, y down (OpenCV/ROS
//! calibrations are shifted by half a pixel on load, see [`calib`]).
//! See `docs/geometry.md` for methods and tolerances.

pub mod calib;
pub mod camera;
mod error;
pub mod geodesy;
pub mod ground;
pub mod homography;

pub use camera::{Distortion, Intrinsics, PinholeCamera};
pub use error::GeometryError;
pub use geodesy::{EnuFrame, Geodetic, ecef_to_geodetic, geodetic_to_ecef};
pub use ground::{ground_point_with_covariance, intersect_ground, pinhole_distance};
pub use homography::Homography;

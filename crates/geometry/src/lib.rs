//! Camera and ground geometry: pinhole with distortion, homography, ray casting, uncertainty, WGS84 geodesy.
//!
//! Frames (project-wide): world = local ENU mission frame in metres (x east, y north, z up);
//! camera = optical frame (x right, y down, z forward); body = FLU. Poses are
//! `Isometry3<f64>` mapping child-frame points into the parent frame (camera -> world).
//! Pixels: origin at the top-left corner of the top-left pixel, x right, y down (OpenCV/ROS
//! calibrations are shifted by half a pixel on load, see [`calib`]).
//! See `docs/geometry.md` for methods and tolerances.
//!
//! ```
//! use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion};
//! use sarmap_geometry::{PinholeCamera, ground_point_with_covariance};
//!
//! // A 90° HFoV camera 20 m up, looking straight down (optical z = world -z, image x = east).
//! let cam = PinholeCamera::from_hfov(640, 480, 90f64.to_radians())?;
//! let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
//! let pose = Isometry3::from_parts(Translation3::new(0.0, 0.0, 20.0), down);
//! let (p, cov) = ground_point_with_covariance(&cam, &pose, &Point2::new(480.0, 240.0), 1.0, 0.0)?;
//! assert!((p.x - 10.0).abs() < 1e-9 && p.y.abs() < 1e-9); // half-way to the edge: 10 m east
//! assert!(cov[(0, 0)] > 0.0);
//! # Ok::<(), sarmap_geometry::GeometryError>(())
//! ```

mod calib;
mod camera;
mod error;
mod geodesy;
mod ground;
mod homography;

pub use calib::{OPENCV_TO_SARMAP_PX, from_opencv_yaml, from_ros_yaml};
pub use camera::{Distortion, Intrinsics, PinholeCamera};
pub use error::GeometryError;
pub use geodesy::{
    EnuFrame, Geodetic, WGS84_A, WGS84_B, WGS84_E2, WGS84_EP2, WGS84_F, ecef_to_geodetic,
    geodetic_to_ecef,
};
pub use ground::{
    ground_point_with_covariance, ground_point_with_pixel_covariance, intersect_ground,
    pinhole_distance, point_at_depth,
};
pub use homography::Homography;

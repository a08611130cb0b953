//! Locating image points on the ground: ray–plane intersection from a 6-DoF camera pose,
//! pinhole distance from known object size, and first-order uncertainty propagation.
//!
//! The ground is the world plane `z = ground_z` (ENU metres); `cam_to_world` maps
//! optical-frame points (x right, y down, z forward) into the world frame.

use nalgebra::{Isometry3, Matrix2, Point2, Point3, Unit, Vector3};

use crate::camera::PinholeCamera;
use crate::error::GeometryError;
use crate::error::finite;
use crate::homography::check_covariance;

/// |world ray z| below which a ray counts as parallel to the ground (≈ 0.06° grazing).
const PARALLEL_EPS: f64 = 1e-3;

fn check_pose(p: &Isometry3<f64>) -> Result<(), GeometryError> {
    for v in p.translation.vector.iter() {
        finite("camera position", *v)?;
    }
    for v in p.rotation.coords.iter() {
        finite("camera orientation", *v)?;
    }
    Ok(())
}

/// Intersects a camera-frame ray with the ground plane `z = ground_z`. Errors when the ray is
/// (near) parallel to the plane or the plane is behind the camera along it.
pub fn intersect_ground(
    cam_to_world: &Isometry3<f64>,
    ray_cam: &Unit<Vector3<f64>>,
    ground_z: f64,
) -> Result<Point3<f64>, GeometryError> {
    check_pose(cam_to_world)?;
    finite("ground_z", ground_z)?;
    for v in ray_cam.iter() {
        finite("ray", *v)?;
    }
    let c = cam_to_world.translation.vector;
    let d = cam_to_world.rotation * ray_cam.into_inner();
    if d.z.abs() < PARALLEL_EPS {
        return Err(GeometryError::RayParallel { dz: d.z });
    }
    let t = (ground_z - c.z) / d.z;
    if t <= 0.0 {
        return Err(GeometryError::BehindCamera { t });
    }
    Ok(Point3::from(c + d * t))
}

/// Ground position of a (distorted) pixel and its 2x2 covariance (m²), for an anisotropic
/// pixel covariance `cov_px` (px²). First order: `J Σ Jᵀ` with J = d(ground xy)/d(pixel)
/// through undistortion, the bearing and the plane intersection.
pub fn ground_point_with_pixel_covariance(
    cam: &PinholeCamera,
    cam_to_world: &Isometry3<f64>,
    px: &Point2<f64>,
    cov_px: &Matrix2<f64>,
    ground_z: f64,
) -> Result<(Point2<f64>, Matrix2<f64>), GeometryError> {
    check_covariance(cov_px)?;
    let (n, j_n_px) = cam.undistort_normalized_with_jacobian(px)?;
    let ray = Unit::new_normalize(Vector3::new(n.x, n.y, 1.0));
    let p = intersect_ground(cam_to_world, &ray, ground_z)?;
    // P = c + h d / d_z with d = R (n_x, n_y, 1), h = ground_z - c_z.
    let r = cam_to_world.rotation.to_rotation_matrix();
    let r = r.matrix();
    let d = r * Vector3::new(n.x, n.y, 1.0);
    let h = ground_z - cam_to_world.translation.vector.z;
    let mut j_p_n = Matrix2::zeros();
    for i in 0..2 {
        let dd = r.column(i);
        let dp = (dd / d.z - d * (dd.z / (d.z * d.z))) * h;
        j_p_n[(0, i)] = dp.x;
        j_p_n[(1, i)] = dp.y;
    }
    let j = j_p_n * j_n_px;
    let cov = j * cov_px * j.transpose();
    Ok((Point2::new(p.x, p.y), 0.5 * (cov + cov.transpose())))
}

/// Ground position of a (distorted) pixel with isotropic pixel noise `pixel_sigma` (px, 1σ)
/// and the resulting ground covariance (m²).
pub fn ground_point_with_covariance(
    cam: &PinholeCamera,
    cam_to_world: &Isometry3<f64>,
    px: &Point2<f64>,
    pixel_sigma: f64,
    ground_z: f64,
) -> Result<(Point2<f64>, Matrix2<f64>), GeometryError> {
    if !(pixel_sigma.is_finite() && pixel_sigma >= 0.0) {
        return Err(GeometryError::InvalidParameter {
            what: "pixel_sigma",
            value: pixel_sigma,
            expected: "finite and >= 0",
        });
    }
    let cov = Matrix2::identity() * (pixel_sigma * pixel_sigma);
    ground_point_with_pixel_covariance(cam, cam_to_world, px, &cov, ground_z)
}

/// Pinhole distance `d = s_real · f / s_image`: the optical-axis depth (m) of an object of
/// real size `size_real_m` (m) that appears `size_image_px` pixels tall at focal length `focal_px`.
pub fn pinhole_distance(
    size_real_m: f64,
    focal_px: f64,
    size_image_px: f64,
) -> Result<f64, GeometryError> {
    for (what, v) in [
        ("real size", size_real_m),
        ("focal length", focal_px),
        ("image size", size_image_px),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(GeometryError::OutOfRange {
                what,
                value: v,
                expected: "finite and > 0",
            });
        }
    }
    Ok(size_real_m * focal_px / size_image_px)
}

/// World point along a pixel's bearing at optical-axis depth `depth_m` (e.g. from
/// [`pinhole_distance`]).
pub fn point_at_depth(
    cam: &PinholeCamera,
    cam_to_world: &Isometry3<f64>,
    px: &Point2<f64>,
    depth_m: f64,
) -> Result<Point3<f64>, GeometryError> {
    check_pose(cam_to_world)?;
    if !(depth_m.is_finite() && depth_m > 0.0) {
        return Err(GeometryError::OutOfRange {
            what: "depth",
            value: depth_m,
            expected: "finite and > 0",
        });
    }
    let n = cam.undistort_normalized(px)?;
    Ok(cam_to_world * Point3::new(n.x * depth_m, n.y * depth_m, depth_m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Translation3, UnitQuaternion};

    /// Camera at height `h` looking straight down, image x = east, image y = south.
    fn nadir(h: f64) -> Isometry3<f64> {
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ));
        Isometry3::from_parts(
            Translation3::new(10.0, 20.0, h),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    #[test]
    fn nadir_camera_centre_pixel_hits_point_below() {
        let cam = PinholeCamera::ideal(640, 480, 500.0, 500.0, 320.0, 240.0).unwrap();
        let (p, cov) =
            ground_point_with_covariance(&cam, &nadir(50.0), &Point2::new(320.0, 240.0), 1.0, 0.0)
                .unwrap();
        assert!((p - Point2::new(10.0, 20.0)).norm() < 1e-12);
        // 1 px at 50 m altitude and f = 500 px is 0.1 m on the ground.
        assert!((cov[(0, 0)].sqrt() - 0.1).abs() < 1e-12, "{cov}");
        assert!((cov[(1, 1)].sqrt() - 0.1).abs() < 1e-12, "{cov}");
    }

    #[test]
    fn covariance_matches_finite_difference_jacobian() {
        let cam = PinholeCamera::new(
            1280,
            720,
            crate::Intrinsics {
                fx: 900.0,
                fy: 910.0,
                cx: 640.0,
                cy: 360.0,
                skew: 0.0,
            },
            crate::Distortion {
                k1: -0.2,
                k2: 0.05,
                p1: 0.001,
                p2: 0.0007,
                k3: 0.0,
            },
        )
        .unwrap();
        // Oblique camera 12 m up, pitched 30° below horizontal, yawed.
        let pose = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 12.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4)
                * UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2 - 0.52, 0.0, 0.0),
        );
        let px = Point2::new(900.0, 600.0);
        let f = |q: Point2<f64>| {
            let ray = cam.pixel_to_ray(&q).unwrap();
            intersect_ground(&pose, &ray, 0.5).unwrap()
        };
        let cov_px = Matrix2::new(2.0, 0.3, 0.3, 1.0);
        let (p, cov) = ground_point_with_pixel_covariance(&cam, &pose, &px, &cov_px, 0.5).unwrap();
        let h = 1e-4;
        let mut j = Matrix2::zeros();
        for k in 0..2 {
            let mut a = px;
            let mut b = px;
            a[k] += h;
            b[k] -= h;
            let d = (f(a) - f(b)) / (2.0 * h);
            j[(0, k)] = d.x;
            j[(1, k)] = d.y;
        }
        let fd_cov = j * cov_px * j.transpose();
        assert!((f(px).xy() - p).norm() < 1e-9);
        assert!(
            (fd_cov - cov).norm() < 1e-6 * cov.norm(),
            "{fd_cov} vs {cov}"
        );
    }

    #[test]
    fn parallel_and_behind_rays_error() {
        let level = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 2.0),
            UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        );
        // Optical axis is horizontal for this pose.
        let fwd = Unit::new_normalize(Vector3::z());
        assert!(matches!(
            intersect_ground(&level, &fwd, 0.0),
            Err(GeometryError::RayParallel { .. })
        ));
        // Image-up (−y optical) points to the sky: the ground is behind.
        let up = Unit::new_normalize(Vector3::new(0.0, -1.0, 1.0));
        assert!(matches!(
            intersect_ground(&level, &up, 0.0),
            Err(GeometryError::BehindCamera { .. })
        ));
        let down = Unit::new_normalize(Vector3::new(0.0, 1.0, 1.0));
        let p = intersect_ground(&level, &down, 0.0).unwrap();
        assert!(p.z.abs() < 1e-12 && p.y > 1.99 && p.y < 2.01, "{p}");
    }

    #[test]
    fn pinhole_distance_and_point_at_depth() {
        let d = pinhole_distance(1.7, 1000.0, 85.0).unwrap();
        assert!((d - 20.0).abs() < 1e-12);
        assert!(pinhole_distance(1.7, 1000.0, 0.0).is_err());
        assert!(pinhole_distance(f64::NAN, 1000.0, 10.0).is_err());
        let cam = PinholeCamera::ideal(640, 480, 500.0, 500.0, 320.0, 240.0).unwrap();
        let p = point_at_depth(&cam, &nadir(30.0), &Point2::new(420.0, 240.0), 30.0).unwrap();
        // 100 px right of centre at depth 30 m and f = 500 px: 6 m east, on the ground.
        assert!((p - Point3::new(16.0, 20.0, 0.0)).norm() < 1e-9, "{p}");
    }
}

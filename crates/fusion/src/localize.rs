//! Per-detection localization: homography, ray casting, pinhole distance, their fusion.

use nalgebra::{
    Isometry3, Matrix2, Matrix3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector2,
    Vector3,
};
use sarmap_geometry::{
    Homography, Intrinsics, PinholeCamera, ground_point_with_covariance, intersect_ground,
};
use serde::{Deserialize, Serialize};

/// Which localization method produced a position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Calibrated image→ground homography of the reference point.
    Homography,
    /// Homography fused with the pinhole distance along the bearing (ground robots).
    HomographyPinhole,
    /// Ray cast through the camera model and the robot pose onto the terrain.
    RayCast,
    /// Ray cast fused with the pinhole distance along the bearing (ground robots).
    RayCastPinhole,
    /// Pinhole distance along the bearing alone (the geometric estimate was unusable: a camera
    /// level with the reference point, a ray missing the ground).
    Pinhole,
}

impl Method {
    /// Label used in counters and docs.
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Homography => "homography",
            Method::HomographyPinhole => "homography_pinhole",
            Method::RayCast => "ray_cast",
            Method::RayCastPinhole => "ray_cast_pinhole",
            Method::Pinhole => "pinhole",
        }
    }

    /// The method once fused with the pinhole distance.
    pub fn with_pinhole(self) -> Self {
        match self {
            Method::Homography | Method::HomographyPinhole => Method::HomographyPinhole,
            Method::RayCast | Method::RayCastPinhole => Method::RayCastPinhole,
            Method::Pinhole => Method::Pinhole,
        }
    }
}

/// A 2D Gaussian position estimate on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate2 {
    /// Position (m).
    pub p: Vector2<f64>,
    /// Covariance (m²).
    pub cov: Matrix2<f64>,
}

/// Inverse-covariance (information) fusion of two independent estimates; None if singular.
pub fn fuse(a: &Estimate2, b: &Estimate2) -> Option<Estimate2> {
    let ia = a.cov.try_inverse()?;
    let ib = b.cov.try_inverse()?;
    let cov = (ia + ib).try_inverse()?;
    let p = cov * (ia * a.p + ib * b.p);
    let cov = 0.5 * (cov + cov.transpose());
    (p.iter().all(|v| v.is_finite()) && cov.iter().all(|v| v.is_finite()))
        .then_some(Estimate2 { p, cov })
}

/// Isometry from a protocol translation and Hamilton `[x, y, z, w]` quaternion; None if the
/// quaternion is degenerate.
pub fn isometry(t: [f64; 3], q: [f64; 4]) -> Option<Isometry3<f64>> {
    let quat = nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]);
    let n = quat.norm();
    if !(n.is_finite() && n > 1e-9) || t.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(quat),
    ))
}

/// Camera pose (camera → world) recovered from a pixel→ground homography and the intrinsics.
///
/// `H⁻¹ ∝ K [r1 r2 t]` for the plane `z = ground_z`: the scale is fixed by `|r1| = |r2| = 1`,
/// the rotation re-orthonormalised, and the sign chosen so the camera is above the plane (the
/// other sign is the same camera mirrored below it; "the plane origin in front of the camera"
/// picks wrongly for a camera facing away from the world origin).
/// The homography maps raw pixels, the intrinsics ideal ones: exact only without distortion, a
/// close approximation for mild distortion (used only for the camera centre and bearing).
pub fn camera_from_homography(
    h: &Homography,
    k: &Intrinsics,
    ground_z: f64,
) -> Option<Isometry3<f64>> {
    let g = h.m.try_inverse()?;
    let kinv = k.matrix().try_inverse()?;
    let m = kinv * g;
    let (c1, c2, c3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let lambda = 2.0 / (c1.norm() + c2.norm());
    if !lambda.is_finite() {
        return None;
    }
    for sign in [1.0, -1.0] {
        let s = sign * lambda;
        let r1 = c1 * s;
        let r2 = c2 * s;
        let t = c3 * s;
        let r3 = r1.cross(&r2);
        // Camera centre height above the plane: C = -Rᵀ t, so C_z = -r3·t.
        if -r3.dot(&t) <= 0.0 {
            continue;
        }
        let r = Matrix3::from_columns(&[r1, r2, r3]);
        let svd = r.svd(true, true);
        let (u, vt) = (svd.u?, svd.v_t?);
        let rot = u * vt;
        if rot.determinant() < 0.0 {
            continue;
        }
        // world(plane) -> camera: X_c = R X_w + t with X_w = (x, y, 0) in plane coordinates.
        let rot = nalgebra::Rotation3::from_matrix_unchecked(rot);
        let w2c = Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let mut c2w = w2c.inverse();
        c2w.translation.vector.z += ground_z;
        return Some(c2w);
    }
    None
}

/// Why a detection could not be placed on the ground (stable labels for counters).
pub type Refusal = (&'static str, String);

/// Homography localization of a pixel showing a point `r` above the floor (a ball's centre),
/// given the camera centre and optical axis in the world.
///
/// The pixel's ray meets the floor at `F = H(px)`; the point at height `r` on the same line is
/// `C + (F - C)·(h - r)/h` (h: camera height above the floor). The line is used projectively, so
/// this also holds for a camera at or below the point's height, whose ray to it climbs and meets
/// the floor behind the camera (`w < 0`): a ground robot's camera 0.10 m up seeing a ball centre
/// 0.105 m up. The covariance is the floor point's scaled by the same factor, plus the height's
/// own sigma along the bearing; near `h = r` it grows without bound, as the geometry does, and a
/// size-based range then carries the estimate.
#[allow(clippy::too_many_arguments)]
pub fn by_homography_raised(
    h: &Homography,
    px: &Point2<f64>,
    sigma_px: f64,
    centre: &Point3<f64>,
    forward: &Vector3<f64>,
    floor_z: f64,
    r: f64,
    r_sigma: f64,
) -> Result<Estimate2, Refusal> {
    let hc = centre.z - floor_z;
    if !(hc.is_finite() && hc > 1e-3) {
        return Err((
            "camera_not_above_floor",
            format!("camera centre {:.3} m above the calibrated floor", hc),
        ));
    }
    let cov_px = Matrix2::identity() * (sigma_px * sigma_px);
    let (f, cov_f) = h.apply_with_covariance(px, &cov_px).map_err(|e| {
        (
            "ray_parallel_to_ground",
            format!("pixel ({:.1}, {:.1}): {e}", px.x, px.y),
        )
    })?;
    let c = Vector2::new(centre.x, centre.y);
    let k = (hc - r) / hc;
    let p = c + (f.coords - c) * k;
    // The point must be ahead of the camera on the pixel's ray, not on the line behind it.
    let d = Vector3::new(p.x - centre.x, p.y - centre.y, floor_z + r - centre.z);
    if d.dot(forward) <= 0.0 {
        return Err((
            "beyond_horizon",
            format!(
                "pixel ({:.1}, {:.1}) sees no point {r} m above the floor in front of the camera",
                px.x, px.y
            ),
        ));
    }
    // dp/dr = -(F - C)/h.
    let off = (f.coords - c) / hc;
    let cov = cov_f * (k * k) + off * off.transpose() * (r_sigma * r_sigma);
    let cov = 0.5 * (cov + cov.transpose());
    if p.iter().chain(cov.iter()).any(|v| !v.is_finite()) {
        return Err((
            "ray_parallel_to_ground",
            format!("pixel ({:.1}, {:.1}) maps to infinity", px.x, px.y),
        ));
    }
    Ok(Estimate2 { p, cov })
}

/// Range from the camera centre to the centre of a sphere of diameter `diameter_m` whose image
/// spans the pixel segments `a`–`b` (left–right edge midpoints) and `c`–`d` (top–bottom), from
/// the angles the segments subtend: `D = r / sin(θ/2)`, θ the mean of the two angular
/// diameters. Angles, not pixel lengths, so the range stays right off the optical axis, and the
/// mean, not the larger of two noisy sides (biased up), since a sphere's every side is its
/// diameter. Returns the range and the mean angle (rad).
pub fn sphere_range(
    cam: &PinholeCamera,
    diameter_m: f64,
    sides: [(Point2<f64>, Point2<f64>); 2],
) -> Option<(f64, f64)> {
    let mut sum = 0.0;
    for (a, b) in sides {
        let ra = cam.pixel_to_ray(&a).ok()?;
        let rb = cam.pixel_to_ray(&b).ok()?;
        sum += ra.dot(&rb).clamp(-1.0, 1.0).acos();
    }
    let theta = sum / 2.0;
    let range = 0.5 * diameter_m / (0.5 * theta).sin();
    (range.is_finite() && range > 0.0 && theta > 0.0).then_some((range, theta))
}

/// Homography localization of a (raw) pixel with isotropic pixel noise.
pub fn by_homography(
    h: &Homography,
    px: &Point2<f64>,
    sigma_px: f64,
) -> Result<Estimate2, Refusal> {
    let cov_px = Matrix2::identity() * (sigma_px * sigma_px);
    let q = h.apply_in_front(px).map_err(|e| {
        let reason = match e {
            sarmap_geometry::GeometryError::BeyondHorizon { .. } => "beyond_horizon",
            _ => "ray_parallel_to_ground",
        };
        (reason, e.to_string())
    })?;
    let (_, cov) = h
        .apply_with_covariance(px, &cov_px)
        .map_err(|e| ("ray_parallel_to_ground", e.to_string()))?;
    Ok(Estimate2 { p: q.coords, cov })
}

/// Perturbs a pose by a 6-vector (x, y, z, roll, pitch, yaw) applied in the world frame.
fn perturb(pose: &Isometry3<f64>, d: &[f64; 6]) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_euler_angles(d[3], d[4], d[5]);
    let mut p = *pose;
    p.translation.vector += Vector3::new(d[0], d[1], d[2]);
    // Attitude error about the body origin: rotate the camera around the body position.
    p.rotation = rot * p.rotation;
    p
}

/// Ray-cast localization onto the plane `z = plane_z`, with first-order covariance from pixel
/// noise, the robot body pose covariance (6×6, x y z roll pitch yaw, world axes) and the plane height
/// sigma.
#[allow(clippy::too_many_arguments)]
pub fn by_ray_cast(
    cam: &PinholeCamera,
    body_to_world: &Isometry3<f64>,
    cam_to_body: &Isometry3<f64>,
    pose_cov: Option<&[f64; 36]>,
    px: &Point2<f64>,
    sigma_px: f64,
    plane_z: f64,
    plane_sigma: f64,
) -> Option<Estimate2> {
    let cam_to_world = body_to_world * cam_to_body;
    let (p, mut cov) =
        ground_point_with_covariance(cam, &cam_to_world, px, sigma_px, plane_z).ok()?;
    let ray = cam.pixel_to_ray(px).ok()?;
    let hit = |body: &Isometry3<f64>, z: f64| -> Option<Vector2<f64>> {
        intersect_ground(&(body * cam_to_body), &ray, z)
            .ok()
            .map(|q| Vector2::new(q.x, q.y))
    };
    if let Some(c6) = pose_cov {
        let steps = [0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3];
        let mut j = nalgebra::Matrix2x6::<f64>::zeros();
        for (i, s) in steps.iter().enumerate() {
            let mut dp = [0.0; 6];
            dp[i] = *s;
            let a = hit(&perturb(body_to_world, &dp), plane_z)?;
            dp[i] = -*s;
            let b = hit(&perturb(body_to_world, &dp), plane_z)?;
            j.set_column(i, &((a - b) / (2.0 * s)));
        }
        let c = nalgebra::Matrix6::from_row_slice(c6);
        cov += j * c * j.transpose();
    }
    if plane_sigma > 0.0 {
        let s = 0.01;
        let a = hit(body_to_world, plane_z + s)?;
        let b = hit(body_to_world, plane_z - s)?;
        let jz = (a - b) / (2.0 * s);
        cov += jz * jz.transpose() * (plane_sigma * plane_sigma);
    }
    Some(Estimate2 {
        p: p.coords,
        cov: 0.5 * (cov + cov.transpose()),
    })
}

/// Pinhole-distance localization: the object at optical-axis depth `depth` along the pixel's
/// bearing; along-bearing sigma from the depth sigma, across-bearing from the pixel sigma.
pub fn by_pinhole(
    cam: &PinholeCamera,
    cam_to_world: &Isometry3<f64>,
    px: &Point2<f64>,
    depth: f64,
    depth_sigma: f64,
    sigma_px: f64,
) -> Option<Estimate2> {
    let ray: Unit<Vector3<f64>> = cam.pixel_to_ray(px).ok()?;
    if !(depth.is_finite() && depth > 0.0 && ray.z > 1e-6) {
        return None;
    }
    let range = depth / ray.z;
    let dir = cam_to_world.rotation * ray.into_inner();
    let c = cam_to_world.translation.vector;
    let p = c + dir * range;
    let horiz = Vector2::new(dir.x, dir.y);
    let hn = horiz.norm();
    if hn < 1e-6 {
        return None;
    }
    let u = horiz / hn;
    let v = Vector2::new(-u.y, u.x);
    let sigma_along = depth_sigma / ray.z * hn;
    let sigma_across = range * hn * sigma_px / cam.focal_px();
    let cov = u * u.transpose() * (sigma_along * sigma_along)
        + v * v.transpose() * (sigma_across * sigma_across);
    Some(Estimate2 {
        p: Vector2::new(p.x, p.y),
        cov,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn oblique_camera() -> (PinholeCamera, Isometry3<f64>) {
        let cam = PinholeCamera::ideal(640, 480, 400.0, 410.0, 322.0, 241.0).unwrap();
        // Looking north, tilted 30° down, 1.2 m above a floor at z = 0.4.
        let look = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            Vector3::x(),
            -Vector3::z(),
            Vector3::y(),
        ]));
        let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), -30f64.to_radians());
        let pose = Isometry3::from_parts(
            Translation3::new(0.5, -2.0, 1.6),
            UnitQuaternion::from_rotation_matrix(&(tilt * look)),
        );
        (cam, pose)
    }

    #[test]
    fn camera_pose_recovered_from_homography() {
        let (cam, pose) = oblique_camera();
        let h = Homography::from_camera_pose(&cam.intrinsics, &pose, 0.4).unwrap();
        let got = camera_from_homography(&h, &cam.intrinsics, 0.4).unwrap();
        assert!(
            (got.translation.vector - pose.translation.vector).norm() < 1e-6,
            "{got:?}"
        );
        assert!(got.rotation.angle_to(&pose.rotation) < 1e-6);
    }

    #[test]
    fn raised_point_lands_on_its_ground_position() {
        let (cam, pose) = oblique_camera();
        let h = Homography::from_camera_pose(&cam.intrinsics, &pose, 0.4).unwrap();
        // A point 0.1 m above the floor at (1, 2): its pixel maps beyond it on the floor.
        let p = Point3::new(1.0, 2.0, 0.5);
        let px = cam.project(&(pose.inverse() * p)).unwrap();
        let floor = h.apply(&px).unwrap().coords;
        assert!((floor - Vector2::new(1.0, 2.0)).norm() > 0.05);
        let c = Point3::from(pose.translation.vector);
        let fwd = pose.rotation * Vector3::z();
        let e = by_homography_raised(&h, &px, 1.0, &c, &fwd, 0.4, 0.1, 0.0).unwrap();
        assert!((e.p - Vector2::new(1.0, 2.0)).norm() < 1e-9, "{}", e.p);
        let (_, cov_f) = h.apply_with_covariance(&px, &Matrix2::identity()).unwrap();
        let k = (1.2 - 0.1) / 1.2;
        assert!((e.cov - cov_f * k * k).norm() < 1e-12);
    }

    #[test]
    fn a_point_above_a_low_camera_is_placed_through_the_ground_behind_it() {
        // The CyberZoo ground robot: camera 0.10 m up, level; a ball centre 0.105 m up, 3 m
        // ahead, lies just above the horizon, so its ray meets the floor behind the camera.
        let cam = PinholeCamera::ideal(854, 480, 427.0, 427.0, 427.0, 240.0).unwrap();
        let look = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            Vector3::x(),
            -Vector3::z(),
            Vector3::y(),
        ]));
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, -3.0, 0.1),
            UnitQuaternion::from_rotation_matrix(&look),
        );
        let h = Homography::from_camera_pose(&cam.intrinsics, &pose, 0.0).unwrap();
        let c = Point3::from(pose.translation.vector);
        let fwd = pose.rotation * Vector3::z();
        for (x, y) in [(0.0, 0.0), (0.8, 0.5), (-1.0, -0.6)] {
            let p = Point3::new(x, y, 0.105);
            let px = cam.project(&(pose.inverse() * p)).unwrap();
            assert!(px.y < 240.0, "above the horizon");
            assert!(h.apply_in_front(&px).is_err());
            let e = by_homography_raised(&h, &px, 1.0, &c, &fwd, 0.0, 0.105, 0.0).unwrap();
            assert!(
                (e.p - Vector2::new(x, y)).norm() < 1e-6,
                "{} for ({x}, {y})",
                e.p
            );
            // One pixel moves the point metres along the bearing: the covariance says so.
            assert!(e.cov.trace().sqrt() > 1.0, "{}", e.cov);
        }
        // A pixel whose ray points away from the plane ahead is refused, not mirrored.
        let up = Point2::new(427.0, 10.0);
        let below = Point3::new(0.0, 0.0, 0.05);
        let low = cam.project(&(pose.inverse() * below)).unwrap();
        let at_low = by_homography_raised(&h, &low, 1.0, &c, &fwd, 0.0, 0.105, 0.0);
        assert_eq!(at_low.unwrap_err().0, "beyond_horizon");
        assert!(by_homography_raised(&h, &up, 1.0, &c, &fwd, 0.0, 0.105, 0.0).is_ok());
    }

    #[test]
    fn sphere_range_is_unbiased_off_axis() {
        let cam = PinholeCamera::from_hfov(854, 480, 90f64.to_radians()).unwrap();
        // Exact silhouette extents of a 0.21 m sphere at various bearings and ranges.
        for (x, z) in [(0.0f64, 3.0f64), (2.0, 2.5), (-2.5, 3.0), (1.0, 6.0)] {
            let centre = Vector3::new(x, 0.05, z);
            let d = centre.norm();
            let r = 0.105;
            let half = (r / d).asin();
            let dir = centre / d;
            let side = Vector3::y().cross(&dir).normalize();
            let up = dir.cross(&side).normalize();
            let edge = |axis: &Vector3<f64>, s: f64| {
                let v = nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(*axis), s * half)
                    * dir;
                cam.project(&Point3::from(v * 10.0)).unwrap()
            };
            let sides = [
                (edge(&up, -1.0), edge(&up, 1.0)),
                (edge(&side, -1.0), edge(&side, 1.0)),
            ];
            let (range, _) = sphere_range(&cam, 0.21, sides).unwrap();
            assert!((range - d).abs() < 1e-6 * d, "{range} vs {d}");
        }
    }

    #[test]
    fn fusion_weights_by_information() {
        let a = Estimate2 {
            p: Vector2::new(0.0, 0.0),
            cov: Matrix2::new(1.0, 0.0, 0.0, 0.01),
        };
        let b = Estimate2 {
            p: Vector2::new(1.0, 1.0),
            cov: Matrix2::new(0.01, 0.0, 0.0, 1.0),
        };
        let f = fuse(&a, &b).unwrap();
        assert!(
            (f.p.x - 1.0 / 1.01).abs() < 1e-9 && (f.p.y - 0.01 / 1.01).abs() < 1e-9,
            "{}",
            f.p
        );
        assert!(f.cov[(0, 0)] < 0.01 && f.cov[(1, 1)] < 0.01);
        assert!(
            fuse(
                &a,
                &Estimate2 {
                    p: b.p,
                    cov: Matrix2::zeros()
                }
            )
            .is_none()
        );
    }

    #[test]
    fn pinhole_point_at_depth_and_covariance_along_bearing() {
        let (cam, pose) = oblique_camera();
        let p = Point3::new(1.0, 3.0, 0.4);
        let pc = pose.inverse() * p;
        let px = cam.project(&pc).unwrap();
        let e = by_pinhole(&cam, &pose, &px, pc.z, 0.1 * pc.z, 1.0).unwrap();
        assert!((e.p - Vector2::new(1.0, 3.0)).norm() < 1e-9);
        // Largest variance along the horizontal bearing from the camera.
        let bearing = (Vector2::new(1.0, 3.0) - Vector2::new(0.5, -2.0)).normalize();
        let eig = e.cov.symmetric_eigen();
        let i = if eig.eigenvalues[0] > eig.eigenvalues[1] {
            0
        } else {
            1
        };
        assert!(eig.eigenvectors.column(i).dot(&bearing).abs() > 0.999);
    }

    #[test]
    fn ray_cast_covariance_grows_with_pose_uncertainty() {
        let (cam, pose) = oblique_camera();
        let px = Point2::new(300.0, 400.0);
        let exact = by_ray_cast(
            &cam,
            &pose,
            &Isometry3::identity(),
            None,
            &px,
            1.0,
            0.4,
            0.0,
        )
        .unwrap();
        let mut c6 = [0.0; 36];
        for i in 0..6 {
            c6[i * 7] = if i < 3 { 0.01 } else { 1e-4 };
        }
        let noisy = by_ray_cast(
            &cam,
            &pose,
            &Isometry3::identity(),
            Some(&c6),
            &px,
            1.0,
            0.4,
            0.05,
        )
        .unwrap();
        assert!((exact.p - noisy.p).norm() < 1e-12);
        assert!(noisy.cov.trace() > 2.0 * exact.cov.trace());
    }
}

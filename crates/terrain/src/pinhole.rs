//! A minimal ideal pinhole camera for the simulated evaluation and tests.
//!
//! The service itself gets rays from `sarmap-geometry` (which also handles lens distortion);
//! this crate keeps its own tiny model so it does not depend on the geometry crate.

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Rotation3, UnitQuaternion, Vector3};

use crate::error::{Result, TerrainError};
use crate::marker::{PixelBox, Ray};

/// Ideal pinhole: square pixels, no distortion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal length, px.
    pub f: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
}

impl Pinhole {
    /// Centred camera with horizontal field of view `hfov_rad`.
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f64) -> Self {
        let f = 0.5 * f64::from(width) / (0.5 * hfov_rad).tan();
        Self {
            width,
            height,
            f,
            cx: 0.5 * f64::from(width),
            cy: 0.5 * f64::from(height),
        }
    }

    /// Unit ray through pixel `p`, camera optical frame.
    pub fn pixel_to_ray(&self, p: &Point2<f64>) -> Result<Ray> {
        let v = Vector3::new((p.x - self.cx) / self.f, (p.y - self.cy) / self.f, 1.0);
        if !v.iter().all(|c| c.is_finite()) {
            return Err(TerrainError::NonFinite {
                what: "pixel",
                value: p.x + p.y,
            });
        }
        Ok(Ray::new_normalize(v))
    }

    /// Pixel of a camera-frame point, None if behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        (p.z > 0.0).then(|| Point2::new(self.f * p.x / p.z + self.cx, self.f * p.y / p.z + self.cy))
    }

    /// Exact bounding box of the image of a sphere (centre in world), or None when the sphere is
    /// not wholly in front of the camera or its box leaves the image.
    ///
    /// The rays grazing the sphere satisfy `(v . C)^2 = |v|^2 (|C|^2 - r^2)`; through `K^-1` this
    /// is a conic in the image whose x and y extremes are the box.
    pub fn sphere_box(
        &self,
        cam_to_world: &Isometry3<f64>,
        centre: &Point3<f64>,
        radius: f64,
    ) -> Option<PixelBox> {
        let c = (cam_to_world.inverse() * centre).coords;
        let dist = c.norm();
        if radius.is_nan() || radius <= 0.0 || dist <= radius {
            return None;
        }
        let half = (radius / dist).asin();
        let off_axis = (c.z / dist).clamp(-1.0, 1.0).acos();
        if off_axis + half >= 85f64.to_radians() {
            return None;
        }
        let m = c * c.transpose() - Matrix3::identity() * (dist * dist - radius * radius);
        let k_inv = Matrix3::new(
            1.0 / self.f,
            0.0,
            -self.cx / self.f,
            0.0,
            1.0 / self.f,
            -self.cy / self.f,
            0.0,
            0.0,
            1.0,
        );
        let q = k_inv.transpose() * m * k_inv;
        let (x_min, x_max) = conic_extremes(&q, 0)?;
        let (y_min, y_max) = conic_extremes(&q, 1)?;
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        if x_min < 0.0 || y_min < 0.0 || x_max > w || y_max > h {
            return None;
        }
        Some(PixelBox {
            x_min,
            y_min,
            x_max,
            y_max,
        })
    }
}

/// Extremes of coordinate `axis` (0 = x, 1 = y) on the conic `p^T q p = 0`, `p = (x, y, 1)`.
fn conic_extremes(q: &Matrix3<f64>, axis: usize) -> Option<(f64, f64)> {
    let other = 1 - axis;
    // At an extreme of `axis`, the gradient along `other` vanishes: other = s * axis + t.
    let qoo = q[(other, other)];
    if qoo.abs() < 1e-300 {
        return None;
    }
    let s = -q[(other, axis)] / qoo;
    let t = -q[(other, 2)] / qoo;
    let mut a_vec = Vector3::zeros();
    a_vec[axis] = 1.0;
    a_vec[other] = s;
    let mut b_vec = Vector3::zeros();
    b_vec[other] = t;
    b_vec[2] = 1.0;
    let a = a_vec.dot(&(q * a_vec));
    let b = 2.0 * a_vec.dot(&(q * b_vec));
    let c = b_vec.dot(&(q * b_vec));
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 || a == 0.0 {
        return None;
    }
    let r1 = (-b - disc.sqrt()) / (2.0 * a);
    let r2 = (-b + disc.sqrt()) / (2.0 * a);
    Some((r1.min(r2), r1.max(r2)))
}

/// Camera pose (camera optical -> world) at `position`, looking along heading `yaw_rad`
/// (counter-clockwise from east), pitched down by `pitch_down_rad`, no roll.
pub fn level_camera_pose(
    position: Point3<f64>,
    yaw_rad: f64,
    pitch_down_rad: f64,
) -> Isometry3<f64> {
    let fwd = Vector3::new(yaw_rad.cos(), yaw_rad.sin(), 0.0);
    let right = Vector3::new(yaw_rad.sin(), -yaw_rad.cos(), 0.0);
    let (sp, cp) = pitch_down_rad.sin_cos();
    let z_c = fwd * cp - Vector3::z() * sp;
    let y_c = -(fwd * sp + Vector3::z() * cp);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, y_c, z_c]));
    Isometry3::from_parts(
        position.coords.into(),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn sphere_box_matches_projection_on_axis() {
        let cam = Pinhole::from_hfov(640, 480, 90f64.to_radians());
        let pose = level_camera_pose(Point3::new(0.0, 0.0, 0.25), 0.0, 0.0);
        let b = cam
            .sphere_box(&pose, &Point3::new(2.0, 0.0, 0.25), 0.0335)
            .unwrap();
        // On the optical axis the image is a circle of radius f * tan(asin(r / d)).
        let rad = cam.f * (0.0335f64 / 2.0).asin().tan();
        assert_relative_eq!(b.x_max - b.x_min, 2.0 * rad, epsilon = 1e-9);
        assert_relative_eq!(b.y_max - b.y_min, 2.0 * rad, epsilon = 1e-9);
        assert_relative_eq!(0.5 * (b.x_min + b.x_max), 320.0, epsilon = 1e-9);
    }

    #[test]
    fn pose_axes() {
        let pose = level_camera_pose(Point3::origin(), 0.0, 0.0);
        // Camera forward (z) is east, right (x) is south, down (y) is -up.
        assert_relative_eq!(pose * Vector3::z(), Vector3::x(), epsilon = 1e-12);
        assert_relative_eq!(pose * Vector3::x(), -Vector3::y(), epsilon = 1e-12);
        assert_relative_eq!(pose * Vector3::y(), -Vector3::z(), epsilon = 1e-12);
    }
}

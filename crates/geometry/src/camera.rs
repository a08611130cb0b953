//! Pinhole camera with Brown–Conrady (OpenCV "plumb_bob") distortion.
//!
//! Model (identical to OpenCV's `projectPoints` with five coefficients, plus optional skew):
//! `x = X/Z, y = Y/Z, r² = x² + y²`,
//! `x_d = x(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
//! `y_d = y(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`,
//! `u = fx x_d + skew y_d + cx, v = fy y_d + cy`.
//! Points are in the optical frame (x right, y down, z forward); pixel (0, 0) is the top-left
//! corner of the top-left pixel.

use nalgebra::{Matrix2, Matrix2x3, Point2, Point3, Unit, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::error::finite;

/// Iteration cap for undistortion (Newton converges in < 10 for any sane lens).
const UNDISTORT_MAX_ITERS: usize = 50;
/// Convergence threshold on the normalised-coordinate residual (≈ 1e-9 px at f = 1000 px).
const UNDISTORT_TOL: f64 = 1e-12;

/// Linear camera parameters in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Horizontal focal length (px).
    pub fx: f64,
    /// Vertical focal length (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Axis skew (K[0][1]); 0 for nearly every real camera.
    #[serde(default)]
    pub skew: f64,
}

impl Intrinsics {
    /// The 3x3 camera matrix K.
    pub fn matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(
            self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0,
        )
    }

    /// Normalised image coordinates to pixel (no distortion).
    pub fn normalized_to_pixel(&self, n: &Point2<f64>) -> Point2<f64> {
        Point2::new(
            self.fx * n.x + self.skew * n.y + self.cx,
            self.fy * n.y + self.cy,
        )
    }

    /// Pixel to normalised image coordinates (no distortion).
    pub fn pixel_to_normalized(&self, px: &Point2<f64>) -> Point2<f64> {
        let y = (px.y - self.cy) / self.fy;
        Point2::new((px.x - self.cx - self.skew * y) / self.fx, y)
    }

    /// Checks focal lengths are positive and all values finite.
    pub fn validate(&self) -> Result<(), GeometryError> {
        if !(self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0) {
            return Err(GeometryError::InvalidFocalLength {
                fx: self.fx,
                fy: self.fy,
            });
        }
        finite("cx", self.cx)?;
        finite("cy", self.cy)?;
        finite("skew", self.skew)?;
        Ok(())
    }
}

/// Brown–Conrady distortion coefficients in OpenCV order (k1, k2, p1, p2, k3).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    /// Radial r² coefficient.
    pub k1: f64,
    /// Radial r⁴ coefficient.
    pub k2: f64,
    /// Tangential coefficient 1.
    pub p1: f64,
    /// Tangential coefficient 2.
    pub p2: f64,
    /// Radial r⁶ coefficient.
    #[serde(default)]
    pub k3: f64,
}

impl Distortion {
    /// No distortion.
    pub const NONE: Distortion = Distortion {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };

    /// True when all coefficients are exactly zero.
    pub fn is_zero(&self) -> bool {
        *self == Self::NONE
    }

    /// Coefficients as `[k1, k2, p1, p2, k3]` (OpenCV order).
    pub fn to_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// Builds from 4 or 5 OpenCV-ordered coefficients (more are rejected: rational/thin-prism models are not supported).
    pub fn from_slice(c: &[f64]) -> Result<Self, GeometryError> {
        match c.len() {
            4 | 5 => Ok(Self {
                k1: c[0],
                k2: c[1],
                p1: c[2],
                p2: c[3],
                k3: c.get(4).copied().unwrap_or(0.0),
            }),
            // OpenCV pads 5 coefficients to 8/12/14 with zeros; accept that when the extras are zero.
            n if n > 5 && c[5..].iter().all(|&v| v == 0.0) => Self::from_slice(&c[..5]),
            n => Err(GeometryError::CalibrationParse(format!(
                "expected 4 or 5 plumb_bob distortion coefficients, got {n} (non-zero rational/thin-prism terms are unsupported)"
            ))),
        }
    }

    fn validate(&self) -> Result<(), GeometryError> {
        for (name, v) in [
            ("k1", self.k1),
            ("k2", self.k2),
            ("p1", self.p1),
            ("p2", self.p2),
            ("k3", self.k3),
        ] {
            finite(name, v)?;
        }
        Ok(())
    }

    /// Distorts normalised coordinates; returns the distorted point and d(distorted)/d(undistorted).
    pub fn distort_with_jacobian(&self, n: &Point2<f64>) -> (Point2<f64>, Matrix2<f64>) {
        let (x, y) = (n.x, n.y);
        let Distortion { k1, k2, p1, p2, k3 } = *self;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let d_radial_dr2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        // d r² / dx = 2x, d r² / dy = 2y
        let dxd_dx = radial + x * d_radial_dr2 * 2.0 * x + 2.0 * p1 * y + p2 * 6.0 * x;
        let dxd_dy = x * d_radial_dr2 * 2.0 * y + 2.0 * p1 * x + p2 * 2.0 * y;
        let dyd_dx = y * d_radial_dr2 * 2.0 * x + p1 * 2.0 * x + 2.0 * p2 * y;
        let dyd_dy = radial + y * d_radial_dr2 * 2.0 * y + p1 * 6.0 * y + 2.0 * p2 * x;
        (
            Point2::new(xd, yd),
            Matrix2::new(dxd_dx, dxd_dy, dyd_dx, dyd_dy),
        )
    }

    /// Distorts normalised image coordinates.
    pub fn distort(&self, n: &Point2<f64>) -> Point2<f64> {
        self.distort_with_jacobian(n).0
    }

    /// True when r ↦ r·(1 + k1 r² + k2 r⁴ + k3 r⁶) is strictly increasing on [0, sqrt(s_max)],
    /// i.e. g(s) = 1 + 3 k1 s + 5 k2 s² + 7 k3 s³ > 0 on [0, s_max] (s = r²). Exact: checks
    /// the end point and the critical points of the cubic inside the interval.
    fn radially_monotonic(&self, s_max: f64) -> bool {
        let Distortion { k1, k2, k3, .. } = *self;
        let g = |s: f64| 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3));
        if g(s_max) <= 0.0 {
            return false;
        }
        // Roots of g'(s) = 3 k1 + 10 k2 s + 21 k3 s².
        let (a, b, c) = (21.0 * k3, 10.0 * k2, 3.0 * k1);
        let mut crit = [f64::NAN; 2];
        if a != 0.0 {
            let disc = b * b - 4.0 * a * c;
            if disc >= 0.0 {
                let sq = disc.sqrt();
                crit = [(-b + sq) / (2.0 * a), (-b - sq) / (2.0 * a)];
            }
        } else if b != 0.0 {
            crit[0] = -c / b;
        }
        crit.iter()
            .filter(|s| **s > 0.0 && **s < s_max)
            .all(|&s| g(s) > 0.0)
    }

    /// Inverts the distortion by Newton's method; `None` if it does not converge to a
    /// locally invertible solution (outside the model's valid region).
    fn undistort_newton(&self, d: &Point2<f64>) -> (Option<Point2<f64>>, usize, f64) {
        let mut u = *d;
        let mut residual = f64::INFINITY;
        for it in 0..UNDISTORT_MAX_ITERS {
            let (f, j) = self.distort_with_jacobian(&u);
            let r: Vector2<f64> = f - d;
            residual = r.norm();
            if !residual.is_finite() {
                return (None, it, residual);
            }
            if residual < UNDISTORT_TOL {
                // Past the radius where the radial polynomial turns back there are spurious
                // pre-images (folded, mirrored through the centre, or on an outer branch where
                // a positive k2/k3 turns it up again). Only the main branch is valid: r_d(r)
                // must increase monotonically from the centre out to the solution.
                return if j.determinant() > 0.0 && self.radially_monotonic(u.coords.norm_squared())
                {
                    (Some(u), it, residual)
                } else {
                    (None, it, residual)
                };
            }
            let Some(jinv) = j.try_inverse() else {
                return (None, it, residual);
            };
            u -= jinv * r;
        }
        (None, UNDISTORT_MAX_ITERS, residual)
    }
}

/// A calibrated pinhole camera: resolution, intrinsics and distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Linear intrinsics.
    pub intrinsics: Intrinsics,
    /// Lens distortion.
    pub distortion: Distortion,
}

impl PinholeCamera {
    /// Validated constructor: non-zero size, positive focal lengths, finite parameters.
    pub fn new(
        width: u32,
        height: u32,
        intrinsics: Intrinsics,
        distortion: Distortion,
    ) -> Result<Self, GeometryError> {
        let cam = Self {
            width,
            height,
            intrinsics,
            distortion,
        };
        cam.validate()?;
        Ok(cam)
    }

    /// Distortion-free camera.
    pub fn ideal(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Result<Self, GeometryError> {
        Self::new(
            width,
            height,
            Intrinsics {
                fx,
                fy,
                cx,
                cy,
                skew: 0.0,
            },
            Distortion::NONE,
        )
    }

    /// Distortion-free camera with square pixels, principal point at the image centre and
    /// the given horizontal field of view (radians, in (0, π)).
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f64) -> Result<Self, GeometryError> {
        if !(hfov_rad.is_finite() && hfov_rad > 0.0 && hfov_rad < std::f64::consts::PI) {
            return Err(GeometryError::OutOfRange {
                what: "horizontal field of view",
                value: hfov_rad,
                expected: "(0, pi) radians",
            });
        }
        let f = f64::from(width) / 2.0 / (hfov_rad / 2.0).tan();
        Self::ideal(
            width,
            height,
            f,
            f,
            f64::from(width) / 2.0,
            f64::from(height) / 2.0,
        )
    }

    /// Checks the parameters (what [`PinholeCamera::new`] enforces).
    pub fn validate(&self) -> Result<(), GeometryError> {
        if self.width == 0 || self.height == 0 {
            return Err(GeometryError::InvalidImageSize {
                width: self.width,
                height: self.height,
            });
        }
        self.intrinsics.validate()?;
        self.distortion.validate()
    }

    /// Mean of fx and fy (px): the focal length for the pinhole distance formula.
    pub fn focal_px(&self) -> f64 {
        0.5 * (self.intrinsics.fx + self.intrinsics.fy)
    }

    /// True when the pixel lies inside the image rectangle [0, w) x [0, h).
    pub fn contains(&self, px: &Point2<f64>) -> bool {
        px.x >= 0.0 && px.y >= 0.0 && px.x < f64::from(self.width) && px.y < f64::from(self.height)
    }

    /// Projects an optical-frame point to a (distorted) pixel; `None` if z <= 0 or non-finite.
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<Point2<f64>> {
        self.project_with_jacobian(p_cam).map(|(px, _)| px)
    }

    /// Like [`PinholeCamera::project`] but says why a point cannot be projected.
    pub fn try_project(&self, p_cam: &Point3<f64>) -> Result<Point2<f64>, GeometryError> {
        for v in p_cam.iter() {
            finite("camera-frame point", *v)?;
        }
        if p_cam.z <= 0.0 {
            return Err(GeometryError::PointBehindCamera { z: p_cam.z });
        }
        self.project(p_cam).ok_or(GeometryError::NonFinite {
            what: "projected pixel",
            value: f64::NAN,
        })
    }

    /// Projects and returns d(pixel)/d(p_cam) (2x3), for covariance propagation.
    pub fn project_with_jacobian(
        &self,
        p_cam: &Point3<f64>,
    ) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        if !(p_cam.z > 0.0 && p_cam.coords.iter().all(|v| v.is_finite())) {
            return None;
        }
        let iz = 1.0 / p_cam.z;
        let n = Point2::new(p_cam.x * iz, p_cam.y * iz);
        let (d, jd) = self.distortion.distort_with_jacobian(&n);
        let k = &self.intrinsics;
        let px = k.normalized_to_pixel(&d);
        let jk = Matrix2::new(k.fx, k.skew, 0.0, k.fy);
        #[rustfmt::skip]
        let jn = Matrix2x3::new(
            iz, 0.0, -p_cam.x * iz * iz,
            0.0, iz, -p_cam.y * iz * iz,
        );
        let j = jk * jd * jn;
        (px.coords.iter().all(|v| v.is_finite())).then_some((px, j))
    }

    /// Removes distortion: pixel to undistorted normalised coordinates (x/z, y/z).
    pub fn undistort_normalized(&self, px: &Point2<f64>) -> Result<Point2<f64>, GeometryError> {
        finite("pixel x", px.x)?;
        finite("pixel y", px.y)?;
        let d = self.intrinsics.pixel_to_normalized(px);
        if self.distortion.is_zero() {
            return Ok(d);
        }
        match self.distortion.undistort_newton(&d) {
            (Some(u), _, _) => Ok(u),
            (None, iterations, residual) => Err(GeometryError::UndistortDiverged {
                x: px.x,
                y: px.y,
                iterations,
                residual_px: residual * self.focal_px(),
            }),
        }
    }

    /// Undistorted normalised coordinates and d(normalised)/d(pixel) (2x2) at that pixel.
    pub fn undistort_normalized_with_jacobian(
        &self,
        px: &Point2<f64>,
    ) -> Result<(Point2<f64>, Matrix2<f64>), GeometryError> {
        let n = self.undistort_normalized(px)?;
        let (_, jd) = self.distortion.distort_with_jacobian(&n);
        let k = &self.intrinsics;
        let jk = Matrix2::new(k.fx, k.skew, 0.0, k.fy);
        let j = (jk * jd).try_inverse().ok_or(GeometryError::Singular {
            what: "distortion Jacobian",
            condition: f64::INFINITY,
        })?;
        Ok((n, j))
    }

    /// Pixel with distortion removed (where an ideal pinhole would have imaged the point).
    pub fn undistort_pixel(&self, px: &Point2<f64>) -> Result<Point2<f64>, GeometryError> {
        Ok(self
            .intrinsics
            .normalized_to_pixel(&self.undistort_normalized(px)?))
    }

    /// Adds distortion to an ideal (undistorted) pixel.
    pub fn distort_pixel(&self, ideal_px: &Point2<f64>) -> Result<Point2<f64>, GeometryError> {
        finite("pixel x", ideal_px.x)?;
        finite("pixel y", ideal_px.y)?;
        let n = self.intrinsics.pixel_to_normalized(ideal_px);
        Ok(self
            .intrinsics
            .normalized_to_pixel(&self.distortion.distort(&n)))
    }

    /// Unit bearing of a pixel in the optical frame (z > 0).
    pub fn pixel_to_ray(&self, px: &Point2<f64>) -> Result<Unit<Vector3<f64>>, GeometryError> {
        let n = self.undistort_normalized(px)?;
        Ok(Unit::new_normalize(Vector3::new(n.x, n.y, 1.0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> PinholeCamera {
        PinholeCamera::new(
            1280,
            720,
            Intrinsics {
                fx: 900.0,
                fy: 905.0,
                cx: 640.5,
                cy: 359.5,
                skew: 0.0,
            },
            Distortion {
                k1: -0.28,
                k2: 0.09,
                p1: 0.001,
                p2: -0.0005,
                k3: -0.01,
            },
        )
        .unwrap()
    }

    #[test]
    fn principal_point_is_fixed_and_ray_is_optical_axis() {
        let c = cam();
        let px = c.project(&Point3::new(0.0, 0.0, 5.0)).unwrap();
        assert!((px - Point2::new(640.5, 359.5)).norm() < 1e-12);
        let r = c.pixel_to_ray(&px).unwrap();
        assert!((r.into_inner() - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let c = cam();
        let p = Point3::new(1.1, -0.7, 4.0);
        let (_, j) = c.project_with_jacobian(&p).unwrap();
        let h = 1e-6;
        for k in 0..3 {
            let mut a = p;
            let mut b = p;
            a[k] += h;
            b[k] -= h;
            let fd = (c.project(&a).unwrap() - c.project(&b).unwrap()) / (2.0 * h);
            assert!(
                (fd - j.column(k)).norm() < 1e-5,
                "col {k}: {fd} vs {}",
                j.column(k)
            );
        }
    }

    #[test]
    fn behind_camera_projects_to_none() {
        assert!(cam().project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        assert!(cam().project(&Point3::new(0.0, 0.0, 0.0)).is_none());
        assert_eq!(
            cam().try_project(&Point3::new(1.0, 0.0, -2.0)),
            Err(GeometryError::PointBehindCamera { z: -2.0 })
        );
        assert!(cam().try_project(&Point3::new(f64::NAN, 0.0, 2.0)).is_err());
    }

    #[test]
    fn undistort_far_outside_fold_over_errors() {
        // With k1 < 0 the radial polynomial turns back near r ≈ 1.2; a pixel far beyond
        // the image has no valid pre-image.
        let c = cam();
        let err = c.undistort_pixel(&Point2::new(1e5, 1e5)).unwrap_err();
        assert!(
            matches!(err, GeometryError::UndistortDiverged { .. }),
            "{err}"
        );
    }

    #[test]
    fn undistort_rejects_spurious_outer_branch() {
        // k1 < 0 with a small k2 > 0: r_d(r) peaks at 0.716 (r = 1.08), dips and rises again,
        // so the image corner (r_d = 1.03) only has a pre-image on the outer branch near r ≈ 6.
        let c = PinholeCamera::new(
            1280,
            720,
            Intrinsics {
                fx: 710.8,
                fy: 703.8,
                cx: 640.0,
                cy: 360.0,
                skew: 0.0,
            },
            Distortion {
                k1: -0.2962,
                k2: 0.0062,
                ..Distortion::NONE
            },
        )
        .unwrap();
        let d = c.distortion;
        let outer = Point2::new(-6.0, 3.4);
        let corner = c.intrinsics.normalized_to_pixel(&d.distort(&outer));
        assert!(matches!(
            c.undistort_pixel(&corner),
            Err(GeometryError::UndistortDiverged { .. })
        ));
        // Well inside the main branch it still works.
        let inner = c
            .intrinsics
            .normalized_to_pixel(&d.distort(&Point2::new(0.5, 0.3)));
        let u = c.undistort_normalized(&inner).unwrap();
        assert!((u - Point2::new(0.5, 0.3)).norm() < 1e-12);
    }

    #[test]
    fn rejects_bad_parameters() {
        assert!(PinholeCamera::ideal(0, 10, 1.0, 1.0, 0.0, 0.0).is_err());
        assert!(PinholeCamera::ideal(10, 10, -1.0, 1.0, 0.0, 0.0).is_err());
        assert!(PinholeCamera::ideal(10, 10, 1.0, 1.0, f64::NAN, 0.0).is_err());
        assert!(PinholeCamera::from_hfov(10, 10, 0.0).is_err());
        assert!(PinholeCamera::from_hfov(10, 10, 4.0).is_err());
    }

    #[test]
    fn hfov_edge_pixel_ray_has_half_fov_angle() {
        let c = PinholeCamera::from_hfov(640, 480, 90f64.to_radians()).unwrap();
        let r = c.pixel_to_ray(&Point2::new(640.0, 240.0)).unwrap();
        let ang = r.x.atan2(r.z);
        assert!((ang - 45f64.to_radians()).abs() < 1e-12);
    }
}

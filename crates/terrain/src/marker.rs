//! Elevation of the ground under a dropped marker of known size, seen by a calibrated camera.
//!
//! The marker is a sphere (a tennis ball by default). Rays from the camera centre that graze a
//! sphere form a circular cone around the direction to the sphere's centre, with half-angle
//! `alpha` where `sin(alpha) = r / d` exactly (`d`: distance from the camera centre to the sphere
//! centre). So the silhouette edge rays give both the direction and the distance of the centre,
//! whatever the lens or where in the image the marker sits — no small-angle or
//! pixels-per-centimetre factor. A drone that sees both robot and marker from above can supply the
//! horizontal distance instead; the two distances are fused by inverse variance. The ground under
//! the marker is then `centre.z - r`.
//!
//! Frames: camera rays are in the camera optical frame (x right, y down, z forward); the pose maps
//! camera to world (local ENU, metres, z up).

use nalgebra::{DMatrix, Isometry3, Matrix3, Point2, Point3, Rotation3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TerrainError, finite, non_negative, positive};

/// Diameter of an ITF tennis ball, metres (the rules allow 6.54–6.86 cm).
pub const TENNIS_BALL_DIAMETER_M: f64 = 0.067;

/// A unit ray in the camera optical frame.
pub type Ray = Unit<Vector3<f64>>;

/// The physical marker: a sphere of known diameter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarkerSpec {
    /// Diameter, metres.
    pub diameter_m: f64,
    /// One-sigma manufacturing / wear tolerance of the diameter, metres.
    pub diameter_sigma_m: f64,
}

impl MarkerSpec {
    /// A tennis ball: 6.7 cm, sigma 0.8 mm (the ITF range 6.54–6.86 cm as +-2 sigma).
    pub fn tennis_ball() -> Self {
        Self {
            diameter_m: TENNIS_BALL_DIAMETER_M,
            diameter_sigma_m: 0.0008,
        }
    }

    fn validate(&self) -> Result<()> {
        positive("marker diameter_m", self.diameter_m)?;
        non_negative("marker diameter_sigma_m", self.diameter_sigma_m)?;
        Ok(())
    }
}

/// Which part of the marker is hidden (grass, rubble, the image border).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Occlusion {
    /// Fully visible.
    #[default]
    None,
    /// The top is cut off: the box's top edge is not the marker's.
    Top,
    /// The bottom is hidden (typical in grass): the box's bottom edge is not the marker's.
    Bottom,
    /// Only a horizontal band is visible: only the left/right edges are the marker's.
    TopAndBottom,
}

/// A detection box in pixels (origin top-left corner of the top-left pixel, x right, y down).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PixelBox {
    /// Left edge, px.
    pub x_min: f64,
    /// Top edge, px.
    pub y_min: f64,
    /// Right edge, px.
    pub x_max: f64,
    /// Bottom edge, px.
    pub y_max: f64,
}

/// Rays through the marker's silhouette edge points (and optionally its centre), camera frame.
///
/// The angular size needs an opposite pair: left+right or top+bottom. Every edge ray present is
/// used in the cone fit. `centre` is used only when no opposite pair exists (drone range needed).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerRays {
    /// Ray through the leftmost silhouette point.
    pub left: Option<Ray>,
    /// Ray through the rightmost silhouette point.
    pub right: Option<Ray>,
    /// Ray through the topmost silhouette point (None when occluded).
    pub top: Option<Ray>,
    /// Ray through the bottommost silhouette point (None when occluded).
    pub bottom: Option<Ray>,
    /// Ray through the detector's centre estimate (fallback direction only).
    pub centre: Option<Ray>,
}

impl MarkerRays {
    /// Rays from a detection box, given which part of the marker is occluded.
    ///
    /// Edge points are the box's side midpoints. When the top (bottom) is hidden the box height is
    /// not the marker's, so the marker's equator is placed half a box *width* below the top (above
    /// the bottom) edge: the width stays valid under vertical occlusion. `pixel_to_ray` is the
    /// camera model (e.g. `PinholeCamera::pixel_to_ray`, which also undistorts).
    pub fn from_box<F, E>(
        bbox: &PixelBox,
        occlusion: Occlusion,
        mut pixel_to_ray: F,
    ) -> Result<Self>
    where
        F: FnMut(Point2<f64>) -> std::result::Result<Ray, E>,
        E: std::fmt::Display,
    {
        finite("box x_min", bbox.x_min)?;
        finite("box y_min", bbox.y_min)?;
        finite("box x_max", bbox.x_max)?;
        finite("box y_max", bbox.y_max)?;
        if bbox.x_max <= bbox.x_min {
            return Err(TerrainError::BoxWidth {
                x_min: bbox.x_min,
                x_max: bbox.x_max,
            });
        }
        if bbox.y_max <= bbox.y_min {
            return Err(TerrainError::BoxHeight {
                y_min: bbox.y_min,
                y_max: bbox.y_max,
            });
        }
        let width = bbox.x_max - bbox.x_min;
        let xc = 0.5 * (bbox.x_min + bbox.x_max);
        let yc = match occlusion {
            Occlusion::None | Occlusion::TopAndBottom => 0.5 * (bbox.y_min + bbox.y_max),
            Occlusion::Top => bbox.y_max - 0.5 * width,
            Occlusion::Bottom => bbox.y_min + 0.5 * width,
        };
        let mut ray = |x: f64, y: f64| -> Result<Ray> {
            pixel_to_ray(Point2::new(x, y)).map_err(|e| TerrainError::PixelToRay {
                x,
                y,
                reason: e.to_string(),
            })
        };
        let top_visible = matches!(occlusion, Occlusion::None | Occlusion::Bottom);
        let bottom_visible = matches!(occlusion, Occlusion::None | Occlusion::Top);
        Ok(Self {
            left: Some(ray(bbox.x_min, yc)?),
            right: Some(ray(bbox.x_max, yc)?),
            top: if top_visible {
                Some(ray(xc, bbox.y_min)?)
            } else {
                None
            },
            bottom: if bottom_visible {
                Some(ray(xc, bbox.y_max)?)
            } else {
                None
            },
            centre: Some(ray(xc, yc)?),
        })
    }
}

/// Horizontal distance from the camera centre to the marker centre, measured by the drone.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DroneRange {
    /// Horizontal (x-y) distance camera centre -> marker centre, metres.
    pub horizontal_m: f64,
    /// One-sigma error, metres.
    pub sigma_m: f64,
}

/// Noise of the inputs, for first-order uncertainty propagation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationNoise {
    /// One-sigma error of each edge point, pixels (detector jitter plus pixel noise).
    pub pixel_sigma_px: f64,
    /// One-sigma shift of the whole detection (all edge points together), pixels per axis.
    /// Moves the direction, not the size.
    pub common_shift_sigma_px: f64,
    /// Focal length, pixels (turns pixel sigma into angle).
    pub focal_px: f64,
    /// One-sigma error of the camera centre height, metres.
    pub camera_z_sigma_m: f64,
    /// One-sigma error of the camera roll and pitch (about world x and y), radians.
    pub camera_tilt_sigma_rad: f64,
}

impl ObservationNoise {
    /// Pixel noise only; the camera pose is taken as exact.
    pub fn pixels(pixel_sigma_px: f64, focal_px: f64) -> Self {
        Self {
            pixel_sigma_px,
            common_shift_sigma_px: 0.0,
            focal_px,
            camera_z_sigma_m: 0.0,
            camera_tilt_sigma_rad: 0.0,
        }
    }

    fn validate(&self) -> Result<()> {
        non_negative("pixel_sigma_px", self.pixel_sigma_px)?;
        non_negative("common_shift_sigma_px", self.common_shift_sigma_px)?;
        positive("focal_px", self.focal_px)?;
        non_negative("camera_z_sigma_m", self.camera_z_sigma_m)?;
        non_negative("camera_tilt_sigma_rad", self.camera_tilt_sigma_rad)?;
        Ok(())
    }
}

/// Where the distance along the centre ray came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeSource {
    /// The marker's angular size.
    Size,
    /// The drone's horizontal distance.
    Drone,
    /// Both, inverse-variance weighted.
    Fused,
}

/// A distance with its one-sigma error, metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Range {
    /// Distance camera centre -> marker centre along the centre ray, metres.
    pub m: f64,
    /// One-sigma error, metres.
    pub sigma_m: f64,
}

/// The estimated marker and the ground under it, world frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarkerEstimate {
    /// Marker centre, world (ENU metres).
    pub centre: Point3<f64>,
    /// Ground point under the marker: centre minus the radius along z.
    pub ground: Point3<f64>,
    /// First-order covariance of `ground`, m^2.
    pub covariance: Matrix3<f64>,
    /// One-sigma error of the ground elevation, metres (sqrt of covariance\[2,2\]).
    pub sigma_z: f64,
    /// Unit direction camera -> marker centre, world.
    pub direction: Unit<Vector3<f64>>,
    /// Distance used (fused when both exist).
    pub range: Range,
    /// Distance from the angular size, when an opposite edge pair was visible.
    pub range_from_size: Option<Range>,
    /// Distance from the drone's horizontal range, when given.
    pub range_from_drone: Option<Range>,
    /// Which distance was used.
    pub source: RangeSource,
    /// Angular radius of the marker, radians (0 when no width was measured).
    pub half_angle_rad: f64,
}

/// Estimate the marker centre and the ground elevation under it.
///
/// `cam_to_world` maps camera optical coordinates to world. `drone`, when given, is fused with the
/// size-based distance by inverse variance. Uncertainty is first-order: the Jacobian (central
/// differences) of the whole pipeline with respect to every edge ray's two tangent angles
/// (`pixel_sigma_px / focal_px` each), a common shift of all rays, the marker diameter, the drone range, the camera height and
/// the camera tilt, with the fusion weight held at its nominal value.
pub fn estimate_marker(
    rays: &MarkerRays,
    marker: &MarkerSpec,
    cam_to_world: &Isometry3<f64>,
    noise: &ObservationNoise,
    drone: Option<&DroneRange>,
) -> Result<MarkerEstimate> {
    marker.validate()?;
    noise.validate()?;
    check_pose(cam_to_world)?;
    if let Some(d) = drone {
        positive("drone horizontal_m", d.horizontal_m)?;
        non_negative("drone sigma_m", d.sigma_m)?;
    }
    let problem = Problem::new(rays, marker, cam_to_world, noise, drone)?;
    problem.solve()
}

fn check_pose(pose: &Isometry3<f64>) -> Result<()> {
    let t = pose.translation.vector;
    let q = pose.rotation.coords;
    for (what, v) in [
        ("camera x", t.x),
        ("camera y", t.y),
        ("camera z", t.z),
        ("camera quaternion", q.x),
        ("camera quaternion", q.y),
        ("camera quaternion", q.z),
        ("camera quaternion", q.w),
    ] {
        finite(what, v)?;
    }
    Ok(())
}

fn check_ray(what: &'static str, r: &Ray) -> Result<Vector3<f64>> {
    let v = r.into_inner();
    for c in v.iter() {
        finite(what, *c)?;
    }
    let n = v.norm();
    if n < 1e-12 {
        return Err(TerrainError::NotPositive { what, value: n });
    }
    let v = v / n;
    if v.z <= 0.0 {
        return Err(TerrainError::BehindCamera { z_cam: v.z });
    }
    Ok(v)
}

fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// Angle below which two edge rays count as the same ray.
const MIN_WIDTH_RAD: f64 = 1e-9;
/// Below this horizontal component a horizontal range cannot fix the distance.
const MIN_HORIZONTAL: f64 = 1e-6;

struct Problem {
    edges: Vec<Vector3<f64>>,
    centre: Option<Vector3<f64>>,
    has_width: bool,
    radius: f64,
    drone: Option<DroneRange>,
    pose: Isometry3<f64>,
    /// One-sigma of every perturbation parameter, in layout order.
    sigmas: Vec<f64>,
}

/// Trailing parameters after the ray angles.
const P_RADIUS: usize = 0;
const P_RHO: usize = 1;
const P_Z: usize = 2;
const P_TILT_X: usize = 3;
const P_TILT_Y: usize = 4;
const P_SHIFT_X: usize = 5;
const P_SHIFT_Y: usize = 6;
const N_TAIL: usize = 7;

struct Eval {
    direction: Vector3<f64>,
    half_angle: f64,
    d_size: Option<f64>,
    d_drone: Option<f64>,
}

impl Problem {
    fn new(
        rays: &MarkerRays,
        marker: &MarkerSpec,
        pose: &Isometry3<f64>,
        noise: &ObservationNoise,
        drone: Option<&DroneRange>,
    ) -> Result<Self> {
        let get = |what, r: &Option<Ray>| r.as_ref().map(|r| check_ray(what, r)).transpose();
        let left = get("left ray", &rays.left)?;
        let right = get("right ray", &rays.right)?;
        let top = get("top ray", &rays.top)?;
        let bottom = get("bottom ray", &rays.bottom)?;
        let centre = get("centre ray", &rays.centre)?;
        let mut has_pair = false;
        for (a, b) in [(&left, &right), (&top, &bottom)] {
            if let (Some(a), Some(b)) = (a, b) {
                let w = angle(a, b);
                if w < MIN_WIDTH_RAD {
                    return Err(TerrainError::ZeroWidth { width_rad: w });
                }
                has_pair = true;
            }
        }
        let missing = || TerrainError::MissingEdges {
            left: left.is_some(),
            right: right.is_some(),
            top: top.is_some(),
            bottom: bottom.is_some(),
        };
        let (edges, centre) = if has_pair {
            let e: Vec<_> = [left, right, top, bottom].into_iter().flatten().collect();
            (e, None)
        } else if drone.is_some() {
            match centre {
                Some(c) => (Vec::new(), Some(c)),
                None => return Err(missing()),
            }
        } else if centre.is_some() {
            return Err(TerrainError::NoRange);
        } else {
            return Err(missing());
        };
        let sigma_ray = noise.pixel_sigma_px / noise.focal_px;
        let n_rays = edges.len() + usize::from(centre.is_some());
        let mut sigmas = vec![sigma_ray; 2 * n_rays];
        let mut tail = [0.0; N_TAIL];
        tail[P_RADIUS] = 0.5 * marker.diameter_sigma_m;
        tail[P_RHO] = drone.map_or(0.0, |d| d.sigma_m);
        tail[P_Z] = noise.camera_z_sigma_m;
        tail[P_TILT_X] = noise.camera_tilt_sigma_rad;
        tail[P_TILT_Y] = noise.camera_tilt_sigma_rad;
        tail[P_SHIFT_X] = noise.common_shift_sigma_px / noise.focal_px;
        tail[P_SHIFT_Y] = noise.common_shift_sigma_px / noise.focal_px;
        sigmas.extend_from_slice(&tail);
        Ok(Self {
            edges,
            centre,
            has_width: has_pair,
            radius: 0.5 * marker.diameter_m,
            drone: drone.copied(),
            pose: *pose,
            sigmas,
        })
    }

    fn n_params(&self) -> usize {
        self.sigmas.len()
    }

    fn tail(&self, x: &[f64], k: usize) -> f64 {
        x[x.len() - N_TAIL + k]
    }

    /// Camera centre and rotation under perturbation `x`.
    fn camera(&self, x: &[f64]) -> (Point3<f64>, Rotation3<f64>) {
        let mut c = Point3::from(self.pose.translation.vector);
        c.z += self.tail(x, P_Z);
        let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), self.tail(x, P_TILT_X))
            * Rotation3::from_axis_angle(&Vector3::y_axis(), self.tail(x, P_TILT_Y));
        (c, tilt * self.pose.rotation.to_rotation_matrix())
    }

    fn eval(&self, x: &[f64]) -> Result<Eval> {
        let (_, rot) = self.camera(x);
        let radius = self.radius + self.tail(x, P_RADIUS);
        // A common image shift is a small rotation of every ray about the camera's y (horizontal
        // shift) and x (vertical shift) axes.
        let shift = Rotation3::from_axis_angle(&Vector3::y_axis(), self.tail(x, P_SHIFT_X))
            * Rotation3::from_axis_angle(&Vector3::x_axis(), -self.tail(x, P_SHIFT_Y));
        let perturbed =
            |i: usize, v: &Vector3<f64>| rot * (shift * perturb_ray(v, x[2 * i], x[2 * i + 1]));
        let (direction, half_angle, d_size) = if self.has_width {
            let world: Vec<_> = self
                .edges
                .iter()
                .enumerate()
                .map(|(i, v)| perturbed(i, v))
                .collect();
            let (axis, alpha) = fit_cone(&world)?;
            if alpha >= std::f64::consts::FRAC_PI_2 - 1e-9 {
                return Err(TerrainError::TooClose {
                    half_angle_rad: alpha,
                });
            }
            (axis, alpha, Some(radius / alpha.sin()))
        } else {
            let c = self.centre.ok_or(TerrainError::NoRange)?;
            (perturbed(0, &c), 0.0, None)
        };
        let cam_dir = rot.inverse() * direction;
        if cam_dir.z <= 0.0 {
            return Err(TerrainError::BehindCamera { z_cam: cam_dir.z });
        }
        let d_drone = match &self.drone {
            Some(d) => {
                let h = direction.xy().norm();
                if h < MIN_HORIZONTAL {
                    return Err(TerrainError::RayVertical { horizontal: h });
                }
                Some((d.horizontal_m + self.tail(x, P_RHO)) / h)
            }
            None => None,
        };
        Ok(Eval {
            direction,
            half_angle,
            d_size,
            d_drone,
        })
    }

    /// Ground point and fused distance for weight `w_size` on the size-based distance.
    fn ground(&self, x: &[f64], w_size: f64) -> Result<(Vector3<f64>, f64)> {
        let e = self.eval(x)?;
        let d = match (e.d_size, e.d_drone) {
            (Some(s), Some(dr)) => w_size * s + (1.0 - w_size) * dr,
            (Some(s), None) => s,
            (None, Some(dr)) => dr,
            (None, None) => return Err(TerrainError::NoRange),
        };
        let (c, _) = self.camera(x);
        let radius = self.radius + self.tail(x, P_RADIUS);
        let centre = c.coords + d * e.direction;
        Ok((centre - Vector3::z() * radius, d))
    }

    /// Central-difference Jacobian of `f` in sigma units: columns are df per one-sigma step, so
    /// the covariance is `J J^T`.
    fn jacobian<const M: usize>(
        &self,
        f: impl Fn(&[f64]) -> Result<[f64; M]>,
    ) -> Result<DMatrix<f64>> {
        let n = self.n_params();
        let mut j = DMatrix::zeros(M, n);
        let mut x = vec![0.0; n];
        // A step of 1e-3 sigma keeps the linearisation local yet far above rounding error.
        const H: f64 = 1e-3;
        for k in 0..n {
            let s = self.sigmas[k];
            if s == 0.0 {
                continue;
            }
            x[k] = H * s;
            let plus = f(&x)?;
            x[k] = -H * s;
            let minus = f(&x)?;
            x[k] = 0.0;
            for m in 0..M {
                j[(m, k)] = (plus[m] - minus[m]) / (2.0 * H);
            }
        }
        Ok(j)
    }

    fn solve(&self) -> Result<MarkerEstimate> {
        let zero = vec![0.0; self.n_params()];
        let nominal = self.eval(&zero)?;
        // One pass for both distances' sigmas (the fusion weights need them).
        let j = self.jacobian(|x| {
            let e = self.eval(x)?;
            Ok([e.d_size.unwrap_or(0.0), e.d_drone.unwrap_or(0.0)])
        })?;
        let range_from_size = nominal.d_size.map(|m| Range {
            m,
            sigma_m: j.row(0).norm(),
        });
        let range_from_drone = nominal.d_drone.map(|m| Range {
            m,
            sigma_m: j.row(1).norm(),
        });
        let (w_size, source) = match (&range_from_size, &range_from_drone) {
            (Some(s), Some(d)) => (
                inverse_variance_weight(s.sigma_m, d.sigma_m),
                RangeSource::Fused,
            ),
            (Some(_), None) => (1.0, RangeSource::Size),
            (None, Some(_)) => (0.0, RangeSource::Drone),
            (None, None) => return Err(TerrainError::NoRange),
        };
        let (ground, d) = self.ground(&zero, w_size)?;
        let j = self.jacobian(|x| {
            let (g, d) = self.ground(x, w_size)?;
            Ok([g.x, g.y, g.z, d])
        })?;
        let cov_all = &j * j.transpose();
        let covariance = cov_all.fixed_view::<3, 3>(0, 0).into_owned();
        let sigma_range = cov_all[(3, 3)].max(0.0).sqrt();
        if !(ground.iter().all(|c| c.is_finite())
            && covariance.iter().all(|c| c.is_finite())
            && sigma_range.is_finite())
        {
            // Extreme but finite inputs (e.g. 1e300 m) can still overflow.
            return Err(TerrainError::NonFinite {
                what: "estimate (overflow)",
                value: ground.z,
            });
        }
        let radius = self.radius;
        let direction = Unit::new_normalize(nominal.direction);
        let ground = Point3::from(ground);
        Ok(MarkerEstimate {
            centre: ground + Vector3::z() * radius,
            ground,
            covariance,
            sigma_z: covariance[(2, 2)].max(0.0).sqrt(),
            direction,
            range: Range {
                m: d,
                sigma_m: sigma_range,
            },
            range_from_size,
            range_from_drone,
            source,
            half_angle_rad: nominal.half_angle,
        })
    }
}

/// Weight of estimate A when fusing A and B by inverse variance (zero sigmas handled).
fn inverse_variance_weight(sigma_a: f64, sigma_b: f64) -> f64 {
    let (va, vb) = (sigma_a * sigma_a, sigma_b * sigma_b);
    if va + vb == 0.0 { 0.5 } else { vb / (va + vb) }
}

/// Rotate unit `v` by small tangent angles `(a, b)` about two axes perpendicular to it.
fn perturb_ray(v: &Vector3<f64>, a: f64, b: f64) -> Vector3<f64> {
    if a == 0.0 && b == 0.0 {
        return *v;
    }
    let helper = if v.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let t1 = v.cross(&helper).normalize();
    let t2 = v.cross(&t1);
    (v + a * t1 + b * t2).normalize()
}

/// Fit the circular cone through unit rays `u_i`: axis `a` and half-angle `alpha` with
/// `a . u_i = cos(alpha)`. Writing `w = a / cos(alpha)` this is linear, `w . u_i = 1`: exact for
/// three rays on the cone, least squares for four; two rays (an opposite pair) give their
/// bisector. To stay well conditioned for tiny cones the system is solved in a frame around the
/// rays' mean direction `m`, for `w - m`, whose components are all small. The half-angle is the
/// mean angle between the axis and the rays.
pub(crate) fn fit_cone(rays: &[Vector3<f64>]) -> Result<(Vector3<f64>, f64)> {
    let n = rays.len();
    if !(2..=4).contains(&n) {
        return Err(TerrainError::DegenerateSilhouette { norm: f64::NAN });
    }
    let axis = if n == 2 {
        let s = rays[0] + rays[1];
        let norm = s.norm();
        if norm < 1e-12 {
            return Err(TerrainError::DegenerateSilhouette { norm });
        }
        s / norm
    } else {
        let m = rays.iter().sum::<Vector3<f64>>().normalize();
        let helper = if m.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = m.cross(&helper).normalize();
        let e2 = m.cross(&e1);
        // Row i: (a_i, b_i, c_i) . (wx, wy, 1 + dz) = 1  <=>  a wx + b wy + c dz = 1 - c,
        // with 1 - c computed without cancellation.
        let mut ata = [[0.0f64; 3]; 3];
        let mut atb = [0.0f64; 3];
        for u in rays {
            let (a, b, c) = (u.dot(&e1), u.dot(&e2), u.dot(&m));
            if c <= 0.0 {
                return Err(TerrainError::DegenerateSilhouette { norm: c });
            }
            let one_minus_c = (a * a + b * b) / (1.0 + c);
            let row = [a, b, c];
            for i in 0..3 {
                for j in 0..3 {
                    ata[i][j] += row[i] * row[j];
                }
                atb[i] += row[i] * one_minus_c;
            }
        }
        let sol = solve3(&ata, &atb).ok_or(TerrainError::DegenerateSilhouette { norm: 0.0 })?;
        let w = e1 * sol[0] + e2 * sol[1] + m * (1.0 + sol[2]);
        let norm = w.norm();
        if !norm.is_finite() || norm <= 1.0 {
            return Err(TerrainError::DegenerateSilhouette { norm });
        }
        w / norm
    };
    let alpha = rays.iter().map(|r| angle(&axis, r)).sum::<f64>() / n as f64;
    Ok((axis, alpha))
}

/// Solve a symmetric 3x3 system by Cramer's rule after scaling rows and columns to unit
/// diagonal (the normal equations mix O(1) and O(alpha^2) entries).
fn solve3(a: &[[f64; 3]; 3], b: &[f64; 3]) -> Option<[f64; 3]> {
    let d: Vec<f64> = (0..3).map(|i| a[i][i].sqrt()).collect();
    if d.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return None;
    }
    let s = |i: usize, j: usize| a[i][j] / (d[i] * d[j]);
    let m = [
        [s(0, 0), s(0, 1), s(0, 2)],
        [s(1, 0), s(1, 1), s(1, 2)],
        [s(2, 0), s(2, 1), s(2, 2)],
    ];
    let r = [b[0] / d[0], b[1] / d[1], b[2] / d[2]];
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(&m);
    if det.is_nan() || det.abs() <= 1e-14 {
        return None;
    }
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut mk = m;
        for i in 0..3 {
            mk[i][k] = r[i];
        }
        *o = det3(&mk) / det / d[k];
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pinhole::{Pinhole, level_camera_pose};
    use approx::assert_relative_eq;

    fn straight_ahead(distance: f64, elevation: f64) -> (Pinhole, Isometry3<f64>, Point3<f64>) {
        let cam = Pinhole::from_hfov(640, 480, 90f64.to_radians());
        let pose = level_camera_pose(Point3::new(0.0, 0.0, 0.25), 0.0, 0.0);
        let r = TENNIS_BALL_DIAMETER_M / 2.0;
        (cam, pose, Point3::new(distance, 0.0, elevation + r))
    }

    #[test]
    fn exact_rays_recover_marker_straight_ahead() {
        // Marker 2 m ahead on a 0.5 m step; camera 0.25 m high, level, looking east.
        let (cam, pose, centre) = straight_ahead(2.0, 0.5);
        let bbox = cam
            .sphere_box(&pose, &centre, TENNIS_BALL_DIAMETER_M / 2.0)
            .unwrap();
        let rays = MarkerRays::from_box(&bbox, Occlusion::None, |p| cam.pixel_to_ray(&p)).unwrap();
        let noise = ObservationNoise::pixels(0.5, cam.f);
        let est = estimate_marker(&rays, &MarkerSpec::tennis_ball(), &pose, &noise, None).unwrap();
        assert_relative_eq!(est.ground.z, 0.5, epsilon = 1e-9);
        assert_relative_eq!(est.ground.x, 2.0, epsilon = 1e-9);
        assert_relative_eq!(est.ground.y, 0.0, epsilon = 1e-9);
        // Hand check: range = |centre - camera| = sqrt(2^2 + 0.2835^2).
        let expected = (4.0f64 + (0.5 + 0.0335 - 0.25f64).powi(2)).sqrt();
        assert_relative_eq!(est.range.m, expected, epsilon = 1e-9);
        assert_relative_eq!(
            est.half_angle_rad,
            (0.0335 / expected).asin(),
            epsilon = 1e-12
        );
        assert_eq!(est.source, RangeSource::Size);
        assert!(est.sigma_z > 0.0);
    }

    #[test]
    fn hand_computed_sigma_matches_small_angle_formula() {
        // Marker at camera height straight ahead: elevation depends on distance only through
        // the (zero) vertical ray component, so sigma_z is set by the vertical angle:
        // sigma_z ~= d * sigma_vertical_angle. With 4 rays, the axis vertical angle has sigma
        // sigma_ray / sqrt(2) (mean of top and bottom).
        let cam = Pinhole::from_hfov(640, 480, 90f64.to_radians());
        let pose = level_camera_pose(Point3::new(0.0, 0.0, 0.25), 0.0, 0.0);
        let centre = Point3::new(3.0, 0.0, 0.25);
        let bbox = cam.sphere_box(&pose, &centre, 0.0335).unwrap();
        let rays = MarkerRays::from_box(&bbox, Occlusion::None, |p| cam.pixel_to_ray(&p)).unwrap();
        let noise = ObservationNoise::pixels(1.0, cam.f);
        let spec = MarkerSpec {
            diameter_m: 0.067,
            diameter_sigma_m: 0.0,
        };
        let est = estimate_marker(&rays, &spec, &pose, &noise, None).unwrap();
        let expected = 3.0 * (1.0 / cam.f) / 2f64.sqrt();
        assert_relative_eq!(est.sigma_z, expected, max_relative = 0.05);
    }

    #[test]
    fn drone_range_alone_and_fused() {
        let (cam, pose, centre) = straight_ahead(3.0, 0.75);
        let bbox = cam.sphere_box(&pose, &centre, 0.0335).unwrap();
        let noise = ObservationNoise::pixels(0.7, cam.f);
        let drone = DroneRange {
            horizontal_m: 3.0,
            sigma_m: 0.02,
        };
        let spec = MarkerSpec::tennis_ball();
        let rays = MarkerRays::from_box(&bbox, Occlusion::None, |p| cam.pixel_to_ray(&p)).unwrap();
        let fused = estimate_marker(&rays, &spec, &pose, &noise, Some(&drone)).unwrap();
        let size_only = estimate_marker(&rays, &spec, &pose, &noise, None).unwrap();
        assert_eq!(fused.source, RangeSource::Fused);
        assert_relative_eq!(fused.ground.z, 0.75, epsilon = 1e-6);
        let s = fused.range_from_size.unwrap().sigma_m;
        let d = fused.range_from_drone.unwrap().sigma_m;
        // Inverse-variance fusion is never worse than the better input.
        assert!(fused.range.sigma_m <= s.min(d) * 1.0001);
        assert!(fused.sigma_z < size_only.sigma_z);
        // Centre ray only (no width): the drone alone fixes the distance.
        let centre_only = MarkerRays {
            centre: rays.centre,
            ..Default::default()
        };
        let est = estimate_marker(&centre_only, &spec, &pose, &noise, Some(&drone)).unwrap();
        assert_eq!(est.source, RangeSource::Drone);
        assert_relative_eq!(est.ground.z, 0.75, epsilon = 1e-3);
        assert_eq!(
            estimate_marker(&centre_only, &spec, &pose, &noise, None),
            Err(TerrainError::NoRange)
        );
    }

    #[test]
    fn bottom_occlusion_uses_width() {
        let (cam, pose, centre) = straight_ahead(2.0, 0.25);
        let mut bbox = cam.sphere_box(&pose, &centre, 0.0335).unwrap();
        bbox.y_max -= 0.4 * (bbox.y_max - bbox.y_min);
        let rays =
            MarkerRays::from_box(&bbox, Occlusion::Bottom, |p| cam.pixel_to_ray(&p)).unwrap();
        assert!(rays.bottom.is_none());
        let noise = ObservationNoise::pixels(0.5, cam.f);
        let est = estimate_marker(&rays, &MarkerSpec::tennis_ball(), &pose, &noise, None).unwrap();
        // The ellipse is slightly taller than wide above the axis, so a few mm of error remain.
        assert!((est.ground.z - 0.25).abs() < 0.005, "z = {}", est.ground.z);
        // Ignoring the occlusion (taking the cut box as the marker) is far worse.
        let naive = MarkerRays::from_box(&bbox, Occlusion::None, |p| cam.pixel_to_ray(&p)).unwrap();
        let bad = estimate_marker(&naive, &MarkerSpec::tennis_ball(), &pose, &noise, None).unwrap();
        assert!((bad.ground.z - 0.25).abs() > 3.0 * (est.ground.z - 0.25).abs());
    }

    #[test]
    fn top_and_band_occlusion_use_width() {
        let (cam, pose, centre) = straight_ahead(1.5, 0.5);
        let full = cam.sphere_box(&pose, &centre, 0.0335).unwrap();
        let h = full.y_max - full.y_min;
        let noise = ObservationNoise::pixels(0.5, cam.f);
        let cases = [
            (Occlusion::Top, full.y_min + 0.3 * h, full.y_max, 3),
            (
                Occlusion::TopAndBottom,
                full.y_min + 0.2 * h,
                full.y_max - 0.2 * h,
                2,
            ),
        ];
        for (occ, y_min, y_max, n_edges) in cases {
            let bbox = PixelBox {
                y_min,
                y_max,
                ..full
            };
            let rays = MarkerRays::from_box(&bbox, occ, |p| cam.pixel_to_ray(&p)).unwrap();
            let present = [rays.left, rays.right, rays.top, rays.bottom]
                .iter()
                .filter(|r| r.is_some())
                .count();
            assert_eq!(present, n_edges, "{occ:?}");
            let est =
                estimate_marker(&rays, &MarkerSpec::tennis_ball(), &pose, &noise, None).unwrap();
            assert!(
                (est.ground.z - 0.5).abs() < 0.005,
                "{occ:?}: z = {}",
                est.ground.z
            );
        }
    }

    #[test]
    fn tilted_camera_is_handled() {
        let cam = Pinhole::from_hfov(640, 480, 90f64.to_radians());
        let pose = level_camera_pose(Point3::new(1.0, -2.0, 0.3), 0.7, 8f64.to_radians());
        let centre = Point3::new(1.0 + 2.5 * 0.7f64.cos(), -2.0 + 2.5 * 0.7f64.sin(), 0.1335);
        let bbox = cam.sphere_box(&pose, &centre, 0.0335).unwrap();
        let rays = MarkerRays::from_box(&bbox, Occlusion::None, |p| cam.pixel_to_ray(&p)).unwrap();
        let noise = ObservationNoise::pixels(0.5, cam.f);
        let est = estimate_marker(&rays, &MarkerSpec::tennis_ball(), &pose, &noise, None).unwrap();
        assert_relative_eq!(est.centre, centre, epsilon = 1e-6);
    }

    fn ray(x: f64, y: f64, z: f64) -> Ray {
        Unit::new_normalize(Vector3::new(x, y, z))
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let pose = Isometry3::identity();
        let noise = ObservationNoise::pixels(0.5, 320.0);
        let spec = MarkerSpec::tennis_ball();
        let same = MarkerRays {
            left: Some(ray(0.0, 0.0, 1.0)),
            right: Some(ray(0.0, 0.0, 1.0)),
            ..Default::default()
        };
        assert!(matches!(
            estimate_marker(&same, &spec, &pose, &noise, None),
            Err(TerrainError::ZeroWidth { .. })
        ));
        let behind = MarkerRays {
            left: Some(ray(-0.01, 0.0, -1.0)),
            right: Some(ray(0.01, 0.0, -1.0)),
            ..Default::default()
        };
        assert!(matches!(
            estimate_marker(&behind, &spec, &pose, &noise, None),
            Err(TerrainError::BehindCamera { .. })
        ));
        let one_side = MarkerRays {
            left: Some(ray(-0.01, 0.0, 1.0)),
            top: Some(ray(0.0, -0.01, 1.0)),
            ..Default::default()
        };
        assert!(matches!(
            estimate_marker(&one_side, &spec, &pose, &noise, None),
            Err(TerrainError::MissingEdges { .. })
        ));
        let ok = MarkerRays {
            left: Some(ray(-0.01, 0.0, 1.0)),
            right: Some(ray(0.01, 0.0, 1.0)),
            ..Default::default()
        };
        let bad_spec = MarkerSpec {
            diameter_m: 0.0,
            diameter_sigma_m: 0.0,
        };
        assert!(matches!(
            estimate_marker(&ok, &bad_spec, &pose, &noise, None),
            Err(TerrainError::NotPositive { .. })
        ));
        let nan_noise = ObservationNoise::pixels(f64::NAN, 320.0);
        assert!(matches!(
            estimate_marker(&ok, &spec, &pose, &nan_noise, None),
            Err(TerrainError::NonFinite { .. })
        ));
        // Camera looking straight down: the centre ray is vertical, a horizontal range is useless.
        let down = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 2.0),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let drone = DroneRange {
            horizontal_m: 1.0,
            sigma_m: 0.02,
        };
        assert!(matches!(
            estimate_marker(&ok, &spec, &down, &noise, Some(&drone)),
            Err(TerrainError::RayVertical { .. })
        ));
        let bbox = PixelBox {
            x_min: 10.0,
            y_min: 10.0,
            x_max: 10.0,
            y_max: 20.0,
        };
        let r = MarkerRays::from_box(&bbox, Occlusion::None, |_| {
            Ok::<_, TerrainError>(ray(0.0, 0.0, 1.0))
        });
        assert!(matches!(r, Err(TerrainError::BoxWidth { .. })));
        let bbox = PixelBox {
            x_min: 10.0,
            y_min: 10.0,
            x_max: 20.0,
            y_max: 20.0,
        };
        let r = MarkerRays::from_box(&bbox, Occlusion::None, |_| Err::<Ray, _>("outside image"));
        assert!(matches!(r, Err(TerrainError::PixelToRay { .. })));
    }

    #[test]
    fn cone_fit_is_exact_for_three_rays() {
        let axis = Vector3::new(0.2, -0.1, 1.0).normalize();
        let alpha: f64 = 0.01;
        let t1 = axis.cross(&Vector3::x()).normalize();
        let t2 = axis.cross(&t1);
        let on_cone = |phi: f64| {
            (axis * alpha.cos() + (t1 * phi.cos() + t2 * phi.sin()) * alpha.sin()).normalize()
        };
        let rays = [on_cone(0.1), on_cone(2.0), on_cone(4.0)];
        let (a, al) = fit_cone(&rays).unwrap();
        assert_relative_eq!(a, axis, epsilon = 1e-9);
        assert_relative_eq!(al, alpha, epsilon = 1e-10);
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        fn any_f() -> impl Strategy<Value = f64> {
            prop_oneof![
                -10.0..10.0f64,
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(0.0),
                Just(-1e-300),
                Just(1e300)
            ]
        }

        proptest! {
            #[test]
            fn never_panics(
                l in proptest::array::uniform3(any_f()),
                r in proptest::array::uniform3(any_f()),
                t in proptest::option::of(proptest::array::uniform3(any_f())),
                cz in any_f(),
                sig in any_f(),
                rho in proptest::option::of((any_f(), any_f())),
            ) {
                let mk = |v: [f64; 3]| Unit::new_unchecked(Vector3::new(v[0], v[1], v[2]));
                let rays = MarkerRays {
                    left: Some(mk(l)),
                    right: Some(mk(r)),
                    top: t.map(mk),
                    ..Default::default()
                };
                let pose = Isometry3::translation(0.0, 0.0, cz);
                let noise = ObservationNoise::pixels(sig, 320.0);
                let drone = rho.map(|(h, s)| DroneRange { horizontal_m: h, sigma_m: s });
                if let Ok(e) = estimate_marker(&rays, &MarkerSpec::tennis_ball(), &pose, &noise, drone.as_ref()) {
                    prop_assert!(e.ground.iter().all(|c| c.is_finite()));
                    prop_assert!(e.sigma_z.is_finite() && e.sigma_z >= 0.0);
                    prop_assert!(e.range.m > 0.0);
                }
            }
        }
    }
}

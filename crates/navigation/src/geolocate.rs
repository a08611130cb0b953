//! Geolocating what the drone sees: cast the ray of a detection's ground-contact pixel onto
//! the ground and convert to WGS84 through exact ENU↔geodetic conversions.
//!
//! Conventions: heading is the yaw of the body's forward axis in degrees clockwise from true
//! north (0 = N, 90 = E). The camera attitude ([`CameraAttitude`]) is relative to the level
//! body frame: pitch forward from nadir plus roll; the research's "18° tilt" is a depression
//! of 18° below the horizon, i.e. `CameraAttitude::from_depression(18°, 0)` (pitch 72° from
//! nadir). Positions are WGS84 with ellipsoidal heights.
//!
//! Flat-ground bound: with the ray's depression angle δ below the horizon, an unmodelled
//! ground height Δh moves the intersection by Δh / tan δ horizontally (toward the drone when
//! the ground is higher). [`Geolocation::horizontal_error_per_m`] reports 1/tan δ.

use nalgebra::{Matrix3, Point2, Vector3};
use sarmap_geometry::GeometryError;
use sarmap_geometry::PinholeCamera;
use sarmap_geometry::{EnuFrame, Geodetic};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::altitude::CameraAttitude;

/// Why a pixel could not be geolocated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeolocateError {
    /// A pose or ground value is not finite or out of range.
    #[error("invalid geolocation input: {what} = {value} ({expected})")]
    InvalidInput {
        /// The input.
        what: &'static str,
        /// Its value.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
    /// The pixel's ray does not descend (steeper than 0.5° below the horizon is needed).
    #[error(
        "ray of pixel ({u:.1}, {v:.1}) is {depression_deg:.2}° below the horizon: does not reach the ground"
    )]
    RayAboveHorizon {
        /// Pixel x.
        u: f64,
        /// Pixel y.
        v: f64,
        /// Depression of the ray (negative = above the horizon).
        depression_deg: f64,
    },
    /// Ground below the camera is not below it (height above ground <= 0).
    #[error("camera is not above the ground: height above ground {0} m")]
    NotAboveGround(f64),
    /// The ray never met the terrain within the search range.
    #[error("ray does not meet the terrain within {max_range_m} m")]
    NoTerrainIntersection {
        /// Search range (m).
        max_range_m: f64,
    },
    /// Camera model error (undistortion).
    #[error("camera: {0}")]
    Geometry(#[from] GeometryError),
}

/// Where the drone and its camera are.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DronePose {
    /// Camera position, WGS84 with ellipsoidal height.
    pub position: Geodetic,
    /// Heading of the body's forward axis, degrees clockwise from true north.
    pub heading_deg: f64,
    /// Camera attitude relative to the level body frame.
    pub attitude: CameraAttitude,
}

impl DronePose {
    /// Rotation taking camera optical-frame vectors into the local ENU frame at the camera.
    pub fn camera_to_enu(&self) -> Matrix3<f64> {
        let (s, c) = self.heading_deg.to_radians().sin_cos();
        // Columns: level forward, left, up expressed in ENU.
        let level_to_enu = Matrix3::new(
            s, -c, 0.0, //
            c, s, 0.0, //
            0.0, 0.0, 1.0,
        );
        level_to_enu * self.attitude.camera_to_level().matrix()
    }

    fn validate(&self) -> Result<(), GeolocateError> {
        self.position.validate()?;
        for (what, value) in [
            ("heading_deg", self.heading_deg),
            ("pitch_from_nadir_rad", self.attitude.pitch_from_nadir_rad),
            ("roll_rad", self.attitude.roll_rad),
        ] {
            if !value.is_finite() {
                return Err(GeolocateError::InvalidInput {
                    what,
                    value,
                    expected: "finite",
                });
            }
        }
        Ok(())
    }
}

/// What the ground is.
pub enum Ground<'a> {
    /// Flat ground this far below the camera (m).
    Flat {
        /// Camera height above the ground (m).
        height_above_ground_m: f64,
    },
    /// A terrain map in a mission ENU frame: `height(x_east, y_north)` gives the ground's z in
    /// that frame, `None` where the map has no data (there the flat fallback is used).
    Terrain {
        /// The mission frame of the map.
        frame: &'a EnuFrame,
        /// Ground height lookup.
        height: &'a dyn Fn(f64, f64) -> Option<f64>,
        /// Camera height above ground where the map has no data (m).
        fallback_height_above_ground_m: f64,
    },
}

/// Which point of a detection touches the ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactPoint {
    /// Bottom-centre of the box: a standing person seen obliquely.
    BottomCentre,
    /// Box centre: a lying person, or any top-down view.
    Centre,
}

/// The ground-contact pixel of an axis-aligned box `(x_min, y_min, x_max, y_max)`.
pub fn contact_pixel(bbox: [f64; 4], contact: ContactPoint) -> Point2<f64> {
    let x = 0.5 * (bbox[0] + bbox[2]);
    match contact {
        ContactPoint::BottomCentre => Point2::new(x, bbox[3]),
        ContactPoint::Centre => Point2::new(x, 0.5 * (bbox[1] + bbox[3])),
    }
}

/// A geolocated ground point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geolocation {
    /// The ground point, WGS84 (ellipsoidal height).
    pub position: Geodetic,
    /// Offset from the camera in the local ENU frame at the camera (m).
    pub offset_enu_m: Vector3<f64>,
    /// Horizontal distance from the camera's nadir point (m).
    pub ground_range_m: f64,
    /// Distance along the ray (m).
    pub slant_range_m: f64,
    /// Depression of the ray below the horizon (radians).
    pub depression_rad: f64,
    /// Horizontal error per metre of unmodelled ground height: 1 / tan(depression).
    pub horizontal_error_per_m: f64,
    /// True when the terrain map supplied the final ground height.
    pub terrain_used: bool,
    /// Terrain iterations (0 for flat ground).
    pub iterations: usize,
}

/// Geolocate the ground point seen at `px` (raw, distorted pixel).
pub fn geolocate_pixel(
    cam: &PinholeCamera,
    pose: &DronePose,
    px: &Point2<f64>,
    ground: &Ground<'_>,
) -> Result<Geolocation, GeolocateError> {
    pose.validate()?;
    let ray_cam = cam.pixel_to_ray(px)?;
    let local = EnuFrame::try_new(pose.position)?;
    let d = pose.camera_to_enu() * ray_cam.into_inner();
    let depression = (-d.z).clamp(-1.0, 1.0).asin();
    if depression < 0.5f64.to_radians() {
        return Err(GeolocateError::RayAboveHorizon {
            u: px.x,
            v: px.y,
            depression_deg: depression.to_degrees(),
        });
    }
    let check_agl = |h: f64| {
        if !h.is_finite() {
            Err(GeolocateError::InvalidInput {
                what: "height_above_ground_m",
                value: h,
                expected: "finite",
            })
        } else if h <= 0.0 {
            Err(GeolocateError::NotAboveGround(h))
        } else {
            Ok(h)
        }
    };
    let (offset, terrain_used, iterations, position) = match ground {
        Ground::Flat {
            height_above_ground_m,
        } => {
            let h = check_agl(*height_above_ground_m)?;
            let off = d * (h / -d.z);
            (off, false, 0, local.to_geodetic(&off))
        }
        Ground::Terrain {
            frame,
            height,
            fallback_height_above_ground_m,
        } => {
            let fallback = check_agl(*fallback_height_above_ground_m)?;
            let p0 = frame.to_enu(&pose.position);
            // Direction into the mission frame: both frames are affine maps of ECEF, so the
            // rotation composition is exact even kilometres from the mission origin.
            let dm = frame.enu_rotation() * local.enu_rotation().transpose() * d;
            let (q, used, it) = intersect_terrain(&p0, &dm, *height, p0.z - fallback)?;
            let g = frame.to_geodetic(&q);
            (local.to_enu(&g), used, it, g)
        }
    };
    let ground_range = offset.xy().norm();
    Ok(Geolocation {
        position,
        offset_enu_m: offset,
        ground_range_m: ground_range,
        slant_range_m: offset.norm(),
        depression_rad: depression,
        horizontal_error_per_m: 1.0 / depression.tan(),
        terrain_used,
        iterations,
    })
}

/// 1-sigma uncertainties of the inputs to a geolocation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeolocationSigmas {
    /// Detector noise on the contact pixel (px, per axis).
    pub pixel: f64,
    /// Camera height above ground / terrain height error (m).
    pub height_m: f64,
    /// Heading error (degrees).
    pub heading_deg: f64,
    /// Camera pitch and roll error (degrees, each).
    pub attitude_deg: f64,
    /// Horizontal GPS position error (m, per axis).
    pub position_m: f64,
}

impl Default for GeolocationSigmas {
    fn default() -> Self {
        // A consumer GNSS + IMU drone: 2 px detector noise, 1 m height, 2° heading (magnetometer),
        // 0.5° gimbal, 1.5 m horizontal GPS.
        Self {
            pixel: 2.0,
            height_m: 1.0,
            heading_deg: 2.0,
            attitude_deg: 0.5,
            position_m: 1.5,
        }
    }
}

/// [`geolocate_pixel`] plus the 2x2 horizontal covariance (east, north; m²) of the ground point,
/// by first-order propagation of `sigmas` through central differences of the full ray cast
/// (so tilt, terrain and distortion are all accounted for).
pub fn geolocate_with_covariance(
    cam: &PinholeCamera,
    pose: &DronePose,
    px: &Point2<f64>,
    ground: &Ground<'_>,
    sigmas: &GeolocationSigmas,
) -> Result<(Geolocation, nalgebra::Matrix2<f64>), GeolocateError> {
    for (what, v) in [
        ("sigma pixel", sigmas.pixel),
        ("sigma height_m", sigmas.height_m),
        ("sigma heading_deg", sigmas.heading_deg),
        ("sigma attitude_deg", sigmas.attitude_deg),
        ("sigma position_m", sigmas.position_m),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(GeolocateError::InvalidInput {
                what,
                value: v,
                expected: "finite and >= 0",
            });
        }
    }
    let base = geolocate_pixel(cam, pose, px, ground)?;
    let mut cov = nalgebra::Matrix2::identity() * sigmas.position_m.powi(2);
    // Each input perturbed by ±h (small against its sigma so curvature does not leak in); a
    // perturbation that fails (ray tips over the horizon) makes the covariance unbounded.
    let mut add = |sigma: f64, h: f64, f: &dyn Fn(f64) -> Result<Geolocation, GeolocateError>| {
        if sigma == 0.0 {
            return Ok(());
        }
        let plus = f(h)?;
        let minus = f(-h)?;
        let j = (plus.offset_enu_m.xy() - minus.offset_enu_m.xy()) / (2.0 * h);
        cov += j * j.transpose() * sigma * sigma;
        Ok::<(), GeolocateError>(())
    };
    add(sigmas.pixel, 0.25, &|e| {
        geolocate_pixel(cam, pose, &Point2::new(px.x + e, px.y), ground)
    })?;
    add(sigmas.pixel, 0.25, &|e| {
        geolocate_pixel(cam, pose, &Point2::new(px.x, px.y + e), ground)
    })?;
    add(sigmas.heading_deg, 0.01, &|e| {
        let mut p = *pose;
        p.heading_deg += e;
        geolocate_pixel(cam, &p, px, ground)
    })?;
    let (att_sigma, da) = (sigmas.attitude_deg.to_radians(), 0.01f64.to_radians());
    add(att_sigma, da, &|e| {
        let mut p = *pose;
        p.attitude.pitch_from_nadir_rad += e;
        geolocate_pixel(cam, &p, px, ground)
    })?;
    add(att_sigma, da, &|e| {
        let mut p = *pose;
        p.attitude.roll_rad += e;
        geolocate_pixel(cam, &p, px, ground)
    })?;
    add(sigmas.height_m, 0.01, &|e| match ground {
        Ground::Flat {
            height_above_ground_m,
        } => geolocate_pixel(
            cam,
            pose,
            px,
            &Ground::Flat {
                height_above_ground_m: height_above_ground_m + e,
            },
        ),
        Ground::Terrain {
            frame,
            height,
            fallback_height_above_ground_m,
        } => {
            let shifted = |x: f64, y: f64| height(x, y).map(|z| z - e);
            geolocate_pixel(
                cam,
                pose,
                px,
                &Ground::Terrain {
                    frame,
                    height: &shifted,
                    fallback_height_above_ground_m: fallback_height_above_ground_m + e,
                },
            )
        }
    })?;
    Ok((base, cov))
}

/// Ray `p0 + t·d` (mission ENU) against terrain `z = h(x, y)`.
///
/// Fixed-point iteration on the ground height first (converges when the terrain slope along
/// the ray is below tan(depression)); if it does not settle, march along the ray and bisect
/// the first crossing.
fn intersect_terrain(
    p0: &Vector3<f64>,
    d: &Vector3<f64>,
    height: &dyn Fn(f64, f64) -> Option<f64>,
    fallback_z: f64,
) -> Result<(Vector3<f64>, bool, usize), GeolocateError> {
    let ground_z = |x: f64, y: f64| -> (f64, bool) {
        match height(x, y) {
            Some(z) if z.is_finite() => (z, true),
            _ => (fallback_z, false),
        }
    };
    let at_z = |z: f64| p0 + d * ((z - p0.z) / d.z);
    let (mut z, _) = ground_z(p0.x, p0.y);
    for it in 1..=50 {
        if z >= p0.z {
            break;
        }
        let q = at_z(z);
        let (zn, used) = ground_z(q.x, q.y);
        if (zn - z).abs() < 1e-4 {
            return Ok((at_z(zn), used, it));
        }
        z = zn;
    }
    // March: f(t) = ray z − ground z changes sign at the first crossing.
    let step = 0.5 / d.xy().norm().max(0.05);
    let max_t = 20_000.0;
    let f = |t: f64| {
        let p = p0 + d * t;
        p.z - ground_z(p.x, p.y).0
    };
    let mut t0 = 0.0;
    let f0 = f(0.0);
    if f0 <= 0.0 {
        return Err(GeolocateError::NotAboveGround(f0));
    }
    let mut t1 = step;
    let mut it = 50;
    while t1 <= max_t {
        it += 1;
        let f1 = f(t1);
        if f1 <= 0.0 {
            for _ in 0..60 {
                let tm = 0.5 * (t0 + t1);
                if f(tm) > 0.0 {
                    t0 = tm;
                } else {
                    t1 = tm;
                }
            }
            let p = p0 + d * t1;
            let (_, u) = ground_z(p.x, p.y);
            return Ok((p, u, it));
        }
        t0 = t1;
        t1 += step;
    }
    Err(GeolocateError::NoTerrainIntersection { max_range_m: max_t })
}

/// Metres per degree of latitude in the research's closed form (and of longitude at the
/// equator, which it meant to use).
pub const M_PER_DEG: f64 = 111_320.0;
/// The research's longitude constant: 11 320 m per degree, a dropped digit of 111 320.
pub const RESEARCH_LON_M_PER_DEG: f64 = 11_320.0;

/// Inputs of the research's closed-form geolocation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResearchGeoInput {
    /// Drone latitude (degrees).
    pub lat_deg: f64,
    /// Drone longitude (degrees).
    pub lon_deg: f64,
    /// Height above flat ground (m).
    pub height_m: f64,
    /// Heading, degrees clockwise from north.
    pub heading_deg: f64,
    /// Camera depression below the horizon (degrees; the research used 18).
    pub tilt_deg: f64,
    /// Focal lengths and principal point (px).
    pub fx: f64,
    /// Vertical focal length (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
}

/// The research's closed form, kept only as a reference: forward ground distance
/// `d = H / tan(tilt + atan((v − cy)/fy))`, lateral `d·(u − cx)/fx`, rotated by the heading,
/// then `lat += north / 111 320`, `lon += east / (lon_m_per_deg · cos lat)`. Pass
/// [`RESEARCH_LON_M_PER_DEG`] to reproduce the published slip, [`M_PER_DEG`] for the intended
/// formula. Returns (lat, lon) in degrees. Our reading of the text; see docs/localization.md.
pub fn research_closed_form(
    inp: &ResearchGeoInput,
    px: &Point2<f64>,
    lon_m_per_deg: f64,
) -> (f64, f64) {
    let beta = inp.tilt_deg.to_radians() + ((px.y - inp.cy) / inp.fy).atan();
    let d = inp.height_m / beta.tan();
    let lateral = d * (px.x - inp.cx) / inp.fx;
    let (s, c) = inp.heading_deg.to_radians().sin_cos();
    let north = d * c - lateral * s;
    let east = d * s + lateral * c;
    (
        inp.lat_deg + north / M_PER_DEG,
        inp.lon_deg + east / (lon_m_per_deg * inp.lat_deg.to_radians().cos()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_4;

    fn cam() -> PinholeCamera {
        PinholeCamera::ideal(1920, 1080, 1416.0, 1416.0, 960.0, 540.0).unwrap()
    }

    fn pose(heading_deg: f64, att: CameraAttitude) -> DronePose {
        DronePose {
            position: Geodetic::new(52.0, 4.37, 80.0).unwrap(),
            heading_deg,
            attitude: att,
        }
    }

    fn offset(a: &Geodetic, b: &Geodetic) -> Vector3<f64> {
        EnuFrame::new(*a).to_enu(b)
    }

    #[test]
    fn nadir_principal_point_is_directly_below() {
        let p = pose(37.0, CameraAttitude::NADIR);
        let g = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 540.0),
            &Ground::Flat {
                height_above_ground_m: 30.0,
            },
        )
        .unwrap();
        assert!(g.ground_range_m < 1e-9);
        assert!((g.position.lat_deg - 52.0).abs() < 1e-10);
        assert!((g.position.lon_deg - 4.37).abs() < 1e-10);
        assert!((g.position.alt_m - 50.0).abs() < 1e-6);
        assert!(g.horizontal_error_per_m.abs() < 1e-9);
    }

    #[test]
    fn nadir_image_top_is_forward() {
        // Heading east, nadir camera: a pixel above the centre lies east of the drone at
        // H·(Δv/f) metres.
        let p = pose(90.0, CameraAttitude::NADIR);
        let g = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 540.0 - 141.6),
            &Ground::Flat {
                height_above_ground_m: 30.0,
            },
        )
        .unwrap();
        let o = offset(&p.position, &g.position);
        assert!((o.x - 3.0).abs() < 1e-6 && o.y.abs() < 1e-6, "{o}");
        // Pixel right of centre: to the right of the heading = south when facing east.
        let g = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0 + 141.6, 540.0),
            &Ground::Flat {
                height_above_ground_m: 30.0,
            },
        )
        .unwrap();
        let o = offset(&p.position, &g.position);
        assert!((o.y + 3.0).abs() < 1e-6 && o.x.abs() < 1e-6, "{o}");
    }

    #[test]
    fn forty_five_degrees_gives_range_equal_height() {
        let p = pose(0.0, CameraAttitude::from_depression(FRAC_PI_4, 0.0));
        let g = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 540.0),
            &Ground::Flat {
                height_above_ground_m: 40.0,
            },
        )
        .unwrap();
        assert!((g.ground_range_m - 40.0).abs() < 1e-9);
        assert!((g.slant_range_m - 40.0 * 2f64.sqrt()).abs() < 1e-9);
        assert!((g.horizontal_error_per_m - 1.0).abs() < 1e-12);
        let o = offset(&p.position, &g.position);
        assert!((o.y - 40.0).abs() < 1e-6 && o.x.abs() < 1e-6 && (o.z + 40.0).abs() < 1e-6);
    }

    #[test]
    fn flat_ground_bound_matches_terrain_offset() {
        // Terrain 2 m above the flat assumption: the point moves toward the drone by
        // 2 / tan(depression).
        let p = pose(
            0.0,
            CameraAttitude::from_depression(30f64.to_radians(), 0.0),
        );
        let flat = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 540.0),
            &Ground::Flat {
                height_above_ground_m: 30.0,
            },
        )
        .unwrap();
        let frame = EnuFrame::new(p.position);
        let raised = |_x: f64, _y: f64| Some(-28.0);
        let terr = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 540.0),
            &Ground::Terrain {
                frame: &frame,
                height: &raised,
                fallback_height_above_ground_m: 30.0,
            },
        )
        .unwrap();
        assert!(terr.terrain_used);
        let shift = flat.ground_range_m - terr.ground_range_m;
        assert!(
            (shift - 2.0 * flat.horizontal_error_per_m).abs() < 1e-3,
            "{shift}"
        );
    }

    #[test]
    fn sloped_terrain_far_from_origin_lands_on_terrain() {
        // Mission origin 1.5 km away; terrain rising northward at 10 %.
        let origin = Geodetic::new(51.99, 4.36, 0.0).unwrap();
        let frame = EnuFrame::new(origin);
        let p = pose(
            10.0,
            CameraAttitude::from_depression(25f64.to_radians(), 0.03),
        );
        let p0 = frame.to_enu(&p.position);
        let base = p0.z - 60.0;
        let slope = move |_x: f64, y: f64| Some(base + 0.1 * (y - p0.y));
        let px = Point2::new(700.0, 800.0);
        let g = geolocate_pixel(
            &cam(),
            &p,
            &px,
            &Ground::Terrain {
                frame: &frame,
                height: &slope,
                fallback_height_above_ground_m: 60.0,
            },
        )
        .unwrap();
        let q = frame.to_enu(&g.position);
        assert!((q.z - slope(q.x, q.y).unwrap()).abs() < 1e-3, "{q}");
        // And it lies on the pixel's ray.
        let d = frame.enu_rotation()
            * EnuFrame::new(p.position).enu_rotation().transpose()
            * (p.camera_to_enu() * cam().pixel_to_ray(&px).unwrap().into_inner());
        let v = (q - p0).normalize();
        assert!((v - d.normalize()).norm() < 1e-6);
        assert!(g.iterations > 1);
    }

    #[test]
    fn steep_terrain_falls_back_to_marching() {
        // A wall 50 m ahead: fixed-point would oscillate; marching finds the face.
        let p = pose(
            0.0,
            CameraAttitude::from_depression(10f64.to_radians(), 0.0),
        );
        let frame = EnuFrame::new(p.position);
        let wall = |_x: f64, y: f64| Some(if y > 50.0 { 0.0 } else { -40.0 });
        let g = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 540.0),
            &Ground::Terrain {
                frame: &frame,
                height: &wall,
                fallback_height_above_ground_m: 40.0,
            },
        )
        .unwrap();
        let q = frame.to_enu(&g.position);
        assert!((q.y - 50.0).abs() < 0.01, "{q}");
    }

    #[test]
    fn above_horizon_and_bad_input_are_errors() {
        let p = pose(0.0, CameraAttitude::from_depression(5f64.to_radians(), 0.0));
        let err = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 100.0),
            &Ground::Flat {
                height_above_ground_m: 30.0,
            },
        );
        assert!(matches!(err, Err(GeolocateError::RayAboveHorizon { .. })));
        let err = geolocate_pixel(
            &cam(),
            &p,
            &Point2::new(960.0, 1000.0),
            &Ground::Flat {
                height_above_ground_m: -1.0,
            },
        );
        assert!(matches!(err, Err(GeolocateError::NotAboveGround(_))));
        let mut bad = p;
        bad.heading_deg = f64::NAN;
        assert!(
            geolocate_pixel(
                &cam(),
                &bad,
                &Point2::new(960.0, 1000.0),
                &Ground::Flat {
                    height_above_ground_m: 30.0
                }
            )
            .is_err()
        );
    }

    #[test]
    fn covariance_matches_hand_propagation() {
        let only = |f: fn(&mut GeolocationSigmas)| {
            let mut s = GeolocationSigmas {
                pixel: 0.0,
                height_m: 0.0,
                heading_deg: 0.0,
                attitude_deg: 0.0,
                position_m: 0.0,
            };
            f(&mut s);
            s
        };
        let flat = Ground::Flat {
            height_above_ground_m: 40.0,
        };
        // 45° down, heading north: a height error moves the point north by σ_H / tan 45°.
        let p = pose(0.0, CameraAttitude::from_depression(FRAC_PI_4, 0.0));
        let c = Point2::new(960.0, 540.0);
        let (_, cov) =
            geolocate_with_covariance(&cam(), &p, &c, &flat, &only(|s| s.height_m = 2.0)).unwrap();
        assert!(
            (cov[(1, 1)] - 4.0).abs() < 1e-4 && cov[(0, 0)].abs() < 1e-8,
            "{cov}"
        );
        // Heading error swings the point across the line of sight: σ = range · σ_ψ.
        let (g, cov) =
            geolocate_with_covariance(&cam(), &p, &c, &flat, &only(|s| s.heading_deg = 1.0))
                .unwrap();
        let expect = (g.ground_range_m * 1f64.to_radians()).powi(2);
        assert!(
            (cov[(0, 0)] - expect).abs() < 1e-3 * expect && cov[(1, 1)] < 1e-6,
            "{cov}"
        );
        // Nadir: a pixel of noise is H/f metres on the ground in each axis.
        let p = pose(0.0, CameraAttitude::NADIR);
        let (_, cov) =
            geolocate_with_covariance(&cam(), &p, &c, &flat, &only(|s| s.pixel = 1.0)).unwrap();
        let e = (40.0f64 / 1416.0).powi(2);
        assert!((cov[(0, 0)] - e).abs() < 1e-3 * e && (cov[(1, 1)] - e).abs() < 1e-3 * e);
        // GPS error adds isotropically; negative sigmas are rejected.
        let (_, cov) =
            geolocate_with_covariance(&cam(), &p, &c, &flat, &only(|s| s.position_m = 1.5))
                .unwrap();
        assert!((cov[(0, 0)] - 2.25).abs() < 1e-12 && cov[(0, 1)] == 0.0);
        assert!(
            geolocate_with_covariance(&cam(), &p, &c, &flat, &only(|s| s.pixel = -1.0)).is_err()
        );
        // Defaults at the research's 18° tilt: the height term dominates (3.08 m per m).
        let p = pose(
            0.0,
            CameraAttitude::from_depression(18f64.to_radians(), 0.0),
        );
        let flat30 = Ground::Flat {
            height_above_ground_m: 30.0,
        };
        let (_, cov) =
            geolocate_with_covariance(&cam(), &p, &c, &flat30, &GeolocationSigmas::default())
                .unwrap();
        assert!(
            cov[(1, 1)].sqrt() > 3.0 && cov[(1, 1)] > cov[(0, 0)],
            "{cov}"
        );
    }

    fn research_input(heading: f64) -> ResearchGeoInput {
        ResearchGeoInput {
            lat_deg: 52.0,
            lon_deg: 4.37,
            height_m: 30.0,
            heading_deg: heading,
            tilt_deg: 18.0,
            fx: 1416.0,
            fy: 1416.0,
            cx: 960.0,
            cy: 540.0,
        }
    }

    #[test]
    fn research_scenario_person_in_front() {
        // Tilt 18° below the horizon, 30 m up, a standing person's feet below the image
        // centre: their formula with the intended 111 320 agrees with the exact ray cast to
        // well under a metre; the published 11 320 puts eastward offsets ~9.8x too far.
        let c = cam();
        let feet = contact_pixel([900.0, 500.0, 1020.0, 760.0], ContactPoint::BottomCentre);
        for heading in [0.0, 90.0, 135.0] {
            let p = pose(
                heading,
                CameraAttitude::from_depression(18f64.to_radians(), 0.0),
            );
            let exact = geolocate_pixel(
                &c,
                &p,
                &feet,
                &Ground::Flat {
                    height_above_ground_m: 30.0,
                },
            )
            .unwrap();
            let inp = research_input(heading);
            let (lat, lon) = research_closed_form(&inp, &feet, M_PER_DEG);
            let intended = Geodetic::new(lat, lon, exact.position.alt_m).unwrap();
            let diff = offset(&exact.position, &intended).xy().norm();
            // The flat-earth degree lengths are off by < 0.6 % at 52°N.
            assert!(
                diff < 0.006 * exact.ground_range_m + 0.05,
                "h{heading}: {diff}"
            );
            let (lat_s, lon_s) = research_closed_form(&inp, &feet, RESEARCH_LON_M_PER_DEG);
            let slipped = Geodetic::new(lat_s, lon_s, exact.position.alt_m).unwrap();
            let o_exact = offset(&p.position, &exact.position);
            let o_slip = offset(&p.position, &slipped);
            if heading == 0.0 {
                assert!((o_slip - o_exact).xy().norm() < 0.006 * exact.ground_range_m + 0.05);
            } else {
                let ratio = o_slip.x / o_exact.x;
                assert!((ratio - 111_320.0 / 11_320.0).abs() < 0.1, "ratio {ratio}");
            }
        }
    }

    #[test]
    fn contact_points() {
        let b = [10.0, 20.0, 30.0, 60.0];
        assert_eq!(
            contact_pixel(b, ContactPoint::BottomCentre),
            Point2::new(20.0, 60.0)
        );
        assert_eq!(
            contact_pixel(b, ContactPoint::Centre),
            Point2::new(20.0, 40.0)
        );
    }

    mod prop {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #[test]
            fn never_panics(
                lat in -89.0f64..89.0, lon in -180.0f64..180.0, alt in -100.0f64..5000.0,
                heading in -720.0f64..720.0, pitch in -3.2f64..3.2, roll in -3.2f64..3.2,
                u in -500.0f64..2500.0, v in -500.0f64..1600.0, agl in -10.0f64..500.0,
            ) {
                let p = DronePose {
                    position: Geodetic { lat_deg: lat, lon_deg: lon, alt_m: alt },
                    heading_deg: heading,
                    attitude: CameraAttitude { pitch_from_nadir_rad: pitch, roll_rad: roll },
                };
                if let Ok(g) = geolocate_pixel(&cam(), &p, &Point2::new(u, v),
                    &Ground::Flat { height_above_ground_m: agl }) {
                    prop_assert!(g.position.lat_deg.is_finite() && g.ground_range_m >= 0.0);
                    prop_assert!((g.offset_enu_m.z + agl).abs() < 1e-6 * agl.max(1.0));
                }
            }
        }
    }
}

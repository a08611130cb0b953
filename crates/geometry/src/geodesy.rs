//! WGS84 geodesy: geodetic (latitude, longitude, ellipsoidal height) <-> ECEF <-> local ENU.
//!
//! Exact on the ellipsoid: no spherical or metres-per-degree approximations. The inverse
//! (ECEF -> geodetic) uses Bowring's parametric-latitude iteration, which converges to
//! better than 1e-12 rad (≈ 6 µm) in two to three iterations for any point outside the
//! Earth's inner few kilometres; we iterate until the latitude stops changing.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::error::finite;

/// WGS84 semi-major axis (m).
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// WGS84 semi-minor axis (m).
pub const WGS84_B: f64 = WGS84_A * (1.0 - WGS84_F);
/// WGS84 first eccentricity squared.
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// WGS84 second eccentricity squared.
pub const WGS84_EP2: f64 = WGS84_E2 / (1.0 - WGS84_E2);

/// A WGS84 position: latitude and longitude in degrees, height above the ellipsoid in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geodetic {
    /// Geodetic latitude in degrees, positive north, [-90, 90].
    pub lat_deg: f64,
    /// Longitude in degrees, positive east.
    pub lon_deg: f64,
    /// Ellipsoidal (not MSL) height in metres.
    pub alt_m: f64,
}

impl Geodetic {
    /// Builds a position after checking it is finite and the latitude is within [-90, 90].
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Result<Self, GeometryError> {
        let g = Self {
            lat_deg,
            lon_deg,
            alt_m,
        };
        g.validate()?;
        Ok(g)
    }

    /// Checks finiteness and the latitude range.
    pub fn validate(&self) -> Result<(), GeometryError> {
        finite("latitude", self.lat_deg)?;
        finite("longitude", self.lon_deg)?;
        finite("altitude", self.alt_m)?;
        if !(-90.0..=90.0).contains(&self.lat_deg) {
            return Err(GeometryError::OutOfRange {
                what: "latitude",
                value: self.lat_deg,
                expected: "[-90, 90] degrees",
            });
        }
        Ok(())
    }
}

/// Prime-vertical radius of curvature N(φ).
fn prime_vertical_radius(sin_lat: f64) -> f64 {
    WGS84_A / (1.0 - WGS84_E2 * sin_lat * sin_lat).sqrt()
}

/// Converts a geodetic position to Earth-centred, Earth-fixed coordinates (m).
pub fn geodetic_to_ecef(g: &Geodetic) -> Vector3<f64> {
    let (sin_lat, cos_lat) = g.lat_deg.to_radians().sin_cos();
    let (sin_lon, cos_lon) = g.lon_deg.to_radians().sin_cos();
    let n = prime_vertical_radius(sin_lat);
    Vector3::new(
        (n + g.alt_m) * cos_lat * cos_lon,
        (n + g.alt_m) * cos_lat * sin_lon,
        (n * (1.0 - WGS84_E2) + g.alt_m) * sin_lat,
    )
}

/// Converts ECEF coordinates (m) to a geodetic position; longitude in (-180, 180].
///
/// Non-finite input gives non-finite output (this function cannot fail otherwise).
pub fn ecef_to_geodetic(ecef: &Vector3<f64>) -> Geodetic {
    let (x, y, z) = (ecef.x, ecef.y, ecef.z);
    let p = x.hypot(y);
    let lon = y.atan2(x);
    // Bowring: start from the parametric latitude of the point's projection, refine.
    let mut beta = z.atan2((1.0 - WGS84_F) * p);
    let mut lat = 0.0;
    for _ in 0..16 {
        let (sb, cb) = beta.sin_cos();
        let new_lat =
            (z + WGS84_EP2 * WGS84_B * sb * sb * sb).atan2(p - WGS84_E2 * WGS84_A * cb * cb * cb);
        let done = (new_lat - lat).abs() < 1e-15;
        lat = new_lat;
        if done {
            break;
        }
        let (sl, cl) = lat.sin_cos();
        beta = ((1.0 - WGS84_F) * sl).atan2(cl);
    }
    let (sl, cl) = lat.sin_cos();
    // This height formula is well conditioned at both the poles and the equator.
    let h = p * cl + z * sl - WGS84_A * (1.0 - WGS84_E2 * sl * sl).sqrt();
    Geodetic {
        lat_deg: lat.to_degrees(),
        lon_deg: lon.to_degrees(),
        alt_m: h,
    }
}

/// A local East-North-Up tangent frame anchored at a WGS84 origin (the mission frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnuFrame {
    origin: Geodetic,
    origin_ecef: Vector3<f64>,
    /// Rows are the east, north and up unit vectors in ECEF.
    ecef_to_enu: Matrix3<f64>,
}

impl EnuFrame {
    /// Anchors an ENU frame at `origin` (its ellipsoidal height is the frame's z = 0).
    pub fn new(origin: Geodetic) -> Self {
        let (sl, cl) = origin.lat_deg.to_radians().sin_cos();
        let (so, co) = origin.lon_deg.to_radians().sin_cos();
        #[rustfmt::skip]
        let r = Matrix3::new(
            -so,       co,      0.0,
            -sl * co, -sl * so, cl,
             cl * co,  cl * so, sl,
        );
        Self {
            origin,
            origin_ecef: geodetic_to_ecef(&origin),
            ecef_to_enu: r,
        }
    }

    /// Like [`EnuFrame::new`] but rejects a non-finite or out-of-range origin.
    pub fn try_new(origin: Geodetic) -> Result<Self, GeometryError> {
        origin.validate()?;
        Ok(Self::new(origin))
    }

    /// The frame's WGS84 origin.
    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// The origin in ECEF (m).
    pub fn origin_ecef(&self) -> Vector3<f64> {
        self.origin_ecef
    }

    /// Rotation taking ECEF vectors to ENU vectors (rows: east, north, up); its transpose goes back.
    pub fn enu_rotation(&self) -> Matrix3<f64> {
        self.ecef_to_enu
    }

    /// ECEF point (m) to ENU (m).
    pub fn ecef_to_enu(&self, ecef: &Vector3<f64>) -> Vector3<f64> {
        self.ecef_to_enu * (ecef - self.origin_ecef)
    }

    /// ENU point (m) to ECEF (m).
    pub fn enu_to_ecef(&self, enu: &Vector3<f64>) -> Vector3<f64> {
        self.origin_ecef + self.ecef_to_enu.transpose() * enu
    }

    /// Geodetic position to ENU (m).
    pub fn to_enu(&self, g: &Geodetic) -> Vector3<f64> {
        self.ecef_to_enu(&geodetic_to_ecef(g))
    }

    /// ENU (m) to geodetic position.
    pub fn to_geodetic(&self, enu: &Vector3<f64>) -> Geodetic {
        ecef_to_geodetic(&self.enu_to_ecef(enu))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ecef_of_equator_and_pole_match_ellipsoid_axes() {
        let e = geodetic_to_ecef(&Geodetic::new(0.0, 0.0, 0.0).unwrap());
        assert!((e - Vector3::new(WGS84_A, 0.0, 0.0)).norm() < 1e-9);
        let n = geodetic_to_ecef(&Geodetic::new(90.0, 0.0, 100.0).unwrap());
        assert!((n - Vector3::new(0.0, 0.0, WGS84_B + 100.0)).norm() < 1e-6);
        let g = ecef_to_geodetic(&n);
        assert!((g.lat_deg - 90.0).abs() < 1e-12 && (g.alt_m - 100.0).abs() < 1e-6);
    }

    #[test]
    fn enu_axes_point_east_north_up() {
        let f = EnuFrame::new(Geodetic::new(45.0, 7.0, 300.0).unwrap());
        let north = f.to_enu(&Geodetic::new(45.001, 7.0, 300.0).unwrap());
        assert!(north.y > 100.0 && north.x.abs() < 1e-6, "{north}");
        let east = f.to_enu(&Geodetic::new(45.0, 7.001, 300.0).unwrap());
        assert!(east.x > 70.0 && east.y.abs() < 0.01, "{east}");
        let up = f.to_enu(&Geodetic::new(45.0, 7.0, 350.0).unwrap());
        assert!((up - Vector3::new(0.0, 0.0, 50.0)).norm() < 1e-6, "{up}");
    }

    #[test]
    fn rejects_bad_latitude() {
        assert!(matches!(
            Geodetic::new(91.0, 0.0, 0.0),
            Err(GeometryError::OutOfRange { .. })
        ));
        assert!(matches!(
            Geodetic::new(f64::NAN, 0.0, 0.0),
            Err(GeometryError::NonFinite { .. })
        ));
    }

    #[test]
    fn ecef_round_trip_is_sub_micrometre_from_seabed_to_leo() {
        for &lat in &[-89.9, -60.0, -1e-9, 0.0, 12.5, 45.0, 77.7, 89.99] {
            for &alt in &[-10_000.0, 0.0, 1_000.0, 400_000.0] {
                let g = Geodetic::new(lat, 123.4, alt).unwrap();
                let back = ecef_to_geodetic(&geodetic_to_ecef(&g));
                let d = geodetic_to_ecef(&back) - geodetic_to_ecef(&g);
                assert!(d.norm() < 1e-6, "lat {lat} alt {alt}: {d}");
            }
        }
    }
}

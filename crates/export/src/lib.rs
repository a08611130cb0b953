//! Map exports for the tools rescue teams already use: GeoJSON (plain and Foxglove), KML (with a
//! refreshing network link), CSV and Cursor-on-Target XML for ATAK/WinTAK, with an optional push
//! to a TAK server over TCP.
//!
//! Every export reads the server's output types ([`VictimsSnapshot`], [`RobotsSnapshot`]) and,
//! when the mission has one, its WGS84 origin as an [`EnuFrame`]. Frames and units: world = local
//! ENU mission frame in metres (x east, y north, z up); geodetic = WGS84 degrees with ellipsoidal
//! height in metres. Times are `stamp_ns`, nanoseconds since the Unix epoch (UTC).
//!
//! Formats that only make sense on the globe (KML, CoT, Foxglove's map) need an origin and
//! return [`ExportError::NoOrigin`] without one; GeoJSON and CSV fall back to the local frame and
//! say so in the output.

mod cot;
mod csv_export;
mod geojson;
mod kml;

use sarmap_geometry::{EnuFrame, Geodetic};
use sarmap_protocol::{RobotsSnapshot, Victim, VictimStatus, VictimsSnapshot};

pub use cot::{
    COT_UNKNOWN_ERROR, CotEvent, CotOptions, cot_delete, cot_event_list, cot_events, push_to_tak,
};
pub use csv_export::{CSV_HEADER, csv};
pub use geojson::{foxglove_geojson, geojson};
pub use kml::{kml, kml_network_link};

/// Export failures; each carries the offending value.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The format needs WGS84 coordinates and the mission has no geodetic origin.
    #[error("{format} needs WGS84 coordinates but the mission has no geodetic origin")]
    NoOrigin {
        /// Format that was asked for.
        format: &'static str,
    },
    /// A victim or robot carries a non-finite coordinate or covariance.
    #[error("{what} has a non-finite value: {value}")]
    NonFinite {
        /// Which item (`victim 3 position`, …).
        what: String,
        /// The value.
        value: f64,
    },
    /// A parameter is out of range.
    #[error("invalid {name}: {value}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Its value as given.
        value: String,
    },
    /// Writing CSV failed.
    #[error("csv: {0}")]
    Csv(#[from] ::csv::Error),
    /// Serialising JSON failed.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    /// Network I/O to a TAK server failed.
    #[error("TAK server {addr}: {source}")]
    Tak {
        /// host:port.
        addr: String,
        /// Cause.
        source: std::io::Error,
    },
}

/// What an export reads: the fused map and, when known, the mission's WGS84 origin.
#[derive(Debug, Clone, Copy)]
pub struct MapView<'a> {
    /// Victims (confirmed tracks).
    pub victims: &'a VictimsSnapshot,
    /// Robots, when the export should show them.
    pub robots: Option<&'a RobotsSnapshot>,
    /// ENU frame anchored at the mission's WGS84 origin.
    pub origin: Option<&'a EnuFrame>,
}

impl<'a> MapView<'a> {
    /// A view of the victims only, in the local frame.
    pub fn new(victims: &'a VictimsSnapshot) -> Self {
        Self {
            victims,
            robots: None,
            origin: None,
        }
    }

    /// Adds robots.
    pub fn with_robots(mut self, robots: &'a RobotsSnapshot) -> Self {
        self.robots = Some(robots);
        self
    }

    /// Adds the WGS84 origin.
    pub fn with_origin(mut self, origin: &'a EnuFrame) -> Self {
        self.origin = Some(origin);
        self
    }

    /// WGS84 position of an ENU point, or `None` without an origin.
    pub fn geodetic(&self, enu: [f64; 3]) -> Option<Geodetic> {
        self.origin
            .map(|f| f.to_geodetic(&nalgebra::Vector3::new(enu[0], enu[1], enu[2])))
    }

    /// WGS84 position of a victim: its own geodetic field when the server filled it in, else the
    /// ENU position through the origin.
    pub fn victim_geodetic(&self, v: &Victim) -> Option<Geodetic> {
        match &v.geodetic {
            Some(g) => Some(Geodetic {
                lat_deg: g.lat_deg,
                lon_deg: g.lon_deg,
                alt_m: g.alt_m,
            }),
            None => self.geodetic(v.position_enu),
        }
    }
}

/// Uncertainty ellipse of a 2×2 covariance: one-sigma semi-axes (major, minor) in metres and the
/// major axis' direction in radians counter-clockwise from east (ENU x).
pub fn ellipse(cov_xy: [f64; 4]) -> Result<(f64, f64, f64), ExportError> {
    for (i, c) in cov_xy.iter().enumerate() {
        if !c.is_finite() {
            return Err(ExportError::NonFinite {
                what: format!("covariance[{i}]"),
                value: *c,
            });
        }
    }
    let (a, b, d) = (cov_xy[0], 0.5 * (cov_xy[1] + cov_xy[2]), cov_xy[3]);
    let mean = 0.5 * (a + d);
    let r = (0.25 * (a - d).powi(2) + b * b).sqrt();
    // A covariance is PSD; clamp round-off below zero rather than return NaN axes.
    let l1 = (mean + r).max(0.0);
    let l2 = (mean - r).max(0.0);
    let angle = 0.5 * (2.0 * b).atan2(a - d);
    Ok((l1.sqrt(), l2.sqrt(), angle))
}

/// Crew-facing word for a status.
pub fn status_label(s: VictimStatus) -> &'static str {
    match s {
        VictimStatus::Detected => "detected",
        VictimStatus::Confirmed => "confirmed",
        VictimStatus::Rescued => "rescued",
        VictimStatus::FalseAlarm => "false_alarm",
    }
}

/// Display colour of a status as `#rrggbb` ([`VictimStatus::rgb`], the palette the web UI shares).
pub fn status_color(s: VictimStatus) -> String {
    let [r, g, b] = s.rgb();
    format!("#{r:02x}{g:02x}{b:02x}")
}

/// RFC 3339 UTC time with millisecond precision, as CoT and KML want it.
pub fn rfc3339(stamp_ns: i64) -> String {
    let secs = stamp_ns.div_euclid(1_000_000_000);
    let ms = stamp_ns.rem_euclid(1_000_000_000) / 1_000_000;
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}

// Howard Hinnant's days-to-civil algorithm; avoids a date-time dependency for one formatter.
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

pub(crate) fn check_finite(what: impl Fn() -> String, vals: &[f64]) -> Result<(), ExportError> {
    match vals.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(ExportError::NonFinite {
            what: what(),
            value: *v,
        }),
        None => Ok(()),
    }
}

pub(crate) fn xml_escape(s: &str) -> std::borrow::Cow<'_, str> {
    quick_xml::escape::escape(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000Z");
        // 2024-02-29T12:34:56.789Z (leap day).
        assert_eq!(
            rfc3339(1_709_210_096_789_000_000),
            "2024-02-29T12:34:56.789Z"
        );
        assert_eq!(rfc3339(-1_000_000), "1969-12-31T23:59:59.999Z");
    }

    #[test]
    fn ellipse_of_rotated_covariance() {
        // Variances 4 and 1 along axes rotated by 30 degrees.
        let t = 30f64.to_radians();
        let (c, s) = (t.cos(), t.sin());
        let cov = [
            4.0 * c * c + s * s,
            3.0 * c * s,
            3.0 * c * s,
            4.0 * s * s + c * c,
        ];
        let (maj, min, ang) = ellipse(cov).unwrap();
        assert!((maj - 2.0).abs() < 1e-12 && (min - 1.0).abs() < 1e-12);
        assert!((ang - t).abs() < 1e-12);
        assert!(ellipse([f64::NAN, 0.0, 0.0, 1.0]).is_err());
    }
}

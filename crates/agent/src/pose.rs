//! The robot's own pose: static config, a Zenoh topic carrying `RobotPose`, or an NMEA log /
//! serial device parsed with `sarmap_navigation`.

// `!(x > t)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::io::BufRead;
use std::path::PathBuf;

use sarmap_navigation::gps::{FixTrackerConfig, GpsFix, GpsFixTracker, GpsState};
use sarmap_navigation::nmea::FixQuality;
use sarmap_protocol::{GeoPoint, PROTOCOL_VERSION, PoseSource, RobotPose};
use thiserror::Error;

/// Pose source failures.
#[derive(Debug, Error)]
pub enum PoseError {
    /// Bad configuration.
    #[error("pose config: {0}")]
    Config(String),
    /// The NMEA log or device could not be opened.
    #[error("open NMEA source {path}: {detail}")]
    Open {
        /// File or device.
        path: String,
        /// Error text.
        detail: String,
    },
}

/// Where the robot pose comes from (the `[pose]` table).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PoseConfig {
    /// No pose: the agent publishes detections only.
    #[default]
    None,
    /// A fixed pose (surveyed ground camera, tests).
    Static {
        /// Body origin, ENU metres.
        #[serde(default)]
        position_enu: Option<[f64; 3]>,
        /// Body origin, WGS84.
        #[serde(default)]
        geodetic: Option<GeoPoint>,
        /// Body (FLU) -> ENU rotation, Hamilton `[x, y, z, w]`.
        #[serde(default = "identity")]
        orientation: [f64; 4],
        /// Height above ground, metres.
        #[serde(default)]
        height_agl_m: Option<f64>,
    },
    /// `RobotPose` messages (JSON or CBOR) on a Zenoh key, e.g. from an autopilot bridge; the
    /// agent republishes the latest one under its own robot id.
    Zenoh {
        /// Key expression to subscribe to.
        key: String,
    },
    /// NMEA 0183 sentences from a log file or a serial device (set the baud rate beforehand,
    /// e.g. `stty -F /dev/ttyUSB0 115200 raw`).
    Nmea {
        /// File or device.
        path: PathBuf,
        /// Body (FLU) -> ENU rotation (GGA carries no attitude).
        #[serde(default = "identity")]
        orientation: [f64; 4],
    },
}

fn identity() -> [f64; 4] {
    [0.0, 0.0, 0.0, 1.0]
}

fn quality_digit(q: FixQuality) -> u8 {
    match q {
        FixQuality::Invalid => 0,
        FixQuality::Gps => 1,
        FixQuality::Dgps => 2,
        FixQuality::Pps => 3,
        FixQuality::RtkFixed => 4,
        FixQuality::RtkFloat => 5,
        FixQuality::Estimated => 6,
        FixQuality::Manual => 7,
        FixQuality::Simulation => 8,
    }
}

/// Builds the static pose message (checked), stamped `stamp_ns`.
pub fn static_pose(
    cfg: &PoseConfig,
    robot: &str,
    stamp_ns: i64,
) -> Result<Option<RobotPose>, PoseError> {
    let PoseConfig::Static {
        position_enu,
        geodetic,
        orientation,
        height_agl_m,
    } = cfg
    else {
        return Ok(None);
    };
    if position_enu.is_none() && geodetic.is_none() {
        return Err(PoseError::Config(
            "static pose needs position_enu or geodetic".into(),
        ));
    }
    let n = orientation.iter().map(|q| q * q).sum::<f64>().sqrt();
    if !((n - 1.0).abs() < 1e-6) {
        return Err(PoseError::Config(format!(
            "orientation {orientation:?} is not a unit quaternion"
        )));
    }
    Ok(Some(RobotPose {
        v: PROTOCOL_VERSION,
        robot: robot.to_string(),
        stamp_ns,
        position_enu: *position_enu,
        geodetic: *geodetic,
        height_agl_m: *height_agl_m,
        orientation: *orientation,
        covariance: None,
        source: PoseSource::Static,
        fix: None,
    }))
}

/// Converts an accepted GPS fix to a pose. Needs an ellipsoidal height (GGA with geoid
/// separation); None otherwise, because MSL used as ellipsoidal height is off by up to ~100 m.
pub fn fix_to_pose(
    fix: &GpsFix,
    robot: &str,
    orientation: [f64; 4],
    stamp_ns: i64,
) -> Option<RobotPose> {
    let g = fix.geodetic()?;
    Some(RobotPose {
        v: PROTOCOL_VERSION,
        robot: robot.to_string(),
        stamp_ns,
        position_enu: None,
        geodetic: Some(GeoPoint {
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            alt_m: g.alt_m,
        }),
        height_agl_m: None,
        orientation,
        covariance: None,
        source: PoseSource::Gps,
        fix: Some(sarmap_protocol::GpsFix {
            quality: quality_digit(fix.quality),
            satellites: fix.satellites.unwrap_or(0),
            hdop: fix.hdop.unwrap_or(99.0),
        }),
    })
}

/// Reads NMEA lines from `reader`, calling `on_pose` for every newly accepted fix. Stamps are
/// the receiver's UTC when it gave a date (RMC), else the arrival time.
pub fn read_nmea<R: BufRead>(
    reader: R,
    robot: &str,
    orientation: [f64; 4],
    mut on_pose: impl FnMut(RobotPose) -> bool,
) -> u64 {
    let mut tracker = GpsFixTracker::new(FixTrackerConfig::default());
    let t0 = std::time::Instant::now();
    let mut last: Option<f64> = None;
    let mut published = 0;
    for line in reader.lines() {
        let Ok(line) = line else { break };
        let now_s = t0.elapsed().as_secs_f64();
        if tracker.push_line(line.trim(), now_s).is_err() {
            continue;
        }
        if let GpsState::Valid { fix, .. } = tracker.state(now_s) {
            if last == Some(fix.received_s) {
                continue;
            }
            last = Some(fix.received_s);
            let stamp = fix
                .unix_time_s
                .map(|s| (s * 1e9) as i64)
                .unwrap_or_else(sarmap_bus::now_ns);
            if let Some(p) = fix_to_pose(&fix, robot, orientation, stamp) {
                published += 1;
                if !on_pose(p) {
                    break;
                }
            }
        }
    }
    published
}

/// Opens an NMEA file or device for [`read_nmea`].
pub fn open_nmea(path: &std::path::Path) -> Result<std::io::BufReader<std::fs::File>, PoseError> {
    std::fs::File::open(path)
        .map(std::io::BufReader::new)
        .map_err(|e| PoseError::Open {
            path: path.display().to_string(),
            detail: e.to_string(),
        })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn static_pose_requires_a_position_and_unit_quaternion() {
        let bad = PoseConfig::Static {
            position_enu: None,
            geodetic: None,
            orientation: identity(),
            height_agl_m: None,
        };
        assert!(static_pose(&bad, "r", 0).is_err());
        let bad_q = PoseConfig::Static {
            position_enu: Some([0.0; 3]),
            geodetic: None,
            orientation: [0.0, 0.0, 0.0, 2.0],
            height_agl_m: None,
        };
        assert!(static_pose(&bad_q, "r", 0).is_err());
        let ok = PoseConfig::Static {
            position_enu: Some([1.0, 2.0, 3.0]),
            geodetic: None,
            orientation: identity(),
            height_agl_m: Some(3.0),
        };
        assert_eq!(
            static_pose(&ok, "r", 5).unwrap().unwrap().position_enu,
            Some([1.0, 2.0, 3.0])
        );
    }

    #[test]
    fn nmea_log_gives_gps_poses_with_ellipsoidal_height() {
        // GGA from the NMEA reference (MSL 545.4 m, geoid separation 46.9 m).
        let log = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\n";
        let mut got = Vec::new();
        let n = read_nmea(log.as_bytes(), "drone", identity(), |p| {
            got.push(p);
            true
        });
        assert_eq!(n, 1);
        let g = got[0].geodetic.unwrap();
        assert!((g.lat_deg - (48.0 + 7.038 / 60.0)).abs() < 1e-9);
        assert!((g.alt_m - (545.4 + 46.9)).abs() < 1e-9);
        assert_eq!(got[0].fix.unwrap().quality, 1);
    }
}

//! The robot's own pose: static config, a Zenoh topic carrying `RobotPose`, or an NMEA log /
//! serial device parsed with `sarmap_navigation`, fused with the known-size altitude
//! ([`crate::altitude`]) and held through GPS dropouts ([`NmeaPoseState`]).

// `!(x > t)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::io::BufRead;
use std::path::PathBuf;

use sarmap_navigation::AltitudeEstimate;
use sarmap_navigation::{AltitudeFilter, AltitudeFilterConfig};
use sarmap_navigation::{FixQuality, Sentence};
use sarmap_navigation::{FixTrackerConfig, GpsFix, GpsFixTracker, GpsState};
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
    /// e.g. `stty -F /dev/ttyUSB0 115200 raw`), with dropout handling (see [`NmeaPoseConfig`]).
    Nmea(NmeaPoseConfig),
    /// Visual odometry on the agent's own camera frames, optionally anchored to an NMEA GPS
    /// (see [`crate::vo::VoPoseConfig`]).
    Vo(Box<crate::vo::VoPoseConfig>),
}

/// The `[pose]` table for `kind = "nmea"`: the receiver, fix acceptance, the covariance model
/// and what happens in a GPS dropout (docs/localization.md, "GPS dropout").
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NmeaPoseConfig {
    /// File or device.
    pub path: PathBuf,
    /// Body (FLU) -> ENU rotation (GGA carries no attitude).
    #[serde(default = "identity")]
    pub orientation: [f64; 4],
    /// Replay a log at the pace of its UTC times (so dropouts last as long as they did) and
    /// stamp its fixes on arrival. Absent: on for regular files, off for devices.
    #[serde(default)]
    pub pace: Option<bool>,
    /// No acceptable fix for longer than this => dropout, seconds.
    #[serde(default = "d_dropout_after")]
    pub dropout_after_s: f64,
    /// Fixes with a higher HDOP are not acceptable.
    #[serde(default = "d_max_hdop")]
    pub max_hdop: f64,
    /// Fixes with fewer satellites are not acceptable (when the receiver reports the count).
    #[serde(default = "d_min_satellites")]
    pub min_satellites: u8,
    /// Standalone-fix horizontal error per axis per unit HDOP, 1 sigma, metres
    /// (σ_h = HDOP × uere_m × quality factor; vertical σ = 2 σ_h).
    #[serde(default = "d_uere")]
    pub uere_m: f64,
    /// Dropout: the held position's σ grows by this much per second since the last fix,
    /// m/s (an unknown drift velocity of this 1-sigma size per axis).
    #[serde(default = "d_growth")]
    pub hold_growth_mps: f64,
    /// Dropout: hold the last fix at most this long, seconds; then no pose is published.
    #[serde(default = "d_max_hold")]
    pub max_hold_s: f64,
    /// Dropout: publish held poses this often, seconds.
    #[serde(default = "d_hold_period")]
    pub hold_period_s: f64,
}

fn d_dropout_after() -> f64 {
    FixTrackerConfig::default().dropout_after_s
}
fn d_max_hdop() -> f64 {
    FixTrackerConfig::default().max_hdop
}
fn d_min_satellites() -> u8 {
    FixTrackerConfig::default().min_satellites
}
fn d_uere() -> f64 {
    2.5
}
fn d_growth() -> f64 {
    2.0
}
fn d_max_hold() -> f64 {
    120.0
}
fn d_hold_period() -> f64 {
    0.5
}

impl NmeaPoseConfig {
    /// Defaults for `path`.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        NmeaPoseConfig {
            path: path.into(),
            orientation: identity(),
            pace: None,
            dropout_after_s: d_dropout_after(),
            max_hdop: d_max_hdop(),
            min_satellites: d_min_satellites(),
            uere_m: d_uere(),
            hold_growth_mps: d_growth(),
            max_hold_s: d_max_hold(),
            hold_period_s: d_hold_period(),
        }
    }

    /// Checks every value (with the value in the error).
    pub fn validate(&self) -> Result<(), PoseError> {
        let checks = [
            (
                "dropout_after_s",
                self.dropout_after_s,
                self.dropout_after_s > 0.0,
                "> 0",
            ),
            ("max_hdop", self.max_hdop, self.max_hdop > 0.0, "> 0"),
            ("uere_m", self.uere_m, self.uere_m > 0.0, "> 0"),
            (
                "hold_growth_mps",
                self.hold_growth_mps,
                self.hold_growth_mps >= 0.0,
                ">= 0",
            ),
            (
                "max_hold_s",
                self.max_hold_s,
                self.max_hold_s >= 0.0,
                ">= 0",
            ),
            (
                "hold_period_s",
                self.hold_period_s,
                self.hold_period_s > 0.0,
                "> 0",
            ),
        ];
        for (what, v, ok, want) in checks {
            if !(ok && v.is_finite()) {
                return Err(PoseError::Config(format!(
                    "pose.{what} = {v}: must be {want}"
                )));
            }
        }
        unit_quaternion(&self.orientation)
    }

    fn tracker(&self) -> FixTrackerConfig {
        FixTrackerConfig {
            dropout_after_s: self.dropout_after_s,
            max_hdop: self.max_hdop,
            min_satellites: self.min_satellites,
        }
    }
}

fn unit_quaternion(q: &[f64; 4]) -> Result<(), PoseError> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !((n - 1.0).abs() < 1e-6) {
        return Err(PoseError::Config(format!(
            "orientation {q:?} is not a unit quaternion"
        )));
    }
    Ok(())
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
    unit_quaternion(orientation)?;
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
        quality: None,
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
        fix: Some(wire_fix(fix)),
        quality: None,
    })
}

fn wire_fix(fix: &GpsFix) -> sarmap_protocol::GpsFix {
    sarmap_protocol::GpsFix {
        quality: quality_digit(fix.quality),
        satellites: fix.satellites.unwrap_or(0),
        hdop: fix.hdop.unwrap_or(99.0).clamp(0.0, 99.0),
    }
}

/// HDOP assumed when the receiver does not report it (RMC-only).
pub const HDOP_WHEN_UNKNOWN: f64 = 2.0;

/// Horizontal 1-sigma per axis of a fix, metres: HDOP × `uere_m` × a quality factor
/// (standalone/PPS 1, DGPS/SBAS 0.4, RTK float 0.1, RTK fixed 0.01).
pub fn fix_sigma_h_m(fix: &GpsFix, uere_m: f64) -> f64 {
    let factor = match fix.quality {
        FixQuality::Dgps => 0.4,
        FixQuality::RtkFloat => 0.1,
        FixQuality::RtkFixed => 0.01,
        _ => 1.0,
    };
    let hdop = fix
        .hdop
        .filter(|h| h.is_finite() && *h > 0.0)
        .unwrap_or(HDOP_WHEN_UNKNOWN);
    hdop * uere_m * factor
}

/// Vertical sigma of a GPS altitude relative to the horizontal one (GGA has no VDOP; VDOP is
/// typically 1.5–2 × HDOP).
pub const GPS_VERTICAL_RATIO: f64 = 2.0;

/// Row-major 6×6 pose covariance with variances (x, y, z) and unmodelled (zero) attitude
/// variances: the orientation comes from config or the autopilot, not from this estimator.
pub fn diag_covariance(var_x: f64, var_y: f64, var_z: f64) -> Vec<f64> {
    let mut c = vec![0.0; 36];
    c[0] = var_x;
    c[7] = var_y;
    c[14] = var_z;
    c
}

/// Why no pose was published although one was due.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Withheld {
    /// Dropout and no acceptable fix was ever received: nothing to hold.
    NoFixEver,
    /// The last fix is older than `max_hold_s`.
    HoldExpired {
        /// Seconds since the last fix.
        since_s: f64,
    },
    /// The last fix has no ellipsoidal height (RMC only, or GGA without geoid separation) and
    /// no known-size altitude with a ground reference is available.
    NoAltitude,
}

/// What [`NmeaPoseState::poll`] produced.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseUpdate {
    /// A pose to publish.
    Pose(Box<RobotPose>),
    /// A pose was due but there is no estimate to publish (counted).
    Withheld(Withheld),
    /// Nothing new.
    Idle,
}

/// Counters of the NMEA pose state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PoseStats {
    /// Poses from a fresh fix (`gps` or `fused`).
    pub from_fix: u64,
    /// Poses during a dropout (`known_size` or held `gps`).
    pub held: u64,
    /// Due poses not published for lack of any estimate.
    pub withheld: u64,
    /// Runs of consecutive withheld poses (one log line each).
    pub withheld_bursts: u64,
    /// Known-size altitude estimates accepted by the filter.
    pub altitude_accepted: u64,
    /// Known-size altitude estimates rejected by the filter's gate or out of order.
    pub altitude_rejected: u64,
}

/// The drone's pose from an NMEA receiver plus the known-size altitude, with dropouts.
///
/// - Fresh fix: `gps` (horizontal σ from HDOP, vertical 2σ), or `fused` when a known-size
///   altitude is current: horizontal from GPS, z = ground reference + height above ground,
///   z variance = the altitude filter's, `height_agl_m` set.
/// - Dropout (no acceptable fix for `dropout_after_s`): the last fix is held; horizontal
///   σ(t)² = σ_fix² + (hold_growth_mps · t)², t = seconds since the fix. With a current
///   known-size altitude and a ground reference: `known_size` (z from it); else `gps` with the
///   held altitude, its σ growing the same way, and `fix.quality` the receiver's current one.
/// - Nothing to hold (no fix ever, or older than `max_hold_s`): no pose, [`Withheld`].
///
/// Time: `now_s` is one monotonic clock for lines, altitudes and polls; `wall_ns` the Unix
/// time of the call, used to stamp fixes that carry no receiver date (or all, when `arrival`).
#[derive(Debug, Clone)]
pub struct NmeaPoseState {
    robot: String,
    orientation: [f64; 4],
    cfg: NmeaPoseConfig,
    arrival_stamps: bool,
    tracker: GpsFixTracker,
    accepted_seen: u64,
    fix_stamp_ns: Option<(f64, i64)>,
    emitted_fix_s: Option<f64>,
    last_due_s: Option<f64>,
    last_stamp_ns: Option<i64>,
    withholding: bool,
    altitude: Option<AltitudeState>,
    stats: PoseStats,
}

#[derive(Debug, Clone)]
struct AltitudeState {
    filter: AltitudeFilter,
    max_age_s: f64,
    last_accept_s: Option<f64>,
    ground_configured: Option<f64>,
    ground_learned: Option<f64>,
}

/// Weight of a new sample in the learned ground altitude (exponential average over fixes:
/// ~10 fixes of memory averages the GPS vertical noise, yet follows sloping ground).
const GROUND_LEARN_WEIGHT: f64 = 0.1;

impl NmeaPoseState {
    /// A state for `robot`; `arrival_stamps` stamps every fix at its arrival (paced logs).
    pub fn new(cfg: &NmeaPoseConfig, robot: &str, arrival_stamps: bool) -> Self {
        NmeaPoseState {
            robot: robot.to_string(),
            orientation: cfg.orientation,
            cfg: cfg.clone(),
            arrival_stamps,
            tracker: GpsFixTracker::new(cfg.tracker()),
            accepted_seen: 0,
            fix_stamp_ns: None,
            emitted_fix_s: None,
            last_due_s: None,
            last_stamp_ns: None,
            withholding: false,
            altitude: None,
            stats: PoseStats::default(),
        }
    }

    /// Turns on the known-size altitude with these filter settings; `ground_alt_m` is the
    /// configured ground ellipsoidal height (else learned from GPS).
    pub fn with_altitude(
        mut self,
        filter: AltitudeFilterConfig,
        max_age_s: f64,
        ground_alt_m: Option<f64>,
    ) -> Self {
        self.altitude = Some(AltitudeState {
            filter: AltitudeFilter::new(filter),
            max_age_s,
            last_accept_s: None,
            ground_configured: ground_alt_m,
            ground_learned: None,
        });
        self
    }

    /// The body orientation the poses carry.
    pub fn orientation(&self) -> [f64; 4] {
        self.orientation
    }

    /// Feeds one NMEA line received at `now_s`.
    pub fn push_line(&mut self, line: &str, now_s: f64, wall_ns: i64) {
        let _ = self.tracker.push_line(line.trim(), now_s);
        let accepted = self.tracker.stats().accepted;
        if accepted != self.accepted_seen {
            self.accepted_seen = accepted;
            self.fix_stamp_ns = Some((now_s, wall_ns));
        }
    }

    /// Feeds one per-frame known-size estimate computed at `now_s` (ignored when the altitude
    /// is not enabled).
    pub fn push_altitude(&mut self, now_s: f64, est: &AltitudeEstimate) {
        let Some(a) = self.altitude.as_mut() else {
            return;
        };
        match a.filter.update(now_s, est) {
            Ok(f) if f.accepted => {
                a.last_accept_s = Some(now_s);
                self.stats.altitude_accepted += 1;
            }
            _ => self.stats.altitude_rejected += 1,
        }
    }

    /// The current known-size height above ground and its sigma, if fresh.
    pub fn height_agl(&self, now_s: f64) -> Option<(f64, f64)> {
        let a = self.altitude.as_ref()?;
        let t = a.last_accept_s?;
        if !(now_s - t <= a.max_age_s) {
            return None;
        }
        a.filter.predict(now_s).map(|f| (f.height_m, f.sigma_m))
    }

    /// The ground ellipsoidal height used to turn a height above ground into an altitude.
    pub fn ground_alt_m(&self) -> Option<f64> {
        let a = self.altitude.as_ref()?;
        a.ground_configured.or(a.ground_learned)
    }

    /// Counters.
    pub fn stats(&self) -> PoseStats {
        self.stats
    }

    /// The GPS state now.
    pub fn gps_state(&mut self, now_s: f64) -> GpsState {
        self.tracker.state(now_s)
    }

    /// What to publish at `now_s`: a pose for each new fix, held poses every `hold_period_s`
    /// during a dropout, or why none.
    pub fn poll(&mut self, now_s: f64) -> PoseUpdate {
        match self.tracker.state(now_s) {
            GpsState::Valid { fix, .. } => {
                if self.emitted_fix_s == Some(fix.received_s) {
                    return PoseUpdate::Idle;
                }
                self.emitted_fix_s = Some(fix.received_s);
                self.last_due_s = Some(now_s);
                let stamp = self.fix_stamp(&fix);
                match self.fix_pose(&fix, now_s, stamp) {
                    Some(p) => {
                        self.stats.from_fix += 1;
                        self.emit(p)
                    }
                    None => self.withhold(Withheld::NoAltitude),
                }
            }
            GpsState::NoFixYet => PoseUpdate::Idle,
            GpsState::Dropout { last_fix, since_s } => {
                if self
                    .last_due_s
                    .is_some_and(|t| now_s - t < self.cfg.hold_period_s)
                {
                    return PoseUpdate::Idle;
                }
                self.last_due_s = Some(now_s);
                let Some(fix) = last_fix else {
                    return self.withhold(Withheld::NoFixEver);
                };
                if since_s > self.cfg.max_hold_s {
                    return self.withhold(Withheld::HoldExpired { since_s });
                }
                let stamp = self.fix_stamp(&fix) + (since_s * 1e9) as i64;
                match self.held_pose(&fix, since_s, now_s, stamp) {
                    Some(p) => {
                        self.stats.held += 1;
                        self.emit(p)
                    }
                    None => self.withhold(Withheld::NoAltitude),
                }
            }
        }
    }

    fn fix_stamp(&self, fix: &GpsFix) -> i64 {
        let arrival = self
            .fix_stamp_ns
            .filter(|(t, _)| *t == fix.received_s)
            .map(|(_, ns)| ns)
            .unwrap_or_else(sarmap_bus::now_ns);
        match fix.unix_time_s {
            Some(s) if !self.arrival_stamps => (s * 1e9) as i64,
            _ => arrival,
        }
    }

    fn emit(&mut self, mut p: RobotPose) -> PoseUpdate {
        // Stamps strictly increase: the server refuses a second pose at the same instant.
        if let Some(last) = self.last_stamp_ns
            && p.stamp_ns <= last
        {
            p.stamp_ns = last + 1;
        }
        self.last_stamp_ns = Some(p.stamp_ns);
        if self.withholding {
            self.withholding = false;
            tracing::info!(source = ?p.source, "robot pose available again");
        }
        PoseUpdate::Pose(Box::new(p))
    }

    fn withhold(&mut self, why: Withheld) -> PoseUpdate {
        self.stats.withheld += 1;
        if !self.withholding {
            self.withholding = true;
            self.stats.withheld_bursts += 1;
            tracing::warn!(
                reason = ?why,
                "no robot pose published: GPS dropout and no estimate to hold (counted in poses_withheld)"
            );
        }
        PoseUpdate::Withheld(why)
    }

    fn base(&self, stamp_ns: i64, lat: f64, lon: f64, alt: f64) -> RobotPose {
        RobotPose {
            v: PROTOCOL_VERSION,
            robot: self.robot.clone(),
            stamp_ns,
            position_enu: None,
            geodetic: Some(GeoPoint {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: alt,
            }),
            height_agl_m: None,
            orientation: self.orientation,
            covariance: None,
            source: PoseSource::Gps,
            fix: None,
            quality: None,
        }
    }

    fn fix_pose(&mut self, fix: &GpsFix, now_s: f64, stamp: i64) -> Option<RobotPose> {
        let sh = fix_sigma_h_m(fix, self.cfg.uere_m);
        let gps_alt = fix.geodetic().map(|g| g.alt_m);
        let agl = self.height_agl(now_s);
        if let (Some(a), Some((h, _)), Some(g)) = (self.altitude.as_mut(), agl, gps_alt)
            && a.ground_configured.is_none()
        {
            let sample = g - h;
            a.ground_learned = Some(match a.ground_learned {
                Some(old) => old + GROUND_LEARN_WEIGHT * (sample - old),
                None => sample,
            });
        }
        let ground = self.ground_alt_m();
        if let (Some((h, sig)), Some(ground)) = (agl, ground) {
            let mut p = self.base(stamp, fix.lat_deg, fix.lon_deg, ground + h);
            p.height_agl_m = Some(h);
            p.covariance = Some(diag_covariance(sh * sh, sh * sh, sig * sig));
            p.source = PoseSource::Fused;
            p.fix = Some(wire_fix(fix));
            return Some(p);
        }
        let alt = gps_alt?;
        let sv = GPS_VERTICAL_RATIO * sh;
        let mut p = self.base(stamp, fix.lat_deg, fix.lon_deg, alt);
        p.height_agl_m = agl.map(|(h, _)| h);
        p.covariance = Some(diag_covariance(sh * sh, sh * sh, sv * sv));
        p.fix = Some(wire_fix(fix));
        Some(p)
    }

    fn held_pose(&self, fix: &GpsFix, since_s: f64, now_s: f64, stamp: i64) -> Option<RobotPose> {
        let sh0 = fix_sigma_h_m(fix, self.cfg.uere_m);
        let drift = self.cfg.hold_growth_mps * since_s.max(0.0);
        let var_h = sh0 * sh0 + drift * drift;
        let agl = self.height_agl(now_s);
        if let (Some((h, sig)), Some(ground)) = (agl, self.ground_alt_m()) {
            let mut p = self.base(stamp, fix.lat_deg, fix.lon_deg, ground + h);
            p.height_agl_m = Some(h);
            p.covariance = Some(diag_covariance(var_h, var_h, sig * sig));
            p.source = PoseSource::KnownSize;
            return Some(p);
        }
        let alt = fix.geodetic()?.alt_m;
        let sv0 = GPS_VERTICAL_RATIO * sh0;
        let mut p = self.base(stamp, fix.lat_deg, fix.lon_deg, alt);
        p.height_agl_m = agl.map(|(h, _)| h);
        p.covariance = Some(diag_covariance(var_h, var_h, sv0 * sv0 + drift * drift));
        p.fix = Some(sarmap_protocol::GpsFix {
            quality: self.tracker.last_quality().map_or(0, quality_digit),
            satellites: 0,
            hdop: 99.0,
        });
        Some(p)
    }
}

/// Reads NMEA lines from `reader` as fast as they come (no pacing, no dropout timer),
/// calling `on_pose` for every newly accepted fix; returns how many were published.
pub fn read_nmea<R: BufRead>(
    reader: R,
    robot: &str,
    orientation: [f64; 4],
    mut on_pose: impl FnMut(RobotPose) -> bool,
) -> u64 {
    let mut cfg = NmeaPoseConfig::new("-");
    cfg.orientation = orientation;
    let mut st = NmeaPoseState::new(&cfg, robot, false);
    let t0 = std::time::Instant::now();
    let mut published = 0;
    for line in reader.lines() {
        let Ok(line) = line else { break };
        let now_s = t0.elapsed().as_secs_f64();
        st.push_line(&line, now_s, sarmap_bus::now_ns());
        if let PoseUpdate::Pose(p) = st.poll(now_s) {
            published += 1;
            if !on_pose(*p) {
                break;
            }
        }
    }
    published
}

/// UTC time of day of a GGA/RMC/GNS line, seconds (for pacing a log).
pub fn line_time_of_day_s(line: &str) -> Option<f64> {
    match sarmap_navigation::parse_sentence(line.trim()).ok()? {
        Sentence::Gga(g) => g.time.map(|t| t.seconds_of_day()),
        Sentence::Rmc(r) => r.time.map(|t| t.seconds_of_day()),
        Sentence::Gns(g) => g.time.map(|t| t.seconds_of_day()),
        Sentence::Other { .. } => None,
    }
}

/// Paces a log by its UTC times: `offset_s(line)` is how long after the first timed line it
/// is due (midnight roll-overs handled). Lines without a time are due at once.
#[derive(Debug, Default)]
pub struct LogPacer {
    first: Option<f64>,
    days: f64,
    prev: Option<f64>,
}

impl LogPacer {
    /// Seconds after the first timed line that `line` is due, if it carries a time.
    pub fn offset_s(&mut self, line: &str) -> Option<f64> {
        let t = line_time_of_day_s(line)?;
        if let Some(p) = self.prev
            && t + 43_200.0 < p
        {
            self.days += 86_400.0;
        }
        self.prev = Some(t);
        let t = t + self.days;
        let first = *self.first.get_or_insert(t);
        Some((t - first).max(0.0))
    }
}

/// The NMEA thread: reads lines (paced for logs), feeds `state` and sends each fresh-fix pose
/// to `on_pose` (held dropout poses are the caller's timer's job, through
/// [`NmeaPoseState::poll`]). `clock` gives the state's `now_s`. Returns at end of input or when
/// `on_pose` returns false.
pub fn run_nmea<R: BufRead>(
    reader: R,
    state: &std::sync::Mutex<NmeaPoseState>,
    pace: bool,
    clock: impl Fn() -> f64,
    mut on_pose: impl FnMut(RobotPose) -> bool,
) {
    let mut pacer = LogPacer::default();
    let mut start: Option<f64> = None;
    for line in reader.lines() {
        let Ok(line) = line else { break };
        if pace && let Some(off) = pacer.offset_s(&line) {
            let t0 = *start.get_or_insert_with(&clock);
            let wait = t0 + off - clock();
            if wait > 0.0 {
                std::thread::sleep(std::time::Duration::from_secs_f64(wait));
            }
        }
        let now_s = clock();
        let update = {
            let Ok(mut st) = state.lock() else { break };
            st.push_line(&line, now_s, sarmap_bus::now_ns());
            st.poll(now_s)
        };
        if let PoseUpdate::Pose(p) = update
            && !on_pose(*p)
        {
            break;
        }
    }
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

    fn gga(t: &str, q: u8, hdop: f64) -> String {
        let body = format!("GPGGA,{t},4807.038,N,01131.000,E,{q},08,{hdop},545.4,M,46.9,M,,");
        format!(
            "${body}*{:02X}",
            sarmap_navigation::checksum(body.as_bytes())
        )
    }

    fn est(h: f64, s: f64) -> AltitudeEstimate {
        AltitudeEstimate {
            height_m: h,
            sigma_m: s,
            used: 3,
            rejected: 0,
            filtered: 0,
            ..AltitudeEstimate::default()
        }
    }

    fn pose(u: PoseUpdate) -> RobotPose {
        match u {
            PoseUpdate::Pose(p) => *p,
            u => panic!("expected a pose, got {u:?}"),
        }
    }

    fn cov(p: &RobotPose) -> (f64, f64, f64) {
        let c = p.covariance.as_ref().unwrap();
        assert_eq!(c.len(), 36);
        (c[0], c[7], c[14])
    }

    const WALL: i64 = 1_800_000_000_000_000_000;

    #[test]
    fn gps_covariance_from_hdop_and_quality() {
        let cfg = NmeaPoseConfig::new("-");
        let mut st = NmeaPoseState::new(&cfg, "drone", true);
        st.push_line(&gga("120000", 1, 1.2), 0.0, WALL);
        let p = pose(st.poll(0.0));
        assert_eq!(p.source, PoseSource::Gps);
        let sh = 1.2 * 2.5;
        let (xx, yy, zz) = cov(&p);
        assert!((xx - sh * sh).abs() < 1e-9 && (yy - sh * sh).abs() < 1e-9);
        assert!((zz - (2.0 * sh).powi(2)).abs() < 1e-9);
        assert_eq!(p.stamp_ns, WALL, "paced logs stamp fixes on arrival");
        assert_eq!(p.fix.unwrap().quality, 1);
        // The same fix is not published twice.
        assert_eq!(st.poll(0.1), PoseUpdate::Idle);
        // RTK fixed: 1 % of the standalone error.
        st.push_line(&gga("120001", 4, 0.8), 1.0, WALL + 1_000_000_000);
        let (xx, _, _) = cov(&pose(st.poll(1.0)));
        assert!((xx - (0.8 * 2.5 * 0.01f64).powi(2)).abs() < 1e-12, "{xx}");
        validate_ok(&p);
    }

    fn validate_ok(p: &RobotPose) {
        use sarmap_protocol::Validate;
        p.validate().unwrap();
    }

    /// fix -> dropout -> covariance growth -> known-size altitude used -> fix returns -> gps.
    #[test]
    fn dropout_state_machine() {
        let mut cfg = NmeaPoseConfig::new("-");
        cfg.dropout_after_s = 1.0;
        cfg.hold_period_s = 0.5;
        cfg.hold_growth_mps = 2.0;
        cfg.max_hold_s = 10.0;
        let ground = 500.0;
        let mut st = NmeaPoseState::new(&cfg, "drone", true).with_altitude(
            AltitudeFilterConfig::default(),
            3.0,
            Some(ground),
        );
        let wall = |t: f64| WALL + (t * 1e9) as i64;
        // 1 Hz fixes without an altitude estimate: gps.
        for k in 0..3 {
            let t = f64::from(k);
            st.push_line(&gga(&format!("12000{k}"), 1, 1.0), t, wall(t));
            let p = pose(st.poll(t));
            assert_eq!(p.source, PoseSource::Gps);
            assert_eq!(p.height_agl_m, None);
        }
        let fix_alt = 545.4 + 46.9;
        // The receiver keeps talking without a fix; still within dropout_after_s: nothing new.
        st.push_line(&gga("120003", 0, 99.0), 3.0, wall(3.0));
        assert_eq!(st.poll(2.9), PoseUpdate::Idle);
        // Dropout, no altitude estimate yet: held gps with growing covariance.
        let a = pose(st.poll(3.5));
        let b = pose(st.poll(4.5));
        assert_eq!((a.source, b.source), (PoseSource::Gps, PoseSource::Gps));
        assert_eq!(a.fix.unwrap().quality, 0, "held pose reports the lost fix");
        let sh0 = 2.5f64;
        let (ax, _, az) = cov(&a);
        let (bx, _, _) = cov(&b);
        assert!(
            (ax - (sh0 * sh0 + (2.0 * 1.5f64).powi(2))).abs() < 1e-9,
            "{ax}"
        );
        assert!(
            (bx - (sh0 * sh0 + (2.0 * 2.5f64).powi(2))).abs() < 1e-9,
            "{bx}"
        );
        assert!(az > (2.0 * sh0).powi(2));
        assert_eq!(a.geodetic.unwrap().alt_m, fix_alt);
        assert_eq!(
            b.stamp_ns - a.stamp_ns,
            1_000_000_000,
            "held stamps follow the clock"
        );
        // Held poses come at most every hold_period_s.
        assert_eq!(st.poll(4.6), PoseUpdate::Idle);
        // Known-size estimates arrive: the altitude is theirs, source known_size.
        for k in 0..5 {
            st.push_altitude(4.6 + f64::from(k) * 0.1, &est(42.0, 0.5));
        }
        let c = pose(st.poll(5.1));
        assert_eq!(c.source, PoseSource::KnownSize);
        let (h, sig) = st.height_agl(5.1).unwrap();
        assert!((h - 42.0).abs() < 0.05 && sig < 0.5);
        assert_eq!(c.height_agl_m, Some(h));
        assert!((c.geodetic.unwrap().alt_m - (ground + h)).abs() < 1e-9);
        let (cx, _, cz) = cov(&c);
        assert!((cz - sig * sig).abs() < 1e-12, "z variance is the filter's");
        assert!(cx > bx, "horizontal keeps growing: {cx} vs {bx}");
        assert_eq!(c.fix, None);
        validate_ok(&c);
        // The fix returns: fused (GPS horizontal, known-size z), covariance back to the fix's.
        st.push_line(&gga("120006", 1, 1.0), 5.2, wall(5.2));
        let d = pose(st.poll(5.2));
        assert_eq!(d.source, PoseSource::Fused);
        let (dx, _, dz) = cov(&d);
        assert!((dx - sh0 * sh0).abs() < 1e-9);
        let (_, sig) = st.height_agl(5.2).unwrap();
        assert!((dz - sig * sig).abs() < 1e-12);
        // The altitude goes stale (no cars for max_age_s): plain gps again.
        st.push_line(&gga("120010", 1, 1.0), 9.0, wall(9.0));
        let e = pose(st.poll(9.0));
        assert_eq!(e.source, PoseSource::Gps);
        assert_eq!(e.geodetic.unwrap().alt_m, fix_alt);
        assert!(e.stamp_ns > d.stamp_ns && d.stamp_ns > c.stamp_ns);
        assert_eq!(st.stats().held, 3);
        assert_eq!(st.stats().withheld, 0);
    }

    #[test]
    fn ground_learned_from_gps_then_used_in_dropout() {
        let mut cfg = NmeaPoseConfig::new("-");
        cfg.dropout_after_s = 1.0;
        let mut st = NmeaPoseState::new(&cfg, "drone", true).with_altitude(
            AltitudeFilterConfig::default(),
            3.0,
            None,
        );
        st.push_altitude(0.0, &est(30.0, 0.4));
        st.push_line(&gga("120000", 1, 1.0), 0.1, WALL);
        let p = pose(st.poll(0.1));
        assert_eq!(p.source, PoseSource::Fused);
        let gps_alt = 545.4 + 46.9;
        let (h0, _) = st.height_agl(0.1).unwrap();
        assert!((st.ground_alt_m().unwrap() - (gps_alt - h0)).abs() < 1e-9);
        // Dropout; the drone climbs 5 m by the known-size estimate; the altitude follows it.
        for k in 0..8 {
            st.push_altitude(1.2 + f64::from(k) * 0.1, &est(35.0, 0.4));
        }
        let q = pose(st.poll(2.0));
        assert_eq!(q.source, PoseSource::KnownSize);
        let (h, _) = st.height_agl(2.0).unwrap();
        assert!(h > 33.0, "{h}");
        assert!((q.geodetic.unwrap().alt_m - (gps_alt - h0 + h)).abs() < 1e-9);
    }

    #[test]
    fn no_estimate_means_no_pose_counted_once_per_burst() {
        let mut cfg = NmeaPoseConfig::new("-");
        cfg.dropout_after_s = 1.0;
        cfg.max_hold_s = 2.0;
        cfg.hold_period_s = 0.5;
        let mut st = NmeaPoseState::new(&cfg, "drone", true);
        // A receiver that never gets a fix: nothing to hold.
        st.push_line(&gga("120000", 0, 99.0), 0.0, WALL);
        assert_eq!(st.poll(0.5), PoseUpdate::Idle, "not yet a dropout");
        assert_eq!(st.poll(1.5), PoseUpdate::Withheld(Withheld::NoFixEver));
        assert_eq!(st.poll(2.0), PoseUpdate::Withheld(Withheld::NoFixEver));
        assert_eq!((st.stats().withheld, st.stats().withheld_bursts), (2, 1));
        // A fix, then a dropout longer than max_hold_s: held, then withheld.
        st.push_line(&gga("120003", 1, 1.0), 3.0, WALL);
        assert_eq!(pose(st.poll(3.0)).source, PoseSource::Gps);
        assert_eq!(pose(st.poll(4.5)).source, PoseSource::Gps);
        assert!(matches!(
            st.poll(5.5),
            PoseUpdate::Withheld(Withheld::HoldExpired { since_s }) if (since_s - 2.5).abs() < 1e-9
        ));
        assert_eq!((st.stats().withheld, st.stats().withheld_bursts), (3, 2));
    }

    #[test]
    fn pacer_follows_utc_and_midnight() {
        let mut p = LogPacer::default();
        assert_eq!(p.offset_s(&gga("235959", 1, 1.0)), Some(0.0));
        assert_eq!(p.offset_s("garbage"), None);
        assert_eq!(p.offset_s(&gga("000001", 1, 1.0)), Some(2.0));
    }

    #[test]
    fn nmea_config_rejects_bad_values() {
        let mut c = NmeaPoseConfig::new("x");
        assert!(c.validate().is_ok());
        c.hold_period_s = 0.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("hold_period_s = 0"), "{e}");
        let mut c = NmeaPoseConfig::new("x");
        c.uere_m = f64::NAN;
        assert!(c.validate().is_err());
    }
}

//! Scenario description: the TOML schema, parsing with clear errors, and the built-in scenarios.

use serde::{Deserialize, Serialize};

use crate::SimError;

/// A full scenario: world, robots with cameras, targets, markers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name (used in reports).
    pub name: String,
    /// Mission id used in key expressions.
    #[serde(default = "default_mission")]
    pub mission: String,
    /// Simulated duration, seconds.
    pub duration_s: f64,
    /// Wall-clock epoch of the scenario start, ns since the Unix epoch (fixed for reproducibility).
    #[serde(default = "default_start_ns")]
    pub start_ns: i64,
    /// World extent and ground.
    pub world: World,
    /// Robots.
    #[serde(default)]
    pub robots: Vec<RobotSpec>,
    /// Targets (balls, people).
    #[serde(default)]
    pub targets: Vec<TargetSpec>,
    /// World occluders blocking lines of sight.
    #[serde(default)]
    pub occluders: Vec<Occluder>,
    /// Terrain markers dropped by a robot.
    #[serde(default)]
    pub markers: Vec<MarkerSpec>,
}

fn default_mission() -> String {
    "sim".into()
}
fn default_start_ns() -> i64 {
    // 2026-01-01T00:00:00Z.
    1_767_225_600_000_000_000
}

/// World extent and ground height field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct World {
    /// Size (x, y) in metres, centred on the ENU origin.
    pub size_m: [f64; 2],
    /// Base ground height, ENU metres.
    #[serde(default)]
    pub ground_z_m: f64,
    /// Gaussian bumps added to the base height (rubble, slopes).
    #[serde(default)]
    pub hills: Vec<Hill>,
}

/// A Gaussian bump of the ground: `height * exp(-d²/(2 sigma²))`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hill {
    /// Centre (x, y), metres.
    pub center: [f64; 2],
    /// Peak height, metres (negative for a pit).
    pub height_m: f64,
    /// Spread, metres.
    pub sigma_m: f64,
}

impl World {
    /// Ground height at (x, y).
    pub fn ground_z(&self, x: f64, y: f64) -> f64 {
        self.ground_z_m
            + self
                .hills
                .iter()
                .map(|h| {
                    let d2 = (x - h.center[0]).powi(2) + (y - h.center[1]).powi(2);
                    h.height_m * (-d2 / (2.0 * h.sigma_m * h.sigma_m)).exp()
                })
                .sum::<f64>()
    }
}

/// How something moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Motion {
    /// Fixed position and heading.
    Static {
        /// Position (x, y, z); for targets z is ignored (they rest on the ground).
        position: [f64; 3],
        /// Heading, degrees from +x toward +y.
        #[serde(default)]
        yaw_deg: f64,
    },
    /// Uniform motion on a horizontal circle.
    Circle {
        /// Centre (x, y).
        center: [f64; 2],
        /// Radius, metres.
        radius_m: f64,
        /// Revolutions per minute.
        rpm: f64,
        /// Counter-clockwise seen from above.
        #[serde(default = "yes")]
        ccw: bool,
        /// Starting angle, degrees from +x.
        #[serde(default)]
        phase_deg: f64,
        /// Height (robots only).
        #[serde(default)]
        z: f64,
    },
    /// Constant speed along waypoints, heading along the path.
    Waypoints {
        /// Points (x, y, z); z ignored for targets.
        points: Vec<[f64; 3]>,
        /// Speed, m/s.
        speed_mps: f64,
        /// Go back to the first point after the last.
        #[serde(default)]
        looped: bool,
        /// Pause at each waypoint, seconds.
        #[serde(default)]
        dwell_s: f64,
    },
    /// Lawnmower sweep of a rectangle at fixed height (drone survey pattern).
    Lawnmower {
        /// Lower-left corner (x, y).
        min: [f64; 2],
        /// Upper-right corner (x, y).
        max: [f64; 2],
        /// Distance between sweep lines, metres.
        spacing_m: f64,
        /// Flight height, ENU metres.
        z: f64,
        /// Speed, m/s.
        speed_mps: f64,
    },
}

fn yes() -> bool {
    true
}

/// Hover imperfections the robot's own pose report does not contain when `unmodelled`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hover {
    /// Peak horizontal/vertical position wobble, metres.
    #[serde(default)]
    pub wobble_m: f64,
    /// Peak roll/pitch jitter, degrees.
    #[serde(default)]
    pub jitter_deg: f64,
    /// Peak yaw jitter, degrees.
    #[serde(default)]
    pub yaw_jitter_deg: f64,
}

/// What a robot reports about its own pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseReport {
    /// Publication rate, Hz (0 = never).
    #[serde(default = "default_pose_rate")]
    pub rate_hz: f64,
    /// Source label on the wire.
    #[serde(default = "default_source")]
    pub source: String,
    /// White position noise (one sigma), metres.
    #[serde(default)]
    pub position_sigma_m: f64,
    /// Slowly varying position bias (one sigma, GPS-like), metres.
    #[serde(default)]
    pub position_bias_m: f64,
    /// White attitude noise (one sigma), degrees.
    #[serde(default)]
    pub attitude_sigma_deg: f64,
    /// Report the nominal (commanded) pose instead of the true one: the wobble and jitter of
    /// [`Hover`] stay unmodelled, as with a camera calibrated once on site.
    #[serde(default)]
    pub nominal: bool,
    /// Publish height above ground (rangefinder).
    #[serde(default)]
    pub height_agl: bool,
}

fn default_pose_rate() -> f64 {
    10.0
}
fn default_source() -> String {
    "sim".into()
}

impl Default for PoseReport {
    fn default() -> Self {
        PoseReport {
            rate_hz: default_pose_rate(),
            source: default_source(),
            position_sigma_m: 0.0,
            position_bias_m: 0.0,
            attitude_sigma_deg: 0.0,
            nominal: false,
            height_agl: false,
        }
    }
}

/// Camera mounting on the body: translation in FLU and the optical axis' direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    /// Camera centre in the body frame (FLU), metres.
    #[serde(default)]
    pub translation: [f64; 3],
    /// Optical axis below the body's forward axis, degrees (90 = looking straight down).
    #[serde(default)]
    pub pitch_down_deg: f64,
    /// Optical axis left of the body's forward axis, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
}

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsSpec {
    /// Focal x.
    pub fx: f64,
    /// Focal y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

/// An azimuth range (degrees, counter-clockwise from +x about `center`) where a camera cannot see
/// targets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sector {
    /// Centre the azimuth is measured about.
    #[serde(default)]
    pub center: [f64; 2],
    /// Start azimuth, degrees.
    pub from_deg: f64,
    /// End azimuth, degrees (counter-clockwise from `from_deg`).
    pub to_deg: f64,
}

impl Sector {
    /// True when (x, y) lies in the sector.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let a = (y - self.center[1]).atan2(x - self.center[0]).to_degrees();
        let span = (self.to_deg - self.from_deg).rem_euclid(360.0);
        (a - self.from_deg).rem_euclid(360.0) <= span
    }
}

/// One camera of a robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Camera id.
    pub id: String,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Horizontal field of view, degrees (square pixels, centred). Ignored when `intrinsics` is given.
    #[serde(default)]
    pub hfov_deg: Option<f64>,
    /// Explicit intrinsics.
    #[serde(default)]
    pub intrinsics: Option<IntrinsicsSpec>,
    /// Distortion (k1, k2, p1, p2, k3).
    #[serde(default)]
    pub distortion: [f64; 5],
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Mounting.
    #[serde(default = "default_mount")]
    pub mount: Mount,
    /// Keypoint / box-centre noise, px (one sigma).
    #[serde(default = "default_pixel_sigma")]
    pub pixel_sigma_px: f64,
    /// Box size jitter as a fraction of the size (one sigma).
    #[serde(default = "default_box_jitter")]
    pub box_jitter: f64,
    /// Probability of missing a visible target in a frame.
    #[serde(default)]
    pub miss_rate: f64,
    /// Mean number of false positives per frame.
    #[serde(default)]
    pub false_positives_per_frame: f64,
    /// Publish a ground homography calibrated at the nominal pose (static/hovering cameras).
    #[serde(default)]
    pub homography: bool,
    /// Azimuth sectors where this camera cannot see targets.
    #[serde(default)]
    pub blocked_sectors: Vec<Sector>,
    /// Smallest box side the detector finds, px.
    #[serde(default = "default_min_box")]
    pub min_box_px: f64,
    /// Detection latency from capture to publication, ms (receive time in recordings).
    #[serde(default = "default_latency")]
    pub latency_ms: f64,
}

fn default_mount() -> Mount {
    Mount {
        translation: [0.0; 3],
        pitch_down_deg: 0.0,
        yaw_deg: 0.0,
    }
}
fn default_pixel_sigma() -> f64 {
    1.0
}
fn default_box_jitter() -> f64 {
    0.03
}
fn default_min_box() -> f64 {
    4.0
}
fn default_latency() -> f64 {
    60.0
}

/// A robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Robot id.
    pub id: String,
    /// Motion of the body.
    pub motion: Motion,
    /// Hover imperfections (drones).
    #[serde(default)]
    pub hover: Option<Hover>,
    /// Self pose reports.
    #[serde(default)]
    pub pose: PoseReport,
    /// Cameras.
    #[serde(default)]
    pub cameras: Vec<CameraSpec>,
}

/// Target kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TargetKind {
    /// A ball.
    Ball {
        /// Diameter, metres.
        diameter_m: f64,
        /// Detector class name.
        #[serde(default = "ball_class")]
        class: String,
    },
    /// A person with a 17-joint skeleton.
    Person {
        /// Stature, metres.
        #[serde(default = "default_stature")]
        height_m: f64,
        /// Posture: standing, sitting, lying or walking.
        posture: Activity,
    },
}

fn ball_class() -> String {
    "sports ball".into()
}
fn default_stature() -> f64 {
    1.72
}

/// What a person does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activity {
    /// Standing still.
    Standing,
    /// Walking (swinging arms and legs).
    Walking,
    /// Sitting.
    Sitting,
    /// Lying.
    Lying,
}

/// A target. (Unknown keys cannot be refused here: serde's `flatten` does not support it.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetSpec {
    /// Target id (ground truth only; never on the wire).
    pub id: String,
    /// What it is.
    #[serde(flatten)]
    pub kind: TargetKind,
    /// How it moves.
    pub motion: Motion,
}

/// A shape blocking lines of sight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Occluder {
    /// Axis-aligned box.
    Box {
        /// Lower corner (x, y, z).
        min: [f64; 3],
        /// Upper corner (x, y, z).
        max: [f64; 3],
    },
    /// Vertical cylinder.
    Cylinder {
        /// Axis (x, y).
        center: [f64; 2],
        /// Radius, metres.
        radius_m: f64,
        /// Bottom z.
        z_min: f64,
        /// Top z.
        z_max: f64,
    },
}

/// A terrain marker dropped by a robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerSpec {
    /// Marker id.
    pub id: String,
    /// Robot that drops it.
    pub robot: String,
    /// Drop time, seconds from start.
    pub drop_s: f64,
    /// Where it lands (x, y); it rests on the ground.
    pub position: [f64; 2],
    /// Diameter, metres.
    #[serde(default = "default_marker_d")]
    pub diameter_m: f64,
    /// Noise of the reported drop position, metres.
    #[serde(default = "default_drop_sigma")]
    pub drop_sigma_m: f64,
    /// Noise of the drone-measured ranges, metres.
    #[serde(default = "default_range_sigma")]
    pub range_sigma_m: f64,
}

fn default_marker_d() -> f64 {
    0.067
}
fn default_drop_sigma() -> f64 {
    0.3
}
fn default_range_sigma() -> f64 {
    0.05
}

/// Names of the built-in scenarios.
pub const BUILTIN: [&str; 6] = [
    "cyberzoo-0.75",
    "cyberzoo-1.0",
    "cyberzoo-1.25",
    "cyberzoo-1.25-obstacles",
    "cyberzoo-1.25-cluttered",
    "disaster-site",
];

/// The CyberZoo scenario names (the research's five experiments).
pub const CYBERZOO: [&str; 5] = [
    "cyberzoo-0.75",
    "cyberzoo-1.0",
    "cyberzoo-1.25",
    "cyberzoo-1.25-obstacles",
    "cyberzoo-1.25-cluttered",
];

fn builtin_toml(name: &str) -> Option<&'static str> {
    Some(match name {
        "cyberzoo-0.75" => include_str!("../../../config/scenarios/cyberzoo-0.75.toml"),
        "cyberzoo-1.0" => include_str!("../../../config/scenarios/cyberzoo-1.0.toml"),
        "cyberzoo-1.25" => include_str!("../../../config/scenarios/cyberzoo-1.25.toml"),
        "cyberzoo-1.25-obstacles" => {
            include_str!("../../../config/scenarios/cyberzoo-1.25-obstacles.toml")
        }
        "cyberzoo-1.25-cluttered" => {
            include_str!("../../../config/scenarios/cyberzoo-1.25-cluttered.toml")
        }
        "disaster-site" => include_str!("../../../config/scenarios/disaster-site.toml"),
        _ => return None,
    })
}

impl Scenario {
    /// A built-in scenario by name (see [`BUILTIN`]).
    pub fn builtin(name: &str) -> Result<Scenario, SimError> {
        let text = builtin_toml(name).ok_or_else(|| SimError::UnknownScenario {
            name: name.to_string(),
            known: BUILTIN.join(", "),
        })?;
        Scenario::from_toml(text)
    }

    /// Parses and checks a scenario from TOML.
    pub fn from_toml(text: &str) -> Result<Scenario, SimError> {
        let s: Scenario = toml::from_str(text).map_err(|e| SimError::Parse {
            message: e.to_string(),
        })?;
        s.check()?;
        Ok(s)
    }

    /// Serializes the scenario to TOML.
    pub fn to_toml(&self) -> Result<String, SimError> {
        toml::to_string_pretty(self).map_err(|e| SimError::Parse {
            message: e.to_string(),
        })
    }

    /// Checks every value for range and consistency.
    pub fn check(&self) -> Result<(), SimError> {
        let bad = |field: String, reason: String| Err(SimError::Invalid { field, reason });
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 86_400.0) {
            return bad(
                "duration_s".into(),
                format!("{} is not in (0, 86400] s", self.duration_s),
            );
        }
        if !self.world.size_m.iter().all(|v| v.is_finite() && *v > 0.0) {
            return bad(
                "world.size_m".into(),
                format!("{:?} must be positive", self.world.size_m),
            );
        }
        for (i, h) in self.world.hills.iter().enumerate() {
            if !(h.sigma_m.is_finite() && h.sigma_m > 0.0 && h.height_m.is_finite()) {
                return bad(
                    format!("world.hills[{i}]"),
                    "sigma_m must be > 0 and height finite".into(),
                );
            }
        }
        if !sarmap_protocol::is_valid_id(&self.mission) {
            return bad(
                "mission".into(),
                format!("{:?} is not a valid id", self.mission),
            );
        }
        let mut ids = std::collections::BTreeSet::new();
        for (i, r) in self.robots.iter().enumerate() {
            let f = format!("robots[{i}] ({})", r.id);
            if !sarmap_protocol::is_valid_id(&r.id) {
                return bad(format!("{f}.id"), "not a valid id ([A-Za-z0-9_-])".into());
            }
            if !ids.insert(r.id.clone()) {
                return bad(format!("{f}.id"), "duplicate robot id".into());
            }
            check_motion(&format!("{f}.motion"), &r.motion)?;
            if !(r.pose.rate_hz.is_finite() && (0.0..=1000.0).contains(&r.pose.rate_hz)) {
                return bad(
                    format!("{f}.pose.rate_hz"),
                    format!("{} not in [0, 1000]", r.pose.rate_hz),
                );
            }
            for (name, v) in [
                ("position_sigma_m", r.pose.position_sigma_m),
                ("position_bias_m", r.pose.position_bias_m),
                ("attitude_sigma_deg", r.pose.attitude_sigma_deg),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return bad(format!("{f}.pose.{name}"), format!("{v} must be >= 0"));
                }
            }
            if let Some(h) = &r.hover {
                for v in [h.wobble_m, h.jitter_deg, h.yaw_jitter_deg] {
                    if !(v.is_finite() && v >= 0.0) {
                        return bad(format!("{f}.hover"), format!("{v} must be >= 0"));
                    }
                }
            }
            let mut cams = std::collections::BTreeSet::new();
            for (j, c) in r.cameras.iter().enumerate() {
                let cf = format!("{f}.cameras[{j}] ({})", c.id);
                if !sarmap_protocol::is_valid_id(&c.id) || !cams.insert(c.id.clone()) {
                    return bad(format!("{cf}.id"), "invalid or duplicate camera id".into());
                }
                if c.width == 0 || c.height == 0 || c.width > 16384 || c.height > 16384 {
                    return bad(
                        cf,
                        format!("resolution {}x{} out of range", c.width, c.height),
                    );
                }
                if c.hfov_deg.is_none() && c.intrinsics.is_none() {
                    return bad(cf, "needs hfov_deg or intrinsics".into());
                }
                if let Some(h) = c.hfov_deg
                    && !(h.is_finite() && h > 1.0 && h < 179.0)
                {
                    return bad(format!("{cf}.hfov_deg"), format!("{h} not in (1, 179)"));
                }
                if !(c.rate_hz.is_finite() && c.rate_hz > 0.0 && c.rate_hz <= 240.0) {
                    return bad(
                        format!("{cf}.rate_hz"),
                        format!("{} not in (0, 240]", c.rate_hz),
                    );
                }
                for (name, v, hi) in [
                    ("miss_rate", c.miss_rate, 1.0),
                    ("pixel_sigma_px", c.pixel_sigma_px, 100.0),
                    ("box_jitter", c.box_jitter, 1.0),
                    (
                        "false_positives_per_frame",
                        c.false_positives_per_frame,
                        50.0,
                    ),
                    ("min_box_px", c.min_box_px, 1000.0),
                    ("latency_ms", c.latency_ms, 10_000.0),
                ] {
                    if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                        return bad(format!("{cf}.{name}"), format!("{v} not in [0, {hi}]"));
                    }
                }
                crate::engine::camera_model(c).map_err(|e| SimError::Invalid {
                    field: cf.clone(),
                    reason: e.to_string(),
                })?;
            }
        }
        let mut tids = std::collections::BTreeSet::new();
        for (i, t) in self.targets.iter().enumerate() {
            let f = format!("targets[{i}] ({})", t.id);
            if !tids.insert(t.id.clone()) {
                return bad(format!("{f}.id"), "duplicate target id".into());
            }
            check_motion(&format!("{f}.motion"), &t.motion)?;
            match &t.kind {
                TargetKind::Ball { diameter_m, class } => {
                    if !(diameter_m.is_finite() && *diameter_m > 0.01 && *diameter_m < 5.0) {
                        return bad(
                            format!("{f}.diameter_m"),
                            format!("{diameter_m} not in (0.01, 5) m"),
                        );
                    }
                    if class.is_empty() || class.len() > 64 {
                        return bad(format!("{f}.class"), "must be 1-64 bytes".into());
                    }
                }
                TargetKind::Person { height_m, .. } => {
                    if !(height_m.is_finite() && (0.5..=2.5).contains(height_m)) {
                        return bad(
                            format!("{f}.height_m"),
                            format!("{height_m} not in [0.5, 2.5] m"),
                        );
                    }
                }
            }
        }
        for (i, o) in self.occluders.iter().enumerate() {
            let ok = match o {
                Occluder::Box { min, max } => {
                    (0..3).all(|k| min[k].is_finite() && max[k].is_finite() && min[k] < max[k])
                }
                Occluder::Cylinder {
                    center,
                    radius_m,
                    z_min,
                    z_max,
                } => center.iter().all(|v| v.is_finite()) && *radius_m > 0.0 && z_min < z_max,
            };
            if !ok {
                return bad(
                    format!("occluders[{i}]"),
                    "degenerate shape (need min < max, radius > 0)".into(),
                );
            }
        }
        for (i, m) in self.markers.iter().enumerate() {
            let f = format!("markers[{i}] ({})", m.id);
            if !self.robots.iter().any(|r| r.id == m.robot) {
                return bad(
                    format!("{f}.robot"),
                    format!("no robot named {:?}", m.robot),
                );
            }
            if !sarmap_protocol::is_valid_id(&m.id) {
                return bad(format!("{f}.id"), "not a valid id".into());
            }
            if !(m.drop_s.is_finite() && m.drop_s >= 0.0 && m.drop_s < self.duration_s) {
                return bad(
                    format!("{f}.drop_s"),
                    format!("{} not in [0, duration)", m.drop_s),
                );
            }
            if !(m.diameter_m.is_finite() && (0.005..=2.0).contains(&m.diameter_m)) {
                return bad(
                    format!("{f}.diameter_m"),
                    format!("{} not in [0.005, 2]", m.diameter_m),
                );
            }
        }
        Ok(())
    }
}

fn check_motion(field: &str, m: &Motion) -> Result<(), SimError> {
    let bad = |reason: String| {
        Err(SimError::Invalid {
            field: field.to_string(),
            reason,
        })
    };
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    match m {
        Motion::Static { position, yaw_deg } => {
            if !finite(position) || !yaw_deg.is_finite() {
                return bad("position/yaw must be finite".into());
            }
        }
        Motion::Circle {
            center,
            radius_m,
            rpm,
            phase_deg,
            z,
            ..
        } => {
            if !(finite(center)
                && finite(&[*phase_deg, *z])
                && *radius_m > 0.0
                && radius_m.is_finite())
            {
                return bad(format!("radius_m {radius_m} must be > 0, values finite"));
            }
            if !(rpm.is_finite() && *rpm >= 0.0) {
                return bad(format!("rpm {rpm} must be >= 0"));
            }
        }
        Motion::Waypoints {
            points,
            speed_mps,
            dwell_s,
            ..
        } => {
            if points.is_empty() {
                return bad("needs at least one waypoint".into());
            }
            if !points.iter().all(|p| finite(p)) {
                return bad("waypoints must be finite".into());
            }
            if !(speed_mps.is_finite()
                && *speed_mps > 0.0
                && dwell_s.is_finite()
                && *dwell_s >= 0.0)
            {
                return bad(format!("speed_mps {speed_mps} must be > 0, dwell_s >= 0"));
            }
        }
        Motion::Lawnmower {
            min,
            max,
            spacing_m,
            z,
            speed_mps,
        } => {
            if !finite(min)
                || !finite(max)
                || !z.is_finite()
                || min[0] >= max[0]
                || min[1] >= max[1]
            {
                return bad("need min < max".into());
            }
            if !(spacing_m.is_finite()
                && *spacing_m > 0.0
                && speed_mps.is_finite()
                && *speed_mps > 0.0)
            {
                return bad(format!(
                    "spacing_m {spacing_m} and speed_mps {speed_mps} must be > 0"
                ));
            }
        }
    }
    Ok(())
}

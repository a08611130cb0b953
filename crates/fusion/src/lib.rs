//! The base-station pipeline without I/O: validated messages in, localized detections and fused victim tracks out.
//!
//! [`Fusion::ingest`] takes every robot message (camera models, poses, detections, marker
//! events) in arrival order, re-validates it, and turns each accepted detection into a world
//! position with a covariance ([`Localized`], see [`localize`]); [`Fusion::advance`] releases the
//! tracker's reordering window and reports victims born, updated and lost. The map is a pure
//! function of the message sequence: the same messages in the same order give the same victims
//! (every container is ordered; no clocks, no randomness).
//!
//! Frames and units: world = local ENU mission frame in metres (x east, y north, z up) with an
//! optional WGS84 origin; camera = optical (x right, y down, z forward); body = FLU. Poses map
//! child-frame points into the parent frame. Times are `stamp_ns` (i64 ns since the Unix epoch)
//! on the API, f64 seconds since 2020-01-01 inside the tracker. See docs/fusion.md.

pub mod config;
pub mod localize;

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use nalgebra::{Isometry3, Matrix2, Point2, Point3, Vector2};
use sarmap_geometry::{Distortion, EnuFrame, Geodetic, Homography, Intrinsics, PinholeCamera};
use sarmap_pose::{Completer, RuleCompleter, RuleTable, Skeleton};
use sarmap_protocol::{
    CameraInfo, Detection, DetectionFrame, GeoPoint, Message, Priority, RobotPose, RobotState,
    SkeletonPoint, TerrainSnapshot, Validate, Victim, VictimPose, VictimStatus,
};
use sarmap_terrain::{ElevationGrid, GridConfig};
use sarmap_tracking::{TrackEvent, TrackId, Tracker, TrackingError};
use serde::{Deserialize, Serialize};

pub use config::{
    ClassConfig, DetectionNoise, FusionConfig, ObjectShape, RaisedPoint, ReferenceHeight,
    RobotConfig, RobotKind, TerrainGridConfig, default_classes,
};
pub use localize::{Estimate2, Method};

/// Epoch of the tracker's f64 seconds (2020-01-01T00:00:00Z), so 2020s stamps keep ~30 ns resolution.
pub const TIME_EPOCH_NS: i64 = 1_577_836_800_000_000_000;

/// Height of a lying person's body centre (hip joints) above the ground, m.
const LYING_CENTRE_HEIGHT_M: f64 = 0.1;

/// Ankle joint (the COCO keypoint) height above the sole as a fraction of stature (lateral
/// malleolus, Drillis & Contini; the pose crate's body model uses the same 0.039): a ray through
/// the ankle keypoint cast onto the floor lands beyond the feet by this height times d/h.
const ANKLE_HEIGHT_FRACTION: f64 = 0.039;

/// How far (m, or 3 sigma if more) a point placed by its size-based range alone may sit from its
/// class's reference height before it is refused as a ghost (terrain relief, a person's posture).
const PINHOLE_HEIGHT_TOLERANCE_M: f64 = 0.5;

/// Longest ray marched over the terrain map, m.
const MAX_RAY_RANGE_M: f64 = 80.0;

/// Hip joint height of a standing person as a fraction of stature (the pose crate's body model).
const HIP_HEIGHT_FRACTION: f64 = 0.53;

fn to_s(ns: i64) -> f64 {
    (ns - TIME_EPOCH_NS) as f64 * 1e-9
}

fn to_ns(s: f64) -> i64 {
    TIME_EPOCH_NS + (s * 1e9).round() as i64
}

/// Errors of the fusion pipeline (configuration, crew actions).
#[derive(Debug, thiserror::Error)]
pub enum FusionError {
    /// A configuration value is unusable.
    #[error("config {field} = {value}: {reason}")]
    Config {
        /// The key.
        field: String,
        /// The offending value.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// The tracker refused its configuration or failed.
    #[error("tracker: {0}")]
    Tracking(#[from] TrackingError),
    /// The terrain grid refused its configuration.
    #[error("terrain: {0}")]
    Terrain(#[from] sarmap_terrain::TerrainError),
    /// A crew action names a victim that does not exist.
    #[error("no victim with id {id}")]
    UnknownVictim {
        /// The id.
        id: u64,
    },
    /// A crew action is malformed (empty author, note too long, ...).
    #[error("crew action on victim {id}: {reason}")]
    BadAction {
        /// The victim.
        id: u64,
        /// What is wrong.
        reason: String,
    },
}

/// Why a message was not accepted; `reason` is a stable label for counters (docs/fusion.md).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejection {
    /// Robot the message claimed to come from.
    pub robot: String,
    /// Stable reason label.
    pub reason: &'static str,
    /// Human-readable detail with the offending values.
    pub detail: String,
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} from {}: {}", self.reason, self.robot, self.detail)
    }
}

/// What an accepted message did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IngestOutcome {
    /// Message kind (`camera`, `pose`, `detections`, ...).
    pub kind: &'static str,
    /// Detections localized and passed to the tracker.
    pub localized: usize,
    /// Detections skipped (unknown class, low score, localization failure).
    pub skipped: usize,
}

/// Per-robot counters.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RobotCounters {
    /// Accepted messages per kind.
    pub accepted: BTreeMap<String, u64>,
    /// Rejected messages per reason label.
    pub rejected: BTreeMap<String, u64>,
    /// Detections of accepted frames not placed on the map, per reason label.
    #[serde(default)]
    pub dropped: BTreeMap<String, u64>,
}

/// The first detection of a robot dropped for a reason (the server logs each once).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DropNotice {
    /// Robot.
    pub robot: String,
    /// Stable reason label (docs/protocol.md lists them with what to change).
    pub reason: &'static str,
    /// The first case's values.
    pub detail: String,
}

/// Running counters, never reset.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Per robot (unknown robots appear under the id they claimed).
    pub robots: BTreeMap<String, RobotCounters>,
    /// Detections localized, per method label.
    pub localized: BTreeMap<String, u64>,
    /// Detections not localized or not tracked, per reason label.
    pub detections_skipped: BTreeMap<String, u64>,
    /// Localization failures per method attempted (`homography`, `ray_cast`, `pinhole`, ...).
    pub localization_failures: BTreeMap<String, u64>,
    /// Marker sightings turned into terrain samples.
    pub terrain_samples: u64,
}

impl Counters {
    /// Total rejected messages of a robot.
    pub fn rejected(&self, robot: &str) -> u64 {
        self.robots
            .get(robot)
            .map_or(0, |r| r.rejected.values().sum())
    }
    /// Total accepted messages of a robot.
    pub fn accepted(&self, robot: &str) -> u64 {
        self.robots
            .get(robot)
            .map_or(0, |r| r.accepted.values().sum())
    }
    /// Detections of one robot dropped for one reason.
    pub fn dropped_for(&self, robot: &str, reason: &str) -> u64 {
        self.robots
            .get(robot)
            .and_then(|r| r.dropped.get(reason))
            .copied()
            .unwrap_or(0)
    }
    /// Rejections of one robot for one reason.
    pub fn rejected_for(&self, robot: &str, reason: &str) -> u64 {
        self.robots
            .get(robot)
            .and_then(|r| r.rejected.get(reason))
            .copied()
            .unwrap_or(0)
    }
}

/// One accepted, localized detection (what the evaluation compares to truth).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Localized {
    /// Sequence number, increasing from 1 over the mission (the tracker's `meta`).
    pub seq: u64,
    /// Robot.
    pub robot: String,
    /// Camera.
    pub camera: String,
    /// Capture time.
    pub stamp_ns: i64,
    /// Frame number.
    pub frame: u64,
    /// Class.
    pub class: String,
    /// Detector score.
    pub score: f64,
    /// Method used.
    pub method: Method,
    /// Ground position, ENU metres (z = ground height used).
    pub position: [f64; 3],
    /// Row-major 2×2 covariance of (x, y), m².
    pub covariance_xy: [f64; 4],
    /// Reference point used (`bottom`, `centre`, `centre_raised`, `ankles`, `hips`).
    pub reference: String,
    /// Pose, for persons with keypoints.
    pub pose: Option<VictimPose>,
    /// Completed skeleton (raw pixels of this camera), for persons with keypoints.
    pub skeleton: Option<Vec<Option<SkeletonPoint>>>,
    /// Pinhole distance used (optical-axis depth, m), when fused.
    pub distance_m: Option<f64>,
}

/// What happened to the victim map during one [`Fusion::advance`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum FusionEvent {
    /// A track was confirmed and became a victim.
    VictimBorn {
        /// Victim id.
        id: u64,
        /// Capture time.
        stamp_ns: i64,
    },
    /// A victim took a measurement.
    VictimUpdated {
        /// Victim id.
        id: u64,
        /// Capture time.
        stamp_ns: i64,
        /// Robot that saw it.
        robot: String,
    },
    /// A newly confirmed track was a lost victim seen again: the victim is live again under its
    /// id (see `reacquire_radius_m`).
    VictimReacquired {
        /// Victim id.
        id: u64,
        /// Capture time of the confirming measurement.
        stamp_ns: i64,
        /// How long the victim had been unseen, s.
        unseen_s: f64,
    },
    /// A victim's track was deleted (kept on the map frozen when `keep_lost_victims`).
    VictimLost {
        /// Victim id.
        id: u64,
        /// Time of deletion.
        stamp_ns: i64,
        /// Why (`misses`, `coasted`, `numerical`).
        reason: String,
    },
}

/// What a crew member did to a victim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CrewAction {
    /// Victim id.
    pub victim: u64,
    /// When.
    pub stamp_ns: i64,
    /// Who (call sign).
    pub author: String,
    /// What.
    pub kind: CrewActionKind,
}

/// The crew's actions on a victim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CrewActionKind {
    /// A person checked: it is a victim.
    Confirm,
    /// Rescued.
    Rescued,
    /// Not a victim.
    FalseAlarm,
    /// Back to `detected`.
    Reopen,
    /// Set evacuation priority.
    SetPriority(Priority),
    /// Free-text note (replaces the previous one).
    Note(String),
}

/// Longest crew note accepted, bytes.
pub const MAX_NOTE_BYTES: usize = 2000;

#[derive(Debug, Clone)]
struct CameraEntry {
    model: PinholeCamera,
    homography: Option<Homography>,
    /// Camera → world recovered from the homography (static / hovering cameras).
    h_pose: Option<Isometry3<f64>>,
    cam_to_body: Isometry3<f64>,
    ground_z: f64,
    stamp_ns: i64,
    width: u32,
    height: u32,
}

#[derive(Debug, Clone)]
struct PoseSample {
    stamp_ns: i64,
    pose: Isometry3<f64>,
    cov: Option<[f64; 36]>,
    /// Ground height below the robot (pose z − measured height above ground), when measured.
    ground_below: Option<f64>,
}

#[derive(Debug, Clone, Default)]
struct FrameWindow {
    newest_stamp: i64,
    max_frame: u64,
    seen: BTreeSet<u64>,
}

#[derive(Debug, Clone)]
struct RobotEntry {
    kind: RobotKind,
    /// Detector noise (the robot's own, else the fleet default).
    noise: DetectionNoise,
    cameras: BTreeMap<String, CameraEntry>,
    poses: VecDeque<PoseSample>,
    last_pose: Option<RobotPose>,
    last_seen_ns: Option<i64>,
    /// Frame windows per (camera, stream): a detection frame and the marker sightings of one
    /// image carry the same frame number, so each stream is de-duplicated on its own.
    frames: BTreeMap<(String, String), FrameWindow>,
}

#[derive(Debug, Clone, Default)]
struct Crew {
    status: VictimStatus,
    priority: Option<Priority>,
    note: Option<String>,
}

#[derive(Debug, Clone)]
struct VictimEntry {
    class_key: String,
    track: TrackId,
    live: bool,
    crew: Crew,
    snapshot: Option<Victim>,
    /// What earlier tracks of this victim contributed (first seen, observations, robots,
    /// score), when it was reacquired.
    earlier: Option<Victim>,
    history: VecDeque<(i64, [f64; 3])>,
    last_meta: Option<u64>,
    pose: Option<VictimPose>,
    skeleton: Option<Vec<Option<SkeletonPoint>>>,
}

/// The fusion pipeline. See the crate docs.
pub struct Fusion {
    cfg: FusionConfig,
    enu: Option<EnuFrame>,
    classes: BTreeMap<String, ClassConfig>,
    robots: BTreeMap<String, RobotEntry>,
    trackers: BTreeMap<String, Tracker>,
    ids: BTreeMap<(String, TrackId), u64>,
    victims: BTreeMap<u64, VictimEntry>,
    next_id: u64,
    seq: u64,
    log: VecDeque<Localized>,
    counters: Counters,
    completer: RuleCompleter,
    grid: ElevationGrid,
    terrain_dirty: bool,
    /// Mission time of the last terrain refresh.
    terrain_refreshed_ns: Option<i64>,
    markers: BTreeMap<String, f64>,
    ranges: BTreeMap<(String, String), (f64, f64)>,
    newest_ns: i64,
    /// First drops per (robot, reason) not yet taken by [`Fusion::take_drop_notices`].
    drop_notices: Vec<DropNotice>,
}

fn cfg_err(field: &str, value: impl std::fmt::Display, reason: impl Into<String>) -> FusionError {
    FusionError::Config {
        field: field.into(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// The geometry crate's camera model of a protocol `CameraInfo` (intrinsics and distortion).
pub fn pinhole_from_camera_info(
    info: &CameraInfo,
) -> Result<PinholeCamera, sarmap_geometry::GeometryError> {
    let i = &info.intrinsics;
    let d = &info.distortion;
    PinholeCamera::new(
        info.width,
        info.height,
        Intrinsics {
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            skew: i.skew,
        },
        Distortion {
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            k3: d.k3,
        },
    )
}

fn camera_entry(info: &CameraInfo) -> Result<CameraEntry, String> {
    let model = pinhole_from_camera_info(info).map_err(|e| format!("camera model: {e}"))?;
    let cam_to_body = localize::isometry(
        info.camera_to_body.translation,
        info.camera_to_body.rotation,
    )
    .ok_or_else(|| {
        format!(
            "camera_to_body rotation {:?} is degenerate",
            info.camera_to_body.rotation
        )
    })?;
    let homography = match info.ground_homography {
        Some(rows) => {
            let m = nalgebra::Matrix3::from_row_slice(&rows.concat());
            // Calibration tools hand over any scale and sign (OpenCV: h33 = 1); the "in front
            // of the camera" test needs the physical one.
            Some(
                Homography::pixel_to_ground_oriented(m)
                    .map_err(|e| format!("ground_homography: {e}"))?,
            )
        }
        None => None,
    };
    let h_pose = homography
        .as_ref()
        .and_then(|h| localize::camera_from_homography(h, &model.intrinsics, info.ground_z_m));
    Ok(CameraEntry {
        model,
        homography,
        h_pose,
        cam_to_body,
        ground_z: info.ground_z_m,
        stamp_ns: info.stamp_ns,
        width: info.width,
        height: info.height,
    })
}

fn skeleton_points(s: &Skeleton) -> Vec<Option<SkeletonPoint>> {
    sarmap_pose::Joint::ALL
        .iter()
        .map(|j| {
            s.get(*j).map(|k| SkeletonPoint {
                x: k.x,
                y: k.y,
                observed: s.is_observed(*j),
                confidence: match s.status(*j) {
                    sarmap_pose::PointStatus::Completed { confidence } => confidence,
                    _ => k.conf,
                },
            })
        })
        .collect()
}

fn pose_class(c: sarmap_pose::PoseClass) -> sarmap_protocol::PoseClass {
    match c {
        sarmap_pose::PoseClass::Standing => sarmap_protocol::PoseClass::Standing,
        sarmap_pose::PoseClass::Sitting => sarmap_protocol::PoseClass::Sitting,
        sarmap_pose::PoseClass::Lying => sarmap_protocol::PoseClass::Lying,
        sarmap_pose::PoseClass::Unknown => sarmap_protocol::PoseClass::Unknown,
    }
}

/// Reference pixel of a detection and its height above the ground.
struct Reference {
    px: Point2<f64>,
    /// The point is the lowest silhouette point of a sphere of this radius resting on the floor
    /// (0: not a silhouette point), seen by a low, level camera: its ray grazes the sphere and
    /// meets the floor `r (1 − cos α) / sin α` short of the contact point (α its depression).
    tangent_sphere_r: f64,
    raised_m: f64,
    /// One-sigma uncertainty of `raised_m`, m.
    raised_sigma_m: f64,
    label: &'static str,
}

/// Person analysis: completed skeleton, pose, reference point.
struct PersonInfo {
    skeleton: Skeleton,
    estimate: sarmap_pose::PoseEstimate,
}

impl Fusion {
    /// Builds the pipeline; checks every configuration value.
    pub fn new(cfg: FusionConfig) -> Result<Self, FusionError> {
        cfg.tracker.validate()?;
        for (field, v, min) in [
            ("pixel_sigma", cfg.pixel_sigma, 0.0),
            ("box_sigma_rel", cfg.box_sigma_rel, 0.0),
            ("pose_history_s", cfg.pose_history_s, 0.0),
            (
                "max_pose_extrapolation_s",
                cfg.max_pose_extrapolation_s,
                0.0,
            ),
            ("late_horizon_s", cfg.late_horizon_s, 0.0),
            ("max_future_s", cfg.max_future_s, 0.0),
            ("min_position_sigma_m", cfg.min_position_sigma_m, 0.0),
            ("terrain_refresh_s", cfg.terrain_refresh_s, 0.0),
            ("reacquire_radius_m", cfg.reacquire_radius_m, 0.0),
            ("reacquire_speed_mps", cfg.reacquire_speed_mps, 0.0),
            ("reacquire_max_m", cfg.reacquire_max_m, 0.0),
        ] {
            if !(v.is_finite() && v >= min) {
                return Err(cfg_err(field, v, "must be finite and >= 0"));
            }
        }
        if !(cfg.min_score.is_finite() && (0.0..=1.0).contains(&cfg.min_score)) {
            return Err(cfg_err("min_score", cfg.min_score, "must be in [0, 1]"));
        }
        if !cfg.ground_z.is_finite() {
            return Err(cfg_err("ground_z", cfg.ground_z, "must be finite"));
        }
        if cfg.pixel_sigma + cfg.box_sigma_rel <= 0.0 && cfg.min_position_sigma_m <= 0.0 {
            return Err(cfg_err(
                "pixel_sigma",
                cfg.pixel_sigma,
                "all noise terms zero: covariances would be singular",
            ));
        }
        let enu = match cfg.origin {
            Some(o) => Some(
                EnuFrame::try_new(
                    Geodetic::new(o.lat_deg, o.lon_deg, o.alt_m)
                        .map_err(|e| cfg_err("origin", format!("{o:?}"), e.to_string()))?,
                )
                .map_err(|e| cfg_err("origin", format!("{o:?}"), e.to_string()))?,
            ),
            None => None,
        };
        let mut classes = BTreeMap::new();
        for c in &cfg.classes {
            if c.name.is_empty() {
                return Err(cfg_err("classes.name", "\"\"", "must not be empty"));
            }
            if !(c.size_m.is_finite() && c.size_m > 0.0) {
                return Err(cfg_err(
                    &format!("classes[{}].size_m", c.name),
                    c.size_m,
                    "must be > 0",
                ));
            }
            if !(c.size_sigma_rel.is_finite() && c.size_sigma_rel >= 0.0) {
                return Err(cfg_err(
                    &format!("classes[{}].size_sigma_rel", c.name),
                    c.size_sigma_rel,
                    "must be >= 0",
                ));
            }
            if let ReferenceHeight::CentreAboveGround(r) = c.reference_height
                && !(r.is_finite() && r >= 0.0)
            {
                return Err(cfg_err(
                    &format!("classes[{}].reference_height", c.name),
                    r,
                    "height must be >= 0",
                ));
            }
            if classes.insert(c.name.clone(), c.clone()).is_some() {
                return Err(cfg_err("classes.name", &c.name, "listed twice"));
            }
        }
        let mut robots = BTreeMap::new();
        for r in &cfg.robots {
            if r.id.is_empty() {
                return Err(cfg_err("robots.id", "\"\"", "must not be empty"));
            }
            let noise = r.noise.unwrap_or(DetectionNoise {
                pixel_sigma: cfg.pixel_sigma,
                box_sigma_rel: cfg.box_sigma_rel,
            });
            for (what, v) in [
                ("pixel_sigma", noise.pixel_sigma),
                ("box_sigma_rel", noise.box_sigma_rel),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(cfg_err(
                        &format!("robots[{}].noise.{what}", r.id),
                        v,
                        "must be finite and >= 0",
                    ));
                }
            }
            let mut entry = RobotEntry::new(r.kind, noise);
            for c in &r.cameras {
                c.validate().map_err(|e| {
                    cfg_err(
                        &format!("robots[{}].cameras", r.id),
                        &c.camera,
                        e.to_string(),
                    )
                })?;
                let ce = camera_entry(c)
                    .map_err(|e| cfg_err(&format!("robots[{}].cameras", r.id), &c.camera, e))?;
                entry.cameras.insert(c.camera.clone(), ce);
            }
            if robots.insert(r.id.clone(), entry).is_some() {
                return Err(cfg_err("robots.id", &r.id, "listed twice"));
            }
        }
        let g = cfg.terrain_grid;
        let mut gc = GridConfig::new(g.origin_x, g.origin_y, g.cell_m, g.rows, g.cols);
        gc.prior_z = cfg.ground_z;
        let grid = ElevationGrid::new(gc)?;
        Ok(Self {
            enu,
            classes,
            robots,
            trackers: BTreeMap::new(),
            ids: BTreeMap::new(),
            victims: BTreeMap::new(),
            next_id: 1,
            seq: 0,
            log: VecDeque::new(),
            drop_notices: Vec::new(),
            counters: Counters::default(),
            completer: RuleCompleter::new(RuleTable::affine(), "affine rules"),
            grid,
            terrain_dirty: false,
            terrain_refreshed_ns: None,
            markers: BTreeMap::new(),
            ranges: BTreeMap::new(),
            newest_ns: i64::MIN,
            cfg,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &FusionConfig {
        &self.cfg
    }

    fn reject(&mut self, robot: &str, reason: &'static str, detail: String) -> Rejection {
        let rc = self.counters.robots.entry(robot.to_owned()).or_default();
        *rc.rejected.entry(reason.to_owned()).or_insert(0) += 1;
        Rejection {
            robot: robot.to_owned(),
            reason,
            detail,
        }
    }

    /// Counts a dropped detection by robot and reason; the first of each pair is kept as a
    /// notice for the operator's log (the detail is built only then: this runs per detection).
    fn skip(&mut self, robot: &str, reason: &'static str, detail: impl FnOnce() -> String) {
        *self
            .counters
            .detections_skipped
            .entry(reason.to_owned())
            .or_insert(0) += 1;
        let rc = self.counters.robots.entry(robot.to_owned()).or_default();
        let n = rc.dropped.entry(reason.to_owned()).or_insert(0);
        *n += 1;
        if *n == 1 {
            self.drop_notices.push(DropNotice {
                robot: robot.to_owned(),
                reason,
                detail: detail(),
            });
        }
    }

    /// Takes the notices of first drops since the last call (robot, reason, first case).
    pub fn take_drop_notices(&mut self) -> Vec<DropNotice> {
        std::mem::take(&mut self.drop_notices)
    }

    fn fail(&mut self, method: &str) {
        *self
            .counters
            .localization_failures
            .entry(method.to_owned())
            .or_insert(0) += 1;
    }

    /// Ingests one robot message received at `recv_ns` (base-station clock; recordings carry it).
    /// Accepted detections are localized and queued in the tracker; call [`Fusion::advance`] to
    /// release them.
    pub fn ingest(&mut self, msg: &Message, recv_ns: i64) -> Result<IngestOutcome, Rejection> {
        let robot = msg.robot().to_owned();
        if let Err(e) = msg.validate() {
            return Err(self.reject(&robot, e.reason_label(), e.to_string()));
        }
        if !self.robots.contains_key(&robot) {
            if !self.cfg.accept_unknown_robots {
                return Err(self.reject(
                    &robot,
                    "unknown_robot",
                    format!("robot {robot:?} is not in the configuration"),
                ));
            }
            self.robots.insert(
                robot.clone(),
                RobotEntry::new(
                    self.cfg.unknown_robot_kind,
                    DetectionNoise {
                        pixel_sigma: self.cfg.pixel_sigma,
                        box_sigma_rel: self.cfg.box_sigma_rel,
                    },
                ),
            );
        }
        let stamp = msg.stamp_ns();
        let ahead_s = (stamp as f64 - recv_ns as f64) * 1e-9;
        if ahead_s > self.cfg.max_future_s {
            return Err(self.reject(
                &robot,
                "future_stamp",
                format!("stamp {stamp} ns is {ahead_s:.3} s after receive time {recv_ns} ns (limit {} s)", self.cfg.max_future_s),
            ));
        }
        let out = match msg {
            Message::Camera(c) => self.ingest_camera(c),
            Message::Pose(p) => self.ingest_pose(p),
            Message::Detections(f) => self.ingest_detections(f),
            Message::MarkerDrop(d) => {
                self.markers.insert(d.marker.clone(), d.diameter_m);
                Ok(IngestOutcome {
                    kind: "marker_drop",
                    ..Default::default()
                })
            }
            Message::MarkerRange(r) => {
                self.ranges.insert(
                    (r.marker.clone(), r.target_robot.clone()),
                    (r.range_m, r.sigma_m),
                );
                Ok(IngestOutcome {
                    kind: "marker_range",
                    ..Default::default()
                })
            }
            Message::MarkerSighting(s) => self.ingest_sighting(s),
        };
        match out {
            Ok(o) => {
                let rc = self.counters.robots.entry(robot.clone()).or_default();
                *rc.accepted.entry(o.kind.to_owned()).or_insert(0) += 1;
                if let Some(r) = self.robots.get_mut(&robot) {
                    r.last_seen_ns = Some(r.last_seen_ns.map_or(stamp, |l| l.max(stamp)));
                }
                self.newest_ns = self.newest_ns.max(stamp);
                Ok(o)
            }
            Err((reason, detail)) => Err(self.reject(&robot, reason, detail)),
        }
    }

    fn ingest_camera(&mut self, c: &CameraInfo) -> Result<IngestOutcome, (&'static str, String)> {
        let entry = camera_entry(c).map_err(|e| ("bad_camera_model", e))?;
        let robot = self
            .robots
            .get_mut(&c.robot)
            .ok_or(("unknown_robot", c.robot.clone()))?;
        if let Some(old) = robot.cameras.get(&c.camera)
            && old.stamp_ns > c.stamp_ns
        {
            return Err((
                "stale_camera_model",
                format!(
                    "model stamped {} is older than the current {}",
                    c.stamp_ns, old.stamp_ns
                ),
            ));
        }
        robot.cameras.insert(c.camera.clone(), entry);
        Ok(IngestOutcome {
            kind: "camera",
            ..Default::default()
        })
    }

    fn ingest_pose(&mut self, p: &RobotPose) -> Result<IngestOutcome, (&'static str, String)> {
        let pos = match (p.position_enu, p.geodetic, &self.enu) {
            (Some(e), _, _) => e,
            (None, Some(g), Some(frame)) => {
                let v = frame.to_enu(&Geodetic {
                    lat_deg: g.lat_deg,
                    lon_deg: g.lon_deg,
                    alt_m: g.alt_m,
                });
                [v.x, v.y, v.z]
            }
            (None, Some(_), None) => {
                return Err((
                    "no_origin",
                    "geodetic-only pose but the mission has no WGS84 origin".into(),
                ));
            }
            (None, None, _) => {
                return Err((
                    "no_position",
                    "pose carries neither position_enu nor geodetic".into(),
                ));
            }
        };
        let iso = localize::isometry(pos, p.orientation)
            .ok_or(("bad_orientation", format!("{:?}", p.orientation)))?;
        let cov = match &p.covariance {
            Some(c) if c.len() == 36 => {
                let mut a = [0.0; 36];
                a.copy_from_slice(c);
                Some(a)
            }
            Some(c) => {
                return Err((
                    "bad_covariance",
                    format!("covariance has {} entries, expected 36", c.len()),
                ));
            }
            None => None,
        };
        let keep_ns = (self.cfg.pose_history_s * 1e9) as i64;
        let robot = self
            .robots
            .get_mut(&p.robot)
            .ok_or(("unknown_robot", p.robot.clone()))?;
        if let Some(last) = robot.poses.back()
            && p.stamp_ns < last.stamp_ns - keep_ns
        {
            return Err((
                "late_pose",
                format!(
                    "pose at {} older than the history window ending {}",
                    p.stamp_ns, last.stamp_ns
                ),
            ));
        }
        let idx = robot.poses.partition_point(|s| s.stamp_ns < p.stamp_ns);
        if robot
            .poses
            .get(idx)
            .is_some_and(|s| s.stamp_ns == p.stamp_ns)
        {
            return Err((
                "duplicate_pose",
                format!("a pose at {} was already received", p.stamp_ns),
            ));
        }
        robot.poses.insert(
            idx,
            PoseSample {
                stamp_ns: p.stamp_ns,
                pose: iso,
                cov,
                ground_below: p.height_agl_m.map(|h| iso.translation.z - h),
            },
        );
        let newest = robot.poses.back().map_or(p.stamp_ns, |s| s.stamp_ns);
        while robot
            .poses
            .front()
            .is_some_and(|s| s.stamp_ns < newest - keep_ns)
            && robot.poses.len() > 2
        {
            robot.poses.pop_front();
        }
        if robot
            .last_pose
            .as_ref()
            .is_none_or(|l| l.stamp_ns <= p.stamp_ns)
        {
            let mut lp = p.clone();
            lp.position_enu = Some(pos);
            robot.last_pose = Some(lp);
        }
        Ok(IngestOutcome {
            kind: "pose",
            ..Default::default()
        })
    }

    /// Duplicate, late and restart rules for one frame of `stream` (a message kind, or one
    /// marker's sightings) of a camera.
    fn check_frame(
        &mut self,
        robot: &str,
        camera: &str,
        stream: &str,
        frame: u64,
        stamp: i64,
    ) -> Result<(), (&'static str, String)> {
        let late_ns = (self.cfg.late_horizon_s * 1e9) as i64;
        let Some(r) = self.robots.get_mut(robot) else {
            return Err(("unknown_robot", robot.to_owned()));
        };
        let w = r
            .frames
            .entry((camera.to_owned(), stream.to_owned()))
            .or_default();
        if w.seen.is_empty() {
            w.newest_stamp = stamp;
            w.max_frame = frame;
            w.seen.insert(frame);
            return Ok(());
        }
        if frame <= w.max_frame && stamp > w.newest_stamp {
            // Frame numbers went back (or repeated) while time went forward: the camera or its
            // agent restarted and counts from 0 again. This must come before the duplicate
            // check, or every frame of a restarted agent (or of the built-in demo after a server
            // restart on the same record) is refused until its count passes the old one.
            w.seen.clear();
            w.max_frame = frame;
        }
        if w.seen.contains(&frame) {
            return Err((
                "duplicate_frame",
                format!("{stream} of frame {frame} of camera {camera} already received"),
            ));
        }
        if stamp < w.newest_stamp - late_ns {
            return Err((
                "late_frame",
                format!(
                    "frame {frame} stamped {stamp} is {:.3} s older than the newest",
                    (w.newest_stamp - stamp) as f64 * 1e-9
                ),
            ));
        }
        if frame > w.max_frame && stamp < w.newest_stamp - late_ns {
            return Err((
                "frame_out_of_order",
                format!(
                    "frame {frame} newer than {} but stamped earlier",
                    w.max_frame
                ),
            ));
        }
        w.seen.insert(frame);
        w.max_frame = w.max_frame.max(frame);
        w.newest_stamp = w.newest_stamp.max(stamp);
        while w.seen.len() > 512 {
            w.seen.pop_first();
        }
        Ok(())
    }

    fn ingest_detections(
        &mut self,
        f: &DetectionFrame,
    ) -> Result<IngestOutcome, (&'static str, String)> {
        let robot = self
            .robots
            .get(&f.robot)
            .ok_or(("unknown_robot", f.robot.clone()))?;
        let Some(cam) = robot.cameras.get(&f.camera).cloned() else {
            return Err((
                "no_camera_model",
                format!("no camera model yet for {}/{}", f.robot, f.camera),
            ));
        };
        if cam.width != f.image_width || cam.height != f.image_height {
            return Err((
                "image_size_mismatch",
                format!(
                    "frame is {}x{}, camera model {}x{}",
                    f.image_width, f.image_height, cam.width, cam.height
                ),
            ));
        }
        let kind = robot.kind;
        self.check_frame(&f.robot, &f.camera, "detections", f.frame, f.stamp_ns)?;
        let body = self.pose_at(&f.robot, f.stamp_ns);
        let mut out = IngestOutcome {
            kind: "detections",
            ..Default::default()
        };
        for d in &f.detections {
            let Some(class) = self.classes.get(&d.class).cloned() else {
                self.skip(&f.robot, "unknown_class", || {
                    format!("class {:?} is not in [[fusion.classes]]", d.class)
                });
                out.skipped += 1;
                continue;
            };
            if d.score < self.cfg.min_score {
                let min = self.cfg.min_score;
                self.skip(&f.robot, "low_score", || {
                    format!(
                        "score {} of {:?} is below min_score {min}",
                        d.score, d.class
                    )
                });
                out.skipped += 1;
                continue;
            }
            match self.localize(f, d, &class, &cam, kind, body.as_ref()) {
                Ok(loc) => {
                    let m = sarmap_tracking::Measurement {
                        t: to_s(loc.stamp_ns),
                        source: f.robot.as_str().into(),
                        position: Vector2::new(loc.position[0], loc.position[1]),
                        covariance: Matrix2::from_row_slice(&loc.covariance_xy),
                        class: loc.class.clone(),
                        score: loc.score as f32,
                        meta: Some(loc.seq),
                    };
                    let tracker = match self.trackers.get_mut(&class.name) {
                        Some(t) => t,
                        None => {
                            let t = Tracker::new(self.cfg.tracker.clone())
                                .map_err(|e| ("tracker", e.to_string()))?;
                            self.trackers.entry(class.name.clone()).or_insert(t)
                        }
                    };
                    match tracker.push(m) {
                        Ok(()) => {
                            *self
                                .counters
                                .localized
                                .entry(loc.method.as_str().to_owned())
                                .or_insert(0) += 1;
                            self.log.push_back(loc);
                            while self.log.len() > self.cfg.localization_log.max(1) {
                                self.log.pop_front();
                            }
                            out.localized += 1;
                        }
                        Err(e) => {
                            let reason = match e {
                                TrackingError::Late { .. } => "tracker_late",
                                TrackingError::Duplicate { .. } => "tracker_duplicate",
                                TrackingError::BufferFull { .. } => "tracker_buffer_full",
                                _ => "tracker_invalid",
                            };
                            self.skip(&f.robot, reason, || e.to_string());
                            out.skipped += 1;
                        }
                    }
                }
                Err((reason, detail)) => {
                    self.skip(&f.robot, reason, || {
                        format!("{} in frame {} of {}: {detail}", d.class, f.frame, f.camera)
                    });
                    out.skipped += 1;
                }
            }
        }
        // The frame is complete, whatever it held: no tracker needs to wait for this robot
        // before its stamp any more (this is what lets the reordering release early).
        let source = sarmap_tracking::SourceId::from(f.robot.as_str());
        let t = to_s(f.stamp_ns);
        for tr in self.trackers.values_mut() {
            tr.note_source(&source, t);
        }
        Ok(out)
    }

    /// Robot body pose at `stamp_ns`: interpolated between samples (linear position, slerp
    /// rotation, nearest covariance), held up to `max_pose_extrapolation_s` beyond the ends.
    /// Ground height below the robot from its pose sample nearest to `stamp_ns` (within the
    /// extrapolation limit) that measured its height above ground (rangefinder, known-size
    /// altitude): a drone without a terrain map knows the ground under it better than the
    /// configured flat `ground_z` does.
    fn ground_below(&self, robot: &str, stamp_ns: i64) -> Option<f64> {
        let poses = &self.robots.get(robot)?.poses;
        let max_ns = (self.cfg.max_pose_extrapolation_s * 1e9) as i64;
        let i = poses.partition_point(|s| s.stamp_ns <= stamp_ns);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| poses.get(j))
            .filter(|s| (s.stamp_ns - stamp_ns).abs() <= max_ns)
            .min_by_key(|s| (s.stamp_ns - stamp_ns).abs())
            .and_then(|s| s.ground_below)
    }

    fn pose_at(&self, robot: &str, stamp_ns: i64) -> Option<(Isometry3<f64>, Option<[f64; 36]>)> {
        let poses = &self.robots.get(robot)?.poses;
        let max_ns = (self.cfg.max_pose_extrapolation_s * 1e9) as i64;
        let first = poses.front()?;
        let last = poses.back()?;
        if stamp_ns <= first.stamp_ns {
            return (first.stamp_ns - stamp_ns <= max_ns).then_some((first.pose, first.cov));
        }
        if stamp_ns >= last.stamp_ns {
            return (stamp_ns - last.stamp_ns <= max_ns).then_some((last.pose, last.cov));
        }
        let i = poses.partition_point(|s| s.stamp_ns <= stamp_ns);
        let (a, b) = (&poses[i - 1], &poses[i]);
        let span = (b.stamp_ns - a.stamp_ns) as f64;
        let u = (stamp_ns - a.stamp_ns) as f64 / span;
        let t = a
            .pose
            .translation
            .vector
            .lerp(&b.pose.translation.vector, u);
        let r = a
            .pose
            .rotation
            .try_slerp(&b.pose.rotation, u, 1e-9)
            .unwrap_or(if u < 0.5 {
                a.pose.rotation
            } else {
                b.pose.rotation
            });
        let cov = if u < 0.5 { a.cov } else { b.cov };
        Some((Isometry3::from_parts(t.into(), r), cov))
    }

    fn person(&self, d: &Detection) -> Option<PersonInfo> {
        let kps = d.keypoints.as_ref()?;
        if kps.len() != sarmap_protocol::COCO_KEYPOINTS {
            return None;
        }
        let mut arr = [[f64::NAN, f64::NAN, 0.0]; sarmap_pose::NUM_JOINTS];
        for (a, k) in arr.iter_mut().zip(kps) {
            if let Some(k) = k {
                *a = [k.0, k.1, k.2];
            }
        }
        let s = Skeleton::from_detections(&arr, self.cfg.keypoint_min_conf);
        if s.observed_count() < 3 {
            return None;
        }
        let skeleton = self.completer.complete(&s);
        let b = d.bbox;
        let estimate =
            sarmap_pose::classify(&skeleton, Some([b.x_min, b.y_min, b.width(), b.height()]));
        Some(PersonInfo { skeleton, estimate })
    }

    fn reference(
        &self,
        d: &Detection,
        class: &ClassConfig,
        person: Option<&PersonInfo>,
    ) -> Reference {
        let b = d.bbox;
        let (cx, cy) = b.center();
        let (bx, by) = b.bottom_center();
        match class.reference_height {
            ReferenceHeight::Feet => Reference {
                px: Point2::new(bx, by),
                tangent_sphere_r: 0.0,
                raised_m: 0.0,
                raised_sigma_m: 0.0,
                label: "bottom",
            },
            ReferenceHeight::Centre => Reference {
                px: Point2::new(cx, cy),
                tangent_sphere_r: 0.0,
                raised_m: 0.0,
                raised_sigma_m: 0.0,
                label: "centre",
            },
            ReferenceHeight::CentreAboveGround(r) => match self.cfg.raised_point {
                RaisedPoint::CentreCorrected => Reference {
                    px: Point2::new(cx, cy),
                    tangent_sphere_r: 0.0,
                    raised_m: r,
                    raised_sigma_m: 0.0,
                    label: "centre_raised",
                },
                RaisedPoint::CentreUncorrected => Reference {
                    px: Point2::new(cx, cy),
                    tangent_sphere_r: 0.0,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "centre",
                },
                RaisedPoint::Bottom => Reference {
                    px: Point2::new(bx, by),
                    tangent_sphere_r: 0.0,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "bottom",
                },
            },
            ReferenceHeight::Person => {
                use sarmap_pose::Joint;
                let lying =
                    person.is_some_and(|p| p.estimate.class == sarmap_pose::PoseClass::Lying);
                if lying {
                    if let Some((x, y)) =
                        person.and_then(|p| p.skeleton.midpoint(Joint::LeftHip, Joint::RightHip))
                    {
                        return Reference {
                            px: Point2::new(x, y),
                            tangent_sphere_r: 0.0,
                            raised_m: LYING_CENTRE_HEIGHT_M,
                            raised_sigma_m: 0.03,
                            label: "hips",
                        };
                    }
                    return Reference {
                        px: Point2::new(cx, cy),
                        tangent_sphere_r: 0.0,
                        raised_m: LYING_CENTRE_HEIGHT_M,
                        raised_sigma_m: 0.03,
                        label: "centre_raised",
                    };
                }
                let height = self.cfg.body_sizes.height_m;
                if let Some(p) = person {
                    let obs = |j: Joint| {
                        p.skeleton
                            .is_observed(j)
                            .then(|| p.skeleton.get(j))
                            .flatten()
                            .map(|k| (k.x, k.y))
                    };
                    let ankles = match (obs(Joint::LeftAnkle), obs(Joint::RightAnkle)) {
                        (Some(a), Some(b)) => Some(((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0)),
                        (a, b) => a.or(b),
                    };
                    if let Some((x, y)) = ankles {
                        return Reference {
                            px: Point2::new(x, y),
                            tangent_sphere_r: 0.0,
                            raised_m: ANKLE_HEIGHT_FRACTION * height,
                            raised_sigma_m: 0.01,
                            label: "ankles",
                        };
                    }
                    // Legs hidden: completed ankles (and the box bottom) are guesses; the hip
                    // joints sit at a known fraction of stature above the feet.
                    if let (Some(a), Some(b)) = (obs(Joint::LeftHip), obs(Joint::RightHip))
                        && p.estimate.class == sarmap_pose::PoseClass::Standing
                    {
                        return Reference {
                            px: Point2::new((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0),
                            tangent_sphere_r: 0.0,
                            raised_m: HIP_HEIGHT_FRACTION * height,
                            raised_sigma_m: HIP_HEIGHT_FRACTION
                                * height
                                * self.cfg.body_sizes.height_rel_sigma,
                            label: "hips_raised",
                        };
                    }
                }
                Reference {
                    px: Point2::new(bx, by),
                    tangent_sphere_r: 0.0,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "bottom",
                }
            }
        }
    }

    /// Pinhole depth (optical axis) of a detection and its sigma, from the class size or the
    /// person's body proportions.
    fn pinhole_depth(
        &self,
        d: &Detection,
        class: &ClassConfig,
        cam: &PinholeCamera,
        person: Option<&PersonInfo>,
        noise: &DetectionNoise,
    ) -> Option<(f64, f64, Point2<f64>)> {
        let b = d.bbox;
        let (cx, cy) = b.center();
        if class.reference_height == ReferenceHeight::Person {
            let p = person?;
            use sarmap_pose::Joint;
            // Completed legs are guesses (a body cut by rubble completes to short legs): with no
            // ankle observed, measure on observed points only, and fall back to the torso
            // measures the pose crate uses for sitting persons (shoulder width / upper arm).
            let legs_seen = p.skeleton.is_observed(Joint::LeftAnkle)
                || p.skeleton.is_observed(Joint::RightAnkle);
            // The pose crate wants ideal pixels.
            let mut ideal = Skeleton::empty();
            for j in Joint::ALL {
                if let Some(k) = p.skeleton.get(j) {
                    let u = cam.undistort_pixel(&Point2::new(k.x, k.y)).ok()?;
                    let kp = sarmap_pose::Keypoint::new(u.x, u.y, k.conf);
                    if p.skeleton.is_observed(j) {
                        ideal.set_observed(j, kp).ok()?;
                    } else if legs_seen {
                        ideal.set_completed(j, u.x, u.y, k.conf).ok()?;
                    }
                }
            }
            let sizes = &self.cfg.body_sizes;
            let est =
                sarmap_pose::distance(&ideal, &p.estimate, cam.focal_px(), sizes).or_else(|_| {
                    let torso = sarmap_pose::PoseEstimate {
                        class: sarmap_pose::PoseClass::Sitting,
                        ..p.estimate
                    };
                    sarmap_pose::distance(&ideal, &torso, cam.focal_px(), sizes)
                });
            let est = est.ok()?;
            let centre = p
                .skeleton
                .midpoint(sarmap_pose::Joint::LeftHip, sarmap_pose::Joint::RightHip)
                .map_or(Point2::new(cx, cy), |(x, y)| Point2::new(x, y));
            return Some((est.distance_m, est.sigma_m, centre));
        }
        if class.shape == ObjectShape::Sphere {
            let sides = [
                (Point2::new(b.x_min, cy), Point2::new(b.x_max, cy)),
                (Point2::new(cx, b.y_min), Point2::new(cx, b.y_max)),
            ];
            let (range, theta) = localize::sphere_range(cam, class.size_m, sides)?;
            let ray = cam.pixel_to_ray(&Point2::new(cx, cy)).ok()?;
            // Mean of two sides, each with its own box noise.
            let side_px = theta * cam.focal_px();
            let sigma_px = noise.pixel_sigma.hypot(noise.box_sigma_rel * side_px);
            let rel = class.size_sigma_rel.hypot(sigma_px / side_px);
            let depth = range * ray.z;
            return Some((depth, depth * rel, Point2::new(cx, cy)));
        }
        // Object: the larger box side in ideal pixels (undistort the side midpoints).
        let u = |x: f64, y: f64| cam.undistort_pixel(&Point2::new(x, y)).ok();
        let (l, r, t, bt) = (
            u(b.x_min, cy)?,
            u(b.x_max, cy)?,
            u(cx, b.y_min)?,
            u(cx, b.y_max)?,
        );
        let size = (r - l).norm().max((bt - t).norm());
        let depth = sarmap_geometry::pinhole_distance(class.size_m, cam.focal_px(), size).ok()?;
        let sigma_px =
            noise.pixel_sigma.hypot(noise.box_sigma_rel * size) * std::f64::consts::SQRT_2;
        let rel = class.size_sigma_rel.hypot(sigma_px / size);
        Some((depth, depth * rel, Point2::new(cx, cy)))
    }

    /// Homography estimate of the reference point; a raised point needs the camera centre.
    fn by_homography(
        &mut self,
        h: &Homography,
        cam: &CameraEntry,
        cam_to_world: Option<&Isometry3<f64>>,
        reference: &Reference,
        sigma_px: f64,
    ) -> Result<Estimate2, localize::Refusal> {
        if reference.raised_m > 0.0 {
            if let Some(c) = cam_to_world {
                return localize::by_homography_raised(
                    h,
                    &reference.px,
                    sigma_px,
                    &Point3::from(c.translation.vector),
                    &(c.rotation * nalgebra::Vector3::z()),
                    cam.ground_z,
                    reference.raised_m,
                    reference.raised_sigma_m,
                );
            }
            // No camera centre: the floor point, biased outward by r·d/h, is all there is.
            self.fail("raised_point_correction");
        }
        let mut e = localize::by_homography(h, &reference.px, sigma_px)?;
        if reference.tangent_sphere_r > 0.0
            && let Some(c) = cam_to_world
        {
            let foot = nalgebra::Vector2::new(c.translation.vector.x, c.translation.vector.y);
            let off = e.p - foot;
            let d = off.norm();
            let hc = c.translation.vector.z - cam.ground_z;
            if d > 1e-6 && hc > 0.0 {
                let alpha = hc.atan2(d);
                e.p += off / d * (reference.tangent_sphere_r * (1.0 - alpha.cos()) / alpha.sin());
            }
        }
        Ok(e)
    }

    /// Ray-cast estimate over the terrain map (flat prior elsewhere), and the ground height used.
    fn by_ray_cast(
        &self,
        f: &DetectionFrame,
        cam: &CameraEntry,
        pose: &Isometry3<f64>,
        cov: Option<&[f64; 36]>,
        reference: &Reference,
        sigma_px: f64,
    ) -> Result<(Estimate2, f64), localize::Refusal> {
        // Flat ground at the configured height, or at the ground the robot measured below it.
        let prior = self
            .ground_below(&f.robot, f.stamp_ns)
            .unwrap_or(self.grid.config().prior_z);
        // March the ray over the terrain map (where it has data; the flat prior elsewhere).
        // A point r above the ground meets terrain + r: march from an origin lowered by r.
        let mut z = prior;
        let mut zsig: f64 = 0.0;
        if self.counters.terrain_samples > 0 {
            let c2w = pose * cam.cam_to_body;
            if let Ok(ray) = cam.model.pixel_to_ray(&reference.px) {
                let dir = nalgebra::Unit::new_normalize(c2w.rotation * ray.into_inner());
                let origin = Point3::from(
                    c2w.translation.vector - nalgebra::Vector3::z() * reference.raised_m,
                );
                if let Ok(Some((_, hs))) = self.grid.intersect_ray(&origin, &dir, MAX_RAY_RANGE_M)
                    && hs.source == sarmap_terrain::HeightSource::Map
                {
                    z = hs.z;
                    zsig = hs.sigma;
                }
            }
        }
        localize::by_ray_cast(
            &cam.model,
            pose,
            &cam.cam_to_body,
            cov,
            &reference.px,
            sigma_px,
            z + reference.raised_m,
            zsig.hypot(reference.raised_sigma_m),
        )
        .map(|e| (e, z))
        .ok_or_else(|| {
            (
                "ray_misses_ground",
                format!(
                    "the ray through ({:.1}, {:.1}) meets no ground {:.2} m up ahead of the camera",
                    reference.px.x,
                    reference.px.y,
                    z + reference.raised_m
                ),
            )
        })
    }

    /// Places one detection on the ground: a geometric estimate (calibrated homography, or a ray
    /// cast from the robot pose) and, for robots that range by size, the pinhole range along the
    /// bearing, fused by information. Either alone is enough: a low camera whose reference
    /// plane is edge-on keeps the range estimate, a detection whose size is unusable keeps the
    /// geometric one. The refusal names why neither worked.
    fn localize(
        &mut self,
        f: &DetectionFrame,
        d: &Detection,
        class: &ClassConfig,
        cam: &CameraEntry,
        kind: RobotKind,
        body: Option<&(Isometry3<f64>, Option<[f64; 36]>)>,
    ) -> Result<Localized, localize::Refusal> {
        let person = if class.reference_height == ReferenceHeight::Person {
            self.person(d)
        } else {
            None
        };
        let mut reference = self.reference(d, class, person.as_ref());
        let b = d.bbox;
        let noise = self.robots.get(&f.robot).map_or(
            DetectionNoise {
                pixel_sigma: self.cfg.pixel_sigma,
                box_sigma_rel: self.cfg.box_sigma_rel,
            },
            |r| r.noise,
        );
        let sigma_px = noise
            .pixel_sigma
            .hypot(noise.box_sigma_rel * (b.width() * b.height()).sqrt());
        // Camera pose: the robot's pose when known, else the homography's own.
        let cam_to_world = body.map(|(p, _)| p * cam.cam_to_body).or(cam.h_pose);
        if reference.label == "centre_raised"
            && class.shape == ObjectShape::Sphere
            && let Some(c2w) = &cam_to_world
        {
            // A camera less than twice the sphere's centre height sees that centre nearly edge-on
            // to its plane (0.10 m camera, 0.105 m ball: |h − r| = 5 mm, so a pixel moves it
            // metres); the box bottom grazes the sphere and meets the floor next to the contact
            // point, conditioned by the whole camera height. Only for a level camera, whose image
            // bottom is the sphere's lowest silhouette point.
            let floor = if cam.homography.is_some() {
                cam.ground_z
            } else {
                self.grid.config().prior_z
            };
            let h = c2w.translation.vector.z - floor;
            let down = c2w.rotation * nalgebra::Vector3::y();
            if h > 0.0 && (h - reference.raised_m) / h < 0.5 && down.z < -0.9 {
                let (bx, by) = b.bottom_center();
                reference = Reference {
                    px: Point2::new(bx, by),
                    tangent_sphere_r: reference.raised_m,
                    raised_m: 0.0,
                    raised_sigma_m: 0.0,
                    label: "bottom_tangent",
                };
            }
        }
        let geometric = if let Some(h) = &cam.homography {
            self.by_homography(h, cam, cam_to_world.as_ref(), &reference, sigma_px)
                .map(|e| (e, Method::Homography, cam.ground_z))
        } else if let Some((pose, cov)) = body {
            self.by_ray_cast(f, cam, pose, cov.as_ref(), &reference, sigma_px)
                .map(|(e, z)| (e, Method::RayCast, z))
        } else {
            Err((
                "no_pose",
                format!(
                    "no robot pose near {} and no ground homography for camera {}",
                    f.stamp_ns, f.camera
                ),
            ))
        };
        let mut ranged = None;
        if kind.uses_pinhole_distance()
            && let Some(c2w) = cam_to_world
        {
            ranged = self
                .pinhole_depth(d, class, &cam.model, person.as_ref(), &noise)
                .and_then(|(depth, dsig, px)| {
                    let e = localize::by_pinhole(&cam.model, &c2w, &px, depth, dsig, sigma_px)?;
                    // Height of the ranged point and its sigma, to check it against the
                    // reference height when the range has to stand alone.
                    let ray = cam.model.pixel_to_ray(&px).ok()?;
                    let dir = c2w.rotation * ray.into_inner();
                    let z = c2w.translation.vector.z + dir.z * depth / ray.z;
                    let z_sigma = (dir.z * dsig / ray.z).abs();
                    Some((e, depth, z, z_sigma))
                });
            if ranged.is_none() {
                self.fail("pinhole");
            }
        }
        let (mut est, method, mut ground_z, distance_m) = match (geometric, ranged) {
            (Ok((g, m, z)), Some((r, depth, _, _))) => match localize::fuse(&g, &r) {
                Some(fused) => (fused, m.with_pinhole(), z, Some(depth)),
                None => (g, m, z, None),
            },
            (Ok((g, m, z)), None) => (g, m, z, None),
            (Err(why), Some((r, depth, pz, pz_sigma))) => {
                let z = if cam.homography.is_some() {
                    cam.ground_z
                } else {
                    self.grid.config().prior_z
                };
                // The range along the bearing places it on its own, if the point it gives sits
                // where the class sits (a box in the sky ranged by size would be a ghost).
                let off = pz - (z + reference.raised_m);
                if off.abs() > PINHOLE_HEIGHT_TOLERANCE_M.max(3.0 * pz_sigma) {
                    self.fail(why.0);
                    return Err((
                        why.0,
                        format!(
                            "{}; the size-based range puts it {off:+.2} m off its reference height",
                            why.1
                        ),
                    ));
                }
                self.fail(why.0);
                (r, Method::Pinhole, z, Some(depth))
            }
            (Err(why), None) => {
                self.fail(why.0);
                return Err(why);
            }
        };
        let floor = self.cfg.min_position_sigma_m;
        est.cov += Matrix2::identity() * (floor * floor);
        if est.p.iter().any(|v| !v.is_finite()) || est.cov.iter().any(|v| !v.is_finite()) {
            self.fail(method.as_str());
            return Err((
                "non_finite_estimate",
                format!("{} gave a non-finite position", method.as_str()),
            ));
        }
        if matches!(
            method,
            Method::Homography | Method::HomographyPinhole | Method::Pinhole
        ) {
            ground_z = self
                .grid
                .height_at(est.p.x, est.p.y)
                .map_or(ground_z, |(z, _)| z);
        }
        self.seq += 1;
        let pose = person.as_ref().map(|p| VictimPose {
            class: pose_class(p.estimate.class),
            view: match p.estimate.view {
                sarmap_pose::View::Facing => "facing",
                sarmap_pose::View::Profile => "profile",
                sarmap_pose::View::Unknown => "unknown",
            }
            .to_owned(),
            measure: "none".to_owned(),
            confidence: p.estimate.confidence,
        });
        Ok(Localized {
            seq: self.seq,
            robot: f.robot.clone(),
            camera: f.camera.clone(),
            stamp_ns: f.stamp_ns,
            frame: f.frame,
            class: class.name.clone(),
            score: d.score,
            method,
            position: [est.p.x, est.p.y, ground_z],
            covariance_xy: [
                est.cov[(0, 0)],
                est.cov[(0, 1)],
                est.cov[(1, 0)],
                est.cov[(1, 1)],
            ],
            reference: reference.label.to_owned(),
            pose,
            skeleton: person.as_ref().map(|p| skeleton_points(&p.skeleton)),
            distance_m,
        })
    }

    fn ingest_sighting(
        &mut self,
        s: &sarmap_protocol::MarkerSighting,
    ) -> Result<IngestOutcome, (&'static str, String)> {
        use sarmap_terrain::{
            DroneRange, MarkerRays, MarkerSpec, ObservationNoise, Occlusion, PixelBox,
        };
        let robot = self
            .robots
            .get(&s.robot)
            .ok_or(("unknown_robot", s.robot.clone()))?;
        let Some(cam) = robot.cameras.get(&s.camera).cloned() else {
            return Err((
                "no_camera_model",
                format!("no camera model yet for {}/{}", s.robot, s.camera),
            ));
        };
        // One image may show several dropped markers, each its own sighting of the same frame.
        // An id no drop announced joins the unidentified stream, so made-up ids cannot grow the
        // frame windows without bound.
        let stream = match &s.marker {
            Some(m) if self.markers.contains_key(m) => format!("marker_sighting/{m}"),
            _ => "marker_sighting".to_owned(),
        };
        self.check_frame(&s.robot, &s.camera, &stream, s.frame, s.stamp_ns)?;
        let c2w = match self.pose_at(&s.robot, s.stamp_ns) {
            Some((p, _)) => p * cam.cam_to_body,
            None => match cam.h_pose {
                Some(p) => p,
                None => {
                    self.fail("marker_no_pose");
                    return Ok(IngestOutcome {
                        kind: "marker_sighting",
                        skipped: 1,
                        ..Default::default()
                    });
                }
            },
        };
        let o = s.occlusion;
        let occlusion = match (o.top, o.bottom) {
            (false, false) => Occlusion::None,
            (true, false) => Occlusion::Top,
            (false, true) => Occlusion::Bottom,
            (true, true) => Occlusion::TopAndBottom,
        };
        let b = s.bbox;
        let pb = PixelBox {
            x_min: b.x_min,
            y_min: b.y_min,
            x_max: b.x_max,
            y_max: b.y_max,
        };
        let model = cam.model;
        let spec = match s.marker.as_ref().and_then(|m| self.markers.get(m)) {
            Some(dia) => MarkerSpec {
                diameter_m: *dia,
                diameter_sigma_m: dia * 0.012,
            },
            None => MarkerSpec::tennis_ball(),
        };
        let drone = s
            .marker
            .as_ref()
            .and_then(|m| self.ranges.get(&(m.clone(), s.robot.clone())))
            .map(|(r, sg)| DroneRange {
                horizontal_m: *r,
                sigma_m: *sg,
            });
        let result =
            MarkerRays::from_box(&pb, occlusion, |p| model.pixel_to_ray(&p)).and_then(|rays| {
                let noise =
                    ObservationNoise::pixels(self.cfg.pixel_sigma.max(0.5), model.focal_px());
                sarmap_terrain::estimate_marker(&rays, &spec, &c2w, &noise, drone.as_ref())
            });
        match result.and_then(|e| self.grid.insert_estimate(&e)) {
            Ok(_) => {
                self.terrain_dirty = true;
                self.counters.terrain_samples += 1;
                Ok(IngestOutcome {
                    kind: "marker_sighting",
                    localized: 1,
                    ..Default::default()
                })
            }
            Err(_) => {
                self.fail("marker");
                Ok(IngestOutcome {
                    kind: "marker_sighting",
                    skipped: 1,
                    ..Default::default()
                })
            }
        }
    }

    /// Releases every measurement older than the reordering window before `now_ns` (capture-time
    /// clock: the newest stamp ingested, or the base-station clock in live use) to the trackers,
    /// and reports what happened to victims.
    pub fn advance(&mut self, now_ns: i64) -> Vec<FusionEvent> {
        let due = self.terrain_refreshed_ns.is_none_or(|last| {
            (now_ns.saturating_sub(last)) as f64 >= self.cfg.terrain_refresh_s * 1e9
        });
        if due && self.terrain_dirty {
            self.refresh_terrain();
            self.terrain_refreshed_ns = Some(now_ns);
        }
        let t = to_s(now_ns);
        let mut all = Vec::new();
        let keys: Vec<String> = self.trackers.keys().cloned().collect();
        for k in keys {
            let events = match self.trackers.get_mut(&k).map(|tr| tr.advance_to(t)) {
                Some(Ok(ev)) => ev,
                _ => continue,
            };
            self.apply_events(&k, events, &mut all);
        }
        all
    }

    /// Capture stamps of the scans (one robot, one class, one capture time) that the last
    /// [`Fusion::advance`] or [`Fusion::flush`] applied to the tracks: from then on they show
    /// in the map.
    pub fn last_applied_stamps(&self) -> impl Iterator<Item = i64> + '_ {
        self.trackers
            .values()
            .flat_map(|tr| tr.last_released().iter().map(|&t| to_ns(t)))
    }

    /// Processes everything still buffered (end of a recording).
    pub fn flush(&mut self) -> Vec<FusionEvent> {
        self.refresh_terrain();
        let mut all = Vec::new();
        let keys: Vec<String> = self.trackers.keys().cloned().collect();
        for k in keys {
            let events = match self.trackers.get_mut(&k) {
                Some(tr) => tr.flush(),
                None => continue,
            };
            self.apply_events(&k, events, &mut all);
        }
        all
    }

    fn refresh_terrain(&mut self) {
        if self.terrain_dirty {
            if self.grid.refresh().is_err() {
                self.fail("terrain_refresh");
            }
            self.terrain_dirty = false;
        }
    }

    fn apply_events(&mut self, key: &str, events: Vec<TrackEvent>, out: &mut Vec<FusionEvent>) {
        let mut touched = BTreeSet::new();
        // One owned lookup key for the whole batch of events (was one String per event).
        let mut lookup = (key.to_owned(), TrackId(0));
        for ev in events {
            match ev {
                TrackEvent::Born { .. } => {}
                TrackEvent::Confirmed { id, t } => {
                    if let Some((vid, unseen_s)) = self.reacquire(key, id, t) {
                        touched.insert(vid);
                        out.push(FusionEvent::VictimReacquired {
                            id: vid,
                            stamp_ns: to_ns(t),
                            unseen_s,
                        });
                        continue;
                    }
                    let vid = self.next_id;
                    self.next_id += 1;
                    self.ids.insert((key.to_owned(), id), vid);
                    let history_len = self.cfg.tracker.history_len;
                    let mut history = VecDeque::new();
                    if let Some(tr) = self.trackers.get(key).and_then(|tr| tr.track(id)) {
                        for (ht, x, y) in tr.history.iter().rev().take(history_len).rev() {
                            history.push_back((to_ns(*ht), [*x, *y, self.height(*x, *y)]));
                        }
                    }
                    self.victims.insert(
                        vid,
                        VictimEntry {
                            class_key: key.to_owned(),
                            track: id,
                            live: true,
                            crew: Crew::default(),
                            snapshot: None,
                            earlier: None,
                            history,
                            last_meta: None,
                            pose: None,
                            skeleton: None,
                        },
                    );
                    touched.insert(vid);
                    out.push(FusionEvent::VictimBorn {
                        id: vid,
                        stamp_ns: to_ns(t),
                    });
                }
                TrackEvent::Updated {
                    id,
                    t,
                    source,
                    position,
                    ..
                } => {
                    lookup.1 = id;
                    if let Some(&vid) = self.ids.get(&lookup) {
                        let z = self.height(position.x, position.y);
                        let cap = self.cfg.tracker.history_len;
                        if let Some(v) = self.victims.get_mut(&vid) {
                            // In time order even for an out-of-sequence update.
                            let ns = to_ns(t);
                            let point = (ns, [position.x, position.y, z]);
                            if v.history.back().is_none_or(|h| h.0 <= ns) {
                                v.history.push_back(point);
                            } else {
                                let at = v.history.partition_point(|h| h.0 <= ns);
                                v.history.insert(at, point);
                            }
                            while v.history.len() > cap {
                                v.history.pop_front();
                            }
                        }
                        touched.insert(vid);
                        out.push(FusionEvent::VictimUpdated {
                            id: vid,
                            stamp_ns: to_ns(t),
                            robot: source.0,
                        });
                    }
                }
                TrackEvent::Deleted { id, t, reason, .. } => {
                    lookup.1 = id;
                    if let Some(vid) = self.ids.remove(&lookup) {
                        if let Some(v) = self.victims.get_mut(&vid) {
                            v.live = false;
                        }
                        touched.remove(&vid);
                        let reason = match reason {
                            sarmap_tracking::DeleteReason::Misses => "misses",
                            sarmap_tracking::DeleteReason::Coasted => "coasted",
                            sarmap_tracking::DeleteReason::Numerical => "numerical",
                        };
                        out.push(FusionEvent::VictimLost {
                            id: vid,
                            stamp_ns: to_ns(t),
                            reason: reason.to_owned(),
                        });
                    }
                }
            }
        }
        for vid in touched {
            self.refresh_snapshot(vid);
        }
    }

    fn height(&self, x: f64, y: f64) -> f64 {
        self.grid
            .height_at(x, y)
            .map_or(self.grid.config().prior_z, |(z, _)| z)
    }

    fn find_log(&self, seq: u64) -> Option<&Localized> {
        let i = self.log.partition_point(|l| l.seq < seq);
        self.log.get(i).filter(|l| l.seq == seq)
    }

    /// Re-attaches a just-confirmed track to the nearest lost victim of its class within the
    /// re-identification radius; returns the victim's id and how long it was unseen (s).
    fn reacquire(&mut self, key: &str, id: TrackId, t: f64) -> Option<(u64, f64)> {
        if self.cfg.reacquire_radius_m <= 0.0 {
            return None;
        }
        let track = self.trackers.get(key)?.track(id)?;
        let (px, py) = (track.smoothed_position.x, track.smoothed_position.y);
        let now = to_ns(t);
        let (vid, _, unseen_s) = self
            .victims
            .iter()
            .filter(|(_, e)| !e.live && e.class_key == key)
            .filter_map(|(vid, e)| {
                let s = e.snapshot.as_ref()?;
                let unseen_s = (now - s.last_seen_ns).max(0) as f64 * 1e-9;
                let r = (self.cfg.reacquire_radius_m + self.cfg.reacquire_speed_mps * unseen_s)
                    .min(self.cfg.reacquire_max_m.max(self.cfg.reacquire_radius_m));
                let d = (s.position_enu[0] - px).hypot(s.position_enu[1] - py);
                (d <= r).then_some((*vid, d, unseen_s))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        let history: Vec<(i64, [f64; 3])> = track
            .history
            .iter()
            .map(|(ht, x, y)| (to_ns(*ht), [*x, *y, self.height(*x, *y)]))
            .collect();
        let cap = self.cfg.tracker.history_len;
        let e = self.victims.get_mut(&vid)?;
        e.earlier = e.snapshot.clone();
        e.track = id;
        e.live = true;
        let after = e.history.back().map_or(i64::MIN, |h| h.0);
        e.history
            .extend(history.into_iter().filter(|h| h.0 > after));
        while e.history.len() > cap {
            e.history.pop_front();
        }
        self.ids.insert((key.to_owned(), id), vid);
        Some((vid, unseen_s))
    }

    fn refresh_snapshot(&mut self, vid: u64) {
        let Some(entry) = self.victims.get(&vid) else {
            return;
        };
        let Some(track) = self
            .trackers
            .get(&entry.class_key)
            .and_then(|tr| tr.track(entry.track))
        else {
            return;
        };
        let (mut pose, mut skeleton) = (entry.pose.clone(), entry.skeleton.clone());
        let last_meta = track.last_meta;
        if last_meta != entry.last_meta
            && let Some(l) = last_meta.and_then(|s| self.find_log(s))
            && l.pose.is_some()
        {
            pose = l.pose.clone();
            skeleton = l.skeleton.clone();
        }
        let p = track.smoothed_position;
        let c = track.covariance;
        let geodetic = self.enu.as_ref().map(|e| {
            let g = e.to_geodetic(&nalgebra::Vector3::new(p.x, p.y, self.height(p.x, p.y)));
            GeoPoint {
                lat_deg: g.lat_deg,
                lon_deg: g.lon_deg,
                alt_m: g.alt_m,
            }
        });
        let v = Victim {
            id: vid,
            status: VictimStatus::Detected,
            priority: None,
            class: track.class.clone(),
            position_enu: [p.x, p.y, self.height(p.x, p.y)],
            velocity_enu: [track.velocity.x, track.velocity.y],
            covariance_xy: [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]],
            geodetic,
            first_seen_ns: to_ns(track.first_seen),
            last_seen_ns: to_ns(track.last_seen),
            seen_by: track.sources.keys().map(|s| s.0.clone()).collect(),
            observations: track.hits,
            score: f64::from(track.max_score),
            pose: None,
            skeleton: None,
            note: None,
        };
        let v = match &entry.earlier {
            // Reacquired: the victim's record spans all its tracks.
            Some(old) => {
                let mut seen_by: BTreeSet<String> = old.seen_by.iter().cloned().collect();
                seen_by.extend(v.seen_by.iter().cloned());
                Victim {
                    first_seen_ns: old.first_seen_ns.min(v.first_seen_ns),
                    seen_by: seen_by.into_iter().collect(),
                    observations: old.observations + v.observations,
                    score: old.score.max(v.score),
                    ..v
                }
            }
            None => v,
        };
        if let Some(e) = self.victims.get_mut(&vid) {
            e.pose = pose;
            e.skeleton = skeleton;
            e.last_meta = last_meta;
            e.snapshot = Some(v);
        }
    }

    fn merged(&self, e: &VictimEntry) -> Option<Victim> {
        let mut v = e.snapshot.clone()?;
        v.status = e.crew.status;
        v.priority = e.crew.priority;
        v.note = e.crew.note.clone();
        v.pose = e.pose.clone();
        v.skeleton = e.skeleton.clone();
        Some(v)
    }

    /// Victims on the map, by id: confirmed live tracks, and (with `keep_lost_victims`) lost ones
    /// frozen at their last state unless marked false alarm. Crew status, priority and note merged.
    pub fn victims(&self) -> Vec<Victim> {
        self.victims
            .iter()
            .filter(|(_, e)| {
                e.live || (self.cfg.keep_lost_victims && e.crew.status != VictimStatus::FalseAlarm)
            })
            .filter_map(|(_, e)| self.merged(e))
            .collect()
    }

    /// One victim (live or lost) by id.
    pub fn victim(&self, id: u64) -> Option<Victim> {
        self.victims.get(&id).and_then(|e| self.merged(e))
    }

    /// Whether a victim's track is still live.
    pub fn is_live(&self, id: u64) -> Option<bool> {
        self.victims.get(&id).map(|e| e.live)
    }

    /// Filtered track positions `(stamp_ns, [x, y, z])`, oldest first (bounded by the tracker's
    /// `history_len`).
    pub fn victim_history(&self, id: u64) -> Option<Vec<(i64, [f64; 3])>> {
        self.victims
            .get(&id)
            .map(|e| e.history.iter().copied().collect())
    }

    /// What the base station knows of each robot.
    pub fn robots(&self) -> Vec<RobotState> {
        self.robots
            .iter()
            .map(|(id, r)| {
                let lp = r.last_pose.as_ref();
                let heading_deg = lp.map(|p| {
                    let q = p.orientation;
                    let quat = nalgebra::UnitQuaternion::from_quaternion(
                        nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]),
                    );
                    let fwd = quat * nalgebra::Vector3::x();
                    // Clockwise from north: atan2(east, north).
                    fwd.x.atan2(fwd.y).to_degrees().rem_euclid(360.0)
                });
                RobotState {
                    robot: id.clone(),
                    kind: r.kind.as_str().to_owned(),
                    position_enu: lp.and_then(|p| p.position_enu),
                    orientation: lp.map(|p| p.orientation),
                    heading_deg,
                    pose_source: lp.map(|p| p.source),
                    last_seen_ns: r.last_seen_ns,
                    accepted: self.counters.accepted(id),
                    rejected: self.counters.rejected(id),
                    rejected_by_reason: self
                        .counters
                        .robots
                        .get(id)
                        .map(|c| c.rejected.clone())
                        .unwrap_or_default(),
                    dropped: self
                        .counters
                        .robots
                        .get(id)
                        .map_or(0, |c| c.dropped.values().sum()),
                    dropped_by_reason: self
                        .counters
                        .robots
                        .get(id)
                        .map(|c| c.dropped.clone())
                        .unwrap_or_default(),
                    cameras: r.cameras.keys().cloned().collect(),
                }
            })
            .collect()
    }

    /// The terrain elevation grid, once any marker has been mapped.
    pub fn terrain(&self) -> Option<TerrainSnapshot> {
        if self.counters.terrain_samples == 0 {
            return None;
        }
        let c = self.grid.config();
        let mut elevation_m = Vec::with_capacity(c.rows * c.cols);
        let mut sigma_m = Vec::with_capacity(c.rows * c.cols);
        for row in 0..c.rows {
            for col in 0..c.cols {
                let (x, y) = self
                    .grid
                    .cell_centre(sarmap_terrain::CellIndex { row, col });
                match self.grid.height_at(x, y) {
                    Some((z, s)) => {
                        elevation_m.push(Some(z));
                        sigma_m.push(Some(s));
                    }
                    None => {
                        elevation_m.push(None);
                        sigma_m.push(None);
                    }
                }
            }
        }
        Some(TerrainSnapshot {
            v: sarmap_protocol::PROTOCOL_VERSION,
            mission: self.cfg.mission.clone(),
            stamp_ns: self.newest_ns,
            origin_enu: [c.origin_x, c.origin_y],
            cell_m: c.cell_m,
            cols: c.cols as u32,
            rows: c.rows as u32,
            elevation_m,
            sigma_m,
        })
    }

    /// Terrain height `(z, sigma)` at a point where the map has data.
    pub fn terrain_height(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        self.grid.height_at(x, y)
    }

    /// Running counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Tracker counters per class.
    pub fn tracker_counters(&self) -> BTreeMap<String, sarmap_tracking::Counters> {
        self.trackers
            .iter()
            .map(|(k, t)| (k.clone(), t.counters()))
            .collect()
    }

    /// Newest capture time ingested (i64::MIN before any).
    pub fn newest_stamp_ns(&self) -> i64 {
        self.newest_ns
    }

    /// The newest `localization_log` localized detections, oldest first.
    pub fn last_localizations(&self) -> impl Iterator<Item = &Localized> {
        self.log.iter()
    }

    /// Takes the logged localizations (the evaluation drains them after each step).
    pub fn drain_localizations(&mut self) -> Vec<Localized> {
        self.log.drain(..).collect()
    }

    /// Applies a crew action. Status changes on any known victim (live or lost).
    pub fn apply_crew_action(&mut self, a: &CrewAction) -> Result<(), FusionError> {
        if a.author.trim().is_empty() {
            return Err(FusionError::BadAction {
                id: a.victim,
                reason: "empty author".into(),
            });
        }
        let e = self
            .victims
            .get_mut(&a.victim)
            .ok_or(FusionError::UnknownVictim { id: a.victim })?;
        match &a.kind {
            CrewActionKind::Confirm => e.crew.status = VictimStatus::Confirmed,
            CrewActionKind::Rescued => e.crew.status = VictimStatus::Rescued,
            CrewActionKind::FalseAlarm => e.crew.status = VictimStatus::FalseAlarm,
            CrewActionKind::Reopen => e.crew.status = VictimStatus::Detected,
            CrewActionKind::SetPriority(p) => e.crew.priority = Some(*p),
            CrewActionKind::Note(n) => {
                if n.len() > MAX_NOTE_BYTES {
                    return Err(FusionError::BadAction {
                        id: a.victim,
                        reason: format!("note is {} bytes, limit {MAX_NOTE_BYTES}", n.len()),
                    });
                }
                e.crew.note = if n.is_empty() { None } else { Some(n.clone()) };
            }
        }
        Ok(())
    }
}

impl RobotEntry {
    fn new(kind: RobotKind, noise: DetectionNoise) -> Self {
        Self {
            kind,
            noise,
            cameras: BTreeMap::new(),
            poses: VecDeque::new(),
            last_pose: None,
            last_seen_ns: None,
            frames: BTreeMap::new(),
        }
    }
}

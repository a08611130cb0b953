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

mod absence;
mod config;
mod ingest;
mod localize;
mod locate;
mod state;
mod terrain_stage;
mod victims;

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use nalgebra::{Isometry3, Matrix2, Point2, Point3, Vector2};
use sarmap_body::{Completer, GaussianCompleter, RuleCompleter, RuleTable, Skeleton};
use sarmap_geometry::{Distortion, EnuFrame, Geodetic, Homography, Intrinsics, PinholeCamera};
use sarmap_protocol::{
    CameraInfo, Detection, DetectionFrame, GeoPoint, Message, Priority, RobotPose, RobotState,
    SkeletonPoint, TerrainSnapshot, Validate, Victim, VictimPosture, VictimStatus,
};
use sarmap_terrain::{ElevationGrid, GridConfig};
use sarmap_tracking::{TrackEvent, TrackId, Tracker, TrackingError};
use serde::{Deserialize, Serialize};

pub use config::{
    ClassConfig, DetectionNoise, FusionConfig, KeypointCompleter, ObjectShape, RaisedPoint,
    ReferenceHeight, RobotConfig, RobotKind, TerrainGridConfig, default_classes,
};
pub use localize::{
    Estimate2, Method, Refusal, by_homography, by_homography_raised, by_pinhole, by_ray_cast,
    camera_from_homography, fuse, isometry, sphere_range,
};
pub use state::FusionState;

/// Robots outside the configuration that get entries of their own: accepted as new robots
/// (with `accept_unknown_robots`; more are refused as `too_many_robots`) or counted when
/// refused (more are counted under [`OTHER_ROBOTS`]).
pub const MAX_UNKNOWN_ROBOTS: usize = 64;

/// Counter key shared by refused robot ids beyond [`MAX_UNKNOWN_ROBOTS`].
pub const OTHER_ROBOTS: &str = "_other";

/// Epoch of the tracker's f64 seconds (2020-01-01T00:00:00Z), so 2020s stamps keep ~30 ns resolution.
pub const TIME_EPOCH_NS: i64 = 1_577_836_800_000_000_000;

/// Height of a lying person's body centre (hip joints) above the ground, m.
const LYING_CENTRE_HEIGHT_M: f64 = 0.1;

/// Ankle joint (the COCO keypoint) height above the sole as a fraction of stature (lateral
/// malleolus, Drillis & Contini; the body crate's body model uses the same 0.039): a ray through
/// the ankle keypoint cast onto the floor lands beyond the feet by this height times d/h.
const ANKLE_HEIGHT_FRACTION: f64 = 0.039;

/// How far (m, or 3 sigma if more) a point placed by its size-based range alone may sit from its
/// class's reference height before it is refused as a ghost (terrain relief, a person's posture).
const PINHOLE_HEIGHT_TOLERANCE_M: f64 = 0.5;

/// Longest ray marched over the terrain map, m.
const MAX_RAY_RANGE_M: f64 = 80.0;

/// Largest turn between two pose samples across which a camera's attitude is interpolated
/// (degrees). Even a drone yawing at 90°/s with poses at 10 Hz turns 9° per interval; more
/// means the robot turned faster than its pose stream shows (a corner taken on the spot), and a
/// ray cast from the interpolated attitude lands metres off (14° at 8 m: 1.9 m).
const MAX_POSE_TURN_DEG: f64 = 10.0;

/// Hip joint height of a standing person as a fraction of stature (the body crate's body model).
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
    pub posture: Option<VictimPosture>,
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
    /// Two victims were one person seen twice (robots with different biases, a track split
    /// by an outlier): `id` is gone from the map, folded into `into` (crew state merged, see
    /// docs/fusion.md); actions and lookups naming `id` reach `into`.
    VictimMerged {
        /// The victim id that is gone.
        id: u64,
        /// The victim that carries on.
        into: u64,
        /// Capture time of the scan that decided it.
        stamp_ns: i64,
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

#[derive(Debug, Clone, Serialize, Deserialize)]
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

impl CameraEntry {
    /// Camera → world: the robot's body pose (when known) through the mounting, else the pose
    /// recovered from the homography; None with neither.
    fn world_pose(&self, body: Option<&Isometry3<f64>>) -> Option<Isometry3<f64>> {
        body.map(|p| p * self.cam_to_body).or(self.h_pose)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct PoseSample {
    stamp_ns: i64,
    pose: Isometry3<f64>,
    #[serde(with = "state::cov36")]
    cov: Option<[f64; 36]>,
    /// Ground height below the robot (pose z − measured height above ground), when measured.
    ground_below: Option<f64>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct FrameWindow {
    newest_stamp: i64,
    max_frame: u64,
    seen: BTreeSet<u64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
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

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Crew {
    status: VictimStatus,
    priority: Option<Priority>,
    note: Option<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct VictimEntry {
    class_key: String,
    track: TrackId,
    live: bool,
    crew: Crew,
    snapshot: Option<Victim>,
    /// What earlier tracks of this victim contributed (first seen, observations, robots,
    /// score), when it was reacquired.
    earlier: Option<Victim>,
    // Persistent: a snapshot of the map shares it rather than copying it under the map's lock.
    history: imbl::Vector<(i64, [f64; 3])>,
    last_meta: Option<u64>,
    posture: Option<VictimPosture>,
    skeleton: Option<Vec<Option<SkeletonPoint>>>,
    /// Looks at its place without finding it since its last sighting (while lost).
    #[serde(default)]
    absent: absence::Absence,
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
    // Victims folded into another as duplicates of one person: gone id -> the id that carries
    // on, so a crew action or a link naming the old id still reaches the person.
    merged_into: BTreeMap<u64, u64>,
    // Lost victims whose places frames are checked against (see `absence`); derived from
    // `victims`, so not part of the saved state.
    recently_lost: BTreeSet<u64>,
    next_id: u64,
    seq: u64,
    log: VecDeque<Localized>,
    counters: Counters,
    completer: Box<dyn Completer>,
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
    sarmap_body::Joint::ALL
        .iter()
        .map(|j| {
            s.get(*j).map(|k| SkeletonPoint {
                x: k.x,
                y: k.y,
                observed: s.is_observed(*j),
                confidence: match s.status(*j) {
                    sarmap_body::PointStatus::Completed { confidence } => confidence,
                    _ => k.conf,
                },
            })
        })
        .collect()
}

fn pose_class(c: sarmap_body::PostureClass) -> sarmap_protocol::PostureClass {
    match c {
        sarmap_body::PostureClass::Standing => sarmap_protocol::PostureClass::Standing,
        sarmap_body::PostureClass::Sitting => sarmap_protocol::PostureClass::Sitting,
        sarmap_body::PostureClass::Lying => sarmap_protocol::PostureClass::Lying,
        sarmap_body::PostureClass::Unknown => sarmap_protocol::PostureClass::Unknown,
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
    estimate: sarmap_body::PostureEstimate,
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
            ("reacquire_moving_max_m", cfg.reacquire_moving_max_m, 0.0),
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
            let noise = r.noise.unwrap_or(cfg.default_noise());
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
            merged_into: BTreeMap::new(),
            recently_lost: BTreeSet::new(),
            next_id: 1,
            seq: 0,
            log: VecDeque::new(),
            drop_notices: Vec::new(),
            counters: Counters::default(),
            completer: match cfg.keypoint_completer {
                KeypointCompleter::Gaussian => Box::new(GaussianCompleter::coco()),
                KeypointCompleter::AffineRules => {
                    Box::new(RuleCompleter::new(RuleTable::affine(), "affine rules"))
                }
            },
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
        // Refusals of ids the mission does not know share one entry past the first few, so
        // traffic from made-up ids cannot grow the counters without bound.
        let known = self.robots.contains_key(robot) || self.counters.robots.contains_key(robot);
        let key = if known || self.counters.robots.len() < self.robots.len() + MAX_UNKNOWN_ROBOTS {
            robot
        } else {
            OTHER_ROBOTS
        };
        let rc = self.counters.robots.entry(key.to_owned()).or_default();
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
                    pose_quality: lp.and_then(|p| p.quality),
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
                    // Shedding happens before fusion sees a message: the server fills these in.
                    shed: 0,
                    shed_by_reason: Default::default(),
                    cameras: r.cameras.keys().cloned().collect(),
                }
            })
            .collect()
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

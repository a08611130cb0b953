//! What the base station publishes back: the fused map (victims, robots, terrain).
//!
//! These types are also the HTTP API's JSON bodies, so the browser UI, exports and other base
//! stations all read one shape.

use crate::messages::{GeoPoint, PoseQuality, PoseSource};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Crew-facing life cycle of a victim.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum VictimStatus {
    /// Seen by robots, not yet checked by a person.
    #[default]
    Detected,
    /// A crew member confirmed it is a person in need.
    Confirmed,
    /// Rescued: no longer needs attention.
    Rescued,
    /// Not a victim (mannequin, debris, duplicate).
    FalseAlarm,
}

impl VictimStatus {
    /// Display colour, RGB: red-orange, red, green-teal, grey, distinct in sunlight and for the
    /// common red-green colour deficiencies (they differ in lightness as well as hue). The one
    /// palette of the crew UI (web/app.js), the exports, Foxglove and RViz markers and Rerun.
    pub const fn rgb(self) -> [u8; 3] {
        match self {
            VictimStatus::Detected => [0xe8, 0x59, 0x0c],
            VictimStatus::Confirmed => [0xc9, 0x2a, 0x2a],
            VictimStatus::Rescued => [0x2b, 0x8a, 0x3e],
            VictimStatus::FalseAlarm => [0x86, 0x8e, 0x96],
        }
    }
}

/// Evacuation precedence, in the words crews use (CASEVAC/MEDEVAC precedence).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Priority {
    /// Urgent: life-threatening, evacuate now.
    Urgent,
    /// Priority: serious, evacuate soon.
    Priority,
    /// Routine: stable.
    Routine,
}

/// Posture class of a person.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PostureClass {
    /// Upright.
    Standing,
    /// Sitting or crouching.
    Sitting,
    /// Lying on the ground.
    Lying,
    /// Not enough keypoints to tell.
    Unknown,
}

/// Posture of a person victim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct VictimPosture {
    /// Posture class.
    pub class: PostureClass,
    /// View of the body (`facing`, `profile`, `unknown`).
    pub view: String,
    /// Body measure used for the distance (`height`, `shoulder_width`, `upper_arm`, or `none`).
    pub measure: String,
    /// Classifier confidence in [0, 1].
    pub confidence: f64,
}

/// One point of a completed skeleton, in the pixel frame of the camera that saw it last.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SkeletonPoint {
    /// x, px.
    pub x: f64,
    /// y, px.
    pub y: f64,
    /// True when the detector saw the point; false when completion filled it in.
    pub observed: bool,
    /// Confidence in [0, 1].
    pub confidence: f64,
}

/// One fused victim (or other tracked object) on the shared map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Victim {
    /// Stable track id, never reused within a mission.
    pub id: u64,
    /// Crew status.
    #[serde(default)]
    pub status: VictimStatus,
    /// Crew-assigned priority.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub priority: Option<Priority>,
    /// Object class (`person`, `sports ball`, …).
    pub class: String,
    /// Position in ENU metres (z = ground height under the victim).
    pub position_enu: [f64; 3],
    /// Velocity in ENU, m/s (x, y).
    pub velocity_enu: [f64; 2],
    /// Row-major 2×2 position covariance (x, y), m².
    pub covariance_xy: [f64; 4],
    /// WGS84 position when the mission has a geodetic origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geodetic: Option<GeoPoint>,
    /// First accepted observation.
    pub first_seen_ns: i64,
    /// Latest accepted observation.
    pub last_seen_ns: i64,
    /// Robots that contributed observations.
    pub seen_by: Vec<String>,
    /// Number of observations fused.
    pub observations: u64,
    /// Best detection score in [0, 1].
    pub score: f64,
    /// Posture, for persons with keypoints (`pose` in recordings before 2026-12-21).
    #[serde(default, alias = "pose", skip_serializing_if = "Option::is_none")]
    pub posture: Option<VictimPosture>,
    /// Latest completed skeleton (17 points, `null` where it could not be located).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skeleton: Option<Vec<Option<SkeletonPoint>>>,
    /// Latest crew note.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The base stations' own tracks this victim joins, with the robots of each (a mission
    /// shared by several stations, see docs/deployment.md); empty on a single station.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stations: Vec<StationTrack>,
}

/// One base station's track of a victim (provenance on a mission shared by several stations).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct StationTrack {
    /// Station id (`[station] id` of its server).
    pub station: String,
    /// The victim's id on that station's own map.
    pub track: u64,
    /// The station's robots that saw it.
    pub seen_by: Vec<String>,
    /// That station's latest observation of it.
    pub last_seen_ns: i64,
}

/// Mission victim ids of a mission shared by several base stations are
/// `station number × MISSION_ID_STRIDE + the station's own track id` (docs/deployment.md).
pub const MISSION_ID_STRIDE: u64 = 1_000_000_000;

impl Victim {
    /// The name crews see: `V3` on a single station, `V1-3` (station 1's track 3) on a mission
    /// shared by several stations. The UI (web/app.js), the exports and the markers agree.
    pub fn label(&self) -> String {
        if self.id >= MISSION_ID_STRIDE {
            format!(
                "V{}-{}",
                self.id / MISSION_ID_STRIDE,
                self.id % MISSION_ID_STRIDE
            )
        } else {
            format!("V{}", self.id)
        }
    }
}

/// The victim list as published on Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct VictimsSnapshot {
    /// Protocol version.
    pub v: u32,
    /// Mission id.
    pub mission: String,
    /// Time of the snapshot (latest capture time fused).
    pub stamp_ns: i64,
    /// Confirmed tracks (tentative ones are not published).
    pub victims: Vec<Victim>,
}

/// What the base station knows of one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotState {
    /// Robot id.
    pub robot: String,
    /// Robot kind from the server config (`drone`, `ground`, …).
    pub kind: String,
    /// Latest position in ENU, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_enu: Option<[f64; 3]>,
    /// Latest orientation (body → ENU), `[x, y, z, w]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<[f64; 4]>,
    /// Heading, degrees clockwise from north.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// Source of the latest pose.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_source: Option<PoseSource>,
    /// Tracking quality of the latest pose (visual odometry: `lost` = frozen at the last good
    /// pose, `reinitialised` = tracked again after a loss); absent when the source reports none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_quality: Option<PoseQuality>,
    /// Last message of any kind.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_seen_ns: Option<i64>,
    /// Messages accepted.
    pub accepted: u64,
    /// Messages rejected.
    pub rejected: u64,
    /// Messages rejected, per reason label (docs/protocol.md says what each means).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub rejected_by_reason: BTreeMap<String, u64>,
    /// Detections of accepted frames not placed on the map.
    #[serde(default)]
    pub dropped: u64,
    /// Detections dropped, per reason label (docs/protocol.md says what each means).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub dropped_by_reason: BTreeMap<String, u64>,
    /// Messages the server's ingest queue shed under overload (never recorded).
    #[serde(default)]
    pub shed: u64,
    /// Messages shed, per reason label (docs/protocol.md says what each means).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub shed_by_reason: BTreeMap<String, u64>,
    /// Cameras with a known model.
    pub cameras: Vec<String>,
}

/// The robot list as published on Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotsSnapshot {
    /// Protocol version.
    pub v: u32,
    /// Mission id.
    pub mission: String,
    /// Snapshot time.
    pub stamp_ns: i64,
    /// Robots.
    pub robots: Vec<RobotState>,
}

/// Terrain elevation grid as published on Zenoh and served over HTTP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TerrainSnapshot {
    /// Protocol version.
    pub v: u32,
    /// Mission id.
    pub mission: String,
    /// Snapshot time.
    pub stamp_ns: i64,
    /// ENU `(x, y)` of the south-west corner of cell (0, 0), metres.
    pub origin_enu: [f64; 2],
    /// Cell edge, metres.
    pub cell_m: f64,
    /// Columns (east).
    pub cols: u32,
    /// Rows (north).
    pub rows: u32,
    /// Row-major elevation per cell, metres; `null` where the map has no data.
    pub elevation_m: Vec<Option<f64>>,
    /// Row-major one-sigma elevation uncertainty per cell, metres.
    pub sigma_m: Vec<Option<f64>>,
}

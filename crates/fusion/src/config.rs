//! Configuration of the fusion pipeline (every key documented in docs/fusion.md).

use sarmap_body::BodySizes;
use sarmap_protocol::{CameraInfo, GeoPoint};
use sarmap_tracking::TrackerConfig;
use serde::{Deserialize, Serialize};

/// What kind of robot a source is; decides which localization methods apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotKind {
    /// Flying robot (hovering or moving); no pinhole-distance fusion (it looks down).
    Drone,
    /// Ground robot: homography or ray cast fused with pinhole distance from known sizes.
    Ground,
    /// Fixed camera (mast, tripod); treated like a ground robot that never moves.
    Fixed,
}

impl RobotKind {
    /// Name as written in configs and `RobotState::kind`.
    pub fn as_str(self) -> &'static str {
        match self {
            RobotKind::Drone => "drone",
            RobotKind::Ground => "ground",
            RobotKind::Fixed => "fixed",
        }
    }

    /// Whether the camera looks roughly horizontally, so that a known object size gives a
    /// useful distance along the bearing.
    pub fn uses_pinhole_distance(self) -> bool {
        matches!(self, RobotKind::Ground | RobotKind::Fixed)
    }
}

/// One robot the base station expects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Robot id as it appears in messages and key expressions.
    pub id: String,
    /// Robot kind.
    pub kind: RobotKind,
    /// Optional static camera models (used until the robot publishes its own `CameraInfo`).
    #[serde(default)]
    pub cameras: Vec<CameraInfo>,
    /// This robot's detector noise, when it differs from the fleet default (`pixel_sigma`,
    /// `box_sigma_rel`): measured on a calibration clip, as a tracker's measurement noise is.
    #[serde(default)]
    pub noise: Option<DetectionNoise>,
}

/// One-sigma noise of a detector's boxes, as the localization's covariance models it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectionNoise {
    /// Constant part of a box edge's or reference point's noise, px (includes unmodelled pose
    /// wobble seen in the image).
    pub pixel_sigma: f64,
    /// Part of a box edge's noise proportional to the box size.
    pub box_sigma_rel: f64,
}

/// Where the point localized for a class sits relative to the ground.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceHeight {
    /// The box's bottom-centre touches the ground (standing objects seen from the side).
    Feet,
    /// The box centre lies on the ground (flat objects, seen from anywhere).
    Centre,
    /// The box centre is the centre of a body this far (m) above the ground (a ball: its radius).
    CentreAboveGround(f64),
    /// A person: reference chosen from keypoints and pose (ankles / feet for standing and
    /// sitting, body centre 0.1 m above the ground for lying).
    Person,
}

/// Size and reference point of one detector class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassConfig {
    /// Class name as the detector reports it.
    pub name: String,
    /// Real size used for the pinhole distance (m): the larger box side's physical extent.
    pub size_m: f64,
    /// Relative one-sigma spread of that size across instances.
    #[serde(default = "default_size_sigma_rel")]
    pub size_sigma_rel: f64,
    /// Where the localized point sits.
    pub reference_height: ReferenceHeight,
    /// What the size measures on the box (the pinhole range rule).
    #[serde(default)]
    pub shape: ObjectShape,
}

/// How a class's real size shows on its box, for the size-based (pinhole) range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectShape {
    /// `size_m` is the larger box side's physical extent (objects of unequal sides).
    #[default]
    Box,
    /// `size_m` is a sphere's diameter: both box sides measure it, so their angular sizes are
    /// averaged (the larger of two noisy sides is biased up) and the range is taken from the
    /// angle subtended (pixel size grows off the optical axis).
    Sphere,
}

fn default_size_sigma_rel() -> f64 {
    0.05
}

/// How a raised reference point (a ball's centre) is handled on a floor homography.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RaisedPoint {
    /// Box centre, pulled back toward the camera by `r · horizontal distance / camera height`.
    #[default]
    CentreCorrected,
    /// Box centre as if it were on the floor (biased outward; for comparison only).
    CentreUncorrected,
    /// Box bottom-centre as the contact point (good for horizontal views, bad from above).
    Bottom,
}

/// Which completer fills a person's hidden keypoints (docs/body.md has their accuracy on COCO).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointCompleter {
    /// The learned Gaussian shape prior fitted on COCO (the most accurate completer that keeps
    /// the server's load target; docs/body.md, "Deployed completer").
    #[default]
    Gaussian,
    /// The fitted affine rule table: cheapest, 1.2-1.7 times less accurate.
    AffineRules,
}

/// Fusion pipeline configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionConfig {
    /// Mission id (snapshots carry it).
    pub mission: String,
    /// WGS84 origin of the ENU mission frame; enables geodetic output and geodetic robot poses.
    pub origin: Option<GeoPoint>,
    /// Robots expected.
    pub robots: Vec<RobotConfig>,
    /// Accept robots not listed in `robots` (registered on first message as `unknown_robot_kind`).
    pub accept_unknown_robots: bool,
    /// Kind given to robots accepted without configuration.
    pub unknown_robot_kind: RobotKind,
    /// Tracker parameters (one tracker per class).
    pub tracker: TrackerConfig,
    /// Class table; detections of classes not listed are ignored (counted as `unknown_class`).
    pub classes: Vec<ClassConfig>,
    /// Reference body sizes for persons.
    pub body_sizes: BodySizes,
    /// Detector pixel noise, px (one sigma), added to the box-size dependent part.
    pub pixel_sigma: f64,
    /// Box-edge noise relative to the box size (detectors jitter proportionally to the box).
    pub box_sigma_rel: f64,
    /// Detections below this score are ignored (counted as `low_score`).
    pub min_score: f64,
    /// Minimum keypoint confidence for a keypoint to count as observed.
    pub keypoint_min_conf: f64,
    /// Completer of hidden keypoints.
    pub keypoint_completer: KeypointCompleter,
    /// How long robot poses are kept for interpolation, s.
    pub pose_history_s: f64,
    /// Largest extrapolation of a robot pose beyond its newest (or before its oldest) sample, s.
    pub max_pose_extrapolation_s: f64,
    /// A frame older than the camera's newest by more than this is `late`, s.
    pub late_horizon_s: f64,
    /// A message stamped more than this after its receive time is `future_stamp`, s.
    pub max_future_s: f64,
    /// Flat ground height used where the terrain map has no data (ENU metres).
    pub ground_z: f64,
    /// Raised reference points on homographies.
    pub raised_point: RaisedPoint,
    /// Floor on the localization standard deviation per axis, m (unmodelled errors).
    pub min_position_sigma_m: f64,
    /// Keep victims whose track was lost in `victims()` (frozen at the last state), so a crew
    /// never loses a victim because robots looked away. False alarms are never kept.
    pub keep_lost_victims: bool,
    /// A newly confirmed track within this distance of a lost victim of its class is that
    /// victim seen again (same id, crew status and note kept), m; 0 disables. Robots that sweep
    /// (a drone's lawnmower) lose and find the same still person on every pass.
    pub reacquire_radius_m: f64,
    /// The re-identification radius grows by this much per second the victim was lost (m/s): an
    /// injured person moves slowly if at all.
    pub reacquire_speed_mps: f64,
    /// Upper bound of the grown radius, m: beyond it two people are more likely than one.
    pub reacquire_max_m: f64,
    /// Upper bound of the grown radius for a victim seen walking (its own pace, up to 1.5 m/s,
    /// sets the growth), m: a walker lost behind rubble for 15 s comes back metres away.
    pub reacquire_moving_max_m: f64,
    /// Terrain grid: south-west corner x, y (m), cell size (m), rows, cols.
    pub terrain_grid: TerrainGridConfig,
    /// Refresh the terrain map at most this often, mission seconds (0: at every `advance`
    /// with new marker estimates). Each refresh re-solves the map around every marker, so a
    /// ground robot sighting markers at 15 fps must not trigger one per frame.
    pub terrain_refresh_s: f64,
    /// Localizations kept for `last_localizations` (the newest N).
    pub localization_log: usize,
}

/// Terrain grid geometry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TerrainGridConfig {
    /// x (east) of the south-west corner, m.
    pub origin_x: f64,
    /// y (north) of the south-west corner, m.
    pub origin_y: f64,
    /// Cell edge, m.
    pub cell_m: f64,
    /// Rows (along y).
    pub rows: usize,
    /// Columns (along x).
    pub cols: usize,
}

impl Default for TerrainGridConfig {
    fn default() -> Self {
        Self {
            origin_x: -50.0,
            origin_y: -50.0,
            cell_m: 0.5,
            rows: 200,
            cols: 200,
        }
    }
}

/// Default class table: persons, the research's volleyball, and a few COCO objects.
pub fn default_classes() -> Vec<ClassConfig> {
    vec![
        ClassConfig {
            name: "person".into(),
            size_m: 1.70,
            size_sigma_rel: 0.05,
            reference_height: ReferenceHeight::Person,
            shape: ObjectShape::Box,
        },
        ClassConfig {
            name: "sports ball".into(),
            size_m: 0.21,
            size_sigma_rel: 0.03,
            reference_height: ReferenceHeight::CentreAboveGround(0.105),
            shape: ObjectShape::Sphere,
        },
        ClassConfig {
            name: "backpack".into(),
            size_m: 0.5,
            size_sigma_rel: 0.2,
            reference_height: ReferenceHeight::Feet,
            shape: ObjectShape::Box,
        },
    ]
}

impl FusionConfig {
    /// The fleet's detector noise: what a robot without its own `noise` gets.
    pub fn default_noise(&self) -> DetectionNoise {
        DetectionNoise {
            pixel_sigma: self.pixel_sigma,
            box_sigma_rel: self.box_sigma_rel,
        }
    }
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            mission: "default".into(),
            origin: None,
            robots: Vec::new(),
            accept_unknown_robots: false,
            unknown_robot_kind: RobotKind::Ground,
            tracker: TrackerConfig::default(),
            classes: default_classes(),
            body_sizes: BodySizes::default(),
            pixel_sigma: 1.5,
            box_sigma_rel: 0.03,
            min_score: 0.25,
            keypoint_min_conf: 0.3,
            keypoint_completer: KeypointCompleter::Gaussian,
            pose_history_s: 5.0,
            max_pose_extrapolation_s: 0.5,
            late_horizon_s: 2.0,
            max_future_s: 5.0,
            ground_z: 0.0,
            raised_point: RaisedPoint::CentreCorrected,
            min_position_sigma_m: 0.10,
            keep_lost_victims: true,
            reacquire_radius_m: 1.5,
            reacquire_speed_mps: 0.2,
            reacquire_max_m: 4.0,
            reacquire_moving_max_m: 10.0,
            terrain_grid: TerrainGridConfig::default(),
            terrain_refresh_s: 1.0,
            localization_log: 4096,
        }
    }
}

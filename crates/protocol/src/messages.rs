//! Messages robots (agents) publish and the base station consumes.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Intrinsics {
    /// Focal length along x, px.
    pub fx: f64,
    /// Focal length along y, px.
    pub fy: f64,
    /// Principal point x, px (from the left edge of the image).
    pub cx: f64,
    /// Principal point y, px (from the top edge of the image).
    pub cy: f64,
    /// Skew, px (0 for every modern sensor).
    #[serde(default)]
    pub skew: f64,
}

/// Brown–Conrady lens distortion in OpenCV's order (k1, k2, p1, p2, k3); all zero means none.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Distortion {
    /// Radial coefficient r².
    #[serde(default)]
    pub k1: f64,
    /// Radial coefficient r⁴.
    #[serde(default)]
    pub k2: f64,
    /// Tangential coefficient 1.
    #[serde(default)]
    pub p1: f64,
    /// Tangential coefficient 2.
    #[serde(default)]
    pub p2: f64,
    /// Radial coefficient r⁶.
    #[serde(default)]
    pub k3: f64,
}

/// A rigid transform from a child frame into its parent frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Transform {
    /// Child origin expressed in the parent frame, metres.
    pub translation: [f64; 3],
    /// Hamilton unit quaternion `[x, y, z, w]` rotating child vectors into the parent frame.
    pub rotation: [f64; 4],
}

impl Default for Transform {
    fn default() -> Self {
        Transform {
            translation: [0.0; 3],
            rotation: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

/// Model of one robot camera. Published on start and whenever it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraInfo {
    /// Protocol version ([`crate::PROTOCOL_VERSION`]).
    pub v: u32,
    /// Robot id.
    pub robot: String,
    /// Camera id, unique per robot.
    pub camera: String,
    /// Time the model became valid.
    pub stamp_ns: i64,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Lens distortion.
    #[serde(default)]
    pub distortion: Distortion,
    /// Camera optical frame (x right, y down, z forward) into the robot body frame (FLU).
    #[serde(default)]
    pub camera_to_body: Transform,
    /// Optional calibrated homography, row-major 3×3, mapping raw (distorted) pixel coordinates to
    /// ground-plane ENU `(x, y)` in metres. Used for static or hovering cameras calibrated on site.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_homography: Option<[[f64; 3]; 3]>,
    /// Height of the ground plane the homography was calibrated on, ENU metres.
    #[serde(default)]
    pub ground_z_m: f64,
}

/// A WGS84 position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GeoPoint {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Height above the WGS84 ellipsoid, metres.
    pub alt_m: f64,
}

/// Where a robot pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// Satellite navigation.
    Gps,
    /// Visual odometry.
    Vo,
    /// Motion-capture system (lab experiments).
    Mocap,
    /// Surveyed, fixed.
    Static,
    /// Altitude from objects of known size (GPS-free).
    KnownSize,
    /// A fusion of several sources on the robot.
    Fused,
    /// Simulated ground truth.
    Sim,
    /// Visual odometry anchored to GPS fixes on the robot (fixes correct drift, VO bridges
    /// dropouts).
    VoGps,
}

/// How far a tracked pose (visual odometry) can be trusted, beyond its covariance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PoseQuality {
    /// Tracked normally.
    Good,
    /// Tracked again after a loss: the motion while lost is unknown, so the position carries an
    /// unknown offset (in the covariance) until a GPS fix re-anchors it.
    Reinitialised,
    /// Tracking failed on this frame: the pose is the last good one, frozen, not a measurement.
    Lost,
}

/// GPS fix quality as reported by the receiver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GpsFix {
    /// NMEA GGA quality indicator (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, …).
    pub quality: u8,
    /// Satellites used.
    pub satellites: u8,
    /// Horizontal dilution of precision.
    pub hdop: f64,
}

/// A robot's pose at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotPose {
    /// Protocol version.
    pub v: u32,
    /// Robot id.
    pub robot: String,
    /// Capture time of the pose.
    pub stamp_ns: i64,
    /// Body origin in the mission ENU frame, metres. At least one of this and `geodetic` is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_enu: Option<[f64; 3]>,
    /// Body origin in WGS84.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geodetic: Option<GeoPoint>,
    /// Height of the body above the ground directly below, metres, when measured (rangefinder,
    /// altitude estimator).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_agl_m: Option<f64>,
    /// Body (FLU) to ENU rotation, Hamilton `[x, y, z, w]`.
    pub orientation: [f64; 4],
    /// Row-major 6×6 covariance of (x, y, z, roll, pitch, yaw) in m² / rad², as in ROS
    /// `PoseWithCovariance`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<Vec<f64>>,
    /// What produced the pose.
    pub source: PoseSource,
    /// GPS fix details when `source` is `gps`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fix: Option<GpsFix>,
    /// Tracking quality, from sources that track (visual odometry); absent: not reported.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<PoseQuality>,
}

/// Axis-aligned box in pixels; `x_min < x_max`, `y_min < y_max`, inside the image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BBox {
    /// Left edge, px.
    pub x_min: f64,
    /// Top edge, px.
    pub y_min: f64,
    /// Right edge, px.
    pub x_max: f64,
    /// Bottom edge, px.
    pub y_max: f64,
}

impl BBox {
    /// Width in px.
    pub fn width(&self) -> f64 {
        self.x_max - self.x_min
    }
    /// Height in px.
    pub fn height(&self) -> f64 {
        self.y_max - self.y_min
    }
    /// Centre `(x, y)` in px.
    pub fn center(&self) -> (f64, f64) {
        (
            (self.x_min + self.x_max) / 2.0,
            (self.y_min + self.y_max) / 2.0,
        )
    }
    /// Bottom-centre `(x, y)` in px: the ground-contact point of an upright object.
    pub fn bottom_center(&self) -> (f64, f64) {
        ((self.x_min + self.x_max) / 2.0, self.y_max)
    }
}

/// Oriented box (YOLO OBB) in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OrientedBox {
    /// Centre x, px.
    pub cx: f64,
    /// Centre y, px.
    pub cy: f64,
    /// Side length along the box's own x axis, px.
    pub width: f64,
    /// Side length along the box's own y axis, px.
    pub height: f64,
    /// Rotation of the box's x axis from the image x axis, radians, clockwise on screen (y down).
    pub angle_rad: f64,
}

/// One body keypoint `[x, y, confidence]` in pixels; confidence in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Keypoint(pub f64, pub f64, pub f64);

impl Keypoint {
    /// x in px.
    pub fn x(&self) -> f64 {
        self.0
    }
    /// y in px.
    pub fn y(&self) -> f64 {
        self.1
    }
    /// Confidence in [0, 1].
    pub fn conf(&self) -> f64 {
        self.2
    }
}

/// One object detection in one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Detection {
    /// Class name as the model calls it (`person`, `sports ball`, `car`, …).
    pub class: String,
    /// Class index in the model, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class_id: Option<u32>,
    /// Detection confidence in [0, 1].
    pub score: f64,
    /// Axis-aligned box.
    pub bbox: BBox,
    /// Oriented box, for OBB models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obb: Option<OrientedBox>,
    /// Exactly 17 COCO keypoints in wire order; `null` for a point the model did not locate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<Vec<Option<Keypoint>>>,
}

/// All detections of one processed image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DetectionFrame {
    /// Protocol version.
    pub v: u32,
    /// Robot id.
    pub robot: String,
    /// Camera id.
    pub camera: String,
    /// Capture time of the image (not processing time).
    pub stamp_ns: i64,
    /// Frame number from the camera, strictly increasing per camera.
    pub frame: u64,
    /// Image width, px.
    pub image_width: u32,
    /// Image height, px.
    pub image_height: u32,
    /// Detections (may be empty: "looked and saw nothing" is information).
    #[serde(default)]
    pub detections: Vec<Detection>,
}

/// The drone dropped a terrain marker of known size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MarkerDrop {
    /// Protocol version.
    pub v: u32,
    /// Robot that dropped it.
    pub robot: String,
    /// Marker id, unique per mission.
    pub marker: String,
    /// Drop time.
    pub stamp_ns: i64,
    /// Marker diameter, metres (a tennis ball is 0.067).
    pub diameter_m: f64,
    /// Drop position estimate in ENU, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_enu: Option<[f64; 3]>,
    /// Drop position in WGS84.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geodetic: Option<GeoPoint>,
}

/// Which edges of a marker's box are cut by an occluder (so that dimension is not its true size).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Occlusion {
    /// Top edge occluded.
    #[serde(default)]
    pub top: bool,
    /// Bottom edge occluded.
    #[serde(default)]
    pub bottom: bool,
    /// Left edge occluded.
    #[serde(default)]
    pub left: bool,
    /// Right edge occluded.
    #[serde(default)]
    pub right: bool,
}

/// A robot camera saw a terrain marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MarkerSighting {
    /// Protocol version.
    pub v: u32,
    /// Observing robot.
    pub robot: String,
    /// Observing camera.
    pub camera: String,
    /// Capture time.
    pub stamp_ns: i64,
    /// Frame number.
    pub frame: u64,
    /// Image width, px.
    pub image_width: u32,
    /// Image height, px.
    pub image_height: u32,
    /// Marker id when the robot could tell which marker it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker: Option<String>,
    /// Detection confidence in [0, 1].
    pub score: f64,
    /// Marker's box in the image.
    pub bbox: BBox,
    /// Occluded edges of the box.
    #[serde(default)]
    pub occlusion: Occlusion,
}

/// The drone measured the horizontal distance between a robot's camera and a marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MarkerRange {
    /// Protocol version.
    pub v: u32,
    /// Measuring robot (the drone).
    pub robot: String,
    /// Measurement time.
    pub stamp_ns: i64,
    /// Marker id.
    pub marker: String,
    /// Robot whose camera the distance is measured from.
    pub target_robot: String,
    /// Horizontal distance from that robot's camera to the marker centre, metres.
    pub range_m: f64,
    /// One-sigma uncertainty of `range_m`, metres.
    pub sigma_m: f64,
}

/// Any message a robot may publish, tagged by kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "msg", rename_all = "snake_case")]
pub enum Message {
    /// Camera model.
    Camera(CameraInfo),
    /// Robot pose.
    Pose(RobotPose),
    /// Detection frame.
    Detections(DetectionFrame),
    /// Marker dropped.
    MarkerDrop(MarkerDrop),
    /// Marker seen.
    MarkerSighting(MarkerSighting),
    /// Drone-supplied marker distance.
    MarkerRange(MarkerRange),
}

impl Message {
    /// Robot the message is from.
    pub fn robot(&self) -> &str {
        match self {
            Message::Camera(m) => &m.robot,
            Message::Pose(m) => &m.robot,
            Message::Detections(m) => &m.robot,
            Message::MarkerDrop(m) => &m.robot,
            Message::MarkerSighting(m) => &m.robot,
            Message::MarkerRange(m) => &m.robot,
        }
    }
    /// Capture time of the message.
    pub fn stamp_ns(&self) -> i64 {
        match self {
            Message::Camera(m) => m.stamp_ns,
            Message::Pose(m) => m.stamp_ns,
            Message::Detections(m) => m.stamp_ns,
            Message::MarkerDrop(m) => m.stamp_ns,
            Message::MarkerSighting(m) => m.stamp_ns,
            Message::MarkerRange(m) => m.stamp_ns,
        }
    }
    /// Short kind name used in logs and counters.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::Camera(_) => "camera",
            Message::Pose(_) => "pose",
            Message::Detections(_) => "detections",
            Message::MarkerDrop(_) => "marker_drop",
            Message::MarkerSighting(_) => "marker_sighting",
            Message::MarkerRange(_) => "marker_range",
        }
    }
}

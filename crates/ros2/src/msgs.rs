//! The ROS 2 messages sarmap reads and writes, field by field as their Jazzy definitions lay them
//! out in CDR (rosbags' type store for the common types; vision_msgs 4.1 for detections).

use crate::Ros2Error;
use crate::cdr::{Reader, Writer};

/// `builtin_interfaces/Time` + `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Header {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
    /// Frame id.
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut Reader) -> Result<Self, Ros2Error> {
        Ok(Header {
            sec: r.i32()?,
            nanosec: r.u32()?,
            frame_id: r.string()?,
        })
    }
    fn write(&self, w: &mut Writer) {
        w.i32(self.sec);
        w.u32(self.nanosec);
        w.string(&self.frame_id);
    }
    /// The stamp in ns since the Unix epoch.
    pub fn stamp_ns(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
    /// A header stamped `ns` in frame `frame_id`.
    pub fn at(ns: i64, frame_id: &str) -> Header {
        Header {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
            frame_id: frame_id.into(),
        }
    }
}

/// `geometry_msgs/Pose`: position and orientation `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    /// Position.
    pub position: [f64; 3],
    /// Orientation (Hamilton, `[x, y, z, w]`).
    pub orientation: [f64; 4],
}

impl Pose {
    fn read(r: &mut Reader) -> Result<Self, Ros2Error> {
        Ok(Pose {
            position: r.f64s()?,
            orientation: r.f64s()?,
        })
    }
    fn write(&self, w: &mut Writer) {
        w.f64s(&self.position);
        w.f64s(&self.orientation);
    }
}

/// `sensor_msgs/CameraInfo` (the fields sarmap uses; ROI and binning are read and checked).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// Header (stamp, optical frame).
    pub header: Header,
    /// Image height, px.
    pub height: u32,
    /// Image width, px.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`, …
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation.
    pub r: [f64; 9],
    /// Projection matrix.
    pub p: [f64; 12],
    /// Binning (0 or 1: none).
    pub binning: (u32, u32),
}

impl CameraInfo {
    /// Decodes a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, Ros2Error> {
        let r = &mut Reader::new(payload)?;
        let header = Header::read(r)?;
        let height = r.u32()?;
        let width = r.u32()?;
        let distortion_model = r.string()?;
        let d = r.f64_seq()?;
        let k = r.f64s()?;
        let rr = r.f64s()?;
        let p = r.f64s()?;
        let binning = (r.u32()?, r.u32()?);
        // RegionOfInterest: x_offset, y_offset, height, width, do_rectify.
        for _ in 0..4 {
            r.u32()?;
        }
        r.u8()?;
        Ok(CameraInfo {
            header,
            height,
            width,
            distortion_model,
            d,
            k,
            r: rr,
            p,
            binning,
        })
    }
}

/// `geometry_msgs/PoseStamped`, or the pose part of `nav_msgs/Odometry` with its covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseReading {
    /// Header (stamp, the frame the pose is in).
    pub header: Header,
    /// The pose.
    pub pose: Pose,
    /// Row-major 6×6 covariance (x, y, z, rot x, rot y, rot z), Odometry only.
    pub covariance: Option<[f64; 36]>,
}

impl PoseReading {
    /// Decodes `geometry_msgs/PoseStamped`.
    pub fn decode_pose_stamped(payload: &[u8]) -> Result<Self, Ros2Error> {
        let r = &mut Reader::new(payload)?;
        Ok(PoseReading {
            header: Header::read(r)?,
            pose: Pose::read(r)?,
            covariance: None,
        })
    }
    /// Decodes `nav_msgs/Odometry` (the twist is read and left).
    pub fn decode_odometry(payload: &[u8]) -> Result<Self, Ros2Error> {
        let r = &mut Reader::new(payload)?;
        let header = Header::read(r)?;
        let _child = r.string()?;
        let pose = Pose::read(r)?;
        let covariance: [f64; 36] = r.f64s()?;
        let _twist: [f64; 6] = r.f64s()?;
        let _twist_cov: [f64; 36] = r.f64s()?;
        Ok(PoseReading {
            header,
            pose,
            covariance: Some(covariance),
        })
    }
}

/// `sensor_msgs/NavSatFix`.
#[derive(Debug, Clone, PartialEq)]
pub struct NavSatFix {
    /// Header.
    pub header: Header,
    /// `NavSatStatus.status`: -1 no fix, 0 fix, 1 SBAS, 2 GBAS.
    pub status: i8,
    /// `NavSatStatus.service` bit mask.
    pub service: u16,
    /// Latitude, degrees.
    pub latitude: f64,
    /// Longitude, degrees.
    pub longitude: f64,
    /// Altitude above the WGS84 ellipsoid, m.
    pub altitude: f64,
    /// ENU position covariance, m², row-major.
    pub position_covariance: [f64; 9],
    /// 0 unknown, 1 approximated, 2 diagonal known, 3 known.
    pub position_covariance_type: u8,
}

impl NavSatFix {
    /// Decodes a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, Ros2Error> {
        let r = &mut Reader::new(payload)?;
        Ok(NavSatFix {
            header: Header::read(r)?,
            status: r.i8()?,
            service: r.u16()?,
            latitude: r.f64()?,
            longitude: r.f64()?,
            altitude: r.f64()?,
            position_covariance: r.f64s()?,
            position_covariance_type: r.u8()?,
        })
    }
    /// Encodes as CDR.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.i8(self.status);
        w.u16(self.service);
        w.f64(self.latitude);
        w.f64(self.longitude);
        w.f64(self.altitude);
        w.f64s(&self.position_covariance);
        w.u8(self.position_covariance_type);
        w.finish()
    }
}

/// One `vision_msgs/Detection2D`: the best hypothesis and the box.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection2D {
    /// Hypotheses `(class_id, score)` in message order.
    pub results: Vec<(String, f64)>,
    /// Box centre, px.
    pub center: [f64; 2],
    /// Box rotation, rad.
    pub theta: f64,
    /// Box size, px.
    pub size: [f64; 2],
    /// Tracking id (may be empty).
    pub id: String,
}

/// `vision_msgs/Detection2DArray` (vision_msgs 4.x: hypotheses with `class_id` strings).
#[derive(Debug, Clone, PartialEq)]
pub struct Detection2DArray {
    /// Header (stamp, camera optical frame).
    pub header: Header,
    /// Detections.
    pub detections: Vec<Detection2D>,
}

impl Detection2DArray {
    /// Decodes a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, Ros2Error> {
        let r = &mut Reader::new(payload)?;
        let header = Header::read(r)?;
        // A Detection2D is at least a header, two sequence counts, a box and an id: 80 bytes.
        let n = r.len(80)?;
        let mut detections = Vec::with_capacity(n);
        for _ in 0..n {
            let _h = Header::read(r)?;
            // ObjectHypothesisWithPose: class_id, score, PoseWithCovariance (pose + 36 doubles).
            let m = r.len(4 + 8 + 8 * 43)?;
            let mut results = Vec::with_capacity(m);
            for _ in 0..m {
                let class_id = r.string()?;
                let score = r.f64()?;
                let _pose = Pose::read(r)?;
                let _cov: [f64; 36] = r.f64s()?;
                results.push((class_id, score));
            }
            let center = r.f64s()?;
            let theta = r.f64()?;
            let size = r.f64s()?;
            let id = r.string()?;
            detections.push(Detection2D {
                results,
                center,
                theta,
                size,
                id,
            });
        }
        Ok(Detection2DArray { header, detections })
    }
}

/// `hri_msgs/Skeleton2D` (ROS4HRI, REP 155): one body's 18 OpenPose-COCO keypoints, image
/// coordinates normalised to [0, 1] with a confidence each.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton2D {
    /// Header (the image's acquisition time).
    pub header: Header,
    /// `(x, y, c)` per keypoint, OpenPose COCO-18 order (nose, neck, right shoulder, …).
    pub points: [(f32, f32, f32); 18],
}

impl Skeleton2D {
    /// Decodes a CDR payload (`NormalizedPointOfInterest2D[18]`: a fixed array, no count).
    pub fn decode(payload: &[u8]) -> Result<Self, Ros2Error> {
        let r = &mut Reader::new(payload)?;
        let header = Header::read(r)?;
        let mut points = [(0.0, 0.0, 0.0); 18];
        for p in &mut points {
            *p = (r.f32()?, r.f32()?, r.f32()?);
        }
        Ok(Skeleton2D { header, points })
    }
}

/// `visualization_msgs/Marker` as sarmap sends it (no points, texture or mesh).
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Header.
    pub header: Header,
    /// Namespace.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// 2 sphere, 9 text facing the viewer, …
    pub kind: i32,
    /// 0 add/modify, 2 delete, 3 delete all.
    pub action: i32,
    /// Pose.
    pub pose: Pose,
    /// Scale, m.
    pub scale: [f64; 3],
    /// RGBA, 0–1.
    pub color: [f32; 4],
    /// Lifetime (0: forever), s.
    pub lifetime_s: i32,
    /// Text (text markers).
    pub text: String,
}

/// Marker type: sphere.
pub const MARKER_SPHERE: i32 = 2;
/// Marker type: text facing the viewer.
pub const MARKER_TEXT: i32 = 9;
/// Marker action: add or modify.
pub const MARKER_ADD: i32 = 0;
/// Marker action: delete every marker.
pub const MARKER_DELETE_ALL: i32 = 3;

impl Marker {
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string(&self.ns);
        w.i32(self.id);
        w.i32(self.kind);
        w.i32(self.action);
        self.pose.write(w);
        w.f64s(&self.scale);
        for c in self.color {
            w.f32(c);
        }
        w.i32(self.lifetime_s);
        w.u32(0);
        w.u8(0); // frame_locked
        w.len(0); // points
        w.len(0); // colors
        w.string(""); // texture_resource
        Header::default().write(w); // texture: sensor_msgs/CompressedImage
        w.string("");
        w.len(0);
        w.len(0); // uv_coordinates
        w.string(&self.text);
        w.string(""); // mesh_resource
        w.string(""); // mesh_file.filename
        w.len(0); // mesh_file.data
        w.u8(0); // mesh_use_embedded_materials
    }
}

/// Encodes `visualization_msgs/MarkerArray`.
pub fn encode_marker_array(markers: &[Marker]) -> Vec<u8> {
    let mut w = Writer::new();
    w.len(markers.len());
    for m in markers {
        m.write(&mut w);
    }
    w.finish()
}

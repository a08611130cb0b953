//! ROS 2 messages → sarmap protocol messages, and the victim map → ROS 2 messages.
//!
//! Conventions (docs/protocol.md, "ROS 2"): the pose topics are in the mission's ENU frame
//! (REP 103/105 `map` with x east, y north; a robot whose map frame is rotated needs a static
//! transform before the bridge), body frame FLU (REP 103 `base_link`), stamps from the headers.

use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, GeoPoint, Intrinsics, OrientedBox,
    PROTOCOL_VERSION, PoseSource, RobotPose, Transform, VictimStatus, VictimsSnapshot,
};

use crate::Ros2Error;
use crate::msgs::{
    self, Detection2DArray, Header, MARKER_ADD, MARKER_DELETE_ALL, MARKER_SPHERE, MARKER_TEXT,
    Marker, NavSatFix, Pose, PoseReading,
};

/// A camera's sarmap identity: ROS carries no mount in `CameraInfo` (it lives in tf), so the
/// bridge config gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraBinding {
    /// Robot id.
    pub robot: String,
    /// sarmap camera id.
    pub camera: String,
    /// Camera optical frame → body (FLU).
    pub camera_to_body: Transform,
}

/// `sensor_msgs/CameraInfo` → the sarmap camera model.
pub fn camera_info(c: &msgs::CameraInfo, b: &CameraBinding) -> Result<CameraInfo, Ros2Error> {
    if c.binning.0 > 1 || c.binning.1 > 1 {
        return Err(Ros2Error::Unsupported(format!(
            "CameraInfo binning {}×{}: send the full-resolution model",
            c.binning.0, c.binning.1
        )));
    }
    let d = &c.d;
    let distortion = match c.distortion_model.as_str() {
        // rational_polynomial's first five are plumb_bob's; its k4–k6 must then be zero.
        "plumb_bob" | "rational_polynomial" | "" => {
            if d.iter().skip(5).any(|x| *x != 0.0) {
                return Err(Ros2Error::Unsupported(format!(
                    "{} with k4..k6 set: sarmap's model is k1, k2, p1, p2, k3",
                    c.distortion_model
                )));
            }
            let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
            Distortion {
                k1: at(0),
                k2: at(1),
                p1: at(2),
                p2: at(3),
                k3: at(4),
            }
        }
        other => {
            return Err(Ros2Error::Unsupported(format!(
                "distortion model {other:?} (plumb_bob or rational_polynomial)"
            )));
        }
    };
    Ok(CameraInfo {
        v: PROTOCOL_VERSION,
        robot: b.robot.clone(),
        camera: b.camera.clone(),
        stamp_ns: c.header.stamp_ns(),
        width: c.width,
        height: c.height,
        intrinsics: Intrinsics {
            fx: c.k[0],
            fy: c.k[4],
            cx: c.k[2],
            cy: c.k[5],
            skew: c.k[1],
        },
        distortion,
        camera_to_body: b.camera_to_body,
        ground_homography: None,
        ground_z_m: 0.0,
    })
}

/// `vision_msgs/Detection2DArray` → a detection frame of an image `width` × `height`.
///
/// The best-scored hypothesis names the class: a numeric `class_id` is looked up in
/// `class_names` (a detector trained on COCO sends `0` for a person) and kept as `class_id`.
/// A rotated box (`theta` ≠ 0) is sent as an oriented box with its axis-aligned hull. Boxes are
/// clipped to the image; one with no area left is dropped and counted in the returned number.
pub fn detections(
    d: &Detection2DArray,
    b: &CameraBinding,
    frame: u64,
    (width, height): (u32, u32),
    class_names: &[String],
) -> (DetectionFrame, usize) {
    let (w, h) = (width as f64, height as f64);
    let mut dropped = 0;
    let detections = d
        .detections
        .iter()
        .filter_map(|x| {
            let best = x
                .results
                .iter()
                .filter(|(_, s)| s.is_finite())
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let Some((class, score)) = best else {
                dropped += 1;
                return None;
            };
            let class_id = class.parse::<u32>().ok();
            let name = class_id
                .and_then(|i| class_names.get(i as usize).cloned())
                .unwrap_or_else(|| class.clone());
            let [cx, cy] = x.center;
            let [sx, sy] = x.size;
            let (c, s) = (x.theta.cos().abs(), x.theta.sin().abs());
            let (hw, hh) = ((sx * c + sy * s) / 2.0, (sx * s + sy * c) / 2.0);
            let bbox = BBox {
                x_min: (cx - hw).max(0.0),
                y_min: (cy - hh).max(0.0),
                x_max: (cx + hw).min(w),
                y_max: (cy + hh).min(h),
            };
            let finite = [cx, cy, sx, sy, x.theta].iter().all(|v| v.is_finite());
            if !finite || bbox.x_max <= bbox.x_min || bbox.y_max <= bbox.y_min {
                dropped += 1;
                return None;
            }
            let obb = (x.theta != 0.0).then_some(OrientedBox {
                cx,
                cy,
                width: sx,
                height: sy,
                angle_rad: x.theta,
            });
            Some(Detection {
                class: name,
                class_id,
                score: score.clamp(0.0, 1.0),
                bbox,
                obb,
                keypoints: None,
            })
        })
        .collect();
    (
        DetectionFrame {
            v: PROTOCOL_VERSION,
            robot: b.robot.clone(),
            camera: b.camera.clone(),
            stamp_ns: d.header.stamp_ns(),
            frame,
            image_width: width,
            image_height: height,
            detections,
        },
        dropped,
    )
}

/// `geometry_msgs/PoseStamped` or `nav_msgs/Odometry` → the robot's pose in the mission frame.
pub fn pose(p: &PoseReading, robot: &str, source: PoseSource) -> RobotPose {
    RobotPose {
        v: PROTOCOL_VERSION,
        robot: robot.into(),
        stamp_ns: p.header.stamp_ns(),
        position_enu: Some(p.pose.position),
        geodetic: None,
        height_agl_m: None,
        orientation: p.pose.orientation,
        // ROS leaves an unknown covariance all zero (or -1 in [0]): not a perfect pose.
        covariance: p
            .covariance
            .filter(|c| c[0] > 0.0 && c.iter().all(|v| v.is_finite()))
            .map(|c| c.to_vec()),
        source,
        fix: None,
        // ROS carries no tracking state in a pose message; the covariance says how good it is.
        quality: None,
    }
}

/// `sensor_msgs/NavSatFix` (with the attitude of the robot's latest pose) → a GPS pose; `None`
/// without a fix (`status` −1).
pub fn navsat(f: &NavSatFix, robot: &str, orientation: [f64; 4]) -> Option<RobotPose> {
    if f.status < 0 {
        return None;
    }
    let covariance = (f.position_covariance_type > 0).then(|| {
        let mut c = vec![0.0; 36];
        for r in 0..3 {
            for k in 0..3 {
                c[r * 6 + k] = f.position_covariance[r * 3 + k];
            }
        }
        // Attitude is not what the receiver measured: a wide prior, not zero.
        for i in 3..6 {
            c[i * 6 + i] = 0.1;
        }
        c
    });
    Some(RobotPose {
        v: PROTOCOL_VERSION,
        robot: robot.into(),
        stamp_ns: f.header.stamp_ns(),
        position_enu: None,
        geodetic: Some(GeoPoint {
            lat_deg: f.latitude,
            lon_deg: f.longitude,
            alt_m: f.altitude,
        }),
        height_agl_m: None,
        orientation,
        covariance,
        source: PoseSource::Gps,
        // NavSatStatus has no satellite count or HDOP, which sarmap's fix details need; the
        // covariance carries the receiver's accuracy instead.
        fix: None,
        quality: None,
    })
}

fn status_color(s: VictimStatus) -> [f32; 4] {
    // The crew UI's status colours (docs/exports.md).
    let (r, g, b) = match s {
        VictimStatus::Detected => (0xe8, 0x59, 0x0c),
        VictimStatus::Confirmed => (0xc9, 0x2a, 0x2a),
        VictimStatus::Rescued => (0x2b, 0x8a, 0x3e),
        VictimStatus::FalseAlarm => (0x86, 0x8e, 0x96),
    };
    [r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0, 0.9]
}

fn status_word(s: VictimStatus) -> &'static str {
    match s {
        VictimStatus::Detected => "detected",
        VictimStatus::Confirmed => "confirmed",
        VictimStatus::Rescued => "rescued",
        VictimStatus::FalseAlarm => "false alarm",
    }
}

/// The victim map as RViz markers in `frame_id` (the mission ENU frame): a DELETEALL first (a
/// victim gone from the map leaves the display), then per victim a sphere 2σ across (at least
/// 0.3 m) in its status colour and a label 1 m above.
pub fn victim_markers(v: &VictimsSnapshot, frame_id: &str) -> Vec<Marker> {
    let header = Header::at(v.stamp_ns, frame_id);
    let mut out = vec![Marker {
        header: header.clone(),
        ns: "sarmap_victims".into(),
        id: 0,
        kind: MARKER_SPHERE,
        action: MARKER_DELETE_ALL,
        pose: Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        },
        scale: [1.0; 3],
        color: [0.0; 4],
        lifetime_s: 0,
        text: String::new(),
    }];
    for x in &v.victims {
        let id = i32::try_from(x.id).unwrap_or(i32::MAX);
        let [px, py, pz] = x.position_enu;
        let sx = (2.0 * x.covariance_xy[0].max(0.0).sqrt()).max(0.3);
        let sy = (2.0 * x.covariance_xy[3].max(0.0).sqrt()).max(0.3);
        let color = status_color(x.status);
        out.push(Marker {
            header: header.clone(),
            ns: "sarmap_victims".into(),
            id,
            kind: MARKER_SPHERE,
            action: MARKER_ADD,
            pose: Pose {
                position: [px, py, pz],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            scale: [sx, sy, 0.3],
            color,
            lifetime_s: 0,
            text: String::new(),
        });
        out.push(Marker {
            header: header.clone(),
            ns: "sarmap_victim_labels".into(),
            id,
            kind: MARKER_TEXT,
            action: MARKER_ADD,
            pose: Pose {
                position: [px, py, pz + 1.0],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            scale: [0.0, 0.0, 0.4],
            color: [1.0; 4],
            lifetime_s: 0,
            text: format!("V{} {} ({})", x.id, x.class, status_word(x.status)),
        });
    }
    out
}

/// One `NavSatFix` per victim with a WGS84 position, `frame_id` = `victim_<id>`: the form GIS
/// and geographic ROS tools take.
pub fn victim_fixes(v: &VictimsSnapshot) -> Vec<NavSatFix> {
    v.victims
        .iter()
        .filter_map(|x| {
            let g = x.geodetic?;
            let c = x.covariance_xy;
            Some(NavSatFix {
                header: Header::at(x.last_seen_ns, &format!("victim_{}", x.id)),
                status: 0,
                service: 0,
                latitude: g.lat_deg,
                longitude: g.lon_deg,
                altitude: g.alt_m,
                // The map's horizontal covariance; no vertical estimate (a wide 10 m²).
                position_covariance: [c[0], c[1], 0.0, c[2], c[3], 0.0, 0.0, 0.0, 100.0],
                position_covariance_type: 3,
            })
        })
        .collect()
}

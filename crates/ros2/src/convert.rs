//! ROS 2 messages → sarmap protocol messages, and the victim map → ROS 2 messages.
//!
//! Conventions (docs/protocol.md, "ROS 2"): the pose topics are in the mission's ENU frame
//! (REP 103/105 `map` with x east, y north; a robot whose map frame is rotated needs a static
//! transform before the bridge), body frame FLU (REP 103 `base_link`), stamps from the headers.

use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, GeoPoint, Intrinsics, Keypoint,
    OrientedBox, PROTOCOL_VERSION, PoseSource, RobotPose, Transform, VictimStatus, VictimsSnapshot,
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

/// OpenPose COCO-18 index (REP 155 `Skeleton2D`) of each COCO-17 keypoint sarmap uses: the
/// neck (18's index 1) has no COCO-17 counterpart.
const COCO17_FROM_OPENPOSE18: [usize; 17] =
    [0, 14, 15, 16, 17, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10];

/// One body's `hri_msgs/Skeleton2D` in an image `width` × `height` → a person detection with
/// its COCO-17 keypoints. The box is the visible keypoints' extent widened by 15 % of it on each
/// side, 10 % above (the crown is above the eyes) and 5 % below (the soles below the ankles),
/// clipped to the image; the score is the visible keypoints' mean confidence. `None` with fewer
/// than two visible keypoints (confidence > 0, inside the image).
pub fn skeleton_detection(s: &msgs::Skeleton2D, (width, height): (u32, u32)) -> Option<Detection> {
    let (w, h) = (width as f64, height as f64);
    let kps: Vec<Option<Keypoint>> = COCO17_FROM_OPENPOSE18
        .iter()
        .map(|&i| {
            let (x, y, c) = s.points[i];
            let (x, y, c) = (x as f64, y as f64, c as f64);
            let ok =
                c > 0.0 && c.is_finite() && (0.0..=1.0).contains(&x) && (0.0..=1.0).contains(&y);
            ok.then(|| Keypoint(x * w, y * h, c.min(1.0)))
        })
        .collect();
    let seen: Vec<&Keypoint> = kps.iter().flatten().collect();
    if seen.len() < 2 {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for k in &seen {
        x0 = x0.min(k.0);
        x1 = x1.max(k.0);
        y0 = y0.min(k.1);
        y1 = y1.max(k.1);
    }
    let (bw, bh) = ((x1 - x0).max(1.0), (y1 - y0).max(1.0));
    let bbox = BBox {
        x_min: (x0 - 0.15 * bw).max(0.0),
        y_min: (y0 - 0.10 * bh).max(0.0),
        x_max: (x1 + 0.15 * bw).min(w),
        y_max: (y1 + 0.05 * bh).min(h),
    };
    let score = seen.iter().map(|k| k.2).sum::<f64>() / seen.len() as f64;
    Some(Detection {
        class: "person".into(),
        class_id: Some(0),
        score,
        bbox,
        obb: None,
        keypoints: Some(kps),
    })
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
    let [r, g, b] = s.rgb();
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
            text: format!("{} {} ({})", x.label(), x.class, status_word(x.status)),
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

/// Gathers the detections of one image that arrive as several messages (a detector's
/// `Detection2DArray` and one REP 155 `Skeleton2D` per body) into one frame: the tracker takes
/// one scan per robot, camera and instant and refuses a second as a duplicate.
///
/// A detector's frame is never held back (waiting would make it late for the tracker): it leaves
/// at once with the skeletons of its image that arrived before it, each joined to the person
/// box that holds most (at least 60 %) of its visible keypoints (the detector's box and score
/// kept; without one, a detection of its own). A skeleton arriving after its image's boxes left
/// is dropped and counted. Without a detector (`with_boxes` false) the skeletons of one image
/// are gathered until a message of a later image, [`Self::release_older`] (the bridge's timer)
/// or [`Self::release`] (end of a bag).
#[derive(Debug, Default)]
pub struct FrameMerger {
    with_boxes: bool,
    // Skeletons (or, without a detector, the gathered frame) of one image, and when it opened.
    pending: Option<(DetectionFrame, i64)>,
    // Stamp of the newest frame sent: skeletons of it or older come too late.
    sent_stamp: i64,
    frame: u64,
}

fn inside_share(kps: &[Option<Keypoint>], b: &BBox) -> f64 {
    let seen: Vec<&Keypoint> = kps.iter().flatten().collect();
    if seen.is_empty() {
        return 0.0;
    }
    let n = seen
        .iter()
        .filter(|k| k.0 >= b.x_min && k.0 <= b.x_max && k.1 >= b.y_min && k.1 <= b.y_max)
        .count();
    n as f64 / seen.len() as f64
}

impl FrameMerger {
    /// A merger; `with_boxes`: a detector's frames come too (skeletons join them).
    pub fn new(with_boxes: bool) -> Self {
        FrameMerger {
            with_boxes,
            pending: None,
            sent_stamp: i64::MIN,
            frame: 0,
        }
    }

    /// Adds a frame received at `now_ns`: all boxes of a detector's message (`from_box`), or one
    /// skeleton's detection. Returns the frames to send and how many skeletons were dropped
    /// (their image's boxes had left, or never came before a later image).
    pub fn push(
        &mut self,
        mut frame: DetectionFrame,
        from_box: bool,
        now_ns: i64,
    ) -> (Vec<DetectionFrame>, usize) {
        let mut dropped = 0;
        if from_box {
            if let Some((p, _)) = self.pending.take() {
                if p.stamp_ns == frame.stamp_ns {
                    for d in p.detections {
                        join(&mut frame, d);
                    }
                } else if p.stamp_ns > frame.stamp_ns {
                    self.pending = Some((p, now_ns));
                } else {
                    dropped += p.detections.len();
                }
            }
            return (vec![self.send(frame)], dropped);
        }
        if frame.stamp_ns <= self.sent_stamp {
            return (vec![], frame.detections.len());
        }
        let mut out = Vec::new();
        match self.pending.take() {
            Some((mut p, opened)) if p.stamp_ns == frame.stamp_ns => {
                p.detections.extend(frame.detections);
                self.pending = Some((p, opened));
            }
            Some((p, _)) if p.stamp_ns > frame.stamp_ns => {
                dropped += frame.detections.len();
                self.pending = Some((p, now_ns));
            }
            older => {
                if let Some((p, _)) = older {
                    if self.with_boxes {
                        dropped += p.detections.len();
                    } else {
                        out.push(self.send(p));
                    }
                }
                self.pending = Some((frame, now_ns));
            }
        }
        (out, dropped)
    }

    /// Without a detector: the gathered skeletons if opened more than `age_ns` before `now_ns`
    /// (with one, skeletons only wait for their boxes: nothing is released here).
    pub fn release_older(&mut self, now_ns: i64, age_ns: i64) -> Option<DetectionFrame> {
        match &self.pending {
            Some((_, opened)) if !self.with_boxes && now_ns.saturating_sub(*opened) > age_ns => {
                self.release()
            }
            _ => None,
        }
    }

    /// Without a detector: the gathered skeletons, whatever their age (the end of a bag).
    pub fn release(&mut self) -> Option<DetectionFrame> {
        if self.with_boxes {
            return None;
        }
        let (f, _) = self.pending.take()?;
        Some(self.send(f))
    }

    fn send(&mut self, mut f: DetectionFrame) -> DetectionFrame {
        self.frame += 1;
        f.frame = self.frame;
        self.sent_stamp = self.sent_stamp.max(f.stamp_ns);
        f
    }
}

/// Joins skeleton detection `d` to the person box of `f` that holds most of its keypoints.
fn join(f: &mut DetectionFrame, d: Detection) {
    let kps = d.keypoints.as_deref().unwrap_or(&[]);
    let best = f
        .detections
        .iter()
        .enumerate()
        .filter(|(_, x)| x.keypoints.is_none() && x.class == "person")
        .map(|(i, x)| (i, inside_share(kps, &x.bbox)))
        .filter(|(_, s)| *s >= 0.6)
        .max_by(|a, b| a.1.total_cmp(&b.1));
    match best {
        Some((i, _)) => f.detections[i].keypoints = d.keypoints,
        None => f.detections.push(d),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(stamp: i64, dets: Vec<Detection>) -> DetectionFrame {
        DetectionFrame {
            v: 1,
            robot: "ugv".into(),
            camera: "front".into(),
            stamp_ns: stamp,
            frame: 0,
            image_width: 640,
            image_height: 480,
            detections: dets,
        }
    }

    fn person_box(x0: f64) -> Detection {
        Detection {
            class: "person".into(),
            class_id: None,
            score: 0.9,
            bbox: BBox {
                x_min: x0,
                y_min: 100.0,
                x_max: x0 + 60.0,
                y_max: 300.0,
            },
            obb: None,
            keypoints: None,
        }
    }

    fn skeleton_at(x: f64) -> Detection {
        let mut pts = [(0.0f32, 0.0f32, 0.0f32); 18];
        for (i, p) in pts.iter_mut().enumerate() {
            *p = (
                (x as f32 + (i % 3) as f32 * 5.0) / 640.0,
                (120.0 + 9.0 * i as f32) / 480.0,
                0.8,
            );
        }
        let s = msgs::Skeleton2D {
            header: Header::default(),
            points: pts,
        };
        skeleton_detection(&s, (640, 480)).unwrap()
    }

    #[test]
    fn skeletons_join_the_boxes_that_follow_them_and_late_ones_are_counted() {
        let mut m = FrameMerger::new(true);
        let sk = |t, x| frame(t, vec![skeleton_at(x)]);
        // Skeletons first, then the boxes of the same image: one frame, sent with the boxes.
        for (x, t) in [(420.0, 10), (110.0, 10), (250.0, 10)] {
            assert_eq!(m.push(sk(t, x), false, 0), (vec![], 0));
        }
        let (out, dropped) = m.push(
            frame(10, vec![person_box(100.0), person_box(400.0)]),
            true,
            0,
        );
        assert_eq!(dropped, 0);
        let f = &out[0];
        assert_eq!((f.stamp_ns, f.frame), (10, 1));
        assert_eq!(
            f.detections.len(),
            3,
            "two boxes with their skeletons and a lone skeleton"
        );
        let at = |x: f64| f.detections.iter().find(|d| d.bbox.x_min == x).unwrap();
        assert!(at(100.0).keypoints.is_some() && at(400.0).keypoints.is_some());
        assert_eq!(
            at(100.0).score,
            0.9,
            "the detector's box and score are kept"
        );
        // A skeleton after its image's boxes left is dropped; boxes never wait.
        assert_eq!(m.push(sk(10, 110.0), false, 0), (vec![], 1));
        let (out, _) = m.push(frame(11, vec![person_box(100.0)]), true, 0);
        assert_eq!((out.len(), out[0].frame), (1, 2));
        // Skeletons whose boxes never came are dropped when a later image's boxes arrive.
        m.push(sk(12, 110.0), false, 0);
        assert_eq!(m.push(frame(13, vec![]), true, 0).1, 1);
        assert!(m.release().is_none() && m.release_older(i64::MAX, 0).is_none());

        // Without a detector the skeletons of one image are gathered into one frame.
        let mut m = FrameMerger::new(false);
        m.push(sk(5, 110.0), false, 1_000);
        m.push(sk(5, 400.0), false, 1_010);
        assert!(m.release_older(1_050, 100).is_none());
        let f = m.release_older(1_200, 100).unwrap();
        assert_eq!((f.detections.len(), f.frame), (2, 1));
        m.push(sk(6, 110.0), false, 2_000);
        let (out, _) = m.push(sk(7, 110.0), false, 2_100);
        assert_eq!(
            out[0].stamp_ns, 6,
            "a later image releases the gathered one"
        );
        assert_eq!(
            m.push(sk(6, 1.0), false, 2_200).1,
            1,
            "an image already sent is late"
        );
        assert_eq!(m.release().unwrap().stamp_ns, 7);
    }
}

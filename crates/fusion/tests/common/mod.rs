//! Hand-built two-robot streams: a drone hovering 3 m above (0, 0) looking down (1920×1080,
//! calibrated floor homography) and a ground robot static at (0, -3) looking +y (640×480,
//! 90° wide angle, camera 0.3 m up), balls (0.21 m) on 1 m circles at 6 rpm.
#![allow(dead_code, clippy::unwrap_used)]

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sarmap_body::SplitMix64;
use sarmap_fusion::{FusionConfig, RobotConfig, RobotKind};
use sarmap_geometry::{Homography, PinholeCamera};
use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, Intrinsics, Message, PROTOCOL_VERSION,
    PoseSource, RobotPose, Transform,
};

pub const T0: i64 = 1_760_000_000_000_000_000;
pub const BALL_R: f64 = 0.105;
pub const OMEGA: f64 = 2.0 * std::f64::consts::PI * 6.0 / 60.0;

pub struct Cam {
    pub robot: &'static str,
    pub model: PinholeCamera,
    pub cam_to_world: Isometry3<f64>,
    pub fps: f64,
}

fn quat(r: &Rotation3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(r);
    [q.i, q.j, q.k, q.w]
}

pub fn drone_cam() -> Cam {
    drone_cam_at([0.0, 0.0, 3.0], 30.0)
}

/// The drone's downward camera (1920×1080, fx 1000) at `position`, `fps` frames per second.
pub fn drone_cam_at(position: [f64; 3], fps: f64) -> Cam {
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::x(),
        -Vector3::y(),
        -Vector3::z(),
    ]));
    Cam {
        robot: "drone",
        model: PinholeCamera::ideal(1920, 1080, 1000.0, 1000.0, 960.0, 540.0).unwrap(),
        cam_to_world: Isometry3::from_parts(
            Translation3::new(position[0], position[1], position[2]),
            rot.into(),
        ),
        fps,
    }
}

pub fn ground_cam() -> Cam {
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::x(),
        -Vector3::z(),
        Vector3::y(),
    ]));
    Cam {
        robot: "ugv",
        model: PinholeCamera::from_hfov(640, 480, std::f64::consts::FRAC_PI_2).unwrap(),
        cam_to_world: Isometry3::from_parts(Translation3::new(0.0, -3.0, 0.3), rot.into()),
        fps: 15.0,
    }
}

pub fn camera_info(c: &Cam, with_homography: bool) -> CameraInfo {
    let i = c.model.intrinsics;
    let h = Homography::from_camera_pose(&i, &c.cam_to_world, 0.0).unwrap();
    let rows = [
        [h.m[(0, 0)], h.m[(0, 1)], h.m[(0, 2)]],
        [h.m[(1, 0)], h.m[(1, 1)], h.m[(1, 2)]],
        [h.m[(2, 0)], h.m[(2, 1)], h.m[(2, 2)]],
    ];
    // Body = camera position, identity orientation: camera_to_body carries the mounting.
    CameraInfo {
        v: PROTOCOL_VERSION,
        robot: c.robot.into(),
        camera: "cam0".into(),
        stamp_ns: T0 - 1_000_000_000,
        width: c.model.width,
        height: c.model.height,
        intrinsics: Intrinsics {
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            skew: 0.0,
        },
        distortion: Distortion::default(),
        camera_to_body: Transform {
            translation: [0.0; 3],
            rotation: quat(&c.cam_to_world.rotation.to_rotation_matrix()),
        },
        ground_homography: with_homography.then_some(rows),
        ground_z_m: 0.0,
    }
}

pub fn pose(c: &Cam, stamp_ns: i64) -> RobotPose {
    let t = c.cam_to_world.translation.vector;
    RobotPose {
        v: PROTOCOL_VERSION,
        robot: c.robot.into(),
        stamp_ns,
        position_enu: Some([t.x, t.y, t.z]),
        geodetic: None,
        height_agl_m: None,
        orientation: [0.0, 0.0, 0.0, 1.0],
        covariance: None,
        source: PoseSource::Sim,
        fix: None,
        quality: None,
    }
}

/// Box of a sphere of radius `r` centred at `p` (world) as seen by `c`, with pixel noise.
pub fn ball_box(
    c: &Cam,
    p: &Point3<f64>,
    r: f64,
    noise: f64,
    rng: &mut SplitMix64,
) -> Option<BBox> {
    let pc = c.cam_to_world.inverse() * p;
    let centre = c.model.project(&pc)?;
    let rad = r * c.model.focal_px() / pc.z;
    let mut b = [
        centre.x - rad,
        centre.y - rad,
        centre.x + rad,
        centre.y + rad,
    ];
    for v in &mut b {
        *v += noise * rng.normal();
    }
    let (w, h) = (f64::from(c.model.width), f64::from(c.model.height));
    if b[0] < 0.0 || b[1] < 0.0 || b[2] > w || b[3] > h || b[2] <= b[0] || b[3] <= b[1] {
        return None;
    }
    Some(BBox {
        x_min: b[0],
        y_min: b[1],
        x_max: b[2],
        y_max: b[3],
    })
}

/// Position of ball `k` of `n` at time `t` s: on a 1 m circle around `centre`, phase-shifted.
pub fn ball_at(centre: [f64; 2], phase: f64, t: f64) -> Point3<f64> {
    let a = OMEGA * t + phase;
    Point3::new(centre[0] + a.cos(), centre[1] + a.sin(), BALL_R)
}

pub struct Scenario {
    pub duration_s: f64,
    pub noise_px: f64,
    pub seed: u64,
    pub use_drone: bool,
    pub use_ground: bool,
    /// Drone sees nothing in this window (s).
    pub drone_blind: Option<(f64, f64)>,
    /// Ball circle centres and phases.
    pub balls: Vec<([f64; 2], f64)>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            duration_s: 20.0,
            noise_px: 1.0,
            seed: 7,
            use_drone: true,
            use_ground: true,
            drone_blind: None,
            balls: vec![([0.0, 0.0], 0.0)],
        }
    }
}

/// Messages in capture-time order, with receive time = capture time + 20 ms.
/// A ball detection (score 0.9) in box `b`.
pub fn ball_detection(b: BBox) -> Detection {
    Detection {
        class: "sports ball".into(),
        class_id: Some(32),
        score: 0.9,
        bbox: b,
        obb: None,
        keypoints: None,
    }
}

/// Detection frame number `frame` of `c`'s camera `cam0` captured at `stamp`.
pub fn frame(c: &Cam, frame: u64, stamp: i64, detections: Vec<Detection>) -> Message {
    Message::Detections(DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: c.robot.into(),
        camera: "cam0".into(),
        stamp_ns: stamp,
        frame,
        image_width: c.model.width,
        image_height: c.model.height,
        detections,
    })
}

pub fn stream(s: &Scenario) -> Vec<(Message, i64)> {
    let mut rng = SplitMix64::new(s.seed);
    let mut msgs: Vec<(i64, u8, Message)> = Vec::new();
    let mut cams = Vec::new();
    if s.use_drone {
        cams.push(drone_cam());
    }
    if s.use_ground {
        cams.push(ground_cam());
    }
    for (ci, c) in cams.iter().enumerate() {
        msgs.push((
            T0 - 1_000_000_000,
            ci as u8,
            Message::Camera(camera_info(c, true)),
        ));
        let n = (s.duration_s * c.fps) as u64;
        for k in 0..n {
            let t = k as f64 / c.fps;
            let stamp = T0 + (t * 1e9) as i64;
            if k % 3 == 0 {
                msgs.push((stamp, ci as u8, Message::Pose(pose(c, stamp))));
            }
            let blind = c.robot == "drone" && s.drone_blind.is_some_and(|(a, b)| t >= a && t < b);
            let mut detections = Vec::new();
            if !blind {
                for (centre, phase) in &s.balls {
                    let p = ball_at(*centre, *phase, t);
                    if let Some(b) = ball_box(c, &p, BALL_R, s.noise_px, &mut rng) {
                        detections.push(ball_detection(b));
                    }
                }
            }
            msgs.push((stamp, ci as u8, frame(c, k + 1, stamp, detections)));
        }
    }
    msgs.sort_by_key(|(t, ci, _)| (*t, *ci));
    msgs.into_iter()
        .map(|(t, _, m)| (m, t + 20_000_000))
        .collect()
}

pub fn config() -> FusionConfig {
    FusionConfig {
        mission: "test".into(),
        robots: vec![
            RobotConfig {
                id: "drone".into(),
                kind: RobotKind::Drone,
                cameras: vec![],
                noise: None,
            },
            RobotConfig {
                id: "ugv".into(),
                kind: RobotKind::Ground,
                cameras: vec![],
                noise: None,
            },
        ],
        ..FusionConfig::default()
    }
}

/// Feeds a stream, advancing after every message to its capture time; flushes at the end.
pub fn run(
    f: &mut sarmap_fusion::Fusion,
    msgs: &[(Message, i64)],
) -> Vec<sarmap_fusion::FusionEvent> {
    let mut events = Vec::new();
    for (m, recv) in msgs {
        let _ = f.ingest(m, *recv);
        events.extend(f.advance(m.stamp_ns()));
    }
    events.extend(f.flush());
    events
}

/// Mean horizontal error of the logged localizations of `robot` against the nearest ball.
pub fn localization_error(f: &sarmap_fusion::Fusion, s: &Scenario, robot: &str) -> (f64, usize) {
    let mut sum = 0.0;
    let mut n = 0;
    for l in f.last_localizations().filter(|l| l.robot == robot) {
        let t = (l.stamp_ns - T0) as f64 * 1e-9;
        let e = s
            .balls
            .iter()
            .map(|(c, ph)| {
                let p = ball_at(*c, *ph, t);
                (p.x - l.position[0]).hypot(p.y - l.position[1])
            })
            .fold(f64::INFINITY, f64::min);
        sum += e;
        n += 1;
    }
    (sum / n.max(1) as f64, n)
}

/// Mean error of a victim's filtered history against ball 0's truth, skipping the first second.
pub fn track_error(f: &sarmap_fusion::Fusion, id: u64, s: &Scenario, ball: usize) -> f64 {
    let h = f.victim_history(id).unwrap();
    let (c, ph) = s.balls[ball];
    let errs: Vec<f64> = h
        .iter()
        .filter(|(t, _)| *t > T0 + 1_000_000_000)
        .map(|(t, p)| {
            let q = ball_at(c, ph, (*t - T0) as f64 * 1e-9);
            (q.x - p[0]).hypot(q.y - p[1])
        })
        .collect();
    errs.iter().sum::<f64>() / errs.len().max(1) as f64
}

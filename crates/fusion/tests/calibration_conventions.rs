//! Calibrations and camera set-ups as other teams send them: a homography normalised by a
//! calibration tool (OpenCV's h33 = 1, which flips its sign for a camera that sees the horizon),
//! a ground robot's camera level with the ball's centre, and every dropped detection counted
//! where an operator sees it.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use nalgebra::{Isometry3, Matrix3, Point2, Rotation3, Translation3, Vector3};
use sarmap_body::SplitMix64;
use sarmap_fusion::{Fusion, RobotConfig, RobotKind};
use sarmap_geometry::{Homography, PinholeCamera};
use sarmap_protocol::{Detection, DetectionFrame, Message, PROTOCOL_VERSION};

/// The CyberZoo ground robot of the foreign streams: 854 × 480, f = 427 px, camera 0.10 m up
/// at (0, -3), level, looking +y: the ball centre (0.105 m) is just above its horizon.
fn low_cam() -> Cam {
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::x(),
        -Vector3::z(),
        Vector3::y(),
    ]));
    Cam {
        robot: "ugv",
        model: PinholeCamera::ideal(854, 480, 427.0, 427.0, 427.0, 240.0).unwrap(),
        cam_to_world: Isometry3::from_parts(Translation3::new(0.0, -3.0, 0.10), rot.into()),
        fps: 15.0,
    }
}

fn frame(c: &Cam, k: u64, stamp: i64, detections: Vec<Detection>) -> Message {
    Message::Detections(DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: c.robot.into(),
        camera: "cam0".into(),
        stamp_ns: stamp,
        frame: k,
        image_width: c.model.width,
        image_height: c.model.height,
        detections,
    })
}

fn ball(b: sarmap_protocol::BBox, class: &str) -> Detection {
    Detection {
        class: class.into(),
        class_id: None,
        score: 0.8,
        bbox: b,
        obb: None,
        keypoints: None,
    }
}

/// Where the backpack stands (its box bottom touches the floor there).
const BACKPACK: [f64; 2] = [-1.0, 0.5];

/// A 0.3 × 0.5 m backpack standing on the floor: its box bottom is a floor pixel.
fn backpack(c: &Cam) -> Detection {
    let w2c = c.cam_to_world.inverse();
    let px = |x: f64, z: f64| {
        c.model
            .project(&(w2c * nalgebra::Point3::new(x, BACKPACK[1], z)))
            .unwrap()
    };
    let (bl, tr) = (px(BACKPACK[0] - 0.15, 0.0), px(BACKPACK[0] + 0.15, 0.5));
    ball(
        sarmap_protocol::BBox {
            x_min: bl.x,
            y_min: tr.y,
            x_max: tr.x,
            y_max: bl.y,
        },
        "backpack",
    )
}

/// 10 s of the ball on a 1 m circle seen by `c`, whose camera model carries `homography`.
fn run_low_camera(c: &Cam, homography: [[f64; 3]; 3]) -> (Fusion, Vec<(i64, Point2<f64>)>) {
    let mut cfg = config();
    cfg.robots = vec![RobotConfig {
        id: "ugv".into(),
        kind: RobotKind::Ground,
        cameras: vec![],
        noise: None,
    }];
    let mut f = Fusion::new(cfg).unwrap();
    let mut info = camera_info(c, true);
    info.ground_homography = Some(homography);
    f.ingest(&Message::Camera(info), T0).unwrap();
    let mut rng = SplitMix64::new(11);
    let mut truth = Vec::new();
    for k in 0..150u64 {
        let t = k as f64 / c.fps;
        let stamp = T0 + (t * 1e9) as i64;
        f.ingest(&Message::Pose(pose(c, stamp)), stamp).unwrap();
        let p = ball_at([0.0, 0.0], 0.0, t);
        let b = ball_box(c, &p, BALL_R, 0.5, &mut rng).unwrap();
        f.ingest(
            &frame(c, k, stamp, vec![ball(b, "sports ball"), backpack(c)]),
            stamp,
        )
        .unwrap();
        truth.push((stamp, Point2::new(p.x, p.y)));
        f.advance(stamp);
    }
    f.flush();
    (f, truth)
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

#[test]
fn a_homography_normalised_to_h33_one_localizes_every_floor_pixel_of_a_low_camera() {
    let c = low_cam();
    let h = Homography::from_camera_pose(&c.model.intrinsics, &c.cam_to_world, 0.0).unwrap();
    let opencv = h.m / h.m[(2, 2)];
    // The defect this guards: with h33 = 1 a floor pixel of this camera has w < 0.
    let floor_px = nalgebra::Vector3::new(427.0, 400.0, 1.0);
    assert!(
        (opencv * floor_px).z < 0.0,
        "test set-up no longer has a negative scale"
    );

    let (f, truth) = run_low_camera(&c, rows(&opencv));
    let localized: Vec<_> = f
        .last_localizations()
        .filter(|l| l.class == "sports ball")
        .collect();
    let packs: Vec<_> = f
        .last_localizations()
        .filter(|l| l.class == "backpack")
        .collect();
    assert_eq!(packs.len(), truth.len(), "{:?}", f.counters().robots);
    for l in packs {
        // The floor point comes from the calibration, not from the size-based range alone.
        assert_eq!(l.method, sarmap_fusion::Method::HomographyPinhole, "{l:?}");
        let e = (l.position[0] - BACKPACK[0]).hypot(l.position[1] - BACKPACK[1]);
        assert!(e < 0.1, "backpack placed {e:.3} m off at {:?}", l.position);
    }
    assert_eq!(
        localized.len(),
        truth.len(),
        "dropped: {:?}",
        f.counters().robots.get("ugv").map(|r| &r.dropped)
    );
    let mut errs: Vec<f64> = localized
        .iter()
        .map(|l| {
            let (_, p) = truth.iter().find(|(s, _)| *s == l.stamp_ns).unwrap();
            (p.x - l.position[0]).hypot(p.y - l.position[1])
        })
        .collect();
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    // 0.5 px box noise on a 15-45 px ball 2-4 m away: the size range is good to a few cm.
    assert!(median < 0.1, "median localization error {median:.3} m");
    let v = f.victims();
    assert_eq!(v.len(), 2, "the ball and the backpack: {v:?}");
}

#[test]
fn either_sign_of_the_same_calibration_gives_the_same_map() {
    let c = low_cam();
    let h = Homography::from_camera_pose(&c.model.intrinsics, &c.cam_to_world, 0.0).unwrap();
    let (a, _) = run_low_camera(&c, rows(&h.m));
    let (b, _) = run_low_camera(&c, rows(&(-h.m * 3.0)));
    let pa: Vec<_> = a.last_localizations().map(|l| l.position).collect();
    let pb: Vec<_> = b.last_localizations().map(|l| l.position).collect();
    assert_eq!(pa.len(), pb.len());
    for (x, y) in pa.iter().zip(&pb) {
        assert!((x[0] - y[0]).hypot(x[1] - y[1]) < 1e-6, "{x:?} vs {y:?}");
    }
}

#[test]
fn every_dropped_detection_is_counted_by_robot_and_reason_and_noticed_once() {
    let c = low_cam();
    let h = Homography::from_camera_pose(&c.model.intrinsics, &c.cam_to_world, 0.0).unwrap();
    let mut cfg = config();
    cfg.min_score = 0.5;
    let mut f = Fusion::new(cfg).unwrap();
    let mut info = camera_info(&c, true);
    info.ground_homography = Some(rows(&h.m));
    f.ingest(&Message::Camera(info), T0).unwrap();
    let good = ball_box(
        &c,
        &ball_at([0.0, 0.0], 0.0, 0.0),
        BALL_R,
        0.0,
        &mut SplitMix64::new(1),
    )
    .unwrap();
    // A box high in the image: the floor is not in front there, and the size-based range puts
    // it metres above the ground, which a backpack on the floor cannot be.
    let sky = sarmap_protocol::BBox {
        x_min: 400.0,
        y_min: 20.0,
        x_max: 430.0,
        y_max: 50.0,
    };
    for k in 0..3u64 {
        let stamp = T0 + k as i64 * 66_000_000;
        let mut low = ball(good, "sports ball");
        low.score = 0.1;
        let dets = vec![
            ball(good, "sports ball"),
            ball(good, "traffic cone"),
            low,
            ball(sky, "backpack"),
        ];
        let out = f.ingest(&frame(&c, k, stamp, dets), stamp).unwrap();
        assert_eq!((out.localized, out.skipped), (1, 3));
    }
    let ctr = f.counters();
    assert_eq!(ctr.dropped_for("ugv", "unknown_class"), 3);
    assert_eq!(ctr.dropped_for("ugv", "low_score"), 3);
    let placed_nowhere: u64 = ctr.robots["ugv"]
        .dropped
        .iter()
        .filter(|(k, _)| !matches!(k.as_str(), "unknown_class" | "low_score"))
        .map(|(_, n)| n)
        .sum();
    assert_eq!(placed_nowhere, 3, "{:?}", ctr.robots["ugv"].dropped);
    let notices = f.take_drop_notices();
    assert_eq!(notices.len(), 3, "{notices:?}");
    assert!(
        notices
            .iter()
            .any(|n| n.reason == "unknown_class" && n.detail.contains("traffic cone"))
    );
    assert!(f.take_drop_notices().is_empty(), "noticed only once");
}

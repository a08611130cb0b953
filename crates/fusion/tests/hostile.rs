//! Hostile and degenerate input never panics and never changes the map; config round trips.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use proptest::prelude::*;
use sarmap_fusion::{Fusion, FusionConfig};
use sarmap_protocol::{BBox, Detection, DetectionFrame, Message, PROTOCOL_VERSION};

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-f64::INFINITY),
        Just(0.0),
        Just(1e300),
        -1e6f64..1e6,
        0.0f64..2000.0,
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn hostile_camera_pose_and_detections_never_panic(
        h in proptest::array::uniform9(any_f64()),
        q in proptest::array::uniform4(any_f64()),
        p in proptest::array::uniform3(any_f64()),
        b in proptest::array::uniform4(any_f64()),
        fx in any_f64(),
        score in any_f64(),
    ) {
        let cam = drone_cam();
        let mut f = Fusion::new(config()).unwrap();
        let mut info = camera_info(&cam, true);
        info.intrinsics.fx = fx;
        info.ground_homography = Some([[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], h[8]]]);
        let _ = f.ingest(&Message::Camera(info), T0);
        let mut pose = pose(&cam, T0);
        pose.orientation = q;
        pose.position_enu = Some(p);
        let _ = f.ingest(&Message::Pose(pose), T0);
        let frame = Message::Detections(DetectionFrame {
            v: PROTOCOL_VERSION,
            robot: "drone".into(),
            camera: "cam0".into(),
            stamp_ns: T0,
            frame: 1,
            image_width: 1920,
            image_height: 1080,
            detections: vec![Detection {
                class: "sports ball".into(),
                class_id: None,
                score,
                bbox: BBox { x_min: b[0], y_min: b[1], x_max: b[2], y_max: b[3] },
                obb: None,
                keypoints: None,
            }],
        });
        let _ = f.ingest(&frame, T0);
        f.advance(T0 + 1_000_000_000);
        f.flush();
        for l in f.last_localizations() {
            prop_assert!(l.position.iter().all(|v| v.is_finite()));
            prop_assert!(l.covariance_xy.iter().all(|v| v.is_finite()));
            prop_assert!(l.covariance_xy[0] > 0.0 && l.covariance_xy[3] > 0.0);
        }
    }
}

#[test]
fn config_round_trips_and_refuses_unknown_keys() {
    let cfg = config();
    let json = serde_json::to_string(&cfg).unwrap();
    let back: FusionConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    let partial: FusionConfig =
        serde_json::from_str(r#"{"mission": "m1", "min_score": 0.5}"#).unwrap();
    assert_eq!(partial.mission, "m1");
    assert_eq!(partial.pixel_sigma, FusionConfig::default().pixel_sigma);
    assert!(serde_json::from_str::<FusionConfig>(r#"{"mision": "typo"}"#).is_err());
}

#[test]
fn bad_config_values_are_refused_with_the_key() {
    for (cfg, key) in [
        (
            FusionConfig {
                pixel_sigma: f64::NAN,
                ..config()
            },
            "pixel_sigma",
        ),
        (
            FusionConfig {
                min_score: 1.5,
                ..config()
            },
            "min_score",
        ),
        (
            FusionConfig {
                robots: vec![config().robots[0].clone(), config().robots[0].clone()],
                ..config()
            },
            "robots.id",
        ),
    ] {
        let err = Fusion::new(cfg).err().unwrap().to_string();
        assert!(err.contains(key), "{err}");
    }
    let mut cfg = config();
    cfg.classes[0].size_m = -1.0;
    assert!(
        Fusion::new(cfg)
            .err()
            .unwrap()
            .to_string()
            .contains("size_m")
    );
}

/// Poses from thousands of made-up robot ids: refused, every one counted, yet the counters hold
/// at most `MAX_UNKNOWN_ROBOTS` ids of their own plus one shared entry; with
/// `accept_unknown_robots` only that many new robots are taken in, the rest refused by name.
#[test]
fn made_up_robot_ids_cost_bounded_memory() {
    use sarmap_fusion::{MAX_UNKNOWN_ROBOTS, OTHER_ROBOTS};
    let cam = drone_cam();
    let n = 5_000;
    let mut f = Fusion::new(config()).unwrap();
    for i in 0..n {
        let mut p = pose(&cam, T0 + i);
        p.robot = format!("ghost{i}");
        let r = f.ingest(&Message::Pose(p), T0 + i).unwrap_err();
        assert_eq!(r.reason, "unknown_robot");
    }
    let c = f.counters();
    assert!(
        c.robots.len() <= 2 + MAX_UNKNOWN_ROBOTS + 1,
        "{}",
        c.robots.len()
    );
    let refused: u64 = c
        .robots
        .values()
        .map(|r| r.rejected.get("unknown_robot").copied().unwrap_or(0))
        .sum();
    assert_eq!(refused, n as u64, "every refusal counted");
    assert!(c.rejected_for(OTHER_ROBOTS, "unknown_robot") > 0);

    let mut open = Fusion::new(FusionConfig {
        accept_unknown_robots: true,
        ..config()
    })
    .unwrap();
    let mut accepted = 0;
    for i in 0..(MAX_UNKNOWN_ROBOTS + 10) {
        let mut p = pose(&cam, T0);
        p.robot = format!("guest{i}");
        match open.ingest(&Message::Pose(p), T0) {
            Ok(_) => accepted += 1,
            Err(r) => assert_eq!(r.reason, "too_many_robots", "{r}"),
        }
    }
    assert_eq!(accepted, MAX_UNKNOWN_ROBOTS);
    assert_eq!(open.robots().len(), 2 + MAX_UNKNOWN_ROBOTS);
}

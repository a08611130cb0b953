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

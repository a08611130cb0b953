//! Marker sightings feed the elevation map, and ray casts then land on the mapped height.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use nalgebra::Point3;
use sarmap_fusion::Fusion;
use sarmap_pose::SplitMix64;
use sarmap_protocol::{MarkerDrop, MarkerSighting, Message, Occlusion, PROTOCOL_VERSION};

#[test]
fn marker_sightings_map_the_step_under_them() {
    let cam = ground_cam();
    let mut f = Fusion::new(config()).unwrap();
    f.ingest(&Message::Camera(camera_info(&cam, false)), T0)
        .unwrap();
    assert!(f.terrain().is_none(), "no terrain before any marker");
    // A 0.2 m marker dropped on a 0.25 m step 2 m in front of the ground robot.
    let r = 0.1;
    let centre = Point3::new(0.3, -1.0, 0.25 + r);
    f.ingest(
        &Message::MarkerDrop(MarkerDrop {
            v: PROTOCOL_VERSION,
            robot: "drone".into(),
            marker: "m1".into(),
            stamp_ns: T0,
            diameter_m: 2.0 * r,
            position_enu: Some([0.3, -1.0, 0.0]),
            geodetic: None,
        }),
        T0,
    )
    .unwrap();
    let mut rng = SplitMix64::new(11);
    for k in 0..10u64 {
        let stamp = T0 + k as i64 * 66_666_667;
        f.ingest(&Message::Pose(pose(&cam, stamp)), stamp).unwrap();
        let bbox = ball_box(&cam, &centre, r, 0.3, &mut rng).unwrap();
        let out = f
            .ingest(
                &Message::MarkerSighting(MarkerSighting {
                    v: PROTOCOL_VERSION,
                    robot: "ugv".into(),
                    camera: "cam0".into(),
                    stamp_ns: stamp,
                    frame: k + 1,
                    image_width: 640,
                    image_height: 480,
                    marker: Some("m1".into()),
                    score: 0.9,
                    bbox,
                    occlusion: Occlusion::default(),
                }),
                stamp,
            )
            .unwrap();
        assert_eq!(out.localized, 1, "{:?}", f.counters());
    }
    f.advance(T0 + 1_000_000_000);
    assert_eq!(f.counters().terrain_samples, 10);
    let snap = f.terrain().unwrap();
    assert!(snap.elevation_m.iter().any(Option::is_some));
    let (z, sigma) = f.terrain_height(0.3, -1.0).unwrap();
    println!("mapped elevation {z:.3} m (sigma {sigma:.3}), truth 0.25 m");
    assert!((z - 0.25).abs() < 0.05, "elevation {z}");
    // A ball on the step: the ray cast lands on the mapped height, not on the flat floor.
    let ball = Point3::new(0.3, -1.0, 0.25 + BALL_R);
    let stamp = T0 + 700_000_000;
    f.ingest(&Message::Pose(pose(&cam, stamp)), stamp).unwrap();
    let det = sarmap_protocol::Detection {
        class: "sports ball".into(),
        class_id: None,
        score: 0.9,
        bbox: ball_box(&cam, &ball, BALL_R, 0.0, &mut rng).unwrap(),
        obb: None,
        keypoints: None,
    };
    let frame = sarmap_protocol::DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: "ugv".into(),
        camera: "cam0".into(),
        stamp_ns: stamp,
        frame: 100,
        image_width: 640,
        image_height: 480,
        detections: vec![det],
    };
    assert_eq!(
        f.ingest(&Message::Detections(frame), stamp)
            .unwrap()
            .localized,
        1
    );
    let l = f.last_localizations().last().unwrap();
    let err = (l.position[0] - 0.3).hypot(l.position[1] + 1.0);
    println!(
        "ball on the step: {:?} via {:?}, error {err:.3} m",
        l.position, l.method
    );
    assert!((l.position[2] - 0.25).abs() < 0.05 && err < 0.05, "{l:?}");
    // Far from the marker there is no data.
    assert!(f.terrain_height(-40.0, 40.0).is_none());
}

//! Marker sightings feed the elevation map, and ray casts then land on the mapped height.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use nalgebra::Point3;
use sarmap_body::SplitMix64;
use sarmap_fusion::Fusion;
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

#[test]
fn a_detection_frame_and_the_marker_sightings_of_one_image_are_all_applied() {
    // One image of the ground robot shows a ball and two dropped markers: the agent reports one
    // detection frame and one sighting per marker, all with the image's frame number. Before
    // 2026-12-16 one set of seen frames per camera refused whichever came second as
    // `duplicate_frame` (the built-in demo lost about a tenth of its messages so).
    let cam = ground_cam();
    let mut f = Fusion::new(config()).unwrap();
    f.ingest(&Message::Camera(camera_info(&cam, false)), T0)
        .unwrap();
    let r = 0.1;
    let markers = [("m1", [0.3, -1.0]), ("m2", [-0.4, -0.8])];
    for (id, [x, y]) in markers {
        f.ingest(
            &Message::MarkerDrop(MarkerDrop {
                v: PROTOCOL_VERSION,
                robot: "drone".into(),
                marker: id.into(),
                stamp_ns: T0,
                diameter_m: 2.0 * r,
                position_enu: Some([x, y, 0.0]),
                geodetic: None,
            }),
            T0,
        )
        .unwrap();
    }
    let mut rng = SplitMix64::new(5);
    let stamp = T0 + 100_000_000;
    f.ingest(&Message::Pose(pose(&cam, stamp)), stamp).unwrap();
    let ball = Point3::new(0.0, -0.5, BALL_R);
    let image = Message::Detections(sarmap_protocol::DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: "ugv".into(),
        camera: "cam0".into(),
        stamp_ns: stamp,
        frame: 7,
        image_width: 640,
        image_height: 480,
        detections: vec![sarmap_protocol::Detection {
            class: "sports ball".into(),
            class_id: None,
            score: 0.9,
            bbox: ball_box(&cam, &ball, BALL_R, 0.0, &mut rng).unwrap(),
            obb: None,
            keypoints: None,
        }],
    });
    let sightings: Vec<Message> = markers
        .iter()
        .map(|(id, [x, y])| {
            let centre = Point3::new(*x, *y, r);
            Message::MarkerSighting(MarkerSighting {
                v: PROTOCOL_VERSION,
                robot: "ugv".into(),
                camera: "cam0".into(),
                stamp_ns: stamp,
                frame: 7,
                image_width: 640,
                image_height: 480,
                marker: Some((*id).into()),
                score: 0.9,
                bbox: ball_box(&cam, &centre, r, 0.0, &mut rng).unwrap(),
                occlusion: Occlusion::default(),
            })
        })
        .collect();
    // Sightings first and the detection frame last, then the other way round on a fresh frame
    // number: neither order may lose a message.
    let mut order = sightings.clone();
    order.push(image.clone());
    for m in &order {
        let out = f.ingest(m, stamp).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(out.localized, 1, "{m:?}: {:?}", f.counters());
    }
    assert_eq!(f.counters().terrain_samples, 2);
    assert_eq!(f.counters().localized.values().sum::<u64>(), 1);
    assert_eq!(f.counters().rejected("ugv"), 0, "{:?}", f.counters());

    // A true re-delivery of any of them is still a duplicate, and changes nothing.
    for m in &order {
        let err = f.ingest(m, stamp).unwrap_err();
        assert_eq!(err.reason, "duplicate_frame", "{err}");
    }
    assert_eq!(f.counters().terrain_samples, 2);
    assert_eq!(f.counters().localized.values().sum::<u64>(), 1);

    let later = stamp + 66_666_667;
    f.ingest(&Message::Pose(pose(&cam, later)), later).unwrap();
    let renumber = |m: &Message| {
        let mut m = m.clone();
        match &mut m {
            Message::Detections(d) => (d.frame, d.stamp_ns) = (8, later),
            Message::MarkerSighting(s) => (s.frame, s.stamp_ns) = (8, later),
            _ => unreachable!(),
        }
        m
    };
    f.ingest(&renumber(&image), later).unwrap();
    for s in &sightings {
        f.ingest(&renumber(s), later).unwrap();
    }
    assert_eq!(f.counters().terrain_samples, 4);
    assert_eq!(f.counters().localized.values().sum::<u64>(), 2);
    assert_eq!(f.counters().rejected_for("ugv", "duplicate_frame"), 3);
}

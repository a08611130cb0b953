//! Round trips and rejections of every message through both encodings.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use sarmap_protocol::*;

fn frame() -> DetectionFrame {
    let kp: Vec<Option<Keypoint>> = (0..17)
        .map(|i| {
            if i == 3 {
                None
            } else {
                Some(Keypoint(100.0 + i as f64, 200.0 + 2.0 * i as f64, 0.9))
            }
        })
        .collect();
    DetectionFrame {
        v: 1,
        robot: "ugv1".into(),
        camera: "front".into(),
        stamp_ns: 1_700_000_000_123_456_789,
        frame: 42,
        image_width: 640,
        image_height: 480,
        detections: vec![Detection {
            class: "person".into(),
            class_id: Some(0),
            score: 0.87,
            bbox: BBox {
                x_min: 90.0,
                y_min: 150.0,
                x_max: 180.0,
                y_max: 420.0,
            },
            obb: None,
            keypoints: Some(kp),
        }],
    }
}

fn pose() -> RobotPose {
    RobotPose {
        v: 1,
        robot: "uav1".into(),
        stamp_ns: 1_700_000_000_000_000_000,
        position_enu: Some([1.0, 2.0, 30.0]),
        geodetic: Some(GeoPoint {
            lat_deg: 52.0,
            lon_deg: 4.37,
            alt_m: 75.0,
        }),
        height_agl_m: Some(30.0),
        orientation: [
            0.0,
            0.0,
            std::f64::consts::FRAC_1_SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
        ],
        covariance: Some(
            (0..36)
                .map(|i| if i % 7 == 0 { 0.01 } else { 0.0 })
                .collect(),
        ),
        source: PoseSource::Gps,
        fix: Some(GpsFix {
            quality: 4,
            satellites: 14,
            hdop: 0.7,
        }),
        quality: Some(PoseQuality::Good),
    }
}

fn camera() -> CameraInfo {
    CameraInfo {
        v: 1,
        robot: "uav1".into(),
        camera: "down".into(),
        stamp_ns: 0,
        width: 1920,
        height: 1080,
        intrinsics: Intrinsics {
            fx: 1400.0,
            fy: 1400.0,
            cx: 960.0,
            cy: 540.0,
            skew: 0.0,
        },
        distortion: Distortion {
            k1: -0.1,
            k2: 0.01,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
        camera_to_body: Transform::default(),
        ground_homography: Some([[0.01, 0.0, -9.6], [0.0, -0.01, 5.4], [0.0, 0.0, 1.0]]),
        ground_z_m: 0.0,
    }
}

fn key(topic: Topic, robot: &str) -> String {
    KeyExpr::new("m1", robot, topic).unwrap().to_string()
}

#[test]
fn every_message_round_trips_in_both_encodings() {
    let msgs = vec![
        Message::Camera(camera()),
        Message::Pose(pose()),
        Message::Detections(frame()),
        Message::MarkerDrop(MarkerDrop {
            v: 1,
            robot: "uav1".into(),
            marker: "mk-1".into(),
            stamp_ns: 5,
            diameter_m: 0.067,
            position_enu: Some([1.0, -2.0, 0.0]),
            geodetic: None,
        }),
        Message::MarkerSighting(MarkerSighting {
            v: 1,
            robot: "ugv1".into(),
            camera: "front".into(),
            stamp_ns: 6,
            frame: 7,
            image_width: 640,
            image_height: 480,
            marker: Some("mk-1".into()),
            score: 0.8,
            bbox: BBox {
                x_min: 300.0,
                y_min: 250.0,
                x_max: 320.0,
                y_max: 271.0,
            },
            occlusion: Occlusion {
                bottom: true,
                ..Default::default()
            },
        }),
        Message::MarkerRange(MarkerRange {
            v: 1,
            robot: "uav1".into(),
            stamp_ns: 8,
            marker: "mk-1".into(),
            target_robot: "ugv1".into(),
            range_m: 2.03,
            sigma_m: 0.02,
        }),
    ];
    for msg in msgs {
        let k = KeyExpr::for_message("m1", &msg).unwrap();
        for enc in [Encoding::Json, Encoding::Cbor] {
            let bytes = encode_message(&msg, enc).unwrap();
            let (k2, back) = decode_message(&k.to_string(), &bytes, Some(enc)).unwrap();
            assert_eq!(back, msg, "{} via {enc:?}", msg.kind());
            assert_eq!(k2, k);
            // Unmarked payloads are sniffed correctly.
            let (_, sniffed) = decode_message(&k.to_string(), &bytes, None).unwrap();
            assert_eq!(sniffed, msg);
        }
    }
}

#[test]
fn cbor_is_more_compact_than_json() {
    let f = frame();
    let j = encode(&f, Encoding::Json).unwrap();
    let c = encode(&f, Encoding::Cbor).unwrap();
    assert!(c.len() < j.len(), "cbor {} vs json {}", c.len(), j.len());
}

fn reject(json: &str) -> ProtocolError {
    let k = key(Topic::Detections("front".into()), "ugv1");
    decode_message(&k, json.as_bytes(), Some(Encoding::Json)).unwrap_err()
}

fn frame_json_with(edit: impl FnOnce(&mut serde_json::Value)) -> String {
    let mut v = serde_json::to_value(frame()).unwrap();
    edit(&mut v);
    v.to_string()
}

#[test]
fn unknown_version_is_reported_as_such() {
    let e = reject(&frame_json_with(|v| v["v"] = 2.into()));
    assert_eq!(
        e,
        ProtocolError::UnsupportedVersion {
            found: 2,
            supported: 1
        }
    );
    // Even when the rest of the body has a shape this build does not know.
    let e = reject(r#"{"v": 7, "entirely": "different"}"#);
    assert!(matches!(
        e,
        ProtocolError::UnsupportedVersion { found: 7, .. }
    ));
}

#[test]
fn missing_fields_are_named() {
    let e = reject(&frame_json_with(|v| {
        v.as_object_mut().unwrap().remove("stamp_ns");
    }));
    assert!(e.to_string().contains("stamp_ns"), "{e}");
    let e = reject(&frame_json_with(|v| {
        v.as_object_mut().unwrap().remove("v");
    }));
    assert!(e.to_string().contains("`v`"), "{e}");
}

#[test]
fn boxes_outside_the_image_and_bad_scores_are_rejected() {
    let e = reject(&frame_json_with(|v| {
        v["detections"][0]["bbox"]["x_max"] = 700.0.into()
    }));
    assert!(e.to_string().contains("outside the 640×480 image"), "{e}");
    let e = reject(&frame_json_with(|v| {
        v["detections"][0]["bbox"]["x_min"] = 200.0.into()
    }));
    assert!(e.to_string().contains("inverted"), "{e}");
    let e = reject(&frame_json_with(|v| {
        v["detections"][0]["score"] = 1.5.into()
    }));
    assert!(
        matches!(e, ProtocolError::OutOfRange { ref field, .. } if field == "detections[0].score"),
        "{e}"
    );
    let e = reject(&frame_json_with(|v| {
        v["detections"][0]["keypoints"][5][2] = (-0.1).into()
    }));
    assert!(e.to_string().contains("keypoints[5]"), "{e}");
    let e = reject(&frame_json_with(|v| {
        v["detections"][0]["keypoints"]
            .as_array_mut()
            .unwrap()
            .pop();
    }));
    assert!(e.to_string().contains("exactly 17"), "{e}");
}

#[test]
fn nan_and_infinity_are_rejected_in_cbor() {
    // JSON cannot spell NaN, CBOR can: the validator must catch it.
    let mut f = frame();
    f.detections[0].bbox.x_min = f64::NAN;
    let bytes = encode(&f, Encoding::Cbor).unwrap();
    let k = key(Topic::Detections("front".into()), "ugv1");
    let e = decode_message(&k, &bytes, Some(Encoding::Cbor)).unwrap_err();
    assert!(matches!(e, ProtocolError::NotFinite { .. }), "{e}");
    let mut p = pose();
    p.position_enu = Some([f64::INFINITY, 0.0, 0.0]);
    let bytes = encode(&p, Encoding::Cbor).unwrap();
    let e = decode_message(&key(Topic::Pose, "uav1"), &bytes, None).unwrap_err();
    assert!(matches!(e, ProtocolError::NotFinite { .. }), "{e}");
}

#[test]
fn wrong_units_are_caught() {
    // Marker diameter in centimetres.
    let m = MarkerDrop {
        v: 1,
        robot: "uav1".into(),
        marker: "mk".into(),
        stamp_ns: 1,
        diameter_m: 6.7,
        position_enu: None,
        geodetic: None,
    };
    assert!(matches!(
        m.validate(),
        Err(ProtocolError::OutOfRange { .. })
    ));
    // Quaternion in degrees or unnormalised.
    let mut p = pose();
    p.orientation = [0.0, 0.0, 90.0, 1.0];
    assert!(p.validate().unwrap_err().to_string().contains("norm"));
    // Latitude and longitude swapped into radians-times-something.
    let mut p = pose();
    p.geodetic = Some(GeoPoint {
        lat_deg: 152.0,
        lon_deg: 4.0,
        alt_m: 0.0,
    });
    assert!(matches!(
        p.validate(),
        Err(ProtocolError::OutOfRange { .. })
    ));
}

/// Each absurd camera model an adversarial tester sent (and one per remaining rule) is refused as
/// `implausible` naming the field; a real wide-angle and a real telephoto model pass.
#[test]
fn physically_implausible_camera_models_are_refused_with_the_field() {
    type Edit = Box<dyn Fn(&mut CameraInfo)>;
    let cases: Vec<(&str, Edit)> = vec![
        ("intrinsics.fx", Box::new(|c| c.intrinsics.fx = 1e6)),
        ("intrinsics.fx", Box::new(|c| c.intrinsics.fx = 8.0)),
        ("intrinsics.fy", Box::new(|c| c.intrinsics.fy = 600.0)),
        ("intrinsics.cx", Box::new(|c| c.intrinsics.cx = 5000.0)),
        ("intrinsics.cy", Box::new(|c| c.intrinsics.cy = -10.0)),
        ("intrinsics.skew", Box::new(|c| c.intrinsics.skew = 500.0)),
        ("distortion.k1", Box::new(|c| c.distortion.k1 = 1e30)),
        ("distortion.p2", Box::new(|c| c.distortion.p2 = 0.5)),
        // Strong barrel distortion whose radial curve turns back before the image corner.
        ("distortion", Box::new(|c| c.distortion.k1 = -1.5)),
        (
            "camera_to_body.translation",
            Box::new(|c| c.camera_to_body.translation = [0.0, 0.0, 1e12]),
        ),
        (
            "camera_to_body.translation",
            Box::new(|c| c.camera_to_body.translation = [0.0, 0.0, 50.0]),
        ),
        ("ground_z_m", Box::new(|c| c.ground_z_m = 5e4)),
    ];
    for (field, edit) in &cases {
        let mut c = camera();
        edit(&mut c);
        match c.validate() {
            Err(ProtocolError::Implausible { field: f, reason }) => {
                assert_eq!(&f, field, "{reason}");
                assert_eq!(
                    ProtocolError::Implausible { field: f, reason }.reason_label(),
                    "implausible"
                );
            }
            Err(ProtocolError::OutOfRange { field: f, .. }) if f == *field => {}
            other => panic!("{field}: expected implausible, got {other:?}"),
        }
    }
    // A 120° wide-angle lens with real barrel distortion, and a 5° telephoto.
    let mut wide = camera();
    wide.intrinsics.fx = 554.0;
    wide.intrinsics.fy = 554.0;
    wide.distortion.k1 = -0.28;
    wide.distortion.k2 = 0.07;
    wide.validate().unwrap();
    let mut tele = camera();
    tele.intrinsics.fx = 22_000.0;
    tele.intrinsics.fy = 22_000.0;
    tele.distortion = Distortion::default();
    tele.validate().unwrap();
}

#[test]
fn homographies_far_from_the_origin_are_valid_and_singular_ones_are_not() {
    let mut c = camera();
    // 0.01 m/px with the camera 5 km east of the mission origin.
    c.ground_homography = Some([[0.01, 0.0, 4990.4], [0.0, -0.01, 5.4], [0.0, 0.0, 1.0]]);
    c.validate().unwrap();
    c.ground_homography = Some([[0.01, 0.02, 1.0], [0.02, 0.04, 2.0], [0.0, 0.0, 1.0]]);
    let e = c.validate().unwrap_err();
    assert!(e.to_string().contains("singular"), "{e}");
}

#[test]
fn oversized_payloads_are_rejected_before_parsing() {
    let big = vec![b' '; MAX_PAYLOAD_BYTES + 1];
    let e = decode_message(&key(Topic::Pose, "uav1"), &big, None).unwrap_err();
    assert_eq!(
        e,
        ProtocolError::Oversized {
            size: MAX_PAYLOAD_BYTES + 1,
            limit: MAX_PAYLOAD_BYTES
        }
    );
}

#[test]
fn a_robot_cannot_speak_for_another() {
    let bytes = encode(&frame(), Encoding::Json).unwrap();
    let e = decode_message(
        &key(Topic::Detections("front".into()), "ugv2"),
        &bytes,
        None,
    )
    .unwrap_err();
    assert!(
        matches!(e, ProtocolError::KeyMismatch { field: "robot", .. }),
        "{e}"
    );
    let e =
        decode_message(&key(Topic::Detections("rear".into()), "ugv1"), &bytes, None).unwrap_err();
    assert!(
        matches!(
            e,
            ProtocolError::KeyMismatch {
                field: "camera",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn keys_parse_and_print_symmetrically_and_bad_keys_fail() {
    for topic in [
        Topic::Camera("down".into()),
        Topic::Pose,
        Topic::Detections("down".into()),
        Topic::MarkerDrop,
        Topic::MarkerSighting("front".into()),
        Topic::MarkerRange,
    ] {
        let k = KeyExpr::new("mission-7", "uav_1", topic).unwrap();
        assert_eq!(KeyExpr::parse(&k.to_string()).unwrap(), k);
    }
    for bad in [
        "sarmap/@v2/m/r/pose",
        "other/@v1/m/r/pose",
        "sarmap/@v1/m/r/teleport",
        "sarmap/@v1/m/@server/pose",
        "sarmap/@v1/m/r",
        "sarmap/@v1/m/r/detections/a*b",
    ] {
        assert!(
            matches!(KeyExpr::parse(bad), Err(ProtocolError::BadKey { .. })),
            "{bad}"
        );
    }
    assert!(KeyExpr::new("m", "robot/evil", Topic::Pose).is_err());
    assert_eq!(
        server_key("m1", ServerTopic::Victims),
        "sarmap/@v1/m1/@server/victims"
    );
}

#[test]
fn committed_json_schemas_match_the_types() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/schemas");
    let update = std::env::var_os("SARMAP_UPDATE_SCHEMAS").is_some();
    for (name, schema) in all_schemas() {
        let path = dir.join(format!("{name}.schema.json"));
        let text = serde_json::to_string_pretty(&schema).unwrap() + "\n";
        if update {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, &text).unwrap();
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!("{}: {e} (run with SARMAP_UPDATE_SCHEMAS=1)", path.display())
        });
        assert_eq!(
            committed, text,
            "{name} schema drifted; rerun with SARMAP_UPDATE_SCHEMAS=1"
        );
    }
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode_message("sarmap/@v1/m/r/detections/c", &bytes, None);
        let _ = decode_message("sarmap/@v1/m/r/pose", &bytes, Some(Encoding::Cbor));
    }

    #[test]
    fn boxes_inside_the_image_validate_and_round_trip(
        x0 in 0.0..600.0f64, y0 in 0.0..440.0f64, w in 1.0..40.0f64, h in 1.0..40.0f64, s in 0.0..=1.0f64
    ) {
        let mut f = frame();
        f.detections[0].bbox = BBox { x_min: x0, y_min: y0, x_max: x0 + w, y_max: y0 + h };
        f.detections[0].score = s;
        for enc in [Encoding::Json, Encoding::Cbor] {
            let bytes = encode(&f, enc).unwrap();
            let back: DetectionFrame = decode(&bytes, Some(enc), "DetectionFrame").unwrap();
            prop_assert_eq!(&back, &f);
        }
    }
}

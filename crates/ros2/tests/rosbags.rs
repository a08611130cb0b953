//! The CDR layer against a real ROS serialiser: PyPI `rosbags` (Jazzy definitions; vision_msgs
//! 4.1 registered from its .msg text) writes the messages a ROS 2 robot sends, the Rust decoders
//! read back every field; the Rust MarkerArray encoder's output is read by rosbags; the type
//! hashes sarmap publishes under are rosbags' REP 2011 hashes. (tests/ros2/ros_robot.py)
#![allow(clippy::unwrap_used)]

use sarmap_protocol::{PoseSource, Transform, Victim, VictimStatus, VictimsSnapshot};
use sarmap_ros2::msgs::{
    CameraInfo, Detection2DArray, NavSatFix, PoseReading, encode_marker_array,
};
use sarmap_ros2::{CameraBinding, Ros2Error};
use std::process::Command;

#[path = "../../../tests/rust/python.rs"]
mod python;
use python::python_with;

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/ros2/ros_robot.py");

fn script(py: &str, args: &[&str]) -> serde_json::Value {
    let o = Command::new(py).arg(SCRIPT).args(args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn hex(s: &serde_json::Value) -> Vec<u8> {
    let s = s.as_str().unwrap();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

const T: i64 = 1_700_000_000_123_456_789;

#[test]
fn rosbags_messages_decode_field_by_field() {
    let Some(py) = python_with("rosbags") else {
        return;
    };
    let v = script(&py, &["vectors"]);

    let c = CameraInfo::decode(&hex(&v["camera_info"])).unwrap();
    assert_eq!(c.header.stamp_ns(), T);
    assert_eq!(c.header.frame_id, "front_optical");
    assert_eq!((c.width, c.height), (640, 480));
    assert_eq!(c.distortion_model, "plumb_bob");
    assert_eq!(c.d, vec![0.01, -0.002, 0.0005, 0.0, 0.0]);
    assert_eq!(
        (c.k[0], c.k[2], c.k[4], c.k[5]),
        (500.0, 320.0, 500.0, 240.0)
    );
    let b = CameraBinding {
        robot: "ugv".into(),
        camera: "front".into(),
        camera_to_body: Transform::default(),
    };
    let m = sarmap_ros2::camera_info(&c, &b).unwrap();
    assert_eq!(
        (m.intrinsics.fx, m.intrinsics.cy, m.distortion.k2),
        (500.0, 240.0, -0.002)
    );
    sarmap_protocol::Validate::validate(&m).unwrap();

    let d = Detection2DArray::decode(&hex(&v["detections"])).unwrap();
    assert_eq!(d.detections.len(), 2);
    assert_eq!(d.detections[0].results, vec![("person".to_string(), 0.9)]);
    assert_eq!(d.detections[0].center, [320.0, 205.0]);
    assert_eq!(d.detections[0].size, [50.0, 170.0]);
    assert_eq!(d.detections[1].theta, 0.3);
    let names = vec!["person".to_string(), "bicycle".into(), "car".into()];
    let (f, dropped) = sarmap_ros2::detections(&d, &b, 7, (640, 480), &names);
    assert_eq!(dropped, 0);
    assert_eq!(f.stamp_ns, T);
    assert_eq!(f.detections[0].class, "person");
    assert_eq!(f.detections[0].bbox.y_max, 290.0);
    // Numeric class ids are named from the list; a rotated box keeps its orientation.
    assert_eq!(
        (f.detections[1].class.as_str(), f.detections[1].class_id),
        ("car", Some(2))
    );
    assert!(f.detections[1].obb.is_some_and(|o| o.angle_rad == 0.3));
    sarmap_protocol::Validate::validate(&f).unwrap();

    let o = PoseReading::decode_odometry(&hex(&v["odometry"])).unwrap();
    assert_eq!(o.pose.position, [1.0, 2.0, 0.1]);
    assert_eq!(o.pose.orientation[2], 0.3826834);
    assert_eq!(o.covariance.unwrap()[7], 0.0004);
    let p = sarmap_ros2::pose(&o, "ugv", PoseSource::Vo);
    assert_eq!(p.covariance.as_ref().unwrap()[35], 0.0004);
    sarmap_protocol::Validate::validate(&p).unwrap();
    let ps = PoseReading::decode_pose_stamped(&hex(&v["pose_stamped"])).unwrap();
    assert_eq!((ps.pose, ps.covariance), (o.pose, None));

    let n = NavSatFix::decode(&hex(&v["navsat"])).unwrap();
    assert_eq!((n.status, n.service), (2, 1));
    assert_eq!((n.latitude, n.longitude, n.altitude), (51.99, 4.375, 45.5));
    assert_eq!(n.position_covariance[8], 9.0);
    assert_eq!(n.position_covariance_type, 3);
    let be = NavSatFix::decode(&hex(&v["navsat_big_endian"])).unwrap();
    assert_eq!((be.latitude, be.status), (51.99, 0), "big-endian CDR too");
    let g = sarmap_ros2::navsat(&n, "ugv", [0.0, 0.0, 0.0, 1.0]).unwrap();
    assert_eq!(g.geodetic.unwrap().lat_deg, 51.99);
    assert_eq!(g.covariance.as_ref().unwrap()[14], 9.0);

    // REP 155 skeleton: OpenPose COCO-18 → COCO-17, normalised → pixels, unseen → None.
    let sk = sarmap_ros2::msgs::Skeleton2D::decode(&hex(&v["skeleton"])).unwrap();
    assert_eq!(sk.header.stamp_ns(), T);
    assert!((sk.points[3].0 - 130.0 / 640.0).abs() < 1e-6);
    let d = sarmap_ros2::skeleton_detection(&sk, (640, 480)).unwrap();
    let k = d.keypoints.as_ref().unwrap();
    let from18 = [0, 14, 15, 16, 17, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10];
    for (coco, op) in from18.iter().enumerate() {
        match k[coco] {
            None => assert_eq!(*op, 16, "only the left ear is unseen"),
            Some(p) => {
                assert!(
                    (p.0 - (100.0 + 10.0 * *op as f64)).abs() < 1e-3,
                    "x of COCO {coco}"
                );
                assert!(
                    (p.1 - (120.0 + 5.0 * *op as f64)).abs() < 1e-3,
                    "y of COCO {coco}"
                );
            }
        }
    }
    assert_eq!((d.class.as_str(), d.class_id), ("person", Some(0)));
    assert!((d.score - 0.8).abs() < 1e-6);
    // The box holds every keypoint, with margins.
    assert!(
        d.bbox.x_min < 100.0
            && d.bbox.x_max > 270.0
            && d.bbox.y_min < 120.0
            && d.bbox.y_max > 205.0
    );
    let frame = sarmap_protocol::DetectionFrame {
        v: 1,
        robot: "ugv".into(),
        camera: "front".into(),
        stamp_ns: T,
        frame: 1,
        image_width: 640,
        image_height: 480,
        detections: vec![d],
    };
    sarmap_protocol::Validate::validate(&frame).unwrap();

    // Truncated or lying payloads are refused with a reason, never a panic or a huge allocation.
    let full = hex(&v["detections"]);
    for cut in [0, 3, 4, 9, 40, full.len() - 1] {
        let e = Detection2DArray::decode(&full[..cut]).unwrap_err();
        assert_eq!(e.reason(), "malformed", "{cut}: {e}");
    }
    let mut lying = full.clone();
    lying[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(Detection2DArray::decode(&lying).is_err());
    let mut xcdr2 = full;
    xcdr2[1] = 0x07;
    assert_eq!(
        Detection2DArray::decode(&xcdr2).unwrap_err(),
        Ros2Error::Encapsulation(0x0007)
    );
}

#[test]
fn rosbags_reads_the_victim_markers_and_the_hashes_are_rosbags() {
    let Some(py) = python_with("rosbags") else {
        return;
    };
    let h = script(&py, &["hashes"]);
    assert_eq!(h["MarkerArray"], sarmap_ros2::MARKER_ARRAY_HASH);
    assert_eq!(h["NavSatFix"], sarmap_ros2::NAVSATFIX_HASH);

    let victim = |id: u64, x: f64, status| Victim {
        id,
        status,
        class: "person".into(),
        position_enu: [x, -1.0, 0.0],
        covariance_xy: [0.25, 0.0, 0.0, 0.09],
        last_seen_ns: T,
        priority: None,
        velocity_enu: [0.0; 2],
        geodetic: None,
        first_seen_ns: T,
        seen_by: vec!["ugv".into()],
        observations: 10,
        score: 0.9,
        posture: None,
        skeleton: None,
        note: None,
        stations: Vec::new(),
    };
    let snap = VictimsSnapshot {
        v: 1,
        mission: "m".into(),
        stamp_ns: T,
        victims: vec![
            victim(3, 4.5, VictimStatus::Confirmed),
            victim(9, -2.0, VictimStatus::Detected),
        ],
    };
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("markers.cdr");
    std::fs::write(
        &file,
        encode_marker_array(&sarmap_ros2::victim_markers(&snap, "map")),
    )
    .unwrap();
    let m = script(&py, &["decode-markers", file.to_str().unwrap()]);
    let m = m.as_array().unwrap();
    assert_eq!(
        m.len(),
        5,
        "delete-all, then a sphere and a label per victim: {m:?}"
    );
    assert_eq!(m[0]["action"], 3);
    assert_eq!(
        (m[1]["id"].as_i64(), m[1]["type"].as_i64()),
        (Some(3), Some(2))
    );
    assert_eq!(m[1]["x"], 4.5);
    assert_eq!(m[1]["frame_id"], "map");
    assert_eq!(m[1]["scale"][0], 1.0, "2σ across: 2·0.5 m");
    assert_eq!(m[2]["type"], 9);
    assert_eq!(m[2]["text"], "V3 person (confirmed)");
    assert_eq!(m[3]["x"], -2.0);
}

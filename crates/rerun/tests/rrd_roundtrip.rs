//! End to end: robot messages and server snapshots published on a real Zenoh loopback link
//! reach the bridge, which saves a `.rrd`; the `rerun-sdk` PyPI package (same version as the
//! crate) reads it back and the entities and values match what was published.
#![allow(clippy::unwrap_used)]

mod common;

use sarmap_bus::{BusConfig, Publisher, open};
use sarmap_protocol::*;
use sarmap_protocol::{ServerTopic, server_key};
use sarmap_rerun::{RerunConfig, RerunMode};
use serde_json::Value;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

const MISSION: &str = "rrtest";
const T0: i64 = 1_800_000_000_000_000_000;
const MS: i64 = 1_000_000;

fn camera() -> CameraInfo {
    CameraInfo {
        v: PROTOCOL_VERSION,
        robot: "ugv".into(),
        camera: "front".into(),
        stamp_ns: T0,
        width: 640,
        height: 480,
        intrinsics: Intrinsics {
            fx: 512.5,
            fy: 498.0,
            cx: 321.0,
            cy: 239.0,
            skew: 0.0,
        },
        distortion: Distortion::default(),
        camera_to_body: Transform {
            translation: [0.2, 0.0, 0.5],
            // optical (x right, y down, z forward) -> FLU body
            rotation: [-0.5, 0.5, -0.5, 0.5],
        },
        ground_homography: None,
        ground_z_m: 0.0,
    }
}

fn pose() -> RobotPose {
    RobotPose {
        v: PROTOCOL_VERSION,
        robot: "ugv".into(),
        stamp_ns: T0 + 5 * MS,
        position_enu: Some([12.5, -3.25, 0.4]),
        geodetic: None,
        height_agl_m: None,
        orientation: [0.0, 0.0, 0.0, 1.0],
        covariance: None,
        source: PoseSource::Sim,
        fix: None,
        quality: None,
    }
}

/// Frame `i` of a 30 fps camera; the box moves 10 px right per frame so the test can tell
/// which frames the rate limit kept.
fn frame(i: u64) -> DetectionFrame {
    let x = 100.0 + 10.0 * i as f64;
    let kps: Vec<Option<Keypoint>> = (0..17)
        .map(|k| (k != 3).then_some(Keypoint(x + k as f64, 150.0 + 5.0 * k as f64, 0.9)))
        .collect();
    DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: "ugv".into(),
        camera: "front".into(),
        stamp_ns: T0 + i as i64 * 33 * MS,
        frame: i,
        image_width: 640,
        image_height: 480,
        detections: vec![Detection {
            class: "person".into(),
            class_id: Some(0),
            score: 0.9,
            bbox: BBox {
                x_min: x,
                y_min: 140.0,
                x_max: x + 40.0,
                y_max: 260.0,
            },
            obb: None,
            keypoints: Some(kps),
        }],
    }
}

fn victim(id: u64, pos: [f64; 3], cov: [f64; 4], status: VictimStatus) -> Victim {
    Victim {
        id,
        status,
        priority: None,
        class: "person".into(),
        position_enu: pos,
        velocity_enu: [0.0, 0.0],
        covariance_xy: cov,
        geodetic: None,
        first_seen_ns: T0,
        last_seen_ns: T0,
        seen_by: vec!["ugv".into()],
        observations: 3,
        score: 0.9,
        posture: None,
        skeleton: None,
        note: None,
        stations: Vec::new(),
    }
}

fn victims(stamp_ns: i64, victims: Vec<Victim>) -> VictimsSnapshot {
    VictimsSnapshot {
        v: PROTOCOL_VERSION,
        mission: MISSION.into(),
        stamp_ns,
        victims,
    }
}

fn rows<'a>(doc: &'a Value, entity: &str) -> &'a Vec<Value> {
    doc["entities"][entity]
        .as_array()
        .unwrap_or_else(|| panic!("entity {entity} missing; have {:?}", keys(doc)))
}

fn keys(doc: &Value) -> Vec<String> {
    doc["entities"]
        .as_object()
        .map(|o| o.keys().cloned().collect())
        .unwrap_or_default()
}

/// Latest row of `entity` that has `component`, and its value.
fn latest<'a>(doc: &'a Value, entity: &str, component: &str) -> (&'a Value, i64) {
    let r = rows(doc, entity)
        .iter()
        .rev()
        .find(|r| !r["components"][component].is_null())
        .unwrap_or_else(|| panic!("{entity} has no {component}"));
    (
        &r["components"][component],
        r["capture_time_ns"].as_i64().unwrap_or(-1),
    )
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-4 * (1.0 + b.abs())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn published_mission_is_read_back_from_the_rrd() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("nested/mission.rrd");
    let (pb, pp) = (common::free_port(), common::free_port());
    let bridge_session = open(&BusConfig::loopback(pb, &[])).await.unwrap();
    let pub_session = open(&BusConfig::loopback(pp, &[pb])).await.unwrap();
    let cfg = RerunConfig {
        mode: RerunMode::Save,
        path: rrd.clone(),
        detections_hz: 5.0,
        // One period (100 s) outlasts the whole test however loaded the machine: the 2nd and
        // 3rd snapshots arrive within it, so the 3rd must replace the 2nd and be logged at
        // shutdown.
        victims_hz: 0.01,
        ..RerunConfig::default()
    };
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    let bridge = sarmap_rerun::spawn(&bridge_session, MISSION, &cfg, &[], stop_rx)
        .await
        .unwrap()
        .expect("mode save starts a bridge");
    let stats = bridge.stats.clone();
    let publ = Publisher::new(pub_session.clone(), MISSION, Encoding::Json);

    // Until every subscription of the bridge has reached the publishing session (they cross the
    // link after it is up): from then on nothing published is lost, so the counts are exact.
    let wait = Duration::from_secs(60);
    for key in [
        KeyExpr::for_message(MISSION, &Message::Camera(camera()))
            .unwrap()
            .to_string(),
        server_key(MISSION, ServerTopic::Victims),
        server_key(MISSION, ServerTopic::Terrain),
    ] {
        let known = sarmap_bus::wait_for_subscriber(&pub_session, &key, wait)
            .await
            .unwrap();
        assert!(known, "the bridge's subscription for {key} never arrived");
    }
    publ.publish(&Message::Camera(camera())).await.unwrap();
    let t = Instant::now();
    while stats.received.load(Ordering::Relaxed) == 0 {
        assert!(t.elapsed() < wait, "bridge never received");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let base = 1;

    publ.publish(&Message::Pose(pose())).await.unwrap();
    for i in 0..10 {
        publ.publish(&Message::Detections(frame(i))).await.unwrap();
    }
    // Malformed bytes on a robot key: skipped and counted.
    publ.put_raw(
        "sarmap/@v1/rrtest/ugv/front/detections",
        b"{\"v\":1,\"robot\":".to_vec(),
        Encoding::Json,
        sarmap_bus::zenoh::qos::CongestionControl::Block,
    )
    .await
    .unwrap();
    let vkey = server_key(MISSION, ServerTopic::Victims);
    let a = victims(
        T0 + 100 * MS,
        vec![victim(
            7,
            [3.0, 4.0, 0.0],
            [0.25, 0.0, 0.0, 0.04],
            VictimStatus::Detected,
        )],
    );
    let b = victims(
        T0 + 200 * MS,
        vec![victim(
            7,
            [3.5, 4.0, 0.0],
            [0.25, 0.0, 0.0, 0.04],
            VictimStatus::Confirmed,
        )],
    );
    let c = victims(
        T0 + 300 * MS,
        vec![
            victim(
                7,
                [4.0, 4.0, 0.0],
                [0.25, 0.0, 0.0, 0.04],
                VictimStatus::Confirmed,
            ),
            victim(
                8,
                [-2.0, 1.0, 0.5],
                [0.09, 0.0, 0.0, 0.09],
                VictimStatus::Rescued,
            ),
            // Not positive semi-definite: not drawable, skipped and counted.
            victim(
                9,
                [0.0, 0.0, 0.0],
                [1.0, 2.0, 2.0, 1.0],
                VictimStatus::Detected,
            ),
        ],
    );
    for s in [&a, &b, &c] {
        publ.publish_value(&vkey, s).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let terrain = TerrainSnapshot {
        v: PROTOCOL_VERSION,
        mission: MISSION.into(),
        stamp_ns: T0 + 300 * MS,
        origin_enu: [0.0, 0.0],
        cell_m: 1.0,
        cols: 2,
        rows: 1,
        elevation_m: vec![Some(0.5), None],
        sigma_m: vec![Some(0.1), None],
    };
    publ.publish_value(&server_key(MISSION, ServerTopic::Terrain), &terrain)
        .await
        .unwrap();
    let sent = 1 + 10 + 1 + 3 + 1;

    // Until everything arrived (nothing else is sent, so no quiet period is needed).
    let t = Instant::now();
    loop {
        let n = stats.received.load(Ordering::Relaxed);
        if n >= base + sent {
            break;
        }
        assert!(t.elapsed() < wait, "bridge received {n} of {}", base + sent);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    stop.send(true).unwrap();
    tokio::time::timeout(wait, bridge.task)
        .await
        .unwrap()
        .unwrap();

    assert_eq!(
        stats.invalid.load(Ordering::Relaxed),
        1,
        "the malformed sample"
    );
    assert_eq!(stats.not_drawable.load(Ordering::Relaxed), 1, "victim 9");
    // 30 fps for 10 frames at 5 Hz: frames 0 (0 ms) and 7 (231 ms) are kept.
    assert_eq!(stats.skipped_detections.load(Ordering::Relaxed), 8);
    assert_eq!(
        stats.skipped_snapshots.load(Ordering::Relaxed),
        1,
        "b replaced by c"
    );
    assert!(rrd.exists());

    let Some(doc) = common::read_rrd(&rrd) else {
        return;
    };
    assert_eq!(doc["rerun_version"], "0.36.3");

    // Camera: pinhole (column-major: fx at 0, fy at 4, cx, cy at 6, 7) and resolution.
    let cam = "/world/robots/ugv/cameras/front";
    let (k, t_cam) = latest(&doc, cam, "Pinhole:image_from_camera");
    let k = &k[0];
    assert_eq!((f(&k[0]), f(&k[4])), (512.5, 498.0));
    assert_eq!((f(&k[6]), f(&k[7])), (321.0, 239.0));
    assert_eq!(t_cam, T0, "logged at the camera's stamp on capture_time");
    let (res, _) = latest(&doc, cam, "Pinhole:resolution");
    assert_eq!((f(&res[0][0]), f(&res[0][1])), (640.0, 480.0));
    let (tr, _) = latest(&doc, cam, "Transform3D:translation");
    assert_eq!(tr[0].as_array().unwrap().len(), 3);
    assert!(close(f(&tr[0][2]), 0.5));

    // Robot pose.
    let (tr, t_pose) = latest(&doc, "/world/robots/ugv", "Transform3D:translation");
    assert_eq!(
        (f(&tr[0][0]), f(&tr[0][1]), f(&tr[0][2])),
        (12.5, -3.25, 0.4f32 as f64)
    );
    assert_eq!(t_pose, T0 + 5 * MS);

    // Detections: exactly the frames the limiter kept, boxes in pixels.
    let det = format!("{cam}/detections");
    let det_rows: Vec<&Value> = rows(&doc, &det)
        .iter()
        .filter(|r| !r["components"]["Boxes2D:centers"].is_null())
        .collect();
    let stamps: Vec<i64> = det_rows
        .iter()
        .map(|r| r["capture_time_ns"].as_i64().unwrap())
        .collect();
    assert_eq!(stamps, vec![T0, T0 + 231 * MS]);
    let last = &det_rows[1]["components"];
    let (cx, cy) = (
        f(&last["Boxes2D:centers"][0][0]),
        f(&last["Boxes2D:centers"][0][1]),
    );
    let (hx, hy) = (
        f(&last["Boxes2D:half_sizes"][0][0]),
        f(&last["Boxes2D:half_sizes"][0][1]),
    );
    // frame 7: x_min 170, x_max 210, y 140..260
    assert_eq!(
        (cx - hx, cx + hx, cy - hy, cy + hy),
        (170.0, 210.0, 140.0, 260.0)
    );
    assert_eq!(last["Boxes2D:labels"][0], "person 0.90");
    // Keypoints: 16 located (index 3 missing), ids are COCO indices.
    let (kp, _) = latest(&doc, &format!("{cam}/keypoints"), "Points2D:positions");
    assert_eq!(kp.as_array().unwrap().len(), 16);
    assert_eq!((f(&kp[0][0]), f(&kp[0][1])), (170.0, 150.0));
    let (ids, _) = latest(&doc, &format!("{cam}/keypoints"), "Points2D:keypoint_ids");
    assert!(
        !ids.as_array()
            .unwrap()
            .iter()
            .any(|i| i.as_u64() == Some(3))
    );
    let (bones, _) = latest(&doc, &format!("{cam}/skeletons"), "LineStrips2D:strips");
    assert_eq!(
        bones.as_array().unwrap().len(),
        19 - 2,
        "edges 1-3 and 3-5 lack keypoint 3"
    );

    // Victims: the last state (snapshot c, held back by the rate limit) is in the recording.
    let (p7, t7) = latest(&doc, "/world/victims/7", "Points3D:positions");
    assert_eq!((f(&p7[0][0]), f(&p7[0][1]), f(&p7[0][2])), (4.0, 4.0, 0.0));
    assert_eq!(t7, T0 + 300 * MS);
    let v7_rows = rows(&doc, "/world/victims/7")
        .iter()
        .filter(|r| !r["components"]["Points3D:positions"].is_null())
        .count();
    assert_eq!(v7_rows, 2, "a and c logged, b superseded");
    let (col, _) = latest(&doc, "/world/victims/7", "Points3D:colors");
    assert_eq!(
        col[0].as_u64().unwrap(),
        0xc92a2aff,
        "confirmed colour (RGBA packed)"
    );
    let (col8, _) = latest(&doc, "/world/victims/8", "Points3D:colors");
    assert_eq!(col8[0].as_u64().unwrap(), 0x2b8a3eff, "rescued colour");
    let (lab, _) = latest(&doc, "/world/victims/7", "Points3D:labels");
    assert_eq!(lab[0], "#7 person confirmed");
    assert!(
        doc["entities"]["/world/victims/9"].is_null(),
        "a non-PSD covariance is not drawn"
    );
    // 2-sigma ellipse of var (0.25, 0.04): semi-axes 1.0 (east) and 0.4 (north).
    let (el, _) = latest(&doc, "/world/victims/7/ellipse", "LineStrips3D:strips");
    let pts = el[0].as_array().unwrap();
    assert_eq!(pts.len(), cfg.ellipse_segments + 1);
    let d: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| (f(&p[0]) - 4.0, f(&p[1]) - 4.0))
        .collect();
    let max_e = d.iter().map(|p| p.0.abs()).fold(0.0, f64::max);
    let max_n = d.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
    assert!(
        close(max_e, 1.0) && close(max_n, 0.4),
        "axes {max_e} {max_n}"
    );
    // Trail: a then c (b never logged).
    let (trail, _) = latest(&doc, "/world/victims/7/trail", "LineStrips3D:strips");
    let tp: Vec<(f64, f64)> = trail[0]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (f(&p[0]), f(&p[1])))
        .collect();
    assert_eq!(tp, vec![(3.0, 4.0), (4.0, 4.0)]);

    // Terrain: one cell with data, centre at (0.5, 0.5) and its elevation.
    let (cells, _) = latest(&doc, "/world/terrain/cells", "Points3D:positions");
    assert_eq!(cells.as_array().unwrap().len(), 1);
    assert_eq!(
        (f(&cells[0][0]), f(&cells[0][1]), f(&cells[0][2])),
        (0.5, 0.5, 0.5)
    );
    let (tri, _) = latest(&doc, "/world/terrain/surface", "Mesh3D:triangle_indices");
    assert_eq!(tri.as_array().unwrap().len(), 2);

    // The world is ENU (z up), static.
    let world = rows(&doc, "/world");
    assert!(world[0]["capture_time_ns"].is_null());
}

#![allow(clippy::unwrap_used)]
//! A ROS 2 ground robot on rmw_zenoh, played by `tests/ros2/ros_robot.py` (rosbags writes the
//! CDR, eclipse-zenoh puts it on rmw_zenoh's keys with Jazzy type hashes and the attachment),
//! joins a live `sarmap serve` through a real `sarmap ros2-bridge` process: its person becomes
//! a victim where it stands, its odometry the robot's pose, and the victims come back into the
//! ROS graph as a MarkerArray and NavSatFixes that rosbags decodes. A truncated payload is
//! counted and logged once; nothing else is lost.

mod common;

use common::*;
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_ros2_robot_maps_a_victim_and_gets_the_map_back() {
    let Some(py) = python_with("rosbags, zenoh") else {
        return;
    };
    let dir = std::env::temp_dir().join(format!(
        "sarmap-ros2-{}-{}",
        std::process::id(),
        sarmap_bus::free_loopback_port().unwrap()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let port = || sarmap_bus::free_loopback_port().unwrap();
    let (zport, bport) = (port(), port());
    let http: SocketAddr = format!("127.0.0.1:{}", port()).parse().unwrap();
    let db = dir.join("mission.db");
    let cfg = dir.join("sarmap.toml");
    std::fs::write(
        &cfg,
        format!(
            r#"mission = "ros"
origin = {{ lat_deg = 51.99, lon_deg = 4.375, alt_m = 43.0 }}
[[robots]]
id = "ugv"
kind = "ground"
[zenoh]
listen = ["tcp/127.0.0.1:{zport}"]
[http]
bind = "{http}"
[store]
path = "{db}"
"#,
            db = db.display()
        ),
    )
    .unwrap();
    serves(http, &db);
    let _server = Killed(
        Command::new(env!("CARGO_BIN_EXE_sarmap"))
            .args(["serve", "--config"])
            .arg(&cfg)
            .env("SARMAP_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    wait_until("the server answering", 120, || {
        http_get_ok(http, "/api/v1/mission")
    });

    // The camera looks straight ahead from 0.5 m up (optical → FLU: z forward, x right, y down).
    let bridge_cfg = dir.join("ros2-bridge.toml");
    std::fs::write(
        &bridge_cfg,
        r#"robot = "ugv"
mission = "ros"
domain_id = 0
[camera]
id = "front"
camera_to_body = { translation = [0.0, 0.0, 0.5], rotation = [-0.5, 0.5, -0.5, 0.5] }
[topics]
detections = "/ugv/detections"
camera_info = "/ugv/camera_info"
odometry = "/ugv/odom"
skeletons = "/humans/bodies"
pose_source = "vo"
"#,
    )
    .unwrap();
    let bridge = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(["ros2-bridge", "--config"])
        .arg(&bridge_cfg)
        .args(["--duration", "120"])
        .args(["--listen", &format!("tcp/127.0.0.1:{bport}")])
        .args(["--connect", &format!("tcp/127.0.0.1:{zport}")])
        .env("SARMAP_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut bridge = Killed(bridge);

    // The robot for 8 s, then 4 s listening for what comes back.
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/ros2/ros_robot.py");
    let out = Command::new(&py)
        .arg(script)
        .args(["run", "--connect", &format!("tcp/127.0.0.1:{bport}")])
        .args(["--seconds", "8", "--linger", "4"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    // On the map: one victim, seen by the ROS robot, about 5 m ahead of it.
    let v = get(http, "/api/v1/victims");
    let victims = v["victims"].as_array().unwrap();
    assert_eq!(victims.len(), 1, "{v:#}");
    let p = &victims[0]["position_enu"];
    let (x, y) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
    assert!(
        (3.5..6.5).contains(&x) && y.abs() < 1.0,
        "victim at ({x}, {y})"
    );
    assert_eq!(victims[0]["seen_by"][0], "ugv");
    // The REP 155 skeletons' keypoints reached the fusion: the victim has a posture.
    assert_eq!(victims[0]["posture"]["class"], "standing", "{v:#}");
    let r = get(http, "/api/v1/robots");
    let ugv = r["robots"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["robot"] == "ugv")
        .unwrap();
    assert_eq!(ugv["pose_source"], "vo", "{ugv:#}");

    // Back in the ROS graph: markers (delete-all, the sphere and its label) and a NavSatFix.
    assert!(got["marker_arrays"].as_u64().unwrap() >= 1, "{got:#}");
    assert_eq!(
        got["attachments"], got["marker_arrays"],
        "every sample carries rmw_zenoh's 32-byte attachment"
    );
    let markers = got["markers"].as_array().unwrap();
    assert_eq!(markers[0]["action"], 3, "{got:#}");
    let sphere = markers
        .iter()
        .find(|m| m["type"] == 2 && m["action"] == 0)
        .unwrap_or_else(|| panic!("no victim sphere: {got:#}"));
    assert!((sphere["x"].as_f64().unwrap() - x).abs() < 0.5, "{got:#}");
    assert!(markers.iter().any(|m| {
        m["type"] == 9
            && m["text"]
                .as_str()
                .unwrap()
                .starts_with(&format!("V{} person", victims[0]["id"]))
    }));
    let fix = &got["fixes"].as_array().unwrap()[0];
    assert_eq!(fix["frame_id"], format!("victim_{}", victims[0]["id"]));
    assert!((fix["lat"].as_f64().unwrap() - 51.99).abs() < 1e-3, "{fix}");

    // The truncated payload: counted and logged once.
    let _ = Command::new("kill")
        .args(["-INT", &bridge.0.id().to_string()])
        .status();
    let mut err = String::new();
    use std::io::Read;
    bridge
        .0
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(
        err.contains("vision_msgs/msg/Detection2DArray malformed: 1"),
        "{err}"
    );
    assert_eq!(
        err.matches("ros2-bridge: vision_msgs/msg/Detection2DArray: malformed:")
            .count(),
        1,
        "{err}"
    );
    let sent = got["frames_sent"].as_u64().unwrap();
    assert!(
        err.contains(&format!("hri_msgs/msg/Skeleton2D converted: {sent}")),
        "every skeleton converted ({sent}): {err}"
    );
    assert!(
        err.contains(&format!(
            "vision_msgs/msg/Detection2DArray converted: {sent}"
        )),
        "every good frame converted ({sent}): {err}"
    );
    // One frame per image: each skeleton joined its image's boxes (the tracker takes one scan
    // per robot, camera and instant).
    assert!(
        err.contains(&format!("sarmap DetectionFrame published: {sent}")),
        "{err}"
    );

    // The same robot as a ROS 2 bag (MCAP storage, written by rosbags): `sarmap eval` maps it
    // offline to the same victim; without the bridge config it says what is missing; `sarmap
    // replay --format ros2-bag` feeds it to the live server, which adds the observations to the
    // victim it has.
    let bag = dir.join("bag");
    let o = Command::new(&py)
        .arg(script)
        .arg("bag")
        .arg(&bag)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bag_file = bag.join("bag.mcap");
    let bag_s = bag_file.to_str().unwrap();
    let cfg_s = bridge_cfg.to_str().unwrap();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_sarmap"))
            .args(args)
            .env("SARMAP_LOG", "warn")
            .output()
            .unwrap()
    };
    let o = run(&["eval", bag_s, "--ros2-config", cfg_s, "--json"]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{err}");
    let offline: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let offline = offline.as_array().unwrap();
    assert_eq!(offline.len(), 1, "{offline:?}");
    let p = &offline[0]["position_enu"];
    assert!((p[0].as_f64().unwrap() - 5.0).abs() < 0.5 && p[1].as_f64().unwrap().abs() < 0.5);
    assert!(
        err.contains("vision_msgs/msg/Detection2DArray converted: 80"),
        "{err}"
    );
    assert!(err.contains("sarmap DetectionFrame published: 80"), "{err}");
    assert!(
        err.contains("bag not_configured: 80"),
        "the bag's /ugv/fix: {err}"
    );
    let o = run(&["eval", bag_s]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("give --ros2-config"));
    let before = victims[0]["observations"].as_u64().unwrap();
    let o = run(&[
        "replay",
        bag_s,
        "--format",
        "ros2-bag",
        "--ros2-config",
        cfg_s,
        "--speed",
        "4",
        "--connect",
        &format!("tcp/127.0.0.1:{zport}"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Most of its 80 frames (the first may come before its pose at the same instant).
    let t0 = std::time::Instant::now();
    loop {
        let v = get(http, "/api/v1/victims");
        let list = v["victims"].as_array().unwrap();
        if list.len() == 1 && list[0]["observations"].as_u64().unwrap() >= before + 70 {
            break;
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(60),
            "the replayed bag's detections on the map (had {before}): {v:#}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn http_get_ok(addr: SocketAddr, path: &str) -> bool {
    matches!(common::http(addr, path), Some((200, _)))
}

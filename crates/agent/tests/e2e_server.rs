#![allow(clippy::unwrap_used)]
//! End to end: the `sarmap-agent` binary on a folder of frames -> Zenoh -> a real in-process
//! `sarmap_server::Server` -> the victim over HTTP, at the world point computed independently
//! from the known pixel box, camera model and robot pose.

mod common;

use std::time::{Duration, Instant};

use sarmap_server::{RobotConfig, RobotKind};
use sarmap_server::{Server, ServerConfig};
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// `GET path` over HTTP/1.1 with `Connection: close` (the server tests' raw client: no HTTP
/// client crate in the agent's tree); returns (status, body).
async fn http_get(addr: std::net::SocketAddr, path: &str) -> (u16, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let text = String::from_utf8_lossy(&buf).to_string();
    let (head, rest) = text.split_once("\r\n\r\n").unwrap();
    let status: u16 = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        let mut out = String::new();
        let mut s = rest;
        while let Some((len, r)) = s.split_once("\r\n") {
            let n = usize::from_str_radix(len.trim(), 16).unwrap_or(0);
            if n == 0 {
                break;
            }
            out.push_str(&r[..n]);
            s = &r[n + 2..];
        }
        out
    } else {
        rest.to_string()
    };
    (status, body)
}

// Scene. Frames 640x480 into the 640x640 network: gain 1, 80 px of padding top and bottom.
const W: u32 = 640;
const H: u32 = 480;
const PAD_Y: f32 = 80.0;
/// The person's box in the network input (cx, cy, w, h): x 370..430, y 160..280 in the frame.
const NET_BOX: [f32; 4] = [400.0, 300.0, 60.0, 120.0];
const HFOV_DEG: f64 = 90.0;
/// Robot body origin (ENU m) and yaw (FLU x axis from east towards north), hovering level.
const ROBOT: [f64; 3] = [10.0, -5.0, 20.0];
const YAW_DEG: f64 = 30.0;
/// Camera optical origin in the body frame (FLU): 0.2 m forward, 0.1 m below.
const CAM_IN_BODY: [f64; 3] = [0.2, 0.0, -0.1];
/// 40 frames at 10 fps, played in real time: 4 s, enough for the tracker to confirm even if
/// the first frames arrive before the server has the camera model and pose.
const FRAMES: usize = 40;
const FPS: f64 = 10.0;

/// Where the fusion server must put the person, computed without sarmap code: the camera looks
/// straight down with image right = body right (-y) and image down = body backward (-x); a
/// person without keypoints is localised at its box's bottom-centre on the z = 0 ground.
fn expected_world() -> [f64; 2] {
    let f = f64::from(W) / 2.0 / (HFOV_DEG.to_radians() / 2.0).tan();
    let (cx, cy) = (f64::from(W) / 2.0, f64::from(H) / 2.0);
    // Bottom-centre of the box in frame pixels.
    let u = f64::from(NET_BOX[0]);
    let v = f64::from(NET_BOX[1] + NET_BOX[3] / 2.0 - PAD_Y);
    let (xc, yc) = ((u - cx) / f, (v - cy) / f); // optical ray (xc, yc, 1)
    let body = [-yc, -xc, -1.0]; // the same ray in FLU
    let (s, c) = YAW_DEG.to_radians().sin_cos();
    let rot = |b: [f64; 3]| [c * b[0] - s * b[1], s * b[0] + c * b[1], b[2]];
    let d = rot(body);
    let off = rot(CAM_IN_BODY);
    let o = [ROBOT[0] + off[0], ROBOT[1] + off[1], ROBOT[2] + off[2]];
    let t = -o[2] / d[2];
    [o[0] + t * d[0], o[1] + t * d[1]]
}

fn quat_toml(q: [f64; 4]) -> String {
    format!("[{:.15}, {:.15}, {:.15}, {:.15}]", q[0], q[1], q[2], q[3])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn folder_of_frames_to_victim_over_http() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // A detect model (person, car) whose output places one person at NET_BOX; a car at another
    // anchor must be filtered out by the agent's class filter.
    let mut person = NET_BOX.to_vec();
    person.extend([0.92, 0.0]);
    let car = vec![150.0, 250.0, 40.0, 40.0, 0.0, 0.9];
    let out = common::output_json(6, 4, &[(0, person), (2, car)], 0.0);
    let model = common::spec_model(
        &py,
        dir.path(),
        "detect",
        &json!({"task": "detect", "names": ["person", "car"], "output": out}),
    );

    let mission = "e2e";
    let (server_port, agent_port) = (common::free_port(), common::free_port());
    let mut cfg = ServerConfig {
        mission: mission.into(),
        ..ServerConfig::default()
    };
    // The robot is configured by id and kind; its camera model comes from the agent's own
    // CameraInfo (a static one here would be replaced by it anyway).
    cfg.robots = vec![RobotConfig {
        id: "drone1".into(),
        kind: RobotKind::Drone,
        cameras: vec![],
        noise: None,
    }];
    cfg.zenoh = sarmap_bus::BusConfig::loopback(server_port, &[]);
    cfg.http.bind = "127.0.0.1:0".into();
    cfg.store.path = dir.path().join("mission.db");
    cfg.ingest.tick_ms = 20;
    cfg.ingest.publish_interval_ms = 50;
    // The live tracker refuses a frame that reaches it more than its reordering window (0.1 s by
    // default) after capture; on a loaded machine inference alone can take that long. This test
    // is about where the person lands, not about the latency budget.
    cfg.fusion.tracker.reorder_window_s = 2.0;
    assert!(!cfg.demo.enabled);
    // This test reads the map only; crew access is tested in the server crate.
    cfg.auth.anonymous_viewer = true;
    let server = Server::start(cfg).await.unwrap();

    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    let img = image::RgbImage::from_fn(W, H, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 100])
    });
    for i in 0..FRAMES {
        img.save(frames.join(format!("{i:03}.png"))).unwrap();
    }
    // The live server's tracker runs on the wall clock (a measurement older than its
    // reordering window is late), so the frames are stamped when the agent reads them, as a
    // camera's would be, rather than with the files' modification times.
    let (hs, hc) = (YAW_DEG.to_radians() / 2.0).sin_cos();
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let agent_cfg = format!(
        r#"
robot = "drone1"
camera = "down"
mission = "{mission}"
encoding = "cbor"
republish_period_s = 0.2
connect_wait_s = 60.0
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{agent_port}"]
connect = ["tcp/127.0.0.1:{server_port}"]
multicast_scouting = false
[model]
path = "{model}"
ort_library = "{lib}"
[detect]
classes = ["person"]
[camera_model]
hfov_deg = {HFOV_DEG}
[camera_model.camera_to_body]
translation = [{}, {}, {}]
rotation = {}
[source]
kind = "directory"
path = "{frames}"
fps = {FPS}
realtime = true
clock = "capture"
[pose]
kind = "static"
position_enu = [{}, {}, {}]
orientation = {}
"#,
        CAM_IN_BODY[0],
        CAM_IN_BODY[1],
        CAM_IN_BODY[2],
        quat_toml([h, -h, 0.0, 0.0]),
        ROBOT[0],
        ROBOT[1],
        ROBOT[2],
        quat_toml([0.0, 0.0, hs, hc]),
        model = model.display(),
        lib = lib.display(),
        frames = frames.display(),
    );
    let cfg_path = dir.path().join("agent.toml");
    std::fs::write(&cfg_path, agent_cfg).unwrap();
    let mut agent = std::process::Command::new(env!("CARGO_BIN_EXE_sarmap-agent"))
        .arg("--config")
        .arg(&cfg_path)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::inherit())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .unwrap();

    let want = expected_world();
    let t0 = Instant::now();
    let mut last = serde_json::Value::Null;
    let mut found = None;
    while t0.elapsed() < Duration::from_secs(60) {
        let (status, body) = http_get(server.http_addr, "/api/v1/victims").await;
        assert_eq!(status, 200, "{body}");
        last = serde_json::from_str(&body).unwrap();
        let persons: Vec<_> = last["victims"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|v| v["class"] == "person")
            .cloned()
            .collect();
        // Wait for enough observations that the estimate has settled on the constant input.
        if let [v] = persons.as_slice()
            && v["observations"].as_u64().unwrap_or(0) >= 8
        {
            found = Some(v.clone());
            break;
        }
        assert!(persons.len() <= 1, "one person, one victim: {last}");
        // A failed agent fails now; one that finished may still have frames on their way to
        // the map, so polling goes on until the deadline.
        if let Ok(Some(st)) = agent.try_wait() {
            assert!(st.success(), "agent exited with {st}");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (_, robots) = http_get(server.http_addr, "/api/v1/robots").await;
    let counters = format!("{:?}", server.shared.fusion().counters());
    let v = found.unwrap_or_else(|| {
        panic!(
            "no settled person victim after {:?}: {last}\nrobots: {robots}\nfusion counters: {counters}",
            t0.elapsed()
        )
    });
    let pos: Vec<f64> = v["position_enu"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let err = (pos[0] - want[0]).hypot(pos[1] - want[1]);
    println!(
        "victim at {pos:?}, expected {want:?}, error {err:.4} m after {:?}",
        t0.elapsed()
    );
    // One pixel on the ground is 20 m / 320 px = 6 cm here: 5 cm is sub-pixel agreement.
    assert!(
        err < 0.05,
        "victim at {pos:?}, expected {want:?}: {err:.3} m"
    );
    let seen: Vec<&str> = v["seen_by"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(seen, ["drone1"], "{v}");
    assert!(
        (v["score"].as_f64().unwrap() - 0.92).abs() < 1e-3,
        "score passes through: {v}"
    );

    match agent.try_wait().unwrap() {
        Some(st) => assert!(st.success(), "agent exited with {st}"),
        None => {
            agent.kill().unwrap();
            let _ = agent.wait();
        }
    }
    server.shutdown().await;
}

//! End to end over real Zenoh on loopback: an OBB model sees cars of known pixel width from a
//! nadir camera while an NMEA log (paced by its UTC times) loses the fix mid-way. The drone's
//! published `RobotPose` must carry the known-size height `H = f·W/w_px + plane height`
//! (`fused` with GPS, `known_size` in the dropout), keep coming through the dropout with a
//! growing horizontal covariance, and return to the fix's covariance when the fix returns.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use sarmap_agent::AgentConfig;
use sarmap_protocol::{Message, PoseSource, RobotPose};
use serde_json::json;

fn gga(t: &str, q: u8, hdop: f64) -> String {
    let body = format!("GPGGA,{t},4807.038,N,01131.000,E,{q},08,{hdop},545.4,M,46.9,M,,");
    format!(
        "${body}*{:02X}",
        sarmap_navigation::checksum(body.as_bytes())
    )
}

/// Focal length of the ideal 640-px camera with a 90° horizontal field of view.
const F_PX: f64 = 320.0;
/// Short side of every car box, px.
const W_PX: f64 = 20.0;

/// Runs the agent on `frames` frames (10 fps, real time) with `nmea` as the pose log and
/// returns its stats and every pose the subscriber received, in stamp order.
fn run_agent(
    lib: &std::path::Path,
    py: &std::path::Path,
    dir: &std::path::Path,
    nmea: &str,
    frames: u32,
    extra_pose: &str,
) -> (sarmap_agent::RunStats, Vec<RobotPose>) {
    // Rows: cx, cy, w, h, car score, angle. Three cars, short side 20 px, length 45–50 px
    // (aspect 2.25–2.5), away from each other so NMS keeps all three.
    let out = common::output_json(
        6,
        4,
        &[
            (0, vec![320.0, 320.0, 50.0, W_PX as f32, 0.9, 0.0]),
            (1, vec![150.0, 450.0, 45.0, W_PX as f32, 0.85, 0.0]),
            (2, vec![480.0, 160.0, W_PX as f32, 48.0, 0.8, 0.0]),
        ],
        0.0,
    );
    let model = common::spec_model(
        py,
        dir,
        "cars_obb",
        &json!({"task": "obb", "names": ["car"], "output": out}),
    );
    let img_dir = dir.join("frames");
    std::fs::create_dir_all(&img_dir).unwrap();
    image::RgbImage::from_pixel(640, 640, image::Rgb([90, 90, 90]))
        .save(img_dir.join("000.png"))
        .unwrap();
    let nmea_path = dir.join("gps.nmea");
    std::fs::write(&nmea_path, nmea).unwrap();

    let (sub_port, agent_port) = (common::free_port(), common::free_port());
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let cfg_text = format!(
        r#"
robot = "drone1"
mission = "alt"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{agent_port}"]
connect = ["tcp/127.0.0.1:{sub_port}"]
[model]
path = "{model}"
ort_library = "{lib}"
[detect]
classes = ["car"]
[camera_model]
hfov_deg = 90.0
[camera_model.camera_to_body]
translation = [0.0, 0.0, 0.0]
rotation = [{s}, {m}, 0.0, 0.0]
[source]
kind = "directory"
path = "{imgs}"
fps = 10.0
realtime = true
repeat = {frames}
[pose]
kind = "nmea"
path = "{nmea}"
{extra_pose}
"#,
        model = model.display(),
        lib = lib.display(),
        imgs = img_dir.display(),
        nmea = nmea_path.display(),
        m = -s,
    );
    let cfg = AgentConfig::from_toml(&cfg_text, "test").unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let session = sarmap_bus::open(&sarmap_bus::BusConfig::loopback(sub_port, &[]))
            .await
            .unwrap();
        let mut sub =
            sarmap_bus::subscribe(&session, &sarmap_protocol::mission_selector("alt"), 1024)
                .await
                .unwrap();
        let stats = sarmap_agent::run(cfg, std::future::pending())
            .await
            .unwrap();
        let mut poses = Vec::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        while let Ok(Some(s)) = tokio::time::timeout_at(deadline, sub.rx.recv()).await {
            let (_, m) = sarmap_protocol::decode_message(&s.key, &s.payload, s.encoding).unwrap();
            if let Message::Pose(p) = m {
                poses.push(p);
            }
        }
        poses.sort_by_key(|p| p.stamp_ns);
        poses.dedup_by_key(|p| p.stamp_ns);
        (stats, poses)
    })
}

fn cov(p: &RobotPose) -> [f64; 3] {
    let c = p
        .covariance
        .as_ref()
        .expect("every NMEA pose has a covariance");
    [c[0], c[7], c[14]]
}

#[test]
fn known_size_altitude_in_pose_through_gps_dropout() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // 2 Hz: valid 0–1.5 s, no fix 2.0–4.0 s (the receiver keeps talking), valid 4.5–6.0 s.
    let mut log = String::new();
    for k in 0..=12 {
        let t = format!("1200{:02}.{:02}", k / 2, (k % 2) * 50);
        let q = if (4..=8).contains(&k) { 0 } else { 1 };
        log.push_str(&gga(&t, q, if q == 1 { 1.0 } else { 99.0 }));
        log.push('\n');
    }
    let (stats, poses) = run_agent(
        &lib,
        &py,
        dir.path(),
        &log,
        72,
        "dropout_after_s = 0.6\nhold_period_s = 0.2\nhold_growth_mps = 2.0",
    );
    let h_want = F_PX * 1.85 / W_PX + 0.8;
    assert!(stats.altitude.estimates > 10, "{:?}", stats.altitude);
    assert_eq!(stats.pose.withheld, 0, "{:?}", stats.pose);
    assert!(stats.pose.held >= 3, "{:?}", stats.pose);

    let sources: Vec<PoseSource> = poses.iter().map(|p| p.source).collect();
    let first_ks = sources
        .iter()
        .position(|s| *s == PoseSource::KnownSize)
        .unwrap_or_else(|| panic!("no known_size pose in the dropout: {sources:?}"));
    // The mid-way dropout (the log's end may start another one before the frames run out).
    let last_ks = first_ks
        + sources[first_ks..]
            .iter()
            .take_while(|s| **s == PoseSource::KnownSize)
            .count()
        - 1;
    assert!(
        sources[..first_ks].contains(&PoseSource::Fused),
        "fused before the dropout: {sources:?}"
    );
    assert!(
        sources[last_ks + 1..].contains(&PoseSource::Fused),
        "fused after the fix returns: {sources:?}"
    );
    let dropout = &poses[first_ks..=last_ks];
    assert!(dropout.len() >= 3, "{sources:?}");
    let gps_alt = 545.4 + 46.9;
    for p in poses
        .iter()
        .filter(|p| matches!(p.source, PoseSource::Fused | PoseSource::KnownSize))
    {
        let h = p.height_agl_m.unwrap();
        assert!(
            (h - h_want).abs() < 0.02 * h_want,
            "height {h} vs f·W/w + plane = {h_want}"
        );
        let [_, _, zz] = cov(p);
        assert!(zz > 0.0 && zz.sqrt() < 0.05 * h_want, "z variance {zz}");
        // Ground learned from GPS while valid: altitude stays the GPS one (the drone hovers).
        assert!((p.geodetic.unwrap().alt_m - gps_alt).abs() < 0.5, "{p:?}");
    }
    // Held horizontally, with a covariance growing strictly through the dropout.
    let fix = poses[first_ks - 1].geodetic.unwrap();
    for w in dropout.windows(2) {
        let (a, b) = (cov(&w[0])[0], cov(&w[1])[0]);
        assert!(b > a, "horizontal variance must grow: {a} then {b}");
        assert_eq!(w[1].geodetic.unwrap().lat_deg, fix.lat_deg);
    }
    let fix_var = cov(&poses[first_ks - 1])[0];
    assert!(
        (fix_var - 2.5f64.powi(2)).abs() < 1e-9,
        "HDOP 1 × 2.5 m: {fix_var}"
    );
    assert!(cov(&dropout[0])[0] > fix_var);
    assert!((cov(&poses[last_ks + 1])[0] - fix_var).abs() < 1e-9);
    // Poses throughout the dropout are the held ones counted above (at least 3 of the ~7 that
    // 1.4 s of holding at 0.2 s gives). How long apart they arrive is not asserted: the stamps
    // are wall-clock arrival times, and a loaded machine stretches them.
}

#[test]
fn no_fix_ever_publishes_no_pose_and_counts() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let mut log = String::new();
    for k in 0..6 {
        log.push_str(&gga(&format!("1200{k:02}.00"), 0, 99.0));
        log.push('\n');
    }
    let (stats, poses) = run_agent(
        &lib,
        &py,
        dir.path(),
        &log,
        30,
        "dropout_after_s = 0.5\nhold_period_s = 0.2",
    );
    assert!(
        poses.is_empty(),
        "cars alone give no horizontal position: {poses:?}"
    );
    assert!(stats.altitude.estimates > 0);
    assert!(stats.pose.withheld >= 3, "{:?}", stats.pose);
    assert_eq!(stats.pose.withheld_bursts, 1, "{:?}", stats.pose);
}

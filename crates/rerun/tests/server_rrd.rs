//! The server's `[rerun] mode = "save"`: a real `sarmap_server::Server` running its simulated
//! mission writes a `.rrd` that is complete once `Server::shutdown()` returns (the path of
//! Ctrl-C / SIGTERM in `sarmap serve`), and the victims in it are the server's final map.
#![allow(clippy::unwrap_used)]

mod common;

use sarmap_rerun::RerunMode;
use sarmap_server::{Server, ServerConfig};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn server_demo_mission_is_saved_and_complete_after_shutdown() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("demo.rrd");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut cfg = ServerConfig::embedded_demo();
    cfg.zenoh = sarmap_bus::BusConfig::loopback(port, &[]);
    cfg.http.bind = "127.0.0.1:0".into();
    cfg.store.path = dir.path().join("demo.db");
    cfg.ingest.publish_interval_ms = 50;
    cfg.rerun.mode = RerunMode::Save;
    cfg.rerun.path = rrd.clone();
    let server = Server::start(cfg).await.unwrap();
    let t = Instant::now();
    while server.shared.victims_snapshot().victims.is_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the demo never produced a victim"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let final_map = server.shared.victims_snapshot();
    server.shutdown().await;
    // What the publisher pushed last is what the map held at shutdown: nothing changes after.
    assert!(rrd.exists());

    let Some(doc) = common::read_rrd(&rrd) else {
        return;
    };
    let ents = doc["entities"].as_object().unwrap();
    let names: Vec<&String> = ents.keys().collect();
    for robot in ["ugv", "drone"] {
        let e = format!("/world/robots/{robot}");
        assert!(
            ents[&e]
                .as_array()
                .unwrap()
                .iter()
                .any(|r| !r["components"]["Transform3D:translation"].is_null()),
            "{e} has no pose; entities {names:?}"
        );
        assert!(
            names.iter().any(
                |n| n.starts_with(&format!("/world/robots/{robot}/cameras/"))
                    && ents[n.as_str()]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|r| !r["components"]["Pinhole:image_from_camera"].is_null())
            ),
            "no camera frustum for {robot}: {names:?}"
        );
    }
    let victims: Vec<&&String> = names
        .iter()
        .filter(|n| n.starts_with("/world/victims/") && n.matches('/').count() == 3)
        .collect();
    assert!(!victims.is_empty(), "no victim entity: {names:?}");
    // The recording ends with the server's final map (the rate limit's pending snapshot is
    // logged at shutdown); the publisher pushes every 50 ms, so allow that much movement.
    let mut checked = 0;
    for v in &final_map.victims {
        if final_map.stamp_ns - v.first_seen_ns < 1_000_000_000 {
            continue; // may be newer than the last push
        }
        let e = format!("/world/victims/{}", v.id);
        let rows = ents
            .get(&e)
            .unwrap_or_else(|| panic!("victim {e} missing: {names:?}"))
            .as_array()
            .unwrap();
        let p = rows
            .iter()
            .rev()
            .find_map(|r| r["components"]["Points3D:positions"].as_array())
            .unwrap();
        let (x, y) = (p[0][0].as_f64().unwrap(), p[0][1].as_f64().unwrap());
        let d = (x - v.position_enu[0]).hypot(y - v.position_enu[1]);
        assert!(
            d < 0.3,
            "victim {} at ({x}, {y}) in the rrd, {:?} in the map",
            v.id,
            v.position_enu
        );
        checked += 1;
    }
    assert!(checked > 0, "no victim old enough to compare");
    assert!(
        names
            .iter()
            .any(|n| n.contains("/detections") && n.starts_with("/world/robots/")),
        "no detections: {names:?}"
    );
}

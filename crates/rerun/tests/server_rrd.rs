//! The server's `[rerun] mode = "save"`: a real `sarmap_server::Server` running its simulated
//! mission writes a `.rrd` that is complete once `Server::shutdown()` returns (the path of
//! Ctrl-C / SIGTERM in `sarmap serve`), and the victims in it are the server's final map.
#![allow(clippy::unwrap_used)]

mod common;

use sarmap_protocol::VictimsSnapshot;
use sarmap_protocol::{ServerTopic, server_key};
use sarmap_rerun::RerunMode;
use sarmap_server::{Server, ServerConfig};
use std::sync::atomic::Ordering;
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
    let victims_key = server_key(&cfg.mission, ServerTopic::Victims);
    let server = Server::start(cfg).await.unwrap();
    // The server's pushes, heard on its own session as the bridge hears them (local delivery to
    // both in the same put): the last one is what the recording must end with.
    let mut pushes = sarmap_bus::subscribe(&server.session, &victims_key, 100_000)
        .await
        .unwrap();
    let decode = |s: &sarmap_bus::RawSample| -> VictimsSnapshot {
        serde_json::from_slice(&s.payload).unwrap()
    };
    let t = Instant::now();
    let mut final_map = loop {
        let left = Duration::from_secs(60).saturating_sub(t.elapsed());
        match tokio::time::timeout(left, pushes.rx.recv()).await {
            Ok(Some(s)) => {
                let snap = decode(&s);
                if !snap.victims.is_empty() {
                    break snap;
                }
            }
            _ => panic!("the demo never pushed a victim in 60 s"),
        }
    };
    server.shutdown().await;
    while let Ok(s) = pushes.rx.try_recv() {
        final_map = decode(&s);
    }
    assert_eq!(pushes.stats.dropped.load(Ordering::Relaxed), 0);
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
    // The recording ends with the server's last push (the rate limit's pending snapshot is
    // logged at shutdown): every victim in it, where it put it.
    let mut checked = 0;
    for v in &final_map.victims {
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
            d < 1e-3,
            "victim {} at ({x}, {y}) in the rrd, {:?} in the last push",
            v.id,
            v.position_enu
        );
        checked += 1;
    }
    assert!(checked > 0, "no victim in the last push");
    assert!(
        names
            .iter()
            .any(|n| n.contains("/detections") && n.starts_with("/world/robots/")),
        "no detections: {names:?}"
    );
}

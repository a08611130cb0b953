#![allow(clippy::unwrap_used)]
//! Robot access on Zenoh through `sarmap serve`'s own configuration: with mTLS and the access
//! control the server generates from `[[robots]]`, a peer without credentials changes nothing
//! on the map and reads nothing, a robot cannot publish as another, and an oversized message
//! neither reaches the server nor stops it.

mod common;

use common::*;
use sarmap_bus::zenoh::qos::CongestionControl;
use sarmap_bus::{AccessControlConfig, BusConfig, Publisher, TlsConfig};
use sarmap_protocol::{Encoding, Message, PoseSource, RobotPose, ServerTopic, server_key};
use std::path::{Path, PathBuf};
use std::time::Duration;

fn make_certs(dir: &Path) -> PathBuf {
    let pki = dir.join("pki");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/make-test-certs.sh");
    let out = std::process::Command::new("bash")
        .arg(&script)
        .arg(&pki)
        .args(["ugv", "drone"])
        .output()
        .expect("running deploy/make-test-certs.sh (needs bash and openssl)");
    assert!(
        out.status.success(),
        "make-test-certs.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    pki
}

fn tls(pki: &Path, id: &str) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: Some(pki.join("ca.pem")),
        certificate: Some(pki.join(format!("{id}.pem"))),
        private_key: Some(pki.join(format!("{id}.key"))),
        enable_mtls: true,
        verify_name_on_connect: true,
    }
}

fn pose(robot: &str, x: f64) -> Vec<u8> {
    let m = Message::Pose(RobotPose {
        v: 1,
        robot: robot.into(),
        stamp_ns: sarmap_bus::now_ns(),
        position_enu: Some([x, x, 0.0]),
        geodetic: None,
        height_agl_m: None,
        orientation: [0.0, 0.0, 0.0, 1.0],
        covariance: None,
        source: PoseSource::Static,
        fix: None,
        quality: None,
    });
    sarmap_protocol::encode_message(&m, Encoding::Json).unwrap()
}

async fn put(p: &Publisher, key: &str, payload: Vec<u8>) {
    p.put_raw(key, payload, Encoding::Json, CongestionControl::Block)
        .await
        .unwrap();
}

/// The robot's entry in `/api/v1/robots`.
async fn robot(addr: std::net::SocketAddr, id: &str) -> serde_json::Value {
    let r = get_json(addr, "/api/v1/robots").await;
    r["robots"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["robot"] == id)
        .cloned()
        .unwrap_or_else(|| panic!("{id} missing from /api/v1/robots: {r}"))
}

/// Polls `/api/v1/robots` until `id` has `accepted` messages.
async fn until_accepted(addr: std::net::SocketAddr, id: &str, accepted: u64) -> serde_json::Value {
    let t0 = tokio::time::Instant::now();
    loop {
        let r = robot(addr, id).await;
        if r["accepted"].as_u64() == Some(accepted) {
            return r;
        }
        assert!(
            t0.elapsed() < WAIT,
            "{id} never had {accepted} accepted: {r}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_robot_with_its_certificate_changes_the_map_and_nobody_else_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let pki = make_certs(dir.path());
    let (tls_port, tool_port) = (free_port(), free_port());
    let mut cfg = config("m1", tls_port, &dir.path().join("m.db"));
    cfg.zenoh = BusConfig {
        // A plain TCP tool port beside the mTLS one: there the access control alone decides.
        listen: vec![
            format!("tls/127.0.0.1:{tls_port}"),
            format!("tcp/127.0.0.1:{tool_port}"),
        ],
        tls: tls(&pki, "server"),
        access_control: AccessControlConfig {
            enabled: true,
            ..AccessControlConfig::default()
        },
        ..BusConfig::default()
    };
    let server = start(cfg).await;
    let addr = server.http_addr;

    // The intruder: no certificate, on the tool port; it moves the ugv to (500, 500), forges a
    // map and listens to the mission.
    let rogue = sarmap_bus::open(&BusConfig {
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{tool_port}")],
        ..BusConfig::default()
    })
    .await
    .unwrap();
    let mut tap_robots =
        sarmap_bus::subscribe(&rogue, &sarmap_protocol::mission_selector("m1"), 64)
            .await
            .unwrap();
    let mut tap_map = sarmap_bus::subscribe(&rogue, &server_key("m1", ServerTopic::Robots), 64)
        .await
        .unwrap();
    let rp = Publisher::new(rogue.clone(), "m1", Encoding::Json);
    put(&rp, "sarmap/@v1/m1/ugv/pose", pose("ugv", 500.0)).await;
    put(
        &rp,
        &server_key("m1", ServerTopic::Victims),
        b"{\"v\":1}".to_vec(),
    )
    .await;

    // The ugv with its certificate: forges the drone's pose first, then its own.
    let ugv = sarmap_bus::open(&BusConfig {
        listen: vec![],
        connect: vec![format!("tls/127.0.0.1:{tls_port}")],
        tls: tls(&pki, "ugv"),
        ..BusConfig::default()
    })
    .await
    .unwrap();
    assert!(
        sarmap_bus::wait_for_subscriber(&ugv, "sarmap/@v1/m1/ugv/pose", WAIT)
            .await
            .unwrap(),
        "the server's subscription never reached the robot"
    );
    let up = Publisher::new(ugv.clone(), "m1", Encoding::Json);
    put(&up, "sarmap/@v1/m1/drone/pose", pose("drone", 500.0)).await;
    put(&up, "sarmap/@v1/m1/ugv/pose", pose("ugv", 1.0)).await;
    let u = until_accepted(addr, "ugv", 1).await;
    assert_eq!(u["position_enu"][0], 1.0, "the intruder moved the ugv: {u}");
    let d = robot(addr, "drone").await;
    assert_eq!(d["accepted"], 0, "the ugv published as the drone: {d}");
    assert!(d["position_enu"].is_null(), "the drone moved: {d}");

    // Oversized: 8 MiB is dropped by Zenoh while it arrives (the server never sees it), 300 KiB
    // passes the transport and is refused and counted by the server; the pose after both lands.
    put(&up, "sarmap/@v1/m1/ugv/pose", vec![b' '; 8 << 20]).await;
    put(&up, "sarmap/@v1/m1/ugv/pose", vec![b' '; 300 * 1024]).await;
    put(&up, "sarmap/@v1/m1/ugv/pose", pose("ugv", 2.0)).await;
    let u = until_accepted(addr, "ugv", 2).await;
    assert_eq!(u["position_enu"][0], 2.0, "{u}");
    assert_eq!(u["rejected_by_reason"]["oversized"], 1, "{u}");
    assert_eq!(
        u["rejected"], 1,
        "only the 300 KiB payload reached the decoder: {u}"
    );

    // The server published its map meanwhile (robots snapshot on each change); the intruder
    // got none of it and none of the ugv's stream (its own forged pose is local to it).
    while let Ok(s) = tap_robots.rx.try_recv() {
        let (_, m) = sarmap_protocol::decode_message(&s.key, &s.payload, s.encoding).unwrap();
        let Message::Pose(p) = m else {
            panic!("the intruder read {}", s.key)
        };
        assert_eq!(
            p.position_enu,
            Some([500.0, 500.0, 0.0]),
            "the intruder read the ugv"
        );
    }
    assert!(
        tap_map.rx.try_recv().is_err(),
        "the intruder read the server's map"
    );
    server.shutdown().await;
}

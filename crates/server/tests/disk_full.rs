//! The disk fills under the mission record (simulated with RLIMIT_FSIZE on this test's own
//! process: no mount, no privileges, and root obeys it too): the server turns read-only with a
//! clear error, counts what it could not record, loses nothing it acknowledged, leaves an intact
//! database, and takes writes again once there is room.
//!
//! Its own test binary: the limit applies to every file this process writes.
// setrlimit and signal are two libc calls with no Rust wrapper in the workspace.
#![allow(clippy::unwrap_used, unsafe_code)]

mod common;
use common::*;
use sarmap_bus::Publisher;
use sarmap_protocol::{Encoding, Message};
use std::time::Duration;

fn set_fsize_limit(bytes: Option<u64>) {
    let mut cur = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: plain syscalls on a local struct.
    unsafe {
        assert_eq!(libc::getrlimit(libc::RLIMIT_FSIZE, &mut cur), 0);
        cur.rlim_cur = bytes.map_or(cur.rlim_max, |b| b as libc::rlim_t);
        assert_eq!(libc::setrlimit(libc::RLIMIT_FSIZE, &cur), 0);
    }
}

fn file_len(p: &std::path::Path) -> u64 {
    std::fs::metadata(p).map_or(0, |m| m.len())
}

fn frames_accounted(r: &serde_json::Value, sent: u64) -> bool {
    let x = robot_entry(r, "cam");
    count(x, "accepted") + count(x, "rejected") + count(x, "shed") == sent + 1
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_makes_the_service_read_only_and_loses_nothing_acknowledged() {
    // Past the limit a write fails with EFBIG instead of the process being killed by SIGXFSZ.
    // SAFETY: setting a signal's disposition to "ignore" has no handler to be unsafe in.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("m.db");
    let port = free_port();
    let mut cfg = config("full", port, &db);
    cfg.robots = fixed_robots(&["cam"]);
    let server = start(cfg.clone()).await;
    let session = publisher_session(port, "full").await;
    let p = Publisher::new(session.clone(), "full", Encoding::Cbor);
    let cam = fixed_camera("cam", 0.0);
    p.publish(&Message::Camera(cam.clone())).await.unwrap();
    let mut sent = 0u64;
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    for _ in 0..30 {
        tick.tick().await;
        sent += 1;
        p.publish(&people_frame("cam", &cam, sent, sarmap_bus::now_ns()))
            .await
            .unwrap();
    }
    wait_for(&server, sent).await;
    let victim = get_json(server.http_addr, "/api/v1/victims").await["victims"][0]["id"]
        .as_u64()
        .expect("a victim before the disk fills");

    // The disk "fills": no file of this process may grow past its current size plus 256 KiB.
    let wal = dir.path().join("m.db-wal");
    let room = file_len(&db).max(file_len(&wal)) + 256 * 1024;
    set_fsize_limit(Some(room));
    // The first failures leave room for smaller commits (a tick, a short batch), as a real
    // disk does; it is full once nothing fits: read-only on several checks in a row.
    let t0 = tokio::time::Instant::now();
    let mut read_only = 0;
    while read_only < 5 {
        for _ in 0..10 {
            tick.tick().await;
            sent += 1;
            p.publish(&people_frame("cam", &cam, sent, sarmap_bus::now_ns()))
                .await
                .unwrap();
        }
        let (status, _) = http(server.http_addr, "GET", "/healthz", None).await;
        read_only = if status == 503 { read_only + 1 } else { 0 };
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the record never filled ({sent} frames, limit {room} B)"
        );
    }
    wait_for(&server, sent).await;
    let (_, m) = http(server.http_addr, "GET", "/metrics", None).await;
    assert!(metric(&m, "sarmap_store_errors_total ") > 0.0, "{m}");

    // Read-only: /healthz says why, reads go on, a crew action is refused and changes nothing.
    let (status, body) = http(server.http_addr, "GET", "/healthz", None).await;
    println!("/healthz while full: {status} {body}");
    assert_eq!(status, 503, "{body}");
    let h: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(h["status"], "read_only", "{body}");
    assert!(
        !h["record_error"].as_str().unwrap_or("").is_empty(),
        "{body}"
    );
    let (status, _) = http(server.http_addr, "GET", "/api/v1/victims", None).await;
    assert_eq!(status, 200);
    let (status, body) = http(
        server.http_addr,
        "POST",
        &format!("/api/v1/victims/{victim}/actions"),
        Some(r#"{"action":"confirm","author":"medic1"}"#),
    )
    .await;
    // Refused, or recorded: SQLite reuses the room a failed batch left in its WAL, so a small
    // transaction can still fit under the size limit. Either way nothing is lost or invented.
    let crew_recorded = match status {
        503 => {
            assert!(body.contains("not writable"), "{body}");
            false
        }
        200 => true,
        s => panic!("crew action while full: {s} {body}"),
    };
    let r = get_json(server.http_addr, "/api/v1/robots").await;
    let x = robot_entry(&r, "cam");
    let unrecorded = reasons(x, "rejected_by_reason")
        .get("record_failed")
        .copied()
        .unwrap_or(0);
    assert!(
        unrecorded > 0,
        "frames that could not be recorded are counted: {x}"
    );
    assert_eq!(count(x, "rejected"), unrecorded, "{x}");
    let acknowledged = count(x, "accepted");
    let v = get_json(server.http_addr, "/api/v1/victims").await;
    let confirmed = v["victims"]
        .as_array()
        .unwrap()
        .iter()
        .any(|x| x["status"] == "confirmed");
    assert_eq!(
        confirmed, crew_recorded,
        "the map shows the action exactly when it was recorded: {v}"
    );

    // Nothing acknowledged is lost, nothing refused was recorded, and the file is intact.
    server.shutdown().await;
    set_fsize_limit(None);
    {
        let c = rusqlite::Connection::open(&db).unwrap();
        let check: String = c
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .unwrap();
        assert_eq!(check, "ok");
    }
    let store = sarmap_store::Store::open(&db, sarmap_store::Durability::Normal).unwrap();
    let st = store.stats().unwrap();
    assert_eq!(st.observations, acknowledged);
    assert_eq!(st.crew_actions, u64::from(crew_recorded));
    drop(store);

    // With room again, a restart on the same record replays what was acknowledged and writes.
    let server = start(cfg).await;
    let r = get_json(server.http_addr, "/api/v1/robots").await;
    assert_eq!(
        count(robot_entry(&r, "cam"), "accepted"),
        acknowledged,
        "{r}"
    );
    let (status, body) = http(server.http_addr, "GET", "/healthz", None).await;
    assert_eq!(status, 200, "{body}");
    let (status, body) = http(
        server.http_addr,
        "POST",
        &format!("/api/v1/victims/{victim}/actions"),
        Some(r#"{"action":"confirm","author":"medic1"}"#),
    )
    .await;
    assert_eq!(status, 200, "{body}");
    server.shutdown().await;
}

/// Waits until every frame sent so far is accepted, refused or shed.
async fn wait_for(server: &sarmap_server::Server, sent: u64) {
    let t0 = tokio::time::Instant::now();
    loop {
        let r = get_json(server.http_addr, "/api/v1/robots").await;
        if frames_accounted(&r, sent) {
            return;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{sent} sent: {r}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

//! SIGKILL under load: a server in a child process (this test binary again, running the ignored
//! `child_server`) is killed while robots publish into it. "Acknowledged" is what the server
//! reported as accepted (`/api/v1/robots`, counted only once the batch is committed): every
//! message acknowledged before the kill is in the record afterwards, the record passes SQLite's
//! integrity check, and a restart on it accepts exactly what the record holds.
#![allow(clippy::unwrap_used)]

mod common;
use common::*;
use sarmap_bus::Publisher;
use sarmap_protocol::{Encoding, Message};
use std::io::BufRead;
use std::time::Duration;

const ROBOTS: [&str; 4] = ["r0", "r1", "r2", "r3"];

fn child_config(dir: &std::path::Path, zenoh_port: u16) -> sarmap_server::ServerConfig {
    let mut cfg = config("kill", zenoh_port, &dir.join("m.db"));
    cfg.robots = fixed_robots(&ROBOTS);
    cfg
}

/// The server of the parent test; does nothing unless started by it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "run by sigkill_under_load_loses_nothing_acknowledged in a child process"]
async fn child_server() {
    let (Ok(dir), Ok(port)) = (
        std::env::var("SARMAP_KILL9_DIR"),
        std::env::var("SARMAP_KILL9_PORT"),
    ) else {
        return;
    };
    let cfg = child_config(std::path::Path::new(&dir), port.parse().unwrap());
    let server = sarmap_server::Server::start(cfg).await.unwrap();
    println!(
        "ready {} {}",
        server.http_addr,
        server.operator_token_path().display()
    );
    // Until killed.
    tokio::time::sleep(Duration::from_secs(600)).await;
}

fn accepted_sum(r: &serde_json::Value) -> u64 {
    r["robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| count(x, "accepted"))
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_under_load_loses_nothing_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_server", "--ignored", "--nocapture"])
        .env("SARMAP_KILL9_DIR", dir.path())
        .env("SARMAP_KILL9_PORT", port.to_string())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let ready = lines
        .find_map(|l| l.ok()?.strip_prefix("ready ").map(str::to_owned))
        .expect("the child server started");
    let (addr, token) = ready.split_once(' ').unwrap();
    let addr: std::net::SocketAddr = addr.parse().unwrap();
    remember_token(addr, &std::fs::read_to_string(token).unwrap());

    let session = publisher_session(port, "kill").await;
    let p = Publisher::new(session, "kill", Encoding::Cbor);
    let cams: Vec<_> = ROBOTS
        .iter()
        .enumerate()
        .map(|(i, id)| fixed_camera(id, 50.0 * i as f64))
        .collect();
    for c in &cams {
        p.publish(&Message::Camera(c.clone())).await.unwrap();
    }
    // Four robots at 100 fps each, while the acknowledged count is read as often as HTTP allows.
    let pl = p.clone();
    let load = tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        for n in 1u64.. {
            tick.tick().await;
            for (id, cam) in ROBOTS.iter().zip(&cams) {
                if pl
                    .publish(&people_frame(id, cam, n, sarmap_bus::now_ns()))
                    .await
                    .is_err()
                {
                    return;
                }
            }
        }
    });
    let mut acknowledged = 0;
    let t0 = tokio::time::Instant::now();
    while t0.elapsed() < Duration::from_secs(3) || acknowledged < 50 {
        let (status, body) = http(addr, "GET", "/api/v1/robots", None).await;
        assert_eq!(status, 200, "{body}");
        acknowledged = accepted_sum(&serde_json::from_str(&body).unwrap());
        assert!(t0.elapsed() < Duration::from_secs(60), "too few accepted");
    }
    // SIGKILL right after the last answer, the load still running: no shutdown code runs.
    child.kill().unwrap();
    child.wait().unwrap();
    load.abort();
    println!("acknowledged before SIGKILL: {acknowledged}");

    let db = dir.path().join("m.db");
    {
        let c = rusqlite::Connection::open(&db).unwrap();
        let check: String = c
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .unwrap();
        assert_eq!(check, "ok");
    }
    let recorded = sarmap_store::Store::open(&db, sarmap_store::Durability::Normal)
        .unwrap()
        .stats()
        .unwrap()
        .observations;
    println!("recorded: {recorded}");
    assert!(
        recorded >= acknowledged,
        "{acknowledged} acknowledged, {recorded} in the record"
    );

    // A restart accepts again exactly what the record holds (no robot message is refused here).
    let server = start(child_config(dir.path(), free_port())).await;
    let r = get_json(server.http_addr, "/api/v1/robots").await;
    assert_eq!(accepted_sum(&r), recorded, "{r}");
    server.shutdown().await;
}

//! Helpers shared by the server's integration tests: a server on loopback, a publisher
//! session, a minimal HTTP client.
#![allow(dead_code, clippy::unwrap_used)]

use sarmap_bus::BusConfig;
use sarmap_server::config::{RobotConfig, RobotKind};
use sarmap_server::{Server, ServerConfig};
use std::path::Path;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// A TCP port free on loopback right now (for Zenoh endpoints).
pub fn free_port() -> u16 {
    sarmap_bus::free_loopback_port().unwrap()
}

/// Config for a test server: loopback Zenoh on `zenoh_port`, HTTP on a free port, `db`.
pub fn config(mission: &str, zenoh_port: u16, db: &Path) -> ServerConfig {
    let mut cfg = ServerConfig {
        mission: mission.into(),
        ..ServerConfig::default()
    };
    cfg.robots = vec![
        RobotConfig {
            id: "ugv".into(),
            kind: RobotKind::Ground,
            cameras: vec![],
            noise: None,
        },
        RobotConfig {
            id: "drone".into(),
            kind: RobotKind::Drone,
            cameras: vec![],
            noise: None,
        },
    ];
    cfg.zenoh = BusConfig::loopback(zenoh_port, &[]);
    cfg.http.bind = "127.0.0.1:0".into();
    cfg.store.path = db.to_path_buf();
    cfg.ingest.tick_ms = 20;
    cfg.ingest.publish_interval_ms = 50;
    cfg
}

/// Starts a server.
pub async fn start(cfg: ServerConfig) -> Server {
    Server::start(cfg).await.unwrap()
}

/// Deadline for anything the tests wait on: far beyond what a loaded machine needs, so it only
/// bounds how long a failing test takes.
pub const WAIT: Duration = Duration::from_secs(60);

/// A publisher session connected to the server's Zenoh port; returns once the server's
/// subscription to `mission` has reached it (declarations cross the link after it is up), so
/// nothing published from then on is lost.
pub async fn publisher_session(server_port: u16, mission: &str) -> sarmap_bus::zenoh::Session {
    let s = sarmap_bus::open(&BusConfig::loopback(free_port(), &[server_port]))
        .await
        .unwrap();
    let key = format!("sarmap/@v1/{mission}/probe/pose");
    let known = sarmap_bus::wait_for_subscriber(&s, &key, WAIT)
        .await
        .unwrap();
    assert!(
        known,
        "the server's subscription for {key} did not reach the publisher in {WAIT:?}"
    );
    s
}

/// Robot messages the server has dealt with: accepted, rejected (at decoding or by the
/// pipeline) or dropped from a full ingest queue.
pub fn handled(metrics: &str) -> u64 {
    let sum = |prefix: &str| -> u64 {
        metrics
            .lines()
            .filter(|l| l.starts_with(prefix))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
            .sum()
    };
    sum("sarmap_messages_accepted_total{")
        + sum("sarmap_messages_rejected_total{")
        + metric(metrics, "sarmap_queue_dropped_total ") as u64
}

/// Waits until the server has dealt with `sent` robot messages and its map has been advanced
/// past `newest_stamp_ns` by the reordering window (every measurement released into the
/// tracks): the state a test may then check no longer depends on how fast the machine is.
pub async fn settled(server: &Server, sent: usize, newest_stamp_ns: i64) {
    let addr = server.http_addr;
    let t0 = tokio::time::Instant::now();
    loop {
        let (_, m) = http(addr, "GET", "/metrics", None).await;
        if handled(&m) >= sent as u64 {
            break;
        }
        assert!(
            t0.elapsed() < WAIT,
            "the server dealt with {} of {sent} messages in {WAIT:?}:\n{m}",
            handled(&m)
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // The map releases a measurement once a tick at least the reordering window after its
    // capture has been applied. A tick counted after `now` has passed that point may still have
    // read the clock before; the one counted after it started later, and was applied by the time
    // a third one is counted (the pipeline runs one batch or tick at a time).
    let window_ns = (ServerConfig::default().fusion.tracker.reorder_window_s * 1e9) as i64;
    while sarmap_bus::now_ns() <= newest_stamp_ns + window_ns {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let ticks = || async {
        get_json(addr, "/api/v1/mission").await["record"]["ticks"]
            .as_u64()
            .unwrap()
    };
    let k0 = ticks().await;
    while ticks().await < k0 + 3 {
        assert!(t0.elapsed() < WAIT, "the pipeline stopped ticking");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// `GET` or `POST` over HTTP/1.1 with `Connection: close`; returns (status, body).
pub async fn http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
) -> (u16, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let body = body.unwrap_or("");
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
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
        dechunk(rest)
    } else {
        rest.to_string()
    };
    (status, body)
}

fn dechunk(mut s: &str) -> String {
    let mut out = String::new();
    while let Some((len, rest)) = s.split_once("\r\n") {
        let n = usize::from_str_radix(len.trim(), 16).unwrap_or(0);
        if n == 0 {
            break;
        }
        out.push_str(&rest[..n]);
        s = &rest[n + 2..];
    }
    out
}

/// `GET` returning JSON.
pub async fn get_json(addr: std::net::SocketAddr, path: &str) -> serde_json::Value {
    let (status, body) = http(addr, "GET", path, None).await;
    assert_eq!(status, 200, "GET {path}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// Value of one sample line of the Prometheus exposition (0 when absent).
pub fn metric(text: &str, series: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(series).and_then(|r| r.trim().parse().ok()))
        .unwrap_or(0.0)
}

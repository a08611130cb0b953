//! Helpers shared by the server's integration tests: a server on loopback, a publisher
//! session, a minimal HTTP client.
#![allow(dead_code, clippy::unwrap_used)]

use sarmap_bus::BusConfig;
use sarmap_server::config::{RobotConfig, RobotKind};
use sarmap_server::{Server, ServerConfig};
use std::path::Path;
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

/// A publisher session connected to the server's Zenoh port; waits until the link is up.
pub async fn publisher_session(server_port: u16) -> sarmap_bus::zenoh::Session {
    let s = sarmap_bus::open(&BusConfig::loopback(free_port(), &[server_port]))
        .await
        .unwrap();
    for _ in 0..100 {
        let peers = s.info().peers_zid().await.count();
        if peers > 0 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    // Subscriber declarations propagate after the link: give them a moment.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    s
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

//! Helpers shared by the server's integration tests: a server on loopback, a publisher
//! session, a minimal HTTP client.
#![allow(dead_code, clippy::unwrap_used)]

use sarmap_bus::{BusConfig, Publisher};
use sarmap_protocol::{Encoding, Message};
use sarmap_server::{RobotConfig, RobotKind};
use sarmap_server::{Server, ServerConfig};
use sarmap_sim::{RealtimeOptions, publish_realtime};
use sarmap_sim::{Scenario, SimRun};
use std::collections::BTreeMap;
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

/// Starts a server; [`http`] then authenticates to it as its operator.
pub async fn start(cfg: ServerConfig) -> Server {
    let server = Server::start(cfg).await.unwrap();
    let token = std::fs::read_to_string(server.operator_token_path()).unwrap();
    TOKENS
        .lock()
        .unwrap()
        .insert(server.http_addr, token.trim().to_string());
    server
}

/// Operator token of each test server, by HTTP address (tests in one binary run in parallel,
/// each with its own server).
static TOKENS: std::sync::Mutex<std::collections::BTreeMap<std::net::SocketAddr, String>> =
    std::sync::Mutex::new(std::collections::BTreeMap::new());

/// Lets [`http`] authenticate to a server this process did not start (a child process).
pub fn remember_token(addr: std::net::SocketAddr, token: &str) {
    TOKENS
        .lock()
        .unwrap()
        .insert(addr, token.trim().to_string());
}

/// The operator token of the server at `addr` (started with [`start`]).
pub fn operator_token(addr: std::net::SocketAddr) -> String {
    TOKENS.lock().unwrap().get(&addr).cloned().unwrap()
}

/// An answer: status, head (lower-cased header names), body.
pub struct Answer {
    pub status: u16,
    pub head: String,
    pub body: String,
}

impl Answer {
    /// Values of header `name` (lower case).
    pub fn headers(&self, name: &str) -> Vec<String> {
        self.head
            .lines()
            .filter_map(|l| l.split_once(':'))
            .filter(|(k, _)| k.trim().eq_ignore_ascii_case(name))
            .map(|(_, v)| v.trim().to_string())
            .collect()
    }
}

/// One HTTP/1.1 request with exactly the given extra headers (no credentials added).
pub async fn raw(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> Answer {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let extra: String = headers
        .iter()
        .map(|(k, v)| format!("{k}: {v}\r\n"))
        .collect();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\n{extra}Content-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    // A server refusing a large body may close before reading it all: what was answered counts.
    let _ = s.read_to_end(&mut buf).await;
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
    Answer {
        status,
        head: head.to_string(),
        body,
    }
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

/// `GET` or `POST` over HTTP/1.1 with `Connection: close`, as the server's operator (see
/// [`start`]); returns (status, body).
pub async fn http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
) -> (u16, String) {
    let bearer = format!("Bearer {}", operator_token(addr));
    let a = raw(
        addr,
        method,
        path,
        &[("Authorization", &bearer)],
        body.unwrap_or(""),
    )
    .await;
    (a.status, a.body)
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

/// The CyberZoo run (ball on a 1 m circle at 6 rpm; ground robot at 15 fps and drone at 30 fps
/// with noise, misses and false positives), cut to `secs`, shifted to start now, with the ground
/// robot blind (no detection frames) between 3 s and 5 s.
pub fn cyberzoo_run(mission: &str, secs: f64, extra_targets: bool) -> SimRun {
    let mut sc = Scenario::builtin("cyberzoo-1.0").unwrap();
    sc.mission = mission.into();
    if extra_targets {
        let base = sc.targets[0].clone();
        for (i, (cx, cy)) in [(1.5, 1.5), (-1.5, 1.2)].into_iter().enumerate() {
            let mut t = base.clone();
            t.id = format!("ball{}", i + 2);
            t.motion = sarmap_sim::Motion::Static {
                position: [cx, cy, 0.0],
                yaw_deg: 0.0,
            };
            sc.targets.push(t);
        }
    }
    let run = sc.generate(11).unwrap();
    let mut run = run.shifted(sarmap_bus::now_ns() + 200_000_000 - run.start_ns, 0);
    let t0 = run.start_ns;
    let end = t0 + (secs * 1e9) as i64;
    run.messages.retain(|(t, m)| {
        let rel = (*t - t0) as f64 / 1e9;
        let blind =
            m.robot() == "ugv" && matches!(m, Message::Detections(_)) && (3.0..5.0).contains(&rel);
        *t < end && !blind
    });
    run.end_ns = end;
    run
}

pub async fn play(session: &sarmap_bus::zenoh::Session, mission: &str, run: &SimRun) {
    let p = Publisher::new(session.clone(), mission, Encoding::Cbor);
    let opts = RealtimeOptions {
        speed: 1.0,
        looped: false,
        restamp_to_now: false,
    };
    publish_realtime(&p, run, opts).await.unwrap();
}

/// The newest capture stamp in `run`.
pub fn newest(run: &SimRun) -> i64 {
    run.messages
        .iter()
        .map(|(_, m)| m.stamp_ns())
        .max()
        .unwrap()
}

/// Opens the live WebSocket as the server's operator with `headers` added (e.g. `Origin`);
/// the handshake's refusal status on failure.
pub async fn live_socket(
    addr: std::net::SocketAddr,
    headers: &[(&'static str, &str)],
) -> Result<
    (
        tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>,
        tokio_tungstenite::tungstenite::handshake::client::Response,
    ),
    u16,
> {
    let bearer = format!("Bearer {}", operator_token(addr));
    let mut all = vec![("authorization", bearer.as_str())];
    all.extend_from_slice(headers);
    live_socket_with(addr, &all).await
}

/// Opens the live WebSocket with exactly `headers` (no credentials added).
pub async fn live_socket_with(
    addr: std::net::SocketAddr,
    headers: &[(&'static str, &str)],
) -> Result<
    (
        tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>,
        tokio_tungstenite::tungstenite::handshake::client::Response,
    ),
    u16,
> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut req = format!("ws://{addr}/api/v1/live")
        .into_client_request()
        .unwrap();
    for (k, v) in headers {
        req.headers_mut().insert(*k, v.parse().unwrap());
    }
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    tokio_tungstenite::client_async(req, tcp)
        .await
        .map_err(|e| match e {
            tokio_tungstenite::tungstenite::Error::Http(r) => r.status().as_u16(),
            other => panic!("websocket: {other}"),
        })
}

/// One robot's entry of `/api/v1/robots`.
pub fn robot_entry<'a>(robots: &'a serde_json::Value, id: &str) -> &'a serde_json::Value {
    robots["robots"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["robot"] == id)
        .unwrap()
}

/// A counter of a robot entry (0 when absent).
pub fn count(r: &serde_json::Value, field: &str) -> u64 {
    r[field].as_u64().unwrap_or(0)
}

/// A per-reason map of a robot entry.
pub fn reasons(r: &serde_json::Value, field: &str) -> BTreeMap<String, u64> {
    serde_json::from_value(r[field].clone()).unwrap_or_default()
}

/// Fixed robots (no pose needed: the camera model places them) with these ids.
pub fn fixed_robots(ids: &[&str]) -> Vec<RobotConfig> {
    ids.iter()
        .map(|id| RobotConfig {
            id: (*id).into(),
            kind: RobotKind::Fixed,
            cameras: vec![],
            noise: None,
        })
        .collect()
}

#[path = "../../../../tests/rust/scenes.rs"]
mod scenes;
#[allow(unused_imports)]
pub use scenes::{fixed_camera, people_frame};

#[path = "../../../../tests/rust/python.rs"]
mod python;
// Not every test binary that includes this module runs Python.
#[allow(unused_imports)]
pub use python::python_with;

//! The live CoT feed, received by a TAK-speaking listener on loopback (tests/tak/listener.py,
//! events decoded with PyPI `takproto`): victims appear on a TAK Server's TCP and TLS inputs and
//! on UDP as the server maps them, follow the map, carry `stale` = last seen + the configured
//! time-to-live, disappear with a TAK delete when the crew clears one as a false alarm, and the
//! whole map comes back after the TAK side restarts. A TLS output with the wrong trust anchor
//! never sends and counts why.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use sarmap_protocol::{Encoding, GeoPoint};
use sarmap_server::TakOutput;
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const WAIT: Duration = Duration::from_secs(60);

/// Test CA and certificates from deploy/make-test-certs.sh (server.pem is the listener's).
fn certs(dir: &Path, client: &str) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/make-test-certs.sh");
    let st = Command::new("bash")
        .arg(script)
        .arg(dir)
        .arg(client)
        .stdout(Stdio::null())
        .status()
        .expect("running deploy/make-test-certs.sh (needs bash and openssl)");
    assert!(st.success(), "make-test-certs.sh failed");
}

/// The listener process and everything it has printed.
struct Listener {
    child: Child,
    lines: Arc<Mutex<Vec<Value>>>,
    ports: (u16, u16, u16),
}

impl Listener {
    fn start(py: &str, certs: &Path, ports: (u16, u16, u16)) -> Listener {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/tak/listener.py");
        let mut child = Command::new(py)
            .arg(script)
            .args(["--tcp-port", &ports.0.to_string()])
            .args(["--tls-port", &ports.1.to_string()])
            .args(["--udp-port", &ports.2.to_string()])
            .arg("--ca")
            .arg(certs.join("ca.pem"))
            .arg("--cert")
            .arg(certs.join("server.pem"))
            .arg("--key")
            .arg(certs.join("server.key"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let out = BufReader::new(child.stdout.take().unwrap());
        let lines = Arc::new(Mutex::new(Vec::new()));
        let l = lines.clone();
        std::thread::spawn(move || {
            for line in out.lines() {
                let Ok(line) = line else { break };
                let v: Value = serde_json::from_str(&line).unwrap_or(Value::String(line));
                l.lock().unwrap().push(v);
            }
        });
        let t0 = std::time::Instant::now();
        let ready = loop {
            if let Some(r) = lines
                .lock()
                .unwrap()
                .iter()
                .find_map(|v| v.get("ready").cloned())
            {
                break r;
            }
            assert!(t0.elapsed() < WAIT, "listener did not start");
            std::thread::sleep(Duration::from_millis(20));
        };
        let p = |k: &str| ready[k].as_u64().unwrap() as u16;
        Listener {
            child,
            lines,
            ports: (p("tcp"), p("tls"), p("udp")),
        }
    }

    /// Decoded events received over `via`.
    fn events(&self, via: &str) -> Vec<Value> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter(|v| v["via"] == via)
            .filter_map(|v| v.get("event").cloned())
            .collect()
    }

    fn saw(&self, f: impl Fn(&Value) -> bool) -> bool {
        self.lines.lock().unwrap().iter().any(f)
    }

    fn stop(mut self) {
        if let Some(mut s) = self.child.stdin.take() {
            let _ = s.flush();
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn until(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = tokio::time::Instant::now();
    while !f() {
        assert!(t0.elapsed() < WAIT, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn victims_reach_tak_live_over_tcp_tls_and_udp() {
    let Some(py) = python_with("takproto") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("pki");
    let other = dir.path().join("other-pki");
    certs(&good, "tak-client");
    certs(&other, "tak-client");
    let l1 = Listener::start(&py, &good, (0, 0, 0));
    let (tcp, tls, udp) = l1.ports;

    let zport = free_port();
    let mut cfg = config("tak", zport, &dir.path().join("m.db"));
    cfg.robots = fixed_robots(&["cam1"]);
    cfg.origin = Some(GeoPoint {
        lat_deg: 51.9990,
        lon_deg: 4.3730,
        alt_m: 45.0,
    });
    let tls_out = |pki: &PathBuf, host: &str| TakOutput::Tls {
        address: format!("{host}:{tls}"),
        ca: pki.join("ca.pem"),
        cert: Some(pki.join("tak-client.pem")),
        key: Some(pki.join("tak-client.key")),
        server_name: None,
    };
    cfg.tak.outputs = vec![
        TakOutput::Tcp {
            address: format!("127.0.0.1:{tcp}"),
        },
        tls_out(&good, "127.0.0.1"),
        TakOutput::Udp {
            address: format!("127.0.0.1:{udp}"),
            ttl: 1,
        },
        // Trusts another CA: the listener's certificate must not pass.
        tls_out(&other, "localhost"),
    ];
    cfg.tak.interval_ms = 200;
    cfg.tak.refresh_s = 3.0;
    cfg.tak.stale_after_s = 120.0;
    let server = start(cfg).await;
    let addr = server.http_addr;

    // Three people in front of a fixed camera for 3 s.
    let pubs = publisher_session(zport, "tak").await;
    let p = sarmap_bus::Publisher::new(pubs.clone(), "tak", Encoding::Cbor);
    let cam = fixed_camera("cam1", 0.0);
    p.publish(&sarmap_protocol::Message::Camera(cam.clone()))
        .await
        .unwrap();
    let mut newest = 0;
    for n in 0..60 {
        newest = sarmap_bus::now_ns();
        p.publish(&people_frame("cam1", &cam, n, newest))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    settled(&server, 61, newest).await;
    let victims = get_json(addr, "/api/v1/victims").await["victims"]
        .as_array()
        .unwrap()
        .clone();
    assert!(victims.len() >= 2, "{victims:?}");
    let uid = |v: &Value| format!("sarmap.tak.victim.{}", v["id"]);

    // Every victim arrives over every transport at the map's coordinates (the last event of a
    // victim, once the map is still, is its final position).
    for via in ["tcp", "tls", "udp"] {
        until(&format!("every victim's final position over {via}"), || {
            let ev = l1.events(via);
            victims.iter().all(|v| {
                let g = &v["geodetic"];
                ev.iter()
                    .rev()
                    .find(|e| e["uid"] == uid(v))
                    .is_some_and(|e| {
                        (e["lat"].as_f64().unwrap() - g["lat_deg"].as_f64().unwrap()).abs() < 1e-7
                            && (e["lon"].as_f64().unwrap() - g["lon_deg"].as_f64().unwrap()).abs()
                                < 1e-7
                    })
            })
        })
        .await;
    }
    let ev = l1.events("tcp");
    let first = uid(&victims[0]);
    let of_first: Vec<&Value> = ev.iter().filter(|e| e["uid"] == first).collect();
    // Seen again and again while the camera watched: re-sent as it was updated, not once.
    let starts: std::collections::BTreeSet<i64> = of_first
        .iter()
        .map(|e| e["start_ms"].as_i64().unwrap())
        .collect();
    assert!(
        starts.len() >= 3,
        "victim updates over the feed: {of_first:?}"
    );
    for e in &of_first {
        assert_eq!(e["type"], "b-r-f-h-c", "a person is a casualty marker");
        let ttl = e["stale_ms"].as_i64().unwrap() - e["start_ms"].as_i64().unwrap();
        assert!(
            (ttl - 120_000).abs() <= 1,
            "stale = last seen + stale_after_s: {e}"
        );
    }
    // The robot is not sent: a fixed camera has no pose, hence no position.
    assert!(
        ev.iter()
            .all(|e| e["uid"].as_str().unwrap().contains(".victim."))
    );

    // The crew marks one rescued: its marker says so (label and detail).
    let rescued = &victims[1];
    let (st, body) = http(
        addr,
        "POST",
        &format!("/api/v1/victims/{}/actions", rescued["id"]),
        Some(r#"{"action":"rescued"}"#),
    )
    .await;
    assert_eq!(st, 200, "{body}");
    for via in ["tcp", "tls", "udp"] {
        until(&format!("the rescue over {via}"), || {
            l1.events(via).iter().any(|e| {
                e["uid"] == uid(rescued)
                    && e["status"] == "rescued"
                    && e["callsign"]
                        .as_str()
                        .is_some_and(|c| c.ends_with("(rescued)"))
            })
        })
        .await;
    }

    // The crew clears one as a false alarm: every TAK side is told to delete it.
    let cleared = victims[0]["id"].as_u64().unwrap();
    let (st, body) = http(
        addr,
        "POST",
        &format!("/api/v1/victims/{cleared}/actions"),
        Some(r#"{"action":"false_alarm"}"#),
    )
    .await;
    assert_eq!(st, 200, "{body}");
    for via in ["tcp", "tls", "udp"] {
        until(&format!("the delete over {via}"), || {
            l1.events(via).iter().any(|e| {
                e["type"] == "t-x-d-d"
                    && e["link_uid"] == first.as_str()
                    && e["forcedelete"] == true
            })
        })
        .await;
    }

    // The TAK side restarts on the same ports; nothing new is published: the feed reconnects and
    // sends the whole map again, without the cleared victim.
    assert!(
        l1.saw(|v| v["refused"] == "tls"),
        "the listener saw the untrusting output's handshake fail too"
    );
    let ports = l1.ports;
    l1.stop();
    let l2 = Listener::start(&py, &good, ports);
    until("the TCP output reconnected", || {
        l2.saw(|v| v["conn"] == "tcp")
    })
    .await;
    for via in ["tcp", "tls"] {
        until(
            &format!("the map again over {via} after the restart"),
            || {
                let ev = l2.events(via);
                victims[1..]
                    .iter()
                    .all(|v| ev.iter().any(|e| e["uid"] == uid(v)))
            },
        )
        .await;
        assert!(
            l2.events(via).iter().all(|e| e["uid"] != first.as_str()),
            "a cleared victim is not sent again"
        );
    }

    let (_, m) = http(addr, "GET", "/metrics", None).await;
    let series = |name: &str, out: &str| metric(&m, &format!("{name}{{output=\"{out}\"}} "));
    let tcp_out = format!("tcp://127.0.0.1:{tcp}");
    assert!(series("sarmap_tak_connects_total", &tcp_out) >= 2.0, "{m}");
    assert!(
        series("sarmap_tak_deletes_sent_total", &tcp_out) >= 1.0,
        "{m}"
    );
    let bad = format!("tls://localhost:{tls}");
    assert_eq!(series("sarmap_tak_events_sent_total", &bad), 0.0, "{m}");
    assert_eq!(series("sarmap_tak_connected", &bad), 0.0, "{m}");
    assert!(
        metric(
            &m,
            &format!("sarmap_tak_errors_total{{output=\"{bad}\",reason=\"tls\"}} ")
        ) >= 1.0,
        "{m}"
    );
    l2.stop();
    server.shutdown().await;
}

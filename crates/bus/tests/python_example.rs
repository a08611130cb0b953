//! The Python example robot publisher (examples/python, eclipse-zenoh) speaks the protocol:
//! every payload it sends decodes and validates on the Rust side.
#![allow(clippy::unwrap_used)]

use sarmap_bus::{BusConfig, open, subscribe};
use sarmap_protocol::{Message, decode_message, mission_selector};
use std::time::Duration;

/// Python with `eclipse-zenoh`: `SARMAP_PYTHON`, else the repo's `.venv`. When neither exists the
/// test is skipped with a message, unless `SARMAP_REQUIRE_EXTERNAL=1` (set by deploy/test-all.sh).
fn python() -> Option<String> {
    if let Ok(p) = std::env::var("SARMAP_PYTHON") {
        return Some(p);
    }
    let venv = concat!(env!("CARGO_MANIFEST_DIR"), "/../../.venv/bin/python");
    if std::path::Path::new(venv).exists() {
        return Some(venv.to_string());
    }
    assert!(
        std::env::var_os("SARMAP_REQUIRE_EXTERNAL").is_none(),
        "no Python with eclipse-zenoh: run deploy/test-all.sh or set SARMAP_PYTHON"
    );
    eprintln!("SKIP: no Python with eclipse-zenoh (set SARMAP_PYTHON or run deploy/test-all.sh)");
    None
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_example_publisher_is_understood() {
    let Some(py) = python() else { return };
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let session = open(&BusConfig::loopback(port, &[])).await.unwrap();
    let mut sub = subscribe(&session, &mission_selector("demo"), 1024)
        .await
        .unwrap();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../examples/python/robot_publisher.py"
    );
    let status = tokio::process::Command::new(&py)
        .args([
            script,
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--frames",
            "20",
            "--fps",
            "50",
            "--wait-s",
            "60",
        ])
        .status()
        .await
        .unwrap();
    assert!(status.success(), "python example failed: {status}");
    let (mut cameras, mut poses, mut frames) = (0, 0, 0);
    // Until everything sent has arrived (a deadline, not a quiet period: on a loaded machine the
    // last samples can trail the publisher's exit), then whatever else is already queued.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    loop {
        let s = if cameras < 1 || poses < 20 || frames < 20 {
            match tokio::time::timeout_at(deadline, sub.rx.recv()).await {
                Ok(Some(s)) => s,
                _ => break,
            }
        } else {
            match sub.rx.try_recv() {
                Ok(s) => s,
                Err(_) => break,
            }
        };
        let (_, msg) = decode_message(&s.key, &s.payload, s.encoding)
            .unwrap_or_else(|e| panic!("{}: {e}", s.key));
        match msg {
            Message::Camera(c) => {
                assert_eq!((c.width, c.height), (640, 480));
                cameras += 1
            }
            Message::Pose(_) => poses += 1,
            Message::Detections(f) => {
                assert_eq!(f.detections.len(), 1);
                assert_eq!(f.detections[0].class, "person");
                frames += 1
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(cameras, 1);
    assert_eq!(
        (poses, frames),
        (20, 20),
        "every pose and frame must arrive and validate"
    );
}

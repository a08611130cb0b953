#![allow(clippy::unwrap_used)]
//! `sarmap serve` killed with SIGKILL and restarted on the same record loses nothing it accepted.

mod common;

use common::*;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};

fn serve(config: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(["serve", "--config"])
        .arg(config)
        .env("SARMAP_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

fn write_config(path: &Path, db: &Path, http: SocketAddr, demo: bool, tick_ms: u64) {
    let text = format!(
        r#"mission = "killtest"
[[robots]]
id = "ugv"
kind = "ground"
[[robots]]
id = "drone"
kind = "drone"
[zenoh]
listen = ["tcp/127.0.0.1:{zport}"]
[http]
bind = "{http}"
[store]
path = "{db}"
[ingest]
tick_ms = {tick_ms}
[demo]
enabled = {demo}
scenario = "cyberzoo-1.0"
"#,
        zport = sarmap_bus::free_loopback_port().unwrap(),
        db = db.display().to_string().replace('\\', "\\\\"),
    );
    std::fs::write(path, text).unwrap();
}

fn ids_and_counts(v: &serde_json::Value) -> Vec<(u64, u64)> {
    v["victims"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            (
                v["id"].as_u64().unwrap(),
                v["observations"].as_u64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn sigkill_then_restart_yields_the_same_victims() {
    // A fresh folder without a tempfile dependency (the CLI manifest is shared).
    let dir = std::env::temp_dir().join(format!(
        "sarmap-serve-kill-{}-{}",
        std::process::id(),
        sarmap_bus::free_loopback_port().unwrap()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("var/mission.db");
    let cfg = dir.join("sarmap.toml");
    let addr: SocketAddr = format!("127.0.0.1:{}", sarmap_bus::free_loopback_port().unwrap())
        .parse()
        .unwrap();
    write_config(&cfg, &db, addr, true, 100);

    let mut child = serve(&cfg);
    wait_until("victims from the demo mission", 60, || {
        request(addr, "GET", "/api/v1/victims", "")
            .and_then(|(_, b)| serde_json::from_str::<serde_json::Value>(&b).ok())
            .is_some_and(|v| v["victims"].as_array().is_some_and(|a| !a.is_empty()))
    });
    let before = get(addr, "/api/v1/victims");
    let id = before["victims"][0]["id"].as_u64().unwrap();
    let (st, body) = request(
        addr,
        "POST",
        &format!("/api/v1/victims/{id}/actions"),
        r#"{"action":"confirm","author":"medic1"}"#,
    )
    .unwrap();
    assert_eq!(st, 200, "{body}");
    // SIGKILL right after the action was acknowledged: no shutdown code runs.
    child.kill().unwrap();
    child.wait().unwrap();

    // Restart without the demo and without idle ticks, so nothing changes the map after replay.
    write_config(&cfg, &db, addr, false, 3_600_000);
    let mut child = serve(&cfg);
    wait_until("restart", 60, || {
        request(addr, "GET", "/healthz", "").is_some()
    });
    let after = get(addr, "/api/v1/victims");
    let confirmed = after["victims"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["id"] == id)
        .unwrap();
    assert_eq!(
        confirmed["status"], "confirmed",
        "the acknowledged crew action survived SIGKILL"
    );
    // Everything accepted before the first read is still there (more may have come after).
    let a: std::collections::BTreeMap<u64, u64> = ids_and_counts(&after).into_iter().collect();
    for (vid, n) in ids_and_counts(&before) {
        let m = a
            .get(&vid)
            .copied()
            .unwrap_or_else(|| panic!("victim {vid} lost: {after}"));
        assert!(
            m >= n,
            "victim {vid}: {m} observations after restart, {n} before"
        );
    }
    child.kill().unwrap();
    child.wait().unwrap();

    // A second SIGKILL/restart rebuilds exactly the same map (the replay is deterministic).
    let mut child = serve(&cfg);
    wait_until("second restart", 60, || {
        request(addr, "GET", "/healthz", "").is_some()
    });
    let again = get(addr, "/api/v1/victims");
    assert_eq!(after["victims"], again["victims"]);
    child.kill().unwrap();
    child.wait().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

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
    serves(addr, &db);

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

/// `sarmap serve` with stdout and stderr in files (stderr holds every log line, at debug).
fn serve_logged(config: &Path, out: &Path, err: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(["serve", "--config"])
        .arg(config)
        .env("SARMAP_LOG", "debug")
        .stdout(std::fs::File::create(out).unwrap())
        .stderr(std::fs::File::create(err).unwrap())
        .spawn()
        .unwrap()
}

#[test]
fn the_first_start_prints_one_login_link_and_no_log_holds_the_token() {
    let dir = std::env::temp_dir().join(format!(
        "sarmap-serve-token-{}-{}",
        std::process::id(),
        sarmap_bus::free_loopback_port().unwrap()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("var/mission.db");
    let cfg = dir.join("sarmap.toml");
    let addr: SocketAddr = format!("127.0.0.1:{}", sarmap_bus::free_loopback_port().unwrap())
        .parse()
        .unwrap();
    write_config(&cfg, &db, addr, false, 100);
    let (out, err) = (dir.join("out1"), dir.join("err1"));
    let mut child = serve_logged(&cfg, &out, &err);
    wait_until("the server", 60, || {
        request_with(addr, "GET", "/healthz", "", "").is_some()
    });
    wait_until("the login link", 60, || {
        std::fs::read_to_string(&out).is_ok_and(|s| s.contains("/login#token="))
    });
    let printed = std::fs::read_to_string(&out).unwrap();
    let links: Vec<&str> = printed
        .lines()
        .filter(|l| l.contains("/login#token="))
        .collect();
    assert_eq!(links.len(), 1, "one login link:\n{printed}");
    let token = links[0]
        .trim()
        .strip_prefix(&format!("http://{addr}/login#token="))
        .unwrap_or_else(|| panic!("link to this server: {}", links[0]))
        .to_string();
    let file = dir.join("var/sarmap-operator.token");
    assert_eq!(std::fs::read_to_string(&file).unwrap().trim(), token);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&file).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    let bearer = format!("Authorization: Bearer {token}\r\n");
    let get = |h: &str| {
        request_with(addr, "GET", "/api/v1/victims", h, "")
            .unwrap()
            .0
    };
    assert_eq!(get(""), 401);
    assert_eq!(get("Authorization: Bearer wrong\r\n"), 401);
    assert_eq!(get(&bearer), 200);
    let (st, _) = request_with(
        addr,
        "POST",
        "/api/v1/session",
        "",
        &format!(r#"{{"token":"{token}"}}"#),
    )
    .unwrap();
    assert_eq!(st, 200);
    child.kill().unwrap();
    child.wait().unwrap();
    let log = std::fs::read_to_string(&err).unwrap();
    assert!(
        log.contains("HTTP request refused"),
        "refusals are logged:\n{log}"
    );
    assert!(!log.contains(&token), "the token is in no log line:\n{log}");

    // A restart keeps the token valid and says where it is instead of printing it.
    let (out, err) = (dir.join("out2"), dir.join("err2"));
    let mut child = serve_logged(&cfg, &out, &err);
    wait_until("the restarted server", 60, || {
        request_with(addr, "GET", "/healthz", "", "").is_some()
    });
    wait_until("the restart's console line", 60, || {
        std::fs::read_to_string(&out).is_ok_and(|s| s.contains("Operator token kept in"))
    });
    assert_eq!(get(&bearer), 200);
    child.kill().unwrap();
    child.wait().unwrap();
    let printed = std::fs::read_to_string(&out).unwrap();
    assert!(printed.contains(&file.display().to_string()), "{printed}");
    for text in [printed, std::fs::read_to_string(&err).unwrap()] {
        assert!(!text.contains(&token), "not shown again:\n{text}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

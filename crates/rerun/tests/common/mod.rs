//! Shared test helpers: Python with rerun-sdk and the `.rrd` reader script.
#![allow(dead_code, clippy::unwrap_used)]

use serde_json::Value;

/// A TCP port free on loopback right now (for Zenoh endpoints).
pub fn free_port() -> u16 {
    sarmap_bus::free_loopback_port().unwrap()
}

/// Python for the reader: `SARMAP_PYTHON`, else the repo's `.venv`, else `python3`.
pub fn python() -> String {
    if let Ok(p) = std::env::var("SARMAP_PYTHON") {
        return p;
    }
    let venv = concat!(env!("CARGO_MANIFEST_DIR"), "/../../.venv/bin/python");
    if std::path::Path::new(venv).exists() {
        return venv.to_string();
    }
    "python3".to_string()
}

/// Reads the recording with rerun-sdk; `None` (test skipped) without it unless
/// `SARMAP_REQUIRE_EXTERNAL=1`.
pub fn read_rrd(rrd: &std::path::Path) -> Option<Value> {
    let py = python();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/rerun/read_rrd.py");
    let required = std::env::var_os("SARMAP_REQUIRE_EXTERNAL").is_some();
    let out = match std::process::Command::new(&py)
        .arg(script)
        .arg(rrd)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            assert!(!required, "cannot run {py}: {e}");
            eprintln!("SKIP: cannot run {py} ({e}); set SARMAP_PYTHON");
            return None;
        }
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(77) {
        assert!(
            !required,
            "rerun-sdk==0.36.3 needed (tests/requirements.txt): {stderr}"
        );
        eprintln!("SKIP: {stderr} (pip install -r tests/requirements.txt, or set SARMAP_PYTHON)");
        return None;
    }
    assert!(out.status.success(), "read_rrd.py failed: {stderr}");
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

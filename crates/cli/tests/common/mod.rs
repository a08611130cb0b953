//! Helpers shared by the CLI's integration tests: a minimal HTTP/1.1 client for the server's
//! API and a condition wait (no test asserts on time, only on conditions with deadlines).
#![allow(dead_code, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The operator token file of the server at each address (tests run in parallel threads).
static TOKEN_FILES: Mutex<BTreeMap<SocketAddr, PathBuf>> = Mutex::new(BTreeMap::new());

/// Says that the server at `addr` records to `db`: [`request`] then authenticates to it as
/// its operator, with the token the server keeps beside the database (read when needed, as
/// the server makes it on start).
pub fn serves(addr: SocketAddr, db: &Path) {
    let file = db
        .parent()
        .unwrap_or(Path::new("."))
        .join("sarmap-operator.token");
    TOKEN_FILES.lock().unwrap().insert(addr, file);
}

/// The operator token of the server at `addr` (see [`serves`]), once it has made it.
pub fn token_of(addr: SocketAddr) -> Option<String> {
    let file = TOKEN_FILES.lock().unwrap().get(&addr).cloned()?;
    let t = std::fs::read_to_string(file).ok()?;
    Some(t.trim().to_string())
}

/// One request with a JSON body; `(status, body)`, or None when the server is not answering.
/// As the operator of a server named with [`serves`].
pub fn request(addr: SocketAddr, method: &str, path: &str, body: &str) -> Option<(u16, String)> {
    let auth = token_of(addr)
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    request_with(addr, method, path, &auth, body)
}

/// One request with exactly the extra header lines `headers` (each ending in CRLF).
pub fn request_with(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &str,
    body: &str,
) -> Option<(u16, String)> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    // Generous: a loaded CI machine may take long to answer; absence is what fails a test.
    s.set_read_timeout(Some(Duration::from_secs(60))).ok()?;
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\n{headers}Content-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).ok()?;
    let mut buf = String::new();
    s.read_to_string(&mut buf).ok()?;
    let (head, rest) = buf.split_once("\r\n\r\n")?;
    let status = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, rest.to_string()))
}

/// A GET; `(status, body)`.
pub fn http(addr: SocketAddr, path: &str) -> Option<(u16, String)> {
    request(addr, "GET", path, "")
}

/// A GET that must answer 200 with JSON.
pub fn get(addr: SocketAddr, path: &str) -> serde_json::Value {
    let (st, body) = http(addr, path).unwrap();
    assert_eq!(st, 200, "{path}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// Polls `f` until it holds; panics naming `what` after `secs`.
pub fn wait_until(what: &str, secs: u64, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(secs) {
        if f() {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("timed out after {secs} s waiting for {what}");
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

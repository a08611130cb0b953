//! Shared test helpers: locating ONNX Runtime and Python, building test models.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};

/// A TCP port free on loopback right now (for Zenoh endpoints).
pub fn free_port() -> u16 {
    sarmap_bus::free_loopback_port().unwrap()
}

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn required() -> bool {
    std::env::var("SARMAP_REQUIRE_EXTERNAL").is_ok_and(|v| v == "1")
}

/// Skips (returns None, printing why) or, under SARMAP_REQUIRE_EXTERNAL=1, fails.
fn missing(what: &str, fix: &str) -> Option<PathBuf> {
    if required() {
        panic!("{what} not found and SARMAP_REQUIRE_EXTERNAL=1. Fix: {fix}");
    }
    eprintln!("SKIP: {what} not found. Fix: {fix}");
    None
}

/// ONNX Runtime library: ORT_DYLIB_PATH, else the repo venv's onnxruntime wheel.
pub fn ort_lib() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from)
        && p.is_file()
    {
        return Some(p);
    }
    let lib = repo().join(".venv/lib");
    if let Ok(rd) = std::fs::read_dir(&lib) {
        for py in rd.flatten() {
            let capi = py.path().join("site-packages/onnxruntime/capi");
            if let Ok(files) = std::fs::read_dir(&capi) {
                for f in files.flatten() {
                    let n = f.file_name().to_string_lossy().to_string();
                    if n.starts_with("libonnxruntime.so.") {
                        return Some(f.path());
                    }
                }
            }
        }
    }
    missing(
        "ONNX Runtime (ORT_DYLIB_PATH or .venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.*)",
        "python3 -m venv .venv && .venv/bin/pip install -r tests/requirements.txt, or set ORT_DYLIB_PATH",
    )
}

/// Python with `onnx`: SARMAP_PYTHON, else the repo venv.
pub fn python() -> Option<PathBuf> {
    let p = std::env::var_os("SARMAP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join(".venv/bin/python"));
    if p.is_file() {
        let ok = std::process::Command::new(&p)
            .args(["-c", "import onnx"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if ok {
            return Some(p);
        }
    }
    missing(
        "Python with the `onnx` package (SARMAP_PYTHON or .venv/bin/python)",
        ".venv/bin/pip install -r tests/requirements.txt, or set SARMAP_PYTHON",
    )
}

/// Both, or None (skip).
pub fn externals() -> Option<(PathBuf, PathBuf)> {
    Some((ort_lib()?, python()?))
}

/// Builds a spec model in `dir` with `make_models.py spec`.
pub fn spec_model(py: &Path, dir: &Path, name: &str, spec: &serde_json::Value) -> PathBuf {
    let spec_path = dir.join(format!("{name}.json"));
    std::fs::write(&spec_path, serde_json::to_vec(spec).unwrap()).unwrap();
    let out = dir.join(format!("{name}.onnx"));
    let o = std::process::Command::new(py)
        .arg(repo().join("tests/models/make_models.py"))
        .arg("spec")
        .arg(&spec_path)
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "make_models.py failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// An output tensor [1, C, N] filled with `fill`, as nested JSON lists, from per-anchor columns.
pub fn output_json(
    channels: usize,
    anchors: usize,
    columns: &[(usize, Vec<f32>)],
    fill: f32,
) -> serde_json::Value {
    let mut t = vec![vec![fill; anchors]; channels];
    for (a, col) in columns {
        assert_eq!(col.len(), channels);
        for (c, v) in col.iter().enumerate() {
            t[c][*a] = *v;
        }
    }
    serde_json::json!([t])
}

/// A solid RGB frame.
pub fn frame(w: u32, h: u32, index: u64) -> sarmap_agent::Frame {
    sarmap_agent::Frame {
        index,
        stamp_ns: 1_700_000_000_000_000_000 + index as i64,
        width: w,
        height: h,
        rgb: vec![90; (w * h * 3) as usize],
        decode_ns: 0,
    }
}

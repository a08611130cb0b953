// Shared by the Rust test trees that run Python checks (included with `#[path]`): one rule for
// which Python they use and when a missing one skips or fails.

/// Python with `modules` importable: `SARMAP_PYTHON`, else the repo's `.venv`; the test is
/// skipped without one unless `SARMAP_REQUIRE_EXTERNAL=1` (set by deploy/test-all.sh).
pub fn python_with(modules: &str) -> Option<String> {
    let py = std::env::var("SARMAP_PYTHON").ok().or_else(|| {
        let venv = concat!(env!("CARGO_MANIFEST_DIR"), "/../../.venv/bin/python");
        std::path::Path::new(venv)
            .exists()
            .then(|| venv.to_string())
    });
    if let Some(p) = &py
        && std::process::Command::new(p)
            .args(["-c", &format!("import {modules}")])
            .status()
            .is_ok_and(|s| s.success())
    {
        return py;
    }
    assert!(
        std::env::var_os("SARMAP_REQUIRE_EXTERNAL").is_none(),
        "no Python with {modules}: run deploy/test-all.sh or set SARMAP_PYTHON"
    );
    eprintln!("SKIP: no Python with {modules} (set SARMAP_PYTHON or run deploy/test-all.sh)");
    None
}

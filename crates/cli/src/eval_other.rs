//! `sarmap eval keypoints|terrain|altitude` (the lead replaces this file).

/// Runs one of the other evaluations.
pub fn run(name: &str, json: bool, annotations: Option<std::path::PathBuf>) -> anyhow::Result<()> {
    let _ = (json, annotations);
    anyhow::bail!("`sarmap eval {name}` is not wired up yet")
}

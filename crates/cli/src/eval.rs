//! `sarmap eval` (being built; see the issue tracker).

/// Arguments of `sarmap eval`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sarmap eval`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sarmap eval` is not built yet")
}

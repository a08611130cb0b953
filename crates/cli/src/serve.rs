//! `sarmap serve` (being built; see the issue tracker).

/// Arguments of `sarmap serve`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sarmap serve`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sarmap serve` is not built yet")
}

//! `sarmap sim` (being built; see the issue tracker).

/// Arguments of `sarmap sim`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sarmap sim`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sarmap sim` is not built yet")
}

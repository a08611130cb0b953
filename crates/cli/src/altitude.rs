//! `sarmap altitude` (being built; see the issue tracker).

/// Arguments of `sarmap altitude`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sarmap altitude`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sarmap altitude` is not built yet")
}

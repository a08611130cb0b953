//! `sarmap replay` (being built; see the issue tracker).

/// Arguments of `sarmap replay`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sarmap replay`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sarmap replay` is not built yet")
}

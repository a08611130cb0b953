//! `sarmap export` (being built; see the issue tracker).

/// Arguments of `sarmap export`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sarmap export`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sarmap export` is not built yet")
}

//! `sarmap record` (being built; see the issue tracker).

/// Arguments of `sarmap record`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `sarmap record`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`sarmap record` is not built yet")
}

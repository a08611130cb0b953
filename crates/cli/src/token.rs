//! `sarmap token`: makes a crew access token and the `[[auth.tokens]]` entry that admits it.
//!
//! The server is configured with the token's SHA-256 only; the token itself is printed once,
//! here, for the crew lead to hand to the crew member (as the login link).

use sarmap_server::{Role, new_token, token_sha256_hex};

/// Arguments of `sarmap token`.
#[derive(clap::Args)]
pub struct Args {
    /// Who will hold it (1-64 of [A-Za-z0-9_-]; shown in the UI).
    #[arg(long)]
    name: String,
    /// `viewer` (reads only) or `operator` (also crew actions).
    #[arg(long, default_value = "viewer")]
    role: String,
    /// The server's address as the crew's browsers reach it, for the login link.
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    url: String,
}

/// Runs `sarmap token`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let role = match args.role.as_str() {
        "viewer" => Role::Viewer,
        "operator" => Role::Operator,
        r => anyhow::bail!("--role {r:?}: expected viewer or operator"),
    };
    anyhow::ensure!(
        sarmap_protocol::is_valid_id(&args.name),
        "--name {:?}: must be 1-64 characters of [A-Za-z0-9_-]",
        args.name
    );
    anyhow::ensure!(
        args.name != sarmap_server::OPERATOR_NAME,
        "--name operator is the operator token file's token: choose another name"
    );
    let token = new_token()?;
    let url = args.url.trim_end_matches('/');
    println!(
        "# Add to the server config ([auth] section), then restart the server:\n\
         [[auth.tokens]]\n\
         name = \"{}\"\n\
         role = \"{}\"\n\
         sha256 = \"{}\"\n\
         \n\
         # Hand this login link to {} (it holds the token; it is shown only now):\n\
         # {url}/login#token={token}",
        args.name,
        role.as_str(),
        token_sha256_hex(&token),
        args.name,
    );
    Ok(())
}

//! `sarmap serve`: the base-station server (logic in `sarmap-server`).

use anyhow::Context;
use sarmap_server::{Server, ServerConfig};
use std::path::PathBuf;

/// Arguments of `sarmap serve`.
#[derive(clap::Args)]
pub struct Args {
    /// Server config (TOML, see config/sarmap.toml). Without one: the embedded demo mission.
    #[arg(long, short, env = "SARMAP_CONFIG")]
    config: Option<PathBuf>,
    /// HTTP bind address (overrides `http.bind`).
    #[arg(long)]
    http: Option<String>,
    /// Mission record database file (overrides `store.path`).
    #[arg(long)]
    db: Option<PathBuf>,
    /// Run the built-in simulated mission (overrides `demo.enabled`).
    #[arg(long, overrides_with = "no_demo")]
    demo: bool,
    /// Do not run the built-in simulated mission.
    #[arg(long, overrides_with = "demo")]
    no_demo: bool,
    /// Zenoh endpoint to listen on (replaces `zenoh.listen`; repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to (replaces `zenoh.connect`; repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Folder served at `/` (overrides `http.web_root`).
    #[arg(long)]
    web_root: Option<PathBuf>,
    /// Raster MBTiles file drawn under the victims in the crew UI (overrides `map.tiles`).
    #[arg(long)]
    tiles: Option<PathBuf>,
}

/// Runs `sarmap serve` until Ctrl-C or SIGTERM.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(p) => ServerConfig::load(p)?,
        None => ServerConfig::embedded_demo(),
    };
    if let Some(h) = args.http {
        cfg.http.bind = h;
    }
    if let Some(db) = args.db {
        cfg.store.path = db;
    }
    if args.demo {
        cfg.demo.enabled = true;
    }
    if args.no_demo {
        cfg.demo.enabled = false;
    }
    if !args.listen.is_empty() {
        cfg.zenoh.listen = args.listen;
    }
    if !args.connect.is_empty() {
        cfg.zenoh.connect = args.connect;
    }
    if let Some(w) = args.web_root {
        cfg.http.web_root = w;
    }
    if let Some(t) = args.tiles {
        cfg.map.tiles = Some(t);
    }
    cfg.check()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let mut server = Server::start(cfg).await?;
        eprintln!(
            "sarmap serving mission {:?} on http://{} (victims: http://{}/api/v1/victims)",
            server.shared.cfg.mission, server.http_addr, server.http_addr
        );
        let base = login_base(server.http_addr);
        let file = server.operator_token_path().display().to_string();
        // The one place the secret is shown: stdout, once, never the log (stderr).
        match server.take_new_operator_token() {
            Some(token) => {
                println!("Crew login (operator; shown this once, kept in {file}):");
                println!("  {base}/login#token={token}");
            }
            None => println!(
                "Operator token kept in {file}: log in at {base}/login#token=<the token in that file>"
            ),
        }
        use std::io::Write as _;
        let _ = std::io::stdout().flush();
        wait_for_signal().await;
        tracing::info!("shutting down");
        server.shutdown().await;
        Ok(())
    })
}

/// The address a browser on this machine reaches the server at (a wildcard bind is reached on
/// loopback).
fn login_base(addr: std::net::SocketAddr) -> String {
    let mut a = addr;
    if a.ip().is_unspecified() {
        a.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
    }
    format!("http://{a}")
}

async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

//! `sarmap-agent`: runs a YOLO model on a camera and publishes detections over Zenoh.

use std::path::PathBuf;

use clap::Parser;

/// Robot agent: camera frames -> YOLO (ONNX Runtime) -> sarmap protocol over Zenoh.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// Agent config (TOML; see config/agent.example.toml).
    #[arg(short, long, env = "SARMAP_AGENT_CONFIG")]
    config: PathBuf,
}

fn main() -> anyhow::Result<()> {
    let mut filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    if let Ok(cap) = sarmap_bus::CONFIG_LOG_CAP.parse() {
        filter = filter.add_directive(cap);
    }
    tracing_subscriber::fmt().with_env_filter(filter).init();
    let cli = Cli::parse();
    let cfg = sarmap_agent::AgentConfig::load(&cli.config)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let stats = rt.block_on(sarmap_agent::run(cfg, async {
        let _ = tokio::signal::ctrl_c().await;
    }))?;
    let [d, p, i, post, publ] = stats.mean_ms();
    tracing::info!(
        processed = stats.processed,
        captured = stats.captured,
        dropped = stats.dropped,
        undecodable = stats.undecodable,
        published = stats.published,
        errors = stats.frame_errors,
        "done: mean ms decode {d:.2} preprocess {p:.2} inference {i:.2} postprocess {post:.2} publish {publ:.2}; {:.2} frames/s overall, {:.2} frames/s steady",
        stats.processed as f64 / stats.wall.as_secs_f64().max(1e-9),
        stats.steady_fps()
    );
    if stats.vo.frames > 0 {
        let v = stats.vo;
        tracing::info!(
            frames = v.frames,
            tracked = v.tracked,
            lost = v.lost,
            reinitialised = v.reinitialised,
            errors = v.errors,
            dropped = v.dropped,
            poses = v.published,
            gps_applied = v.gps_applied,
            gps_refused = v.gps_refused,
            "visual odometry pose"
        );
    }
    Ok(())
}

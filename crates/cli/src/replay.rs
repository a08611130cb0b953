//! `sarmap replay`: publish a recording onto Zenoh, exact payloads, relative timing ×N; or, with
//! `--format cyberzoo-foreign`, another team's clip folder in real time, scoring the victims the
//! live server shows (`replay_foreign.rs`).

use std::path::PathBuf;

use sarmap_bus::zenoh::qos::CongestionControl;

#[path = "replay_foreign.rs"]
pub mod replay_foreign;

/// Arguments of `sarmap replay`.
#[derive(clap::Args)]
pub struct Args {
    /// MCAP recording, or with `--format cyberzoo-foreign` a clip folder (`<scenario>/seed<k>`).
    pub file: PathBuf,
    /// Input format: `mcap` or `cyberzoo-foreign`.
    #[arg(long, default_value = "mcap")]
    pub format: String,
    /// Time scale (2 = twice as fast); 0 = as fast as possible (`mcap` only: a foreign clip is
    /// always published in real time, stamped with the wall clock).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// `cyberzoo-foreign`: robot set, `ground`, `air` or `both`.
    #[arg(long, default_value = "both")]
    pub robots: String,
    /// `cyberzoo-foreign`: the live server's HTTP address (victims are polled there).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// `cyberzoo-foreign`: mission id (default: the server's, from /api/v1/mission).
    #[arg(long)]
    pub mission: Option<String>,
    /// `cyberzoo-foreign`: poll period of /api/v1/victims, ms.
    #[arg(long, default_value_t = 20)]
    pub poll_ms: u64,
    /// `cyberzoo-foreign`: publish only the clip's first seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// `cyberzoo-foreign`: print the scores as JSON.
    #[arg(long)]
    pub json: bool,
    /// `cyberzoo-foreign`: write the display samples (JSON) to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Zenoh options.
    #[command(flatten)]
    pub bus: crate::sim::BusArgs,
}

/// Runs `sarmap replay`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.format.as_str() {
        "mcap" => {}
        "cyberzoo-foreign" => {
            anyhow::ensure!(
                args.speed == 1.0,
                "--speed: a foreign clip is replayed in real time only (its stamps become the wall clock)"
            );
            anyhow::ensure!(args.poll_ms > 0, "--poll-ms must be > 0");
            return replay_foreign::run(
                replay_foreign::ForeignReplay {
                    clip: &args.file,
                    robots: &args.robots,
                    http: args.http,
                    mission: args.mission.as_deref(),
                    poll: std::time::Duration::from_millis(args.poll_ms),
                    duration_s: args.duration,
                    json: args.json,
                    out: args.out.as_ref(),
                },
                &args.bus.config(),
            );
        }
        f => anyhow::bail!("--format {f:?}: expected mcap or cyberzoo-foreign"),
    }
    anyhow::ensure!(
        args.speed >= 0.0 && args.speed.is_finite(),
        "--speed {} must be >= 0",
        args.speed
    );
    let recs = sarmap_record::read(&args.file)?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let session = sarmap_bus::open(&args.bus.config()).await?;
        let publisher =
            sarmap_bus::Publisher::new(session.clone(), "replay", sarmap_protocol::Encoding::Json);
        let t0 = recs.first().map_or(0, |r| r.recv_ns);
        let wall0 = tokio::time::Instant::now();
        for r in &recs {
            if args.speed > 0.0 {
                let rel = (r.recv_ns - t0) as f64 / 1e9 / args.speed;
                tokio::time::sleep_until(wall0 + std::time::Duration::from_secs_f64(rel.max(0.0)))
                    .await;
            }
            publisher
                .put_raw(
                    &r.key,
                    r.payload.clone(),
                    r.encoding,
                    CongestionControl::Block,
                )
                .await?;
        }
        eprintln!(
            "replayed {} messages from {}",
            recs.len(),
            args.file.display()
        );
        let _ = session.close().await;
        anyhow::Ok(())
    })
}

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
    /// Input format: `mcap`, `ros2-bag` (a ROS 2 bag in MCAP, with `--ros2-config`) or
    /// `cyberzoo-foreign`.
    #[arg(long, default_value = "mcap")]
    pub format: String,
    /// Time scale (2 = twice as fast); 0 = as fast as possible (`mcap` only: a foreign clip is
    /// always published in real time, stamped with the wall clock).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Publish the recorded payloads byte for byte, with their recorded stamps (for another
    /// recorder; a live server drops old stamps as late). By default stamps are re-timed onto
    /// the wall clock at publish (recording time ×speed), as a live robot would stamp them.
    #[arg(long)]
    pub keep_stamps: bool,
    /// `cyberzoo-foreign`: robot set, `ground`, `air` or `both`.
    #[arg(long, default_value = "both")]
    pub robots: String,
    /// `cyberzoo-foreign`: the live server's HTTP address (victims are polled there).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// `cyberzoo-foreign`: a viewer token for the server's HTTP API (`sarmap token`, or the
    /// operator token file's contents).
    #[arg(long, env = "SARMAP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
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
    /// `ros2-bag`: the `sarmap ros2-bridge` config that maps the bag's topics to a robot.
    #[arg(long)]
    pub ros2_config: Option<PathBuf>,
    /// Zenoh options.
    #[command(flatten)]
    pub bus: crate::sim::BusArgs,
}

/// Runs `sarmap replay`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.format.as_str() {
        "mcap" | "ros2-bag" => {}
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
                    token: args.token.as_deref(),
                    mission: args.mission.as_deref(),
                    poll: std::time::Duration::from_millis(args.poll_ms),
                    duration_s: args.duration,
                    json: args.json,
                    out: args.out.as_ref(),
                },
                &args.bus.config(),
            );
        }
        f => anyhow::bail!("--format {f:?}: expected mcap, ros2-bag or cyberzoo-foreign"),
    }
    anyhow::ensure!(
        args.speed >= 0.0 && args.speed.is_finite(),
        "--speed {} must be >= 0",
        args.speed
    );
    anyhow::ensure!(
        args.keep_stamps || args.speed > 0.0,
        "--speed 0 (as fast as possible) has no wall-clock time to re-time stamps with, and a \
         live server drops the recorded stamps as late: give a speed, or --keep-stamps for a recorder"
    );
    anyhow::ensure!(
        (args.format == "ros2-bag") == args.ros2_config.is_some(),
        "--ros2-config goes with --format ros2-bag (it maps the bag's ROS topics to a robot)"
    );
    let recs = match &args.ros2_config {
        Some(c) => {
            let cfg = crate::ros2_bridge::load_config(c)?;
            let (recs, tally) = crate::ros2_bridge::bag_records(&args.file, &cfg)?;
            eprintln!("ros2 bag {}: {}", args.file.display(), tally.join("; "));
            recs
        }
        None => sarmap_record::read(&args.file)?,
    };
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let session = sarmap_bus::open(&args.bus.config()).await?;
        let publisher =
            sarmap_bus::Publisher::new(session.clone(), "replay", sarmap_protocol::Encoding::Json);
        let t0 = recs.first().map_or(0, |r| r.recv_ns);
        let wall0 = tokio::time::Instant::now();
        let now0 = sarmap_bus::now_ns();
        let mut undecodable = 0u64;
        for r in &recs {
            let rel = if args.speed > 0.0 {
                (r.recv_ns - t0) as f64 / 1e9 / args.speed
            } else {
                0.0
            };
            if args.speed > 0.0 {
                tokio::time::sleep_until(wall0 + std::time::Duration::from_secs_f64(rel.max(0.0)))
                    .await;
            }
            let payload = if args.keep_stamps {
                r.payload.clone()
            } else {
                // Every message moves by the same affine map of its receive time, so poses and
                // detections of one instant stay together; the capture-to-receive latency is kept.
                let dt = now0 + (rel * 1e9) as i64 - r.recv_ns;
                match sarmap_protocol::decode_message(&r.key, &r.payload, Some(r.encoding)) {
                    Ok((_, mut m)) => {
                        sarmap_sim::restamp(&mut m, dt, 0);
                        sarmap_protocol::encode_message(&m, r.encoding)?
                    }
                    Err(e) => {
                        // Sent as recorded: the server counts it under its own reason.
                        if undecodable == 0 {
                            eprintln!(
                                "warning: {} is not a valid message, sent as recorded: {e}",
                                r.key
                            );
                        }
                        undecodable += 1;
                        r.payload.clone()
                    }
                }
            };
            publisher
                .put_raw(&r.key, payload, r.encoding, CongestionControl::Block)
                .await?;
        }
        eprintln!(
            "replayed {} messages from {}{}{}",
            recs.len(),
            args.file.display(),
            if args.keep_stamps {
                " (recorded stamps)"
            } else {
                " (stamps re-timed to the wall clock)"
            },
            if undecodable > 0 {
                format!(", {undecodable} not valid messages sent as recorded")
            } else {
                String::new()
            }
        );
        let _ = session.close().await;
        anyhow::Ok(())
    })
}

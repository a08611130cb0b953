//! `sarmap replay`: publish a recording onto Zenoh, exact payloads, relative timing ×N.

use std::path::PathBuf;

use sarmap_bus::zenoh::qos::CongestionControl;

/// Arguments of `sarmap replay`.
#[derive(clap::Args)]
pub struct Args {
    /// MCAP recording.
    pub file: PathBuf,
    /// Time scale (2 = twice as fast); 0 = as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Zenoh options.
    #[command(flatten)]
    pub bus: crate::sim::BusArgs,
}

/// Runs `sarmap replay`.
pub fn run(args: Args) -> anyhow::Result<()> {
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

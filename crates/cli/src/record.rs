//! `sarmap record`: write what is on Zenoh for a mission into an MCAP file.

use std::path::PathBuf;

use sarmap_record::{Record, RecordWriter};

/// Arguments of `sarmap record`.
#[derive(clap::Args)]
pub struct Args {
    /// Output MCAP file.
    #[arg(long)]
    pub out: PathBuf,
    /// Mission to record (selector `sarmap/@v1/<mission>/**`).
    #[arg(long, default_value = "cyberzoo")]
    pub mission: String,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Zenoh options.
    #[command(flatten)]
    pub bus: crate::sim::BusArgs,
}

/// Runs `sarmap record`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let session = sarmap_bus::open(&args.bus.config()).await?;
        let sel = sarmap_protocol::mission_selector(&args.mission);
        let mut sub = sarmap_bus::subscribe(&session, &sel, 65_536).await?;
        let mut w = RecordWriter::create(&args.out)?;
        eprintln!("recording {sel} into {}", args.out.display());
        let deadline = args.duration.map(|d| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(d.max(0.0)));
        loop {
            let sample = tokio::select! {
                s = sub.rx.recv() => s,
                _ = tokio::signal::ctrl_c() => None,
                _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => None,
            };
            let Some(s) = sample else { break };
            w.write(&Record::from_raw(&s.key, s.payload, s.encoding, s.recv_ns))?;
        }
        let sum = w.finish()?;
        let dropped = sub.stats.dropped.load(std::sync::atomic::Ordering::Relaxed);
        eprintln!("wrote {} messages on {} channels ({dropped} dropped by a full queue)", sum.messages, sum.channels);
        let _ = session.close().await;
        anyhow::Ok(())
    })
}

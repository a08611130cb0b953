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
    /// Also record the server's victim list and write Foxglove views (`/foxglove/tf`,
    /// `/foxglove/<robot>/fix`, `/foxglove/victims`) for its 3D and Map panels.
    #[arg(long)]
    pub foxglove: bool,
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
        // `**` does not reach `@server`: the server's victims are a subscription of their own.
        let victims_key = sarmap_protocol::server_key(&args.mission, sarmap_protocol::ServerTopic::Victims);
        let mut victims = match args.foxglove {
            true => Some(sarmap_bus::subscribe(&session, &victims_key, 1024).await?),
            false => None,
        };
        let mut w = RecordWriter::create(&args.out)?.with_foxglove(args.foxglove);
        // Listening before the banner: a signal sent as soon as the banner shows is never missed.
        let stop = stop_signal()?;
        tokio::pin!(stop);
        eprintln!("recording {sel} into {}", args.out.display());
        let deadline = args.duration.map(|d| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(d.max(0.0)));
        let mut lists = 0u64;
        loop {
            let sample = tokio::select! {
                biased;
                _ = &mut stop => None,
                _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => None,
                s = sub.rx.recv() => s,
                Some(s) = async { match victims.as_mut() { Some(v) => v.rx.recv().await, None => std::future::pending().await } } => {
                    lists += 1;
                    Some(s)
                }
            };
            let Some(s) = sample else { break };
            w.write(&Record::from_raw(&s.key, s.payload, s.encoding, s.recv_ns))?;
        }
        let sum = w.finish()?;
        let dropped = sub.stats.dropped.load(std::sync::atomic::Ordering::Relaxed);
        // The robots' messages first: what `sarmap eval` and `replay` read back from the file.
        eprintln!("wrote {} messages on {} channels ({dropped} dropped by a full queue)", sum.messages - lists, sum.channels);
        if args.foxglove {
            eprintln!("and {lists} server victim lists, {} Foxglove view messages under /foxglove/", sum.derived);
        }
        // The file is complete; a peer that does not answer the close must not hold the exit.
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), session.close()).await;
        anyhow::Ok(())
    })
}

/// Resolves on SIGINT or SIGTERM. One listener for the whole recording: a `ctrl_c()` made afresh
/// per sample only sees signals after it was made, so a Ctrl-C that landed while a busy stream
/// was being written was lost and the recorder never stopped.
#[cfg(unix)]
fn stop_signal() -> anyhow::Result<impl std::future::Future<Output = ()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut int = signal(SignalKind::interrupt())?;
    let mut term = signal(SignalKind::terminate())?;
    Ok(async move {
        tokio::select! {
            _ = int.recv() => {}
            _ = term.recv() => {}
        }
    })
}

/// Resolves on Ctrl-C.
#[cfg(not(unix))]
fn stop_signal() -> anyhow::Result<impl std::future::Future<Output = ()>> {
    Ok(async {
        let _ = tokio::signal::ctrl_c().await;
    })
}

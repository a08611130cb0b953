//! `sarmap sim`: publish a simulated scenario over Zenoh like real agents, or write it straight
//! into an MCAP recording.

use std::path::PathBuf;

use anyhow::Context;
use sarmap_protocol::Encoding;
use sarmap_sim::Scenario;
use sarmap_sim::{RealtimeOptions, publish_realtime};

/// Zenoh options shared by `sim`, `record` and `replay`.
#[derive(clap::Args, Clone, Debug)]
pub struct BusArgs {
    /// Zenoh mode: peer or client.
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// Endpoints to listen on (e.g. tcp/0.0.0.0:7447); repeatable.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoints to connect to (e.g. tcp/127.0.0.1:7447); repeatable.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Enable multicast scouting (unreliable over WiFi).
    #[arg(long)]
    pub multicast: bool,
}

impl BusArgs {
    /// The bus configuration.
    pub fn config(&self) -> sarmap_bus::BusConfig {
        sarmap_bus::BusConfig {
            mode: self.mode.clone(),
            listen: self.listen.clone(),
            connect: if self.connect.is_empty() && self.listen.is_empty() {
                vec!["tcp/127.0.0.1:7447".into()]
            } else {
                self.connect.clone()
            },
            multicast_scouting: self.multicast,
            ..sarmap_bus::BusConfig::default()
        }
    }
}

/// Loads a scenario: a built-in name or a TOML file.
pub fn load_scenario(name: &str) -> anyhow::Result<Scenario> {
    if sarmap_sim::BUILTIN.contains(&name) {
        return Ok(Scenario::builtin(name)?);
    }
    let text = std::fs::read_to_string(name).with_context(|| {
        format!(
            "{name:?} is neither a built-in scenario ({}) nor a readable file",
            sarmap_sim::BUILTIN.join(", ")
        )
    })?;
    Scenario::from_toml(&text).with_context(|| format!("loading {name}"))
}

/// Arguments of `sarmap sim`.
#[derive(clap::Args)]
pub struct Args {
    /// Built-in scenario name or TOML file.
    pub scenario: String,
    /// Random seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Time scale (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Publish as fast as possible.
    #[arg(long)]
    pub fast: bool,
    /// Loop the scenario forever.
    #[arg(long = "loop")]
    pub looped: bool,
    /// Write an MCAP recording instead of publishing.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Payload encoding: json or cbor.
    #[arg(long, default_value = "json")]
    pub encoding: String,
    /// Override the scenario's mission id.
    #[arg(long)]
    pub mission: Option<String>,
    /// Zenoh options.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Parses an encoding name.
pub fn encoding(s: &str) -> anyhow::Result<Encoding> {
    match s {
        "json" => Ok(Encoding::Json),
        "cbor" => Ok(Encoding::Cbor),
        o => anyhow::bail!("unknown encoding {o:?} (json or cbor)"),
    }
}

/// Runs `sarmap sim`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut s = load_scenario(&args.scenario)?;
    if let Some(m) = &args.mission {
        s.mission = m.clone();
    }
    let enc = encoding(&args.encoding)?;
    let run = s.generate(args.seed)?;
    if let Some(path) = &args.record {
        let sum = sarmap_record::write_messages(
            path,
            &run.mission,
            run.messages.iter().map(|(t, m)| (*t, m)),
            enc,
        )?;
        eprintln!(
            "wrote {} messages on {} channels to {}",
            sum.messages,
            sum.channels,
            path.display()
        );
        return Ok(());
    }
    let speed = if args.fast { f64::INFINITY } else { args.speed };
    // At a finite speed the stamps are re-timed onto the wall clock (scenario time ×speed), so a
    // live server takes them; `--fast` keeps the scenario's own stamps, for recorders only.
    if !speed.is_finite() {
        eprintln!(
            "warning: --fast publishes the scenario's own stamps as fast as possible; a live \
             `sarmap serve` drops them as late (counted as tracker_late / late_frame). Use \
             --speed N to re-time them to the wall clock, or --record FILE."
        );
    }
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let session = sarmap_bus::open(&args.bus.config()).await?;
        let publisher = sarmap_bus::Publisher::new(session.clone(), &run.mission, enc);
        eprintln!(
            "publishing {} ({} messages, {:.0} s) on mission {:?}",
            s.name,
            run.messages.len(),
            s.duration_s,
            run.mission
        );
        let n = publish_realtime(
            &publisher,
            &run,
            RealtimeOptions {
                speed,
                looped: args.looped,
                restamp_to_now: speed.is_finite(),
            },
        )
        .await?;
        eprintln!("published {n} messages");
        let _ = session.close().await;
        anyhow::Ok(())
    })
}

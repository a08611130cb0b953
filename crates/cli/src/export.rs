//! `sarmap export`: rebuilds the map from a mission record (the same replay the server runs at
//! start) and writes it as GeoJSON, Foxglove GeoJSON, KML, a KML network link, CSV or
//! Cursor-on-Target XML; `--tak host:port` also pushes the CoT events to a TAK server.

use anyhow::{Context, bail};
use sarmap_export::{CotOptions, MapView};
use sarmap_fusion::Fusion;
use sarmap_geometry::{EnuFrame, Geodetic};
use sarmap_protocol::{PROTOCOL_VERSION, RobotsSnapshot, VictimsSnapshot};
use sarmap_server::ServerConfig;
use std::io::Write;
use std::path::PathBuf;

/// Export formats.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// GeoJSON FeatureCollection (WGS84 with an origin, else local ENU metres).
    Geojson,
    /// `foxglove.GeoJSON` message for Foxglove's Map panel (needs an origin).
    Foxglove,
    /// KML document (needs an origin).
    Kml,
    /// KML NetworkLink that refreshes from `--url`.
    KmlLink,
    /// CSV, one row per victim.
    Csv,
    /// Cursor-on-Target XML events, one per line (needs an origin).
    Cot,
}

/// Arguments of `sarmap export`.
#[derive(clap::Args)]
pub struct Args {
    /// Mission record (SQLite database written by `sarmap serve`).
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Server config (mission id, WGS84 origin); defaults to the embedded demo config.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output file (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rebuild the map as it was at this capture time (ns since the Unix epoch).
    #[arg(long)]
    pub at_ns: Option<i64>,
    /// Override the WGS84 origin: `lat,lon,alt`.
    #[arg(long)]
    pub origin: Option<String>,
    /// For `kml-link`: the URL the link refreshes from.
    #[arg(long, default_value = "http://127.0.0.1:8080/api/v1/map.kml")]
    pub url: String,
    /// For `kml-link`: refresh interval, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub refresh_s: f64,
    /// Also push the CoT events to a TAK server's plain TCP input (`host:port`, often 8087).
    #[arg(long)]
    pub tak: Option<String>,
    /// CSV only: start with a UTF-8 byte order mark, so spreadsheets that guess the encoding
    /// (Excel on Windows) read names and notes with accents right.
    #[arg(long)]
    pub bom: bool,
}

/// Replays a mission record into a fresh fusion engine, stopping after `until_ns` if given.
pub fn rebuild(cfg: &ServerConfig, until_ns: Option<i64>) -> anyhow::Result<Fusion> {
    sarmap_server::rebuild_from_record(cfg, until_ns)
        .with_context(|| format!("rebuilding the map from {}", cfg.store.path.display()))
}

/// Runs `sarmap export`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(p) => ServerConfig::load(p).with_context(|| format!("loading {}", p.display()))?,
        None => ServerConfig::embedded_demo(),
    };
    if let Some(db) = &args.db {
        cfg.store.path = db.clone();
    }
    if !cfg.store.path.exists() {
        bail!(
            "mission record {} does not exist (pass --db)",
            cfg.store.path.display()
        );
    }
    // The server refuses a record of another mission; so does its export, or the map would go
    // out under the wrong mission id (CoT uids, KML names).
    let found = sarmap_store::Store::open_for_reading(&cfg.store.path, cfg.store.durability)
        .and_then(|s| s.meta("mission"))
        .with_context(|| format!("reading the mission of {}", cfg.store.path.display()))?;
    if let Some(found) = found
        && found != cfg.mission
    {
        bail!(
            "mission record {} holds mission {found:?}, not {:?} (pass --config with that mission)",
            cfg.store.path.display(),
            cfg.mission
        );
    }
    let origin = match &args.origin {
        Some(s) => {
            let p: Vec<f64> = s
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("--origin {s:?}: expected lat,lon,alt"))?;
            if p.len() != 3 {
                bail!("--origin {s:?}: expected lat,lon,alt");
            }
            Some(Geodetic {
                lat_deg: p[0],
                lon_deg: p[1],
                alt_m: p[2],
            })
        }
        None => cfg.origin.map(|g| Geodetic {
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            alt_m: g.alt_m,
        }),
    };
    // The rebuilt victims carry WGS84 positions from the config's origin: an override has to
    // reach the rebuild too, or victims and robots would sit on different origins.
    if let Some(g) = origin {
        cfg.origin = Some(sarmap_protocol::GeoPoint {
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            alt_m: g.alt_m,
        });
    }
    let frame = match origin {
        Some(g) => Some(EnuFrame::try_new(g).with_context(|| format!("origin {g:?}"))?),
        None => None,
    };
    let fusion = rebuild(&cfg, args.at_ns)?;
    let stamp = fusion.newest_stamp_ns();
    let victims = VictimsSnapshot {
        v: PROTOCOL_VERSION,
        mission: cfg.mission.clone(),
        stamp_ns: stamp,
        victims: fusion.victims(),
    };
    let robots = RobotsSnapshot {
        v: PROTOCOL_VERSION,
        mission: cfg.mission.clone(),
        stamp_ns: stamp,
        robots: fusion.robots(),
    };
    let mut view = MapView::new(&victims).with_robots(&robots);
    if let Some(f) = &frame {
        view = view.with_origin(f);
    }
    let now_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(stamp);
    let cot = || sarmap_export::cot_events(&view, now_ns, &CotOptions::default());
    if args.bom && !matches!(args.format, Format::Csv) {
        anyhow::bail!("--bom applies to --format csv only");
    }
    let text = match args.format {
        Format::Geojson => serde_json::to_string_pretty(&sarmap_export::geojson(&view)?)?,
        Format::Foxglove => serde_json::to_string(&sarmap_export::foxglove_geojson(&view)?)?,
        Format::Kml => sarmap_export::kml(&view)?,
        Format::KmlLink => sarmap_export::kml_network_link(
            &format!("sarmap {}", cfg.mission),
            &args.url,
            args.refresh_s,
        )?,
        Format::Csv if args.bom => format!("\u{feff}{}", sarmap_export::csv(&view)?),
        Format::Csv => sarmap_export::csv(&view)?,
        Format::Cot => cot()?.join("\n"),
    };
    match &args.out {
        Some(p) => std::fs::write(p, text.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?,
        None => {
            let mut o = std::io::stdout().lock();
            o.write_all(text.as_bytes())?;
            o.write_all(b"\n")?;
        }
    }
    if let Some(addr) = &args.tak {
        let n = sarmap_export::push_to_tak(addr, &cot()?, std::time::Duration::from_secs(10))?;
        eprintln!("pushed {n} CoT events to {addr}");
    }
    eprintln!(
        "{} victims, {} robots exported from {}",
        victims.victims.len(),
        robots.robots.len(),
        cfg.store.path.display()
    );
    Ok(())
}

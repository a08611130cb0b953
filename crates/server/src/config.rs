//! Server configuration (`config/sarmap.toml` documents every key and its default).

use sarmap_bus::BusConfig;
use sarmap_protocol::GeoPoint;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors loading a configuration.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("reading config {path}: {source}")]
    Read {
        /// File.
        path: PathBuf,
        /// OS error.
        #[source]
        source: std::io::Error,
    },
    /// The TOML is invalid or has unknown keys.
    #[error("parsing config {path}: {source}")]
    Parse {
        /// File.
        path: PathBuf,
        /// Parser error (line, column, key).
        #[source]
        source: toml::de::Error,
    },
    /// A value is out of range.
    #[error("config key `{key}` = {value}: {reason}")]
    Invalid {
        /// Key.
        key: &'static str,
        /// Value.
        value: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// A `[station]` value is out of range.
    #[error("config key `{key}` = {value}: {reason}")]
    Station {
        /// Key.
        key: &'static str,
        /// Value.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// A setting written where the server does not read it (each setting has one place).
    #[error("config key `{key}` is not read there: set `{instead}` instead")]
    Misplaced {
        /// The key as written.
        key: &'static str,
        /// The key that holds this setting.
        instead: &'static str,
    },
    /// A `[zenoh]` setting is refused (missing certificate, unreadable key file, …).
    #[error(transparent)]
    Zenoh(#[from] sarmap_bus::BusError),
    /// The fusion pipeline refuses a value (checked on load, before anything starts).
    #[error("config key `{key}`: {detail}")]
    Fusion {
        /// Key, with its table (`fusion.min_score`, `origin`, `robots[ugv].cameras`).
        key: String,
        /// The value and what is wrong with it.
        detail: String,
    },
}

/// `[fusion]` keys of `FusionConfig` that the server sets from its own keys: writing them in
/// `[fusion]` is refused, with the key that holds the setting.
const SERVER_OWNED_FUSION_KEYS: [(&str, &str, &str); 4] = [
    ("mission", "fusion.mission", "mission"),
    ("origin", "fusion.origin", "origin"),
    ("robots", "fusion.robots", "robots"),
    (
        "accept_unknown_robots",
        "fusion.accept_unknown_robots",
        "ingest.accept_unknown_robots",
    ),
];

impl From<sarmap_fusion::FusionError> for ConfigError {
    fn from(e: sarmap_fusion::FusionError) -> Self {
        use sarmap_fusion::FusionError;
        let (key, detail) = match e {
            FusionError::Config {
                field,
                value,
                reason,
            } => {
                // The server's own keys are top-level; every other one lives in `[fusion]`.
                let top = field == "origin" || field.starts_with("robots");
                let key = if top {
                    field
                } else {
                    format!("fusion.{field}")
                };
                (key, format!("{value}: {reason}"))
            }
            FusionError::Tracking(e) => ("fusion.tracker".to_string(), e.to_string()),
            FusionError::Terrain(e) => ("fusion.terrain_grid".to_string(), e.to_string()),
            other => ("fusion".to_string(), other.to_string()),
        };
        ConfigError::Fusion { key, detail }
    }
}

pub use sarmap_fusion::{RobotConfig, RobotKind};

/// The `[http]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    /// Address the HTTP API binds to. Loopback by default: expose it on purpose.
    pub bind: String,
    /// Folder served at `/` (the browser UI).
    pub web_root: PathBuf,
    /// Allow cross-origin requests from any origin (a UI served elsewhere). Such a UI
    /// authenticates with a bearer token: the session cookie is never sent cross-site.
    pub cors_any_origin: bool,
    /// Origins (`scheme://host[:port]`) accepted besides the server's own on writes, the login
    /// and the live push (e.g. the address of a reverse proxy in front of the server).
    pub allowed_origins: Vec<String>,
    /// Largest request body, bytes (413 beyond).
    pub max_body_bytes: usize,
}

impl Default for HttpConfig {
    fn default() -> Self {
        HttpConfig {
            bind: "127.0.0.1:8080".into(),
            web_root: PathBuf::from("web"),
            cors_any_origin: false,
            allowed_origins: vec![],
            max_body_bytes: 64 * 1024,
        }
    }
}

/// The `[store]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoreConfig {
    /// Database file of the mission record.
    pub path: PathBuf,
    /// `normal` (survives process kill) or `full` (also survives power loss; one fsync per batch).
    pub durability: sarmap_store::Durability,
    /// Most entries committed in one transaction.
    pub batch_max: usize,
    /// A snapshot of the fused map is written once this many record entries were committed
    /// since the last one (0: not by count).
    pub snapshot_every_entries: u64,
    /// A snapshot is also written when this many seconds passed since the last one and
    /// anything was committed since (0: not by time).
    pub snapshot_every_s: u64,
    /// Snapshots kept in the database (at least 1): older ones are thinned so the kept ones
    /// stay spread over the whole record.
    pub snapshots_kept: usize,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig {
            path: PathBuf::from("var/sarmap.db"),
            durability: sarmap_store::Durability::Normal,
            batch_max: 2048,
            snapshot_every_entries: 50_000,
            snapshot_every_s: 600,
            snapshots_kept: 32,
        }
    }
}

/// The `[ingest]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IngestConfig {
    /// Samples queued between Zenoh and the pipeline over all robots; beyond it the longest
    /// lane's oldest sample is shed and counted.
    pub queue_capacity: usize,
    /// Samples queued per robot and topic (one lane); beyond it the lane's oldest is shed.
    pub lane_capacity: usize,
    /// Longest a detection frame waits in its lane while a newer one of the same robot waits
    /// behind it, ms; older ones are shed as `superseded`: under overload the map is kept
    /// current from each robot's newest frames instead of working through a backlog.
    pub max_wait_ms: u64,
    /// Accept robots not listed in `[[robots]]` (with kind `unknown`).
    pub accept_unknown_robots: bool,
    /// Pipeline tick period (advances time-driven logic: reordering window, track deletion), ms.
    pub tick_ms: u64,
    /// Least time between two pushes of the map (Zenoh, WebSocket, SSE), ms.
    pub publish_interval_ms: u64,
    /// Least time between two log lines about rejections from one robot for one reason, s.
    pub reject_log_interval_s: u64,
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            queue_capacity: 65_536,
            lane_capacity: 256,
            max_wait_ms: 250,
            accept_unknown_robots: false,
            tick_ms: 100,
            publish_interval_ms: 200,
            reject_log_interval_s: 10,
        }
    }
}

/// The `[demo]` table: a built-in simulated mission published over Zenoh in-process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DemoConfig {
    /// Run the simulated mission.
    pub enabled: bool,
    /// Simulation seed (same seed, same noise).
    pub seed: u64,
    /// Built-in scenario played in a loop (see `sarmap_sim::BUILTIN`).
    pub scenario: String,
    /// Playback speed (1 = real time).
    pub speed: f64,
}

impl Default for DemoConfig {
    fn default() -> Self {
        DemoConfig {
            enabled: false,
            seed: 7,
            scenario: "cyberzoo-1.0".into(),
            speed: 1.0,
        }
    }
}

/// WGS84 origin of the embedded demo mission: a fixed point near TU Delft's CyberZoo, where the
/// research ran the demo's experiment (chosen, not surveyed) (docs/assumptions.md). With it every
/// export format works on the demo's record; a config file has no origin unless it sets one.
pub const DEMO_ORIGIN: GeoPoint = GeoPoint {
    lat_deg: 51.99,
    lon_deg: 4.375,
    alt_m: 43.0,
};

/// The whole server configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Mission id (key expressions `sarmap/@v1/<mission>/…`; one database holds one mission).
    pub mission: String,
    /// WGS84 origin of the mission's ENU frame; victims then also carry latitude/longitude.
    pub origin: Option<GeoPoint>,
    /// Robots expected in the mission.
    pub robots: Vec<RobotConfig>,
    /// Zenoh session.
    pub zenoh: BusConfig,
    /// HTTP API.
    pub http: HttpConfig,
    /// Mission record.
    pub store: StoreConfig,
    /// Ingest queue and cadence.
    pub ingest: IngestConfig,
    /// Fusion pipeline settings (see `sarmap_fusion::FusionConfig`).
    pub fusion: sarmap_fusion::FusionConfig,
    /// Built-in simulated mission.
    pub demo: DemoConfig,
    /// Rerun view / `.rrd` recording (off by default; see `sarmap_rerun::RerunConfig`).
    #[serde(default)]
    pub rerun: sarmap_rerun::RerunConfig,
    /// Crew access on HTTP (roles, tokens, sessions, rate limits).
    pub auth: crate::auth::AuthConfig,
    /// The crew UI's base map.
    pub map: crate::tiles::MapConfig,
    /// Live Cursor-on-Target feed to TAK (off unless outputs are given).
    #[serde(default)]
    pub tak: crate::tak::TakConfig,
    /// One base station of a mission shared by several over Zenoh (docs/deployment.md); absent
    /// for a single station.
    #[serde(default)]
    pub station: Option<crate::mesh::StationConfig>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            mission: "demo".into(),
            origin: None,
            robots: vec![],
            zenoh: BusConfig::default(),
            http: HttpConfig::default(),
            store: StoreConfig::default(),
            ingest: IngestConfig::default(),
            fusion: sarmap_fusion::FusionConfig::default(),
            demo: DemoConfig::default(),
            rerun: sarmap_rerun::RerunConfig::default(),
            auth: crate::auth::AuthConfig::default(),
            map: crate::tiles::MapConfig::default(),
            tak: crate::tak::TakConfig::default(),
            station: None,
        }
    }
}

impl ServerConfig {
    /// Parses a TOML document and checks every value, the fusion pipeline's included.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let parse = |source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        };
        let cfg: ServerConfig = toml::from_str(text).map_err(parse)?;
        // `FusionConfig` has these keys, so serde takes them; refuse them by name (a value equal
        // to the default would pass `check`).
        let doc: toml::Table = toml::from_str(text).map_err(parse)?;
        if let Some(toml::Value::Table(fusion)) = doc.get("fusion") {
            for (key, written, instead) in SERVER_OWNED_FUSION_KEYS {
                if fusion.contains_key(key) {
                    return Err(ConfigError::Misplaced {
                        key: written,
                        instead,
                    });
                }
            }
        }
        cfg.check()?;
        Ok(cfg)
    }

    /// Reads and parses a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// The embedded default of `sarmap serve` without a config: the demo mission with its two
    /// robots, simulated and published over an in-process Zenoh peer, at [`DEMO_ORIGIN`].
    pub fn embedded_demo() -> Self {
        ServerConfig {
            origin: Some(DEMO_ORIGIN),
            robots: vec![
                RobotConfig {
                    id: "drone".into(),
                    kind: RobotKind::Drone,
                    cameras: vec![],
                    noise: None,
                },
                RobotConfig {
                    id: "ugv".into(),
                    kind: RobotKind::Ground,
                    cameras: vec![],
                    noise: None,
                },
            ],
            demo: DemoConfig {
                enabled: true,
                ..DemoConfig::default()
            },
            ..ServerConfig::default()
        }
    }

    /// Checks values serde cannot, the fusion pipeline's included (by building it once, so the
    /// rules are the pipeline's own): a bad value stops `sarmap serve` before anything starts.
    pub fn check(&self) -> Result<(), ConfigError> {
        // Set in code rather than parsed: the server would overwrite them, so refuse them.
        let d = sarmap_fusion::FusionConfig::default();
        let f = &self.fusion;
        for (set, (_, written, instead)) in [
            f.mission != d.mission,
            f.origin != d.origin,
            f.robots != d.robots,
            f.accept_unknown_robots != d.accept_unknown_robots,
        ]
        .into_iter()
        .zip(SERVER_OWNED_FUSION_KEYS)
        {
            if set {
                return Err(ConfigError::Misplaced {
                    key: written,
                    instead,
                });
            }
        }
        if !sarmap_protocol::is_valid_id(&self.mission) {
            return Err(ConfigError::Invalid {
                key: "mission",
                value: self.mission.clone(),
                reason: "must be 1-64 characters of [A-Za-z0-9_-]",
            });
        }
        for r in &self.robots {
            if !sarmap_protocol::is_valid_id(&r.id) {
                return Err(ConfigError::Invalid {
                    key: "robots.id",
                    value: r.id.clone(),
                    reason: "must be 1-64 characters of [A-Za-z0-9_-]",
                });
            }
        }
        self.zenoh.check()?;
        self.tak.check(self.origin.is_some())?;
        if let Some(st) = &self.station {
            st.check()
                .map_err(|(key, value, reason)| ConfigError::Station { key, value, reason })?;
            if self.zenoh.access_control.enabled {
                return Err(ConfigError::Invalid {
                    key: "zenoh.access_control.enabled",
                    value: "true".into(),
                    reason: "the generated rules admit robots and @server only, and would refuse                              the other stations' @station traffic; on a mesh, authenticate the                              links with TLS and enforce access at the routers                              (docs/deployment.md)",
                });
            }
        }
        if self.zenoh.access_control.enabled && self.ingest.accept_unknown_robots {
            return Err(ConfigError::Invalid {
                key: "ingest.accept_unknown_robots",
                value: "true".into(),
                reason: "zenoh.access_control.enabled admits only the robots in [[robots]] on \
                         Zenoh: an unknown robot could never publish; turn one of them off",
            });
        }
        if self.ingest.queue_capacity == 0 {
            return Err(ConfigError::Invalid {
                key: "ingest.queue_capacity",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.ingest.lane_capacity == 0 {
            return Err(ConfigError::Invalid {
                key: "ingest.lane_capacity",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.store.batch_max == 0 {
            return Err(ConfigError::Invalid {
                key: "store.batch_max",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.store.snapshots_kept == 0 {
            return Err(ConfigError::Invalid {
                key: "store.snapshots_kept",
                value: "0".into(),
                reason: "must be at least 1 (set snapshot_every_entries and snapshot_every_s to 0 to write none)",
            });
        }
        if self.ingest.tick_ms == 0 {
            return Err(ConfigError::Invalid {
                key: "ingest.tick_ms",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        self.rerun.check().map_err(|e| ConfigError::Invalid {
            key: e.key,
            value: e.value,
            reason: e.reason,
        })?;
        if self.http.bind.parse::<std::net::SocketAddr>().is_err() {
            return Err(ConfigError::Invalid {
                key: "http.bind",
                value: self.http.bind.clone(),
                reason: "must be an IP:port socket address",
            });
        }
        for o in &self.http.allowed_origins {
            if !is_origin(o) {
                return Err(ConfigError::Invalid {
                    key: "http.allowed_origins",
                    value: o.clone(),
                    reason: "must be an origin: http:// or https://, a host, an optional port, no path",
                });
            }
        }
        if self.http.max_body_bytes < 1024 {
            return Err(ConfigError::Invalid {
                key: "http.max_body_bytes",
                value: self.http.max_body_bytes.to_string(),
                reason: "must be at least 1024",
            });
        }
        self.auth.check().map_err(|e| ConfigError::Invalid {
            key: e.key,
            value: e.value,
            reason: e.reason,
        })?;
        if self.demo.enabled && !sarmap_sim::BUILTIN.contains(&self.demo.scenario.as_str()) {
            return Err(ConfigError::Invalid {
                key: "demo.scenario",
                value: self.demo.scenario.clone(),
                reason: "not a built-in scenario (see config/sarmap.toml)",
            });
        }
        sarmap_fusion::Fusion::new(crate::fusion_config(self))?;
        Ok(())
    }
}

/// Whether `s` is a serialised origin as browsers send it (`Origin` header).
fn is_origin(s: &str) -> bool {
    let Some(rest) = s
        .strip_prefix("http://")
        .or_else(|| s.strip_prefix("https://"))
    else {
        return false;
    };
    !rest.is_empty()
        && rest
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-.:[]".contains(&b))
}

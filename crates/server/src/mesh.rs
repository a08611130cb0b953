//! A mission shared by several base stations over Zenoh (docs/deployment.md).
//!
//! Each station fuses its own robots (it subscribes to their key spaces only) and keeps its own
//! record. It shares two things under `sarmap/@v1/<mission>/@station/<station>/`:
//! - `map`: its own victims ([`StationMap`]), every `heartbeat_ms`;
//! - `actions`: each crew decision taken at it ([`MeshAction`]), once, when taken;
//!
//! and answers `sync` queries with its map and the decisions the asker lacks (from any origin:
//! a station can catch up from whichever station it reaches). Every `sync_interval_ms` a station
//! asks all the others, so a station that joins late, restarts, or comes back from a cut catches
//! up within one interval of the link returning, and a decision lost in flight is fetched again.
//! Decisions from other stations enter the record like the station's own (the same sequencer),
//! so a restart rebuilds them; other stations' maps are live state, held in memory and asked for
//! again at start. The mission map is [`sarmap_federation::mission_map`] of the station's own
//! map, the others' latest and the decision log: the same inputs give the same map everywhere.

use crate::{Command, Shared};
use sarmap_bus::zenoh::Wait;
use sarmap_federation::{
    ActionLog, AssociationConfig, MAX_STATION_NUMBER, MeshAction, StationMap, mission_map,
};
use sarmap_protocol::{GeoPoint, PROTOCOL_VERSION, Victim};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::{Notify, mpsc, watch};
use tokio::task::JoinHandle;

/// The verbatim chunk under which stations talk to each other (robot wildcards never match it).
pub const STATION_CHUNK: &str = "@station";

/// Most decisions one sync reply carries (the asker asks again for the rest).
const SYNC_ACTIONS_MAX: usize = 2_000;

/// `[station]`: this server is one base station of a mission shared by several.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StationConfig {
    /// Station id, unique in the mission (`[A-Za-z0-9_-]`, e.g. `north`).
    pub id: String,
    /// Station number, unique in the mission, 1..=999999: mission victim ids are
    /// `number × 10⁹ + the station's own track id`.
    pub number: u32,
    /// How often the station shares its own map, ms.
    pub heartbeat_ms: u64,
    /// How often it asks the other stations for what it lacks, ms.
    pub sync_interval_ms: u64,
    /// How long it waits for the answers, ms.
    pub query_timeout_ms: u64,
    /// After this long without a map from a station, it is shown as unreachable (its victims
    /// stay on the map, as last heard), s.
    pub unreachable_after_s: f64,
    /// Largest map or decision accepted from another station, bytes.
    pub max_payload_bytes: usize,
    /// Most victims in one station's map.
    pub max_victims: usize,
    /// When two stations' tracks are one victim.
    pub association: AssociationConfig,
}

impl Default for StationConfig {
    fn default() -> Self {
        StationConfig {
            id: String::new(),
            number: 0,
            heartbeat_ms: 1_000,
            sync_interval_ms: 3_000,
            query_timeout_ms: 2_000,
            unreachable_after_s: 5.0,
            max_payload_bytes: 8 << 20,
            max_victims: 10_000,
            association: AssociationConfig::default(),
        }
    }
}

impl StationConfig {
    /// Checks the table; the error names the key.
    pub fn check(&self) -> Result<(), (&'static str, String, String)> {
        if !sarmap_protocol::is_valid_id(&self.id) {
            return Err((
                "station.id",
                self.id.clone(),
                "must be 1-64 characters of [A-Za-z0-9_-]".into(),
            ));
        }
        if self.number == 0 || self.number > MAX_STATION_NUMBER {
            return Err((
                "station.number",
                self.number.to_string(),
                format!("must be 1..={MAX_STATION_NUMBER}, unique in the mission"),
            ));
        }
        for (key, v) in [
            ("station.heartbeat_ms", self.heartbeat_ms),
            ("station.sync_interval_ms", self.sync_interval_ms),
            ("station.query_timeout_ms", self.query_timeout_ms),
        ] {
            if v == 0 {
                return Err((key, "0".into(), "must be at least 1".into()));
            }
        }
        if !(self.unreachable_after_s.is_finite() && self.unreachable_after_s > 0.0) {
            return Err((
                "station.unreachable_after_s",
                self.unreachable_after_s.to_string(),
                "must be positive".into(),
            ));
        }
        if self.max_payload_bytes < 1024 || self.max_victims == 0 {
            return Err((
                "station.max_payload_bytes",
                self.max_payload_bytes.to_string(),
                "max_payload_bytes must be at least 1024 and max_victims at least 1".into(),
            ));
        }
        self.association
            .check()
            .map_err(|e| ("station.association", String::new(), e))
    }
}

/// `sarmap/@v1/<mission>/@station/<station>/<topic>`.
pub fn station_key(mission: &str, station: &str, topic: &str) -> String {
    format!("sarmap/@v1/{mission}/{STATION_CHUNK}/{station}/{topic}")
}

fn all_stations(mission: &str, topic: &str) -> String {
    station_key(mission, "*", topic)
}

/// A sync query's payload.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SyncRequest {
    station: String,
    /// Per origin, the gapless prefix of decisions the asker holds.
    known: BTreeMap<String, u64>,
    /// Per station, `sent_ns` of the map the asker holds: a replier whose map the asker has
    /// (recent by the replier's own clock) leaves it out, the heartbeat carries it.
    #[serde(default)]
    heard: BTreeMap<String, i64>,
}

/// A sync reply.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SyncReply {
    station: String,
    map: Option<StationMap>,
    actions: Vec<MeshAction>,
}

/// How a mesh decision is kept in the record (`Entry::CrewAction`'s JSON): wrapped, so that it
/// can never be read as a single station's `CrewAction`, which refuses unknown fields.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct MeshEntry {
    pub(crate) mesh: MeshAction,
}

impl MeshEntry {
    /// Whether a crew-action entry's JSON is a mesh decision (never a single station's action).
    pub(crate) fn is_mesh(json: &str) -> bool {
        json.trim_start().starts_with("{\"mesh\"")
    }

    /// The decision in a record entry's JSON, if it is one.
    pub(crate) fn parse(json: &str) -> Option<MeshAction> {
        if !Self::is_mesh(json) {
            return None;
        }
        serde_json::from_str::<MeshEntry>(json).ok().map(|e| e.mesh)
    }
}

/// Takes decision `a` into `log` and applies the log's decisions on this station's own tracks
/// it names to its fusion, so that its own map (and what it shares) carries them: the one call
/// for a decision taken here, one from another station, and either read back on replay.
pub(crate) fn take_decision(
    fusion: &mut sarmap_fusion::Fusion,
    log: &mut ActionLog,
    me: &str,
    a: MeshAction,
) {
    log.insert(a.clone());
    for t in a.targets.iter().filter(|t| t.station == me) {
        for kind in log.crew_of([t]).as_actions() {
            let act = sarmap_fusion::CrewAction {
                victim: t.track,
                stamp_ns: a.action.stamp_ns,
                author: a.action.author.clone(),
                kind,
            };
            if let Err(e) = fusion.apply_crew_action(&act) {
                tracing::debug!(
                    track = t.track,
                    "decision on a track this station no longer has: {e}"
                );
            }
        }
    }
}

/// What the sequencer did with another station's decision.
#[derive(Debug)]
pub(crate) enum Taken {
    /// Recorded and applied.
    New,
    /// Already held.
    Held,
    /// The record refused it (disk full, read-only): not held, so a later sync brings it again.
    NotRecorded(String),
}

struct Remote {
    map: StationMap,
    heard_ns: i64,
}

/// What the operator sees of the other stations (`GET /api/v1/stations`).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StationInfo {
    /// Station id.
    pub station: String,
    /// Station number.
    pub number: u32,
    /// Whether this is the station answering.
    pub this_station: bool,
    /// When its map was last heard (this station's clock), ns; `None` for this station.
    pub last_heard_ns: Option<i64>,
    /// Whether its map was heard within `unreachable_after_s`.
    pub reachable: bool,
    /// Victims on its own map as last heard.
    pub victims: usize,
}

/// `GET /api/v1/stations`.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StationsSnapshot {
    /// Mission id.
    pub mission: String,
    /// This station (`None`: a single base station, no `[station]` table).
    pub station: Option<String>,
    /// Every station heard, this one first.
    pub stations: Vec<StationInfo>,
    /// Crew decisions held, from every station.
    pub decisions: usize,
}

/// Mesh counters (`sarmap_mesh_*` in `/metrics`).
#[derive(Default)]
pub struct MeshStats {
    maps_received: AtomicU64,
    maps_published: AtomicU64,
    actions_new: AtomicU64,
    actions_duplicate: AtomicU64,
    actions_published: AtomicU64,
    syncs_sent: AtomicU64,
    sync_replies: AtomicU64,
    syncs_served: AtomicU64,
    refused: Mutex<BTreeMap<(String, &'static str), u64>>,
}

/// This station's part of the mesh.
pub struct Mesh {
    /// `[station]`.
    pub cfg: StationConfig,
    mission: String,
    remote: Mutex<BTreeMap<String, Remote>>,
    log: Mutex<ActionLog>,
    /// Counters.
    pub stats: MeshStats,
    /// Woken when another station's map changed the mission map (the publisher pushes it).
    pub changed: Notify,
    out: mpsc::UnboundedSender<MeshAction>,
    out_rx: Mutex<Option<mpsc::UnboundedReceiver<MeshAction>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Mesh {
    /// The mesh state of a station whose record held `log`.
    pub fn new(cfg: StationConfig, mission: &str, log: ActionLog) -> Arc<Mesh> {
        let (out, out_rx) = mpsc::unbounded_channel();
        Arc::new(Mesh {
            cfg,
            mission: mission.to_string(),
            remote: Mutex::new(BTreeMap::new()),
            log: Mutex::new(log),
            stats: MeshStats::default(),
            changed: Notify::new(),
            out,
            out_rx: Mutex::new(Some(out_rx)),
        })
    }

    /// The decision log, locked (short: the sequencer and the map readers wait on it).
    pub(crate) fn log(&self) -> MutexGuard<'_, ActionLog> {
        lock(&self.log)
    }

    /// This station's own map as it shares it ([`sarmap_federation::shareable`] victims).
    pub fn shared_map(&self, victims: &[Victim]) -> StationMap {
        self.own_map(victims.iter().map(sarmap_federation::shareable).collect())
    }

    /// This station's own map from its fusion's victims.
    pub fn own_map(&self, victims: Vec<Victim>) -> StationMap {
        StationMap {
            v: PROTOCOL_VERSION,
            mission: self.mission.clone(),
            station: self.cfg.id.clone(),
            number: self.cfg.number,
            sent_ns: sarmap_bus::now_ns(),
            victims,
        }
    }

    /// The mission map: this station's own victims, the others' as last heard, one victim per
    /// person, decisions from every station; WGS84 positions recomputed where stations joined.
    pub fn mission_victims(&self, own: &StationMap, origin: Option<GeoPoint>) -> Vec<Victim> {
        let remote = lock(&self.remote);
        let log = lock(&self.log);
        let mut maps: Vec<&StationMap> = vec![own];
        maps.extend(remote.values().map(|r| &r.map));
        let mut victims = mission_map(&maps, &log, &self.cfg.association);
        drop(log);
        drop(remote);
        if let Some(o) = origin {
            let enu = crate::geojson::enu_frame(o);
            for v in victims.iter_mut().filter(|v| v.geodetic.is_none()) {
                let p = v.position_enu;
                let g = enu.to_geodetic(&nalgebra::Vector3::new(p[0], p[1], p[2]));
                v.geodetic = Some(GeoPoint {
                    lat_deg: g.lat_deg,
                    lon_deg: g.lon_deg,
                    alt_m: g.alt_m,
                });
            }
        }
        victims
    }

    /// The stations heard, this one first.
    pub fn stations(&self, own_victims: usize) -> StationsSnapshot {
        let now = sarmap_bus::now_ns();
        let limit = (self.cfg.unreachable_after_s * 1e9) as i64;
        let mut stations = vec![StationInfo {
            station: self.cfg.id.clone(),
            number: self.cfg.number,
            this_station: true,
            last_heard_ns: None,
            reachable: true,
            victims: own_victims,
        }];
        for (id, r) in lock(&self.remote).iter() {
            stations.push(StationInfo {
                station: id.clone(),
                number: r.map.number,
                this_station: false,
                last_heard_ns: Some(r.heard_ns),
                reachable: now - r.heard_ns <= limit,
                victims: r.map.victims.len(),
            });
        }
        StationsSnapshot {
            mission: self.mission.clone(),
            station: Some(self.cfg.id.clone()),
            stations,
            decisions: self.log().len(),
        }
    }

    /// Queues this station's own new decision for publication.
    pub(crate) fn publish_action(&self, a: MeshAction) {
        let _ = self.out.send(a);
    }

    /// Counts a refused map, decision or query; logs the first of each (station, reason).
    fn refuse(&self, from: &str, reason: &'static str, detail: &str) {
        let from = if sarmap_protocol::is_valid_id(from) {
            from
        } else {
            "_invalid"
        };
        let first = {
            let mut m = lock(&self.stats.refused);
            // Bounded: a flood of made-up station ids costs one series.
            let key = if m.len() >= 256 && !m.contains_key(&(from.to_string(), reason)) {
                ("_other".to_string(), reason)
            } else {
                (from.to_string(), reason)
            };
            let n = m.entry(key).or_insert(0);
            *n += 1;
            *n == 1
        };
        if first {
            tracing::warn!(
                station = from,
                reason,
                "refused from another station (first one; all counted in \
                 sarmap_mesh_refused_total): {detail}"
            );
        }
    }

    /// Takes a map heard from another station (live or in a sync reply); true when it changed
    /// what this station holds.
    fn take_map(&self, map: StationMap) -> bool {
        if let Err(r) = map.check(&self.mission, self.cfg.max_victims) {
            self.refuse(&map.station, r.reason, &r.detail);
            return false;
        }
        if map.station == self.cfg.id {
            if map.number != self.cfg.number {
                self.refuse(
                    &map.station,
                    "duplicate_station",
                    &format!(
                        "another server calls itself station {:?} (number {}): give every \
                         station its own [station] id",
                        map.station, map.number
                    ),
                );
            }
            return false;
        }
        let mut remote = lock(&self.remote);
        let clash = (map.number == self.cfg.number)
            .then(|| self.cfg.id.clone())
            .or_else(|| {
                remote
                    .iter()
                    .find(|(id, r)| **id != map.station && r.map.number == map.number)
                    .map(|(id, _)| id.clone())
            });
        if let Some(other) = clash {
            drop(remote);
            self.refuse(
                &map.station,
                "number_conflict",
                &format!(
                    "station {:?} has number {}, as station {other:?} has: victim ids would clash",
                    map.station, map.number
                ),
            );
            return false;
        }
        self.stats.maps_received.fetch_add(1, Ordering::Relaxed);
        let now = sarmap_bus::now_ns();
        match remote.get_mut(&map.station) {
            Some(r) if r.map.sent_ns > map.sent_ns => {
                // An older copy (a sync reply overtaken by a live map): only the time heard.
                r.heard_ns = now;
                false
            }
            Some(r) => {
                let changed = r.map.victims != map.victims;
                r.map = map;
                r.heard_ns = now;
                changed
            }
            None => {
                tracing::info!(station = %map.station, number = map.number, victims = map.victims.len(), "station heard");
                remote.insert(map.station.clone(), Remote { map, heard_ns: now });
                true
            }
        }
    }

    /// Checks a decision from another station; `None` (counted) when refused or already held.
    fn screen_action(&self, a: MeshAction) -> Option<MeshAction> {
        if let Err(r) = a.check(crate::auth::AUTHOR_MAX_BYTES) {
            self.refuse(&a.origin, r.reason, &r.detail);
            return None;
        }
        if self.log().contains(&a.origin, a.seq) {
            self.stats.actions_duplicate.fetch_add(1, Ordering::Relaxed);
            return None;
        }
        Some(a)
    }

    /// Counts what the sequencer did with another station's decision.
    pub(crate) fn counted(&self, origin: &str, taken: Taken) {
        match taken {
            Taken::New => {
                self.stats.actions_new.fetch_add(1, Ordering::Relaxed);
            }
            Taken::Held => {
                self.stats.actions_duplicate.fetch_add(1, Ordering::Relaxed);
            }
            Taken::NotRecorded(why) => self.refuse(
                origin,
                "record_failed",
                &format!("decision not recorded, fetched again by a later sync: {why}"),
            ),
        }
    }

    /// Appends the `sarmap_mesh_*` series.
    pub fn render(&self, out: &mut String) {
        use std::fmt::Write;
        let s = &self.stats;
        let now = sarmap_bus::now_ns();
        let limit = (self.cfg.unreachable_after_s * 1e9) as i64;
        let remote = lock(&self.remote);
        let reachable = remote
            .values()
            .filter(|r| now - r.heard_ns <= limit)
            .count();
        let mut series = vec![
            (
                "sarmap_mesh_stations_heard",
                "gauge",
                "Other stations whose map this station holds.",
                remote.len() as u64,
            ),
            (
                "sarmap_mesh_stations_reachable",
                "gauge",
                "Other stations heard within station.unreachable_after_s.",
                reachable as u64,
            ),
        ];
        drop(remote);
        let c = |a: &AtomicU64| a.load(Ordering::Relaxed);
        series.extend([
            (
                "sarmap_mesh_decisions",
                "gauge",
                "Crew decisions held, from every station.",
                self.log().len() as u64,
            ),
            (
                "sarmap_mesh_maps_received_total",
                "counter",
                "Maps taken from other stations (live and in sync replies).",
                c(&s.maps_received),
            ),
            (
                "sarmap_mesh_maps_published_total",
                "counter",
                "Times this station shared its own map.",
                c(&s.maps_published),
            ),
            (
                "sarmap_mesh_decisions_received_total",
                "counter",
                "Decisions of other stations recorded here.",
                c(&s.actions_new),
            ),
            (
                "sarmap_mesh_decisions_duplicate_total",
                "counter",
                "Decisions received again (live and by sync) and not recorded twice.",
                c(&s.actions_duplicate),
            ),
            (
                "sarmap_mesh_decisions_published_total",
                "counter",
                "This station's own decisions sent to the others.",
                c(&s.actions_published),
            ),
            (
                "sarmap_mesh_syncs_sent_total",
                "counter",
                "Sync queries sent to the other stations.",
                c(&s.syncs_sent),
            ),
            (
                "sarmap_mesh_sync_replies_total",
                "counter",
                "Sync replies received.",
                c(&s.sync_replies),
            ),
            (
                "sarmap_mesh_syncs_served_total",
                "counter",
                "Sync queries of other stations answered.",
                c(&s.syncs_served),
            ),
        ]);
        for (name, kind, help, v) in series {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {v}"
            );
        }
        let _ = writeln!(
            out,
            "# HELP sarmap_mesh_refused_total Maps, decisions and queries from other stations refused, by station and reason.\n# TYPE sarmap_mesh_refused_total counter"
        );
        for ((from, reason), n) in lock(&s.refused).iter() {
            let _ = writeln!(
                out,
                "sarmap_mesh_refused_total{{station=\"{}\",reason=\"{reason}\"}} {n}",
                crate::metrics::esc(from)
            );
        }
    }
}

fn decode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    serde_json::from_slice(bytes).map_err(|e| e.to_string())
}

/// The station that sent `key` (`…/@station/<station>/<topic>`), for counting.
fn sender(key: &str) -> &str {
    key.split('/').nth(4).unwrap_or("_invalid")
}

/// Starts the mesh's Zenoh side: the subscriptions to the other stations' maps and decisions,
/// the sync queryable, and the task that shares this station's map and asks for what it lacks.
pub(crate) async fn spawn(
    shared: Arc<Shared>,
    mesh: Arc<Mesh>,
    session: sarmap_bus::zenoh::Session,
    shutdown: watch::Receiver<bool>,
) -> Result<Vec<JoinHandle<()>>, crate::ServerError> {
    let mission = shared.cfg.mission.clone();
    let me = mesh.cfg.id.clone();
    let zerr = |op: &'static str, key: String| {
        move |e: sarmap_bus::zenoh::Error| {
            crate::ServerError::Bus(sarmap_bus::BusError::Zenoh {
                op,
                key,
                detail: e.to_string(),
            })
        }
    };
    let max = mesh.cfg.max_payload_bytes;

    let m = mesh.clone();
    let maps_key = all_stations(&mission, "map");
    let maps_sub = session
        .declare_subscriber(&maps_key)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let from = sender(key).to_string();
            if from == m.cfg.id {
                return;
            }
            let bytes = sample.payload().to_bytes();
            if bytes.len() > max {
                m.refuse(
                    &from,
                    "oversized",
                    &format!("map of {} bytes, limit {max}", bytes.len()),
                );
                return;
            }
            match decode::<StationMap>(&bytes) {
                Ok(map) if map.station != from => m.refuse(
                    &from,
                    "wrong_key",
                    &format!("map of station {:?} under {key}", map.station),
                ),
                Ok(map) => {
                    if m.take_map(map) {
                        m.changed.notify_one();
                    }
                }
                Err(e) => m.refuse(&from, "undecodable", &e),
            }
        })
        .await
        .map_err(zerr("declare_subscriber", maps_key))?;

    // Decisions go to the sequencer (it records them before they count); the hand-over queue
    // is bounded and a decision that finds it full is fetched again by the next sync.
    let (act_tx, mut act_rx) = mpsc::channel::<MeshAction>(1024);
    let m = mesh.clone();
    let actions_key = all_stations(&mission, "actions");
    let tx = act_tx.clone();
    let actions_sub = session
        .declare_subscriber(&actions_key)
        .callback(move |sample| {
            let from = sender(sample.key_expr().as_str()).to_string();
            if from == m.cfg.id {
                return;
            }
            let bytes = sample.payload().to_bytes();
            if bytes.len() > max {
                m.refuse(
                    &from,
                    "oversized",
                    &format!("decision of {} bytes", bytes.len()),
                );
                return;
            }
            match decode::<MeshAction>(&bytes) {
                Ok(a) => {
                    if let Some(a) = m.screen_action(a)
                        && tx.try_send(a).is_err()
                    {
                        m.refuse(
                            &from,
                            "queue_full",
                            "decision queue full; the next sync fetches it",
                        );
                    }
                }
                Err(e) => m.refuse(&from, "undecodable", &e),
            }
        })
        .await
        .map_err(zerr("declare_subscriber", actions_key))?;

    let sh = shared.clone();
    let m = mesh.clone();
    let sync_key = station_key(&mission, &me, "sync");
    // Replies go out under this station's own key (the query's is the `*` selector): the asker
    // reads the replier from it.
    let reply_key = sync_key.clone();
    let queryable = session
        .declare_queryable(&sync_key)
        .callback(move |query| {
            let bytes = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            let req = match decode::<SyncRequest>(&bytes) {
                Ok(r) if bytes.len() <= max => r,
                Ok(r) => {
                    m.refuse(&r.station, "oversized", "sync query");
                    return;
                }
                Err(e) => {
                    m.refuse("_unknown", "undecodable", &format!("sync query: {e}"));
                    return;
                }
            };
            let now = sarmap_bus::now_ns();
            let fresh = (2 * m.cfg.heartbeat_ms as i64).saturating_mul(1_000_000);
            let has_ours = req
                .heard
                .get(&m.cfg.id)
                .is_some_and(|sent| now.saturating_sub(*sent) <= fresh);
            let map = (!has_ours).then(|| m.shared_map(&sh.fusion().victims()));
            let actions = m.log().missing_for(&req.known, SYNC_ACTIONS_MAX);
            let reply = SyncReply {
                station: m.cfg.id.clone(),
                map,
                actions,
            };
            match serde_json::to_vec(&reply) {
                Ok(payload) => {
                    if let Err(e) = query.reply(reply_key.as_str(), payload).wait() {
                        tracing::debug!(asker = %req.station, "sync reply not sent: {e}");
                    } else {
                        m.stats.syncs_served.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(e) => tracing::error!("sync reply not encodable: {e}"),
            }
        })
        .await
        .map_err(zerr("declare_queryable", sync_key))?;

    let mut tasks = Vec::new();
    // The decisions to the sequencer.
    let sh = shared.clone();
    let m = mesh.clone();
    let mut stop = shutdown.clone();
    tasks.push(tokio::spawn(async move {
        loop {
            let a = tokio::select! {
                _ = crate::stopped(&mut stop) => return,
                a = act_rx.recv() => match a { Some(a) => a, None => return },
            };
            let (reply, rx) = tokio::sync::oneshot::channel();
            let origin = a.origin.clone();
            if sh
                .cmd
                .send(Command::Mesh { action: a, reply })
                .await
                .is_err()
            {
                return;
            }
            if let Ok(taken) = rx.await {
                m.counted(&origin, taken);
            }
        }
    }));

    // Sharing this station's map and decisions; asking the others for what it lacks.
    let m = mesh.clone();
    let sh = shared.clone();
    let mut stop = shutdown.clone();
    let mut out_rx = lock(&mesh.out_rx).take();
    tasks.push(tokio::spawn(async move {
        // Moved whole: the subscribers and the queryable live as long as this task.
        let _held = (maps_sub, actions_sub, queryable);
        let map_key = station_key(&sh.cfg.mission, &m.cfg.id, "map");
        let act_key = station_key(&sh.cfg.mission, &m.cfg.id, "actions");
        let mut beat = tokio::time::interval(Duration::from_millis(m.cfg.heartbeat_ms));
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut sync = tokio::time::interval(Duration::from_millis(m.cfg.sync_interval_ms));
        sync.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut syncing: Option<JoinHandle<()>> = None;
        loop {
            tokio::select! {
                _ = crate::stopped(&mut stop) => return,
                Some(a) = async { match out_rx.as_mut() { Some(r) => r.recv().await, None => None } } => {
                    match serde_json::to_vec(&a) {
                        Ok(p) => match session.put(&act_key, p).encoding(sarmap_bus::zenoh::bytes::Encoding::APPLICATION_JSON).await {
                            Ok(()) => { m.stats.actions_published.fetch_add(1, Ordering::Relaxed); }
                            // The next sync of the others fetches it.
                            Err(e) => tracing::debug!("decision not sent now: {e}"),
                        },
                        Err(e) => tracing::error!("decision not encodable: {e}"),
                    }
                }
                _ = beat.tick() => {
                    let sh2 = sh.clone();
                    let m2 = m.clone();
                    let Ok(own) = tokio::task::spawn_blocking(move || m2.shared_map(&sh2.fusion().victims())).await else { return };
                    match serde_json::to_vec(&own) {
                        Ok(p) => {
                            if session.put(&map_key, p).encoding(sarmap_bus::zenoh::bytes::Encoding::APPLICATION_JSON).await.is_ok() {
                                m.stats.maps_published.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        Err(e) => tracing::error!("own map not encodable: {e}"),
                    }
                }
                _ = sync.tick() => {
                    // One sync at a time: a slow one (timeout) must not pile up behind itself.
                    if syncing.as_ref().is_some_and(|h| !h.is_finished()) {
                        continue;
                    }
                    syncing = Some(tokio::spawn(sync_once(m.clone(), session.clone(), act_tx.clone())));
                }
            }
        }
    }));
    Ok(tasks)
}

/// Asks every other station for its map and the decisions this one lacks.
async fn sync_once(
    mesh: Arc<Mesh>,
    session: sarmap_bus::zenoh::Session,
    to_sequencer: mpsc::Sender<MeshAction>,
) {
    let heard = lock(&mesh.remote)
        .iter()
        .map(|(id, r)| (id.clone(), r.map.sent_ns))
        .collect();
    let req = SyncRequest {
        station: mesh.cfg.id.clone(),
        known: mesh.log().known(),
        heard,
    };
    let Ok(payload) = serde_json::to_vec(&req) else {
        return;
    };
    let sel = all_stations(&mesh.mission, "sync");
    let replies = match session
        .get(&sel)
        .payload(payload)
        .target(sarmap_bus::zenoh::query::QueryTarget::All)
        .consolidation(sarmap_bus::zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_millis(mesh.cfg.query_timeout_ms))
        .await
    {
        Ok(r) => r,
        Err(e) => {
            tracing::debug!("sync query not sent: {e}");
            return;
        }
    };
    mesh.stats.syncs_sent.fetch_add(1, Ordering::Relaxed);
    let mut changed = false;
    let mut seen: BTreeSet<(String, u64)> = BTreeSet::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else {
            continue;
        };
        let from = sender(sample.key_expr().as_str()).to_string();
        if from == mesh.cfg.id {
            continue;
        }
        let bytes = sample.payload().to_bytes();
        if bytes.len() > mesh.cfg.max_payload_bytes {
            mesh.refuse(
                &from,
                "oversized",
                &format!("sync reply of {} bytes", bytes.len()),
            );
            continue;
        }
        let r = match decode::<SyncReply>(&bytes) {
            Ok(r) => r,
            Err(e) => {
                mesh.refuse(&from, "undecodable", &format!("sync reply: {e}"));
                continue;
            }
        };
        mesh.stats.sync_replies.fetch_add(1, Ordering::Relaxed);
        if r.station != from || r.map.as_ref().is_some_and(|m| m.station != from) {
            mesh.refuse(&from, "wrong_key", "sync reply for another station");
            continue;
        }
        if let Some(map) = r.map {
            changed |= mesh.take_map(map);
        }
        for a in r.actions {
            // Several stations answer with the same decision: one goes to the sequencer.
            if !seen.insert((a.origin.clone(), a.seq)) {
                continue;
            }
            if let Some(a) = mesh.screen_action(a)
                && to_sequencer.send(a).await.is_err()
            {
                return;
            }
        }
    }
    if changed {
        mesh.changed.notify_one();
    }
}

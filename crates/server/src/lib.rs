//! The sarmap base-station server: Zenoh ingest, the fusion pipeline, the durable mission
//! record, the HTTP API and live push.
//!
//! One task, the *sequencer*, owns the mission record and is the only writer of the map: Zenoh
//! samples, pipeline ticks and crew actions all pass through it, so the order in the record is
//! the order the map saw, and a replay of the record rebuilds the same map. Per batch it
//! decodes and validates, appends what was accepted to the record, waits for the commit, and only
//! then applies the batch to the in-memory [`Fusion`]: "accepted" means "durable".
//!
//! HTTP handlers read the map under a short lock (always current); pushes to Zenoh, WebSocket
//! and SSE go out at a bounded rate from a separate task, so a slow network or client never
//! slows ingest.

mod auth;
mod config;
mod demo;
mod geojson;
mod http;
mod mesh;
mod metrics;
mod openapi;
mod snapshot;
mod tak;
mod tiles;

pub use auth::{
    AUTHOR_MAX_BYTES, Auth, AuthConfig, AuthConfigError, AuthError, COOKIE, NOTE_MAX_BYTES,
    OPERATOR_NAME, OperatorToken, Principal, Refusal, Role, TokenConfig,
    load_or_create_operator_token, new_token, token_sha256_hex,
};
pub use config::{
    ConfigError, DEMO_ORIGIN, DemoConfig, HttpConfig, IngestConfig, RobotConfig, RobotKind,
    ServerConfig, StoreConfig,
};
pub use demo::{generate, robots, spawn};
pub use geojson::terrain_cells;
pub use http::{
    ActionRequest, ApiError, LoginRequest, MissionInfo, SessionInfo, TrackPoint, VictimDetail,
    router,
};
pub use mesh::{Mesh, STATION_CHUNK, StationConfig, StationInfo, StationsSnapshot, station_key};
pub use metrics::{Histogram, MAX_UNCONFIGURED_LABELS, Metrics, OTHER_ROBOTS, render_fusion};
pub use openapi::document;
pub use snapshot::SNAPSHOT_FORMAT;
pub use tak::{TakConfig, TakOutput, TakStats};
pub use tiles::{MapConfig, TileFormat, TileInfo, Tiles, TilesError};

use sarmap_bus::{QueueStats, RawSample};
use sarmap_fusion::{CrewAction, Fusion, FusionError};
use sarmap_protocol::{
    PROTOCOL_VERSION, RobotState, RobotsSnapshot, TerrainSnapshot, Victim, VictimsSnapshot,
    decode_message,
};
use sarmap_protocol::{ServerTopic, server_key};
use sarmap_store::{Entry, Observation, RecordStats, Store};
use serde::Serialize;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use thiserror::Error;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;

/// Errors starting or running the server.
#[derive(Debug, Error)]
pub enum ServerError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The mission record failed.
    #[error(transparent)]
    Store(#[from] sarmap_store::StoreError),
    /// The fusion pipeline refused its configuration.
    #[error("fusion pipeline: {0}")]
    Fusion(#[from] FusionError),
    /// Zenoh failed.
    #[error(transparent)]
    Bus(#[from] sarmap_bus::BusError),
    /// Binding the HTTP listener failed.
    #[error("binding HTTP on {addr}: {source}")]
    Bind {
        /// Address.
        addr: String,
        /// OS error.
        #[source]
        source: std::io::Error,
    },
    /// The demo mission could not be built.
    #[error("demo mission: {0}")]
    Demo(String),
    /// Crew access could not be set up (the operator token file).
    #[error(transparent)]
    Auth(#[from] auth::AuthError),
    /// Snapshots of the map could not be set up (never a reason to serve a wrong map: a
    /// snapshot that cannot be used is passed over, see [`SNAPSHOT_FORMAT`]).
    #[error("snapshots: {0}")]
    Snapshot(String),
    /// The base map's tile file is unusable (`[map] tiles`).
    #[error(transparent)]
    Tiles(#[from] tiles::TilesError),
    /// The live TAK feed could not start (TLS material unreadable, …).
    #[error("TAK feed: {0}")]
    Tak(String),
}

/// Why a crew action was refused (mapped to HTTP status codes by [`http`]).
#[derive(Debug, Error)]
pub enum ActionError {
    /// No victim with that id.
    #[error("no victim with id {0}")]
    UnknownVictim(u64),
    /// The action is malformed.
    #[error("{0}")]
    Bad(String),
    /// The record could not be written; nothing changed.
    #[error("mission record: {0}")]
    Store(String),
    /// The server is shutting down.
    #[error("server is shutting down")]
    Closed,
}

/// A request to the sequencer.
enum Command {
    Crew {
        action: CrewAction,
        reply: oneshot::Sender<Result<Victim, ActionError>>,
    },
    /// A decision of another station (mesh); the reply says what became of it.
    Mesh {
        action: sarmap_federation::MeshAction,
        reply: oneshot::Sender<mesh::Taken>,
    },
}

/// One push of the live map.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "type", content = "data", rename_all = "snake_case")]
pub enum LiveMessage {
    /// The victim list.
    Victims(VictimsSnapshot),
    /// The robot list.
    Robots(RobotsSnapshot),
    /// The terrain grid.
    Terrain(TerrainSnapshot),
}

/// State shared by the sequencer, the HTTP handlers and the publisher.
pub struct Shared {
    /// Configuration in effect.
    pub cfg: ServerConfig,
    fusion: Mutex<Fusion>,
    /// Metrics.
    pub metrics: Metrics,
    /// Live pushes, already serialised as JSON (`{"type": …, "data": …}`).
    pub live: broadcast::Sender<Arc<str>>,
    cmd: mpsc::Sender<Command>,
    record: Mutex<RecordStats>,
    // The last append's failure, until an append succeeds: the service is read-only meanwhile.
    record_error: Mutex<Option<String>>,
    queue: Mutex<Option<Arc<QueueStats>>>,
    /// Server start, ns since the Unix epoch.
    pub started_ns: i64,
    /// Entries replayed from the record at start.
    pub replayed: u64,
    /// Crew access: tokens, sessions, rate limits, refusal counts.
    pub auth: auth::Auth,
    /// The crew UI's base map (`[map] tiles`), opened and checked at start.
    pub tiles: Option<Arc<tiles::Tiles>>,
    /// The live TAK feed's counters.
    pub tak: tak::TakStats,
    /// This station's part of a mission shared by several (`[station]`).
    pub mesh: Option<Arc<mesh::Mesh>>,
}

impl Shared {
    /// The map, locked (keep the guard short: ingest waits on it).
    pub fn fusion(&self) -> MutexGuard<'_, Fusion> {
        self.fusion.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Record counts as of the last commit.
    pub fn record_stats(&self) -> RecordStats {
        *self.record.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Why the mission record cannot be written now (disk full, read-only file), if it cannot:
    /// nothing new is accepted until an append succeeds again; reads go on.
    pub fn record_error(&self) -> Option<String> {
        self.record_error
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Current victim list: the mission map (every station's victims, one per person) when
    /// this server is one station of several, else its own map.
    pub fn victims_snapshot(&self) -> VictimsSnapshot {
        let f = self.fusion();
        let own = snapshot_victims(&self.cfg.mission, &f);
        drop(f);
        match &self.mesh {
            None => own,
            Some(m) => {
                let stamp_ns = own.stamp_ns;
                let map = m.own_map(own.victims);
                VictimsSnapshot {
                    v: PROTOCOL_VERSION,
                    mission: self.cfg.mission.clone(),
                    stamp_ns,
                    victims: m.mission_victims(&map, self.cfg.origin),
                }
            }
        }
    }

    /// The stations of the mission (`None` for a single station).
    pub fn stations_snapshot(&self) -> StationsSnapshot {
        match &self.mesh {
            Some(m) => m.stations(self.fusion().victims().len()),
            None => StationsSnapshot {
                mission: self.cfg.mission.clone(),
                station: None,
                stations: Vec::new(),
                decisions: 0,
            },
        }
    }

    /// Current robot list, with the server's own rejections (undecodable messages) included and
    /// configured robots that have not spoken yet listed.
    pub fn robots_snapshot(&self) -> RobotsSnapshot {
        let f = self.fusion();
        snapshot_robots(&self.cfg, &self.metrics, &f)
    }

    /// Current terrain grid, if any marker was mapped.
    pub fn terrain_snapshot(&self) -> Option<TerrainSnapshot> {
        self.fusion().terrain()
    }

    /// Records and applies a crew action through the sequencer; returns the updated victim.
    pub async fn crew_action(&self, action: CrewAction) -> Result<Victim, ActionError> {
        let (reply, rx) = oneshot::channel();
        self.cmd
            .send(Command::Crew { action, reply })
            .await
            .map_err(|_| ActionError::Closed)?;
        rx.await.map_err(|_| ActionError::Closed)?
    }

    pub(crate) fn sync_queue_metrics(&self) {
        if let Some(q) = self
            .queue
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
        {
            self.metrics
                .queue_received
                .store(q.received.load(Ordering::Relaxed), Ordering::Relaxed);
            self.metrics
                .queue_dropped
                .store(q.dropped.load(Ordering::Relaxed), Ordering::Relaxed);
        }
    }
}

fn stamp_or_zero(f: &Fusion) -> i64 {
    f.newest_stamp_ns().max(0)
}

pub(crate) fn snapshot_victims(mission: &str, f: &Fusion) -> VictimsSnapshot {
    VictimsSnapshot {
        v: PROTOCOL_VERSION,
        mission: mission.to_string(),
        stamp_ns: stamp_or_zero(f),
        victims: f.victims(),
    }
}

pub(crate) fn snapshot_robots(cfg: &ServerConfig, metrics: &Metrics, f: &Fusion) -> RobotsSnapshot {
    let mut robots: Vec<RobotState> = f.robots();
    for r in &mut robots {
        // The server's count holds fusion's refusals and those before fusion (undecodable,
        // oversized, bad key): adding fusion's own again counted its refusals twice.
        r.rejected_by_reason = metrics.rejected_reasons(&r.robot);
        r.rejected = r.rejected_by_reason.values().sum();
        r.shed_by_reason = metrics.shed_reasons(&r.robot);
        r.shed = r.shed_by_reason.values().sum();
    }
    for rc in &cfg.robots {
        if !robots.iter().any(|r| r.robot == rc.id) {
            robots.push(RobotState {
                robot: rc.id.clone(),
                kind: rc.kind.as_str().to_string(),
                position_enu: None,
                orientation: None,
                heading_deg: None,
                pose_source: None,
                pose_quality: None,
                last_seen_ns: None,
                accepted: 0,
                rejected: metrics.rejected_by(&rc.id),
                rejected_by_reason: metrics.rejected_reasons(&rc.id),
                dropped: 0,
                dropped_by_reason: Default::default(),
                shed_by_reason: metrics.shed_reasons(&rc.id),
                shed: metrics.shed_reasons(&rc.id).values().sum(),
                cameras: rc.cameras.iter().map(|c| c.camera.clone()).collect(),
            });
        }
    }
    robots.sort_by(|a, b| a.robot.cmp(&b.robot));
    RobotsSnapshot {
        v: PROTOCOL_VERSION,
        mission: cfg.mission.clone(),
        stamp_ns: sarmap_bus::now_ns(),
        robots,
    }
}

/// Logs the first detection of each robot dropped for each reason (every one is counted in
/// `/metrics` and `/api/v1/robots`; the log says that it started and why).
pub(crate) fn log_drop_notices(notices: Vec<sarmap_fusion::DropNotice>) {
    for n in notices {
        tracing::warn!(
            robot = %n.robot,
            reason = n.reason,
            "detections dropped (first one; all counted in sarmap_detections_dropped_total): {}",
            n.detail
        );
    }
}

/// Logs a rejection at most once per interval per (robot, reason), with the count suppressed.
struct RejectLog {
    interval: Duration,
    last: HashMap<(String, String), (Instant, u64)>,
}

impl RejectLog {
    fn note(&mut self, robot: &str, reason: &str, detail: &dyn std::fmt::Display) {
        let now = Instant::now();
        let key = (robot.to_string(), reason.to_string());
        match self.last.get_mut(&key) {
            Some((at, suppressed)) if now.duration_since(*at) < self.interval => *suppressed += 1,
            Some((at, suppressed)) => {
                tracing::warn!(robot, reason, more = *suppressed, "rejected: {detail}");
                *at = now;
                *suppressed = 0;
            }
            None => {
                tracing::warn!(robot, reason, "rejected: {detail}");
                self.last.insert(key, (now, 0));
            }
        }
    }
}

/// The sequencer's state; runs on the blocking pool (SQLite and fusion are CPU/disk work).
struct Core {
    store: Store,
    shared: Arc<Shared>,
    rejects: RejectLog,
    snap: snapshot::Policy,
}

/// Robot id claimed by a key that may not parse (for counting hostile traffic).
fn claimed_robot(key: &str) -> String {
    let parts: Vec<&str> = key.split('/').collect();
    match parts.get(3) {
        Some(r) if sarmap_protocol::is_valid_id(r) => (*r).to_string(),
        _ => "_invalid".to_string(),
    }
}

/// One batch of samples decoded and validated, ready for the sequencer.
struct Decoded {
    entries: Vec<Entry>,
    msgs: Vec<(sarmap_protocol::Message, i64)>,
    /// (robot, reason, detail) of each sample refused before the record.
    rejects: Vec<(String, &'static str, String)>,
    decode_ns: i64,
}

impl Decoded {
    fn append(&mut self, mut other: Decoded) {
        self.entries.append(&mut other.entries);
        self.msgs.append(&mut other.msgs);
        self.rejects.append(&mut other.rejects);
        self.decode_ns += other.decode_ns;
    }
}

/// The protocol's decoding and validation plus the server's mission rule, or (robot, reason,
/// detail) of the refusal: live ingest applies it before the record, the replay of the record
/// again, so both hand the pipeline the same messages.
fn decode_for_mission(
    mission: &str,
    key: &str,
    payload: &[u8],
    encoding: Option<sarmap_protocol::Encoding>,
) -> Result<sarmap_protocol::Message, (String, &'static str, String)> {
    match decode_message(key, payload, encoding) {
        Err(e) => Err((claimed_robot(key), e.reason_label(), e.to_string())),
        Ok((k, _)) if k.mission != mission => {
            Err((k.robot.clone(), "wrong_mission", format!("key {key}")))
        }
        Ok((_, msg)) => Ok(msg),
    }
}

/// Who may write to the record, decided before a message is stored: the mission's robots, or
/// anyone when `ingest.accept_unknown_robots` is set. A refused robot's traffic costs no row in
/// the record (the pipeline refuses it again on every replay of older records).
#[derive(Clone)]
struct Admission {
    mission: String,
    robots: Arc<std::collections::HashSet<String>>,
    accept_unknown: bool,
}

impl Admission {
    fn new(cfg: &ServerConfig) -> Result<Self, ServerError> {
        let eff = effective_config(cfg)?;
        Ok(Admission {
            mission: cfg.mission.clone(),
            robots: Arc::new(eff.robots.iter().map(|r| r.id.clone()).collect()),
            accept_unknown: cfg.ingest.accept_unknown_robots,
        })
    }
}

/// Decodes and validates a batch; runs beside the sequencer (it needs no state), so the
/// sequencer's time goes to the record and the map only.
fn decode_batch(admission: &Admission, batch: Vec<RawSample>) -> Decoded {
    let mission = admission.mission.as_str();
    let t0 = Instant::now();
    let mut entries = Vec::with_capacity(batch.len() + 1);
    let mut msgs = Vec::with_capacity(batch.len());
    let mut rejects = Vec::new();
    for s in batch {
        match decode_for_mission(mission, &s.key, &s.payload, s.encoding) {
            Err(r) => rejects.push(r),
            Ok(msg) if !admission.accept_unknown && !admission.robots.contains(msg.robot()) => {
                rejects.push((
                    msg.robot().to_owned(),
                    "unknown_robot",
                    format!("robot {:?} is not in the configuration", msg.robot()),
                ));
            }
            Ok(msg) => {
                entries.push(Entry::Observation(Observation {
                    key: s.key,
                    payload: s.payload,
                    encoding: s.encoding,
                    recv_ns: s.recv_ns,
                    stamp_ns: msg.stamp_ns(),
                    robot: msg.robot().to_string(),
                    kind: msg.kind().to_string(),
                }));
                msgs.push((msg, s.recv_ns));
            }
        }
    }
    Decoded {
        entries,
        msgs,
        rejects,
        decode_ns: t0.elapsed().as_nanos() as i64,
    }
}

impl Core {
    fn reject(&mut self, robot: &str, reason: &str, detail: &dyn std::fmt::Display) {
        self.shared.metrics.reject(robot, reason);
        // Logged under the metrics' label, so a flood from made-up ids is rate limited as one
        // source, not one line per id.
        let label = self.shared.metrics.robot_label(robot);
        self.rejects.note(&label, reason, detail);
    }

    /// The time a batch advances the map to: `now_ns`, held back under overload to the batch's
    /// oldest receive time plus a quarter of the tracker's reordering window. Behind a backlog
    /// the wall clock runs ahead of what is admitted; advancing to it skipped every admitted
    /// frame as late (the map stayed empty under flood). Each batch takes a sample of every
    /// waiting lane, so no frame waiting at one batch's start is behind the next batch's oldest:
    /// held back this way, a frame is late only if it arrived three quarters of the window
    /// after its capture, however long it queued. Under normal load a batch is applied within
    /// milliseconds of its receipt and the bound never binds. The tick is recorded with this
    /// time, so a replay makes the same calls.
    fn advance_time(&self, msgs: &[(sarmap_protocol::Message, i64)], now_ns: i64) -> i64 {
        let Some(oldest) = msgs.iter().map(|(_, recv)| *recv).min() else {
            return now_ns;
        };
        let window_ns = (self.shared.cfg.fusion.tracker.reorder_window_s * 1e9) as i64;
        now_ns.min(oldest.saturating_add(window_ns / 4))
    }

    /// Records, then applies one decoded batch followed by a tick at `now_ns`.
    fn process_decoded(&mut self, batch: Decoded, now_ns: i64) {
        let Decoded {
            mut entries,
            msgs,
            rejects,
            decode_ns,
        } = batch;
        for (robot, reason, detail) in rejects {
            self.reject(&robot, reason, &detail);
        }
        self.shared.metrics.decode.observe_ns(decode_ns);
        let now_ns = self.advance_time(&msgs, now_ns);
        entries.push(Entry::Tick { now_ns });
        if !self.commit(&entries) {
            return;
        }
        let m = &self.shared.metrics;
        let t_fusion = Instant::now();
        let mut fusion = self.shared.fusion();
        let mut rejected = Vec::new();
        let mut applied_stamps = Vec::with_capacity(msgs.len());
        for (msg, recv_ns) in &msgs {
            match fusion.ingest(msg, *recv_ns) {
                Ok(outcome) => {
                    m.accept(msg.robot(), outcome.kind);
                    if let sarmap_protocol::Message::Detections(d) = msg {
                        m.detections
                            .fetch_add(d.detections.len() as u64, Ordering::Relaxed);
                    }
                    applied_stamps.push((msg.stamp_ns(), *recv_ns));
                }
                Err(r) => rejected.push(r),
            }
        }
        fusion.advance(now_ns);
        let visible: Vec<i64> = fusion.last_applied_stamps().collect();
        let notices = fusion.take_drop_notices();
        drop(fusion);
        log_drop_notices(notices);
        let done = sarmap_bus::now_ns();
        m.fusion.observe_ns((t_fusion.elapsed().as_nanos()) as i64);
        for (stamp, recv) in applied_stamps {
            m.recv_to_applied.observe_ns(done - recv);
            m.stamp_to_applied.observe_ns(done - stamp);
        }
        for stamp in visible {
            m.stamp_to_visible.observe_ns(done - stamp);
        }
        m.batches.fetch_add(1, Ordering::Relaxed);
        for r in rejected {
            // Fusion already counts per robot; the server's metric carries the same label.
            self.reject(&r.robot.clone(), r.reason, &r.detail);
        }
    }

    /// Appends; on failure counts it and returns false (nothing is applied). Every observation
    /// of a failed batch is counted as rejected (`record_failed`) under its robot: it was never
    /// acknowledged, and the robot's counts still add up to what it sent.
    fn commit(&mut self, entries: &[Entry]) -> bool {
        let t0 = Instant::now();
        let result = self.store.append(entries);
        self.shared
            .metrics
            .store_commit
            .observe_ns(t0.elapsed().as_nanos() as i64);
        match result {
            Ok(seqs) => {
                self.snap.committed(entries);
                let recovered = self
                    .shared
                    .record_error
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .take();
                if let Some(e) = recovered {
                    tracing::info!("mission record writable again (it failed with: {e})");
                }
                let mut st = self.shared.record.lock().unwrap_or_else(|p| p.into_inner());
                for e in entries {
                    match e {
                        Entry::Observation(_) => st.observations += 1,
                        Entry::CrewAction { .. } => st.crew_actions += 1,
                        Entry::Tick { .. } => st.ticks += 1,
                    }
                }
                if let Some(last) = seqs.last() {
                    st.last_seq = *last;
                }
                true
            }
            Err(e) => {
                self.shared
                    .metrics
                    .store_errors
                    .fetch_add(1, Ordering::Relaxed);
                let text = e.to_string();
                let first = {
                    let mut last = self
                        .shared
                        .record_error
                        .lock()
                        .unwrap_or_else(|p| p.into_inner());
                    let first = last.as_deref() != Some(text.as_str());
                    *last = Some(text.clone());
                    first
                };
                // Once per distinct error: a full disk fails every batch, and the log must not
                // fill what is left of it. Every failure is counted (sarmap_store_errors_total).
                if first {
                    tracing::error!(
                        entries = entries.len(),
                        "mission record append failed, batch not applied; the service is \
                         read-only until an append succeeds: {text}"
                    );
                }
                for e in entries {
                    if let Entry::Observation(o) = e {
                        self.shared.metrics.reject(&o.robot, "record_failed");
                    }
                }
                false
            }
        }
    }

    /// Hands a copy of the map to the snapshot writer when one is due. Call after a commit and
    /// its apply: the copy is then the map after the record's last entry.
    fn maybe_snapshot(&mut self) {
        if !self.snap.due() {
            return;
        }
        let t0 = Instant::now();
        let seq = self.shared.record_stats().last_seq;
        let state = self.shared.fusion().state();
        self.shared
            .metrics
            .snapshot_capture
            .observe_ns(t0.elapsed().as_nanos() as i64);
        self.snap.hand_over(seq, state);
    }

    fn process_tick(&mut self, now_ns: i64) {
        if self.commit(&[Entry::Tick { now_ns }]) {
            let mut fusion = self.shared.fusion();
            fusion.advance(now_ns);
            let visible: Vec<i64> = fusion.last_applied_stamps().collect();
            drop(fusion);
            let done = sarmap_bus::now_ns();
            for stamp in visible {
                self.shared
                    .metrics
                    .stamp_to_visible
                    .observe_ns(done - stamp);
            }
        }
    }

    fn process_crew(&mut self, action: CrewAction) -> Result<Victim, ActionError> {
        if action.author.trim().is_empty() {
            return Err(ActionError::Bad("author must not be empty".into()));
        }
        if let sarmap_fusion::CrewActionKind::Note(n) = &action.kind
            && n.len() > sarmap_fusion::MAX_NOTE_BYTES
        {
            return Err(ActionError::Bad(format!(
                "note is {} bytes, limit {}",
                n.len(),
                sarmap_fusion::MAX_NOTE_BYTES
            )));
        }
        if let Some(mesh) = self.shared.mesh.clone() {
            return self.process_crew_mesh(&mesh, action);
        }
        if self.shared.fusion().victim(action.victim).is_none() {
            return Err(ActionError::UnknownVictim(action.victim));
        }
        let json = serde_json::to_string(&action).map_err(|e| ActionError::Bad(e.to_string()))?;
        self.commit_crew(json)?;
        let mut f = self.shared.fusion();
        match f.apply_crew_action(&action) {
            Ok(()) => f
                .victim(action.victim)
                .ok_or(ActionError::UnknownVictim(action.victim)),
            // Checked above; a failure here is replayed identically, so the map stays consistent.
            Err(FusionError::UnknownVictim { id }) => Err(ActionError::UnknownVictim(id)),
            Err(e) => Err(ActionError::Bad(e.to_string())),
        }
    }
}

impl Core {
    /// Records one crew action (its JSON) and counts it; nothing changes when the record
    /// refuses it, and the crew is told why.
    fn commit_crew(&mut self, json: String) -> Result<(), ActionError> {
        let entry = Entry::CrewAction {
            recv_ns: sarmap_bus::now_ns(),
            json,
        };
        if !self.commit(&[entry]) {
            return Err(ActionError::Store(format!(
                "not writable, nothing changed: {}",
                self.shared
                    .record_error()
                    .unwrap_or_else(|| "append failed; see the server log".into())
            )));
        }
        self.shared
            .metrics
            .crew_actions
            .fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// A crew action at this station of a mesh: on the mission victim `action.victim`, kept
    /// under the station tracks it joins, recorded, applied, then sent to the other stations.
    fn process_crew_mesh(
        &mut self,
        mesh: &mesh::Mesh,
        action: CrewAction,
    ) -> Result<Victim, ActionError> {
        let id = action.victim;
        let map = self.shared.victims_snapshot().victims;
        let targets =
            sarmap_federation::targets_of(&map, id).ok_or(ActionError::UnknownVictim(id))?;
        let (seq, hlc) = {
            let log = mesh.log();
            (log.next_seq(&mesh.cfg.id), log.next_hlc(action.stamp_ns))
        };
        let a = sarmap_federation::MeshAction {
            origin: mesh.cfg.id.clone(),
            seq,
            hlc,
            targets,
            action,
        };
        let json = serde_json::to_string(&mesh::MeshEntry { mesh: a.clone() })
            .map_err(|e| ActionError::Bad(e.to_string()))?;
        self.commit_crew(json)?;
        {
            let mut log = mesh.log();
            let mut f = self.shared.fusion();
            mesh::take_decision(&mut f, &mut log, &mesh.cfg.id, a.clone());
        }
        mesh.publish_action(a);
        self.shared
            .victims_snapshot()
            .victims
            .into_iter()
            .find(|v| v.id == id)
            .ok_or(ActionError::UnknownVictim(id))
    }

    /// Records and applies another station's decision: what became of it.
    fn process_mesh(&mut self, a: sarmap_federation::MeshAction) -> mesh::Taken {
        let Some(mesh) = self.shared.mesh.clone() else {
            return mesh::Taken::Held;
        };
        if mesh.log().contains(&a.origin, a.seq) {
            return mesh::Taken::Held;
        }
        let json = match serde_json::to_string(&mesh::MeshEntry { mesh: a.clone() }) {
            Ok(j) => j,
            Err(e) => return mesh::Taken::NotRecorded(e.to_string()),
        };
        let entry = Entry::CrewAction {
            recv_ns: sarmap_bus::now_ns(),
            json,
        };
        if !self.commit(&[entry]) {
            // Not in the log either: the next sync brings it again once the record is writable.
            return mesh::Taken::NotRecorded(
                self.shared
                    .record_error()
                    .unwrap_or_else(|| "append failed".into()),
            );
        }
        let mut log = mesh.log();
        let mut f = self.shared.fusion();
        mesh::take_decision(&mut f, &mut log, &mesh.cfg.id, a);
        mesh::Taken::New
    }
}

/// Rebuilds the map from the record: the same calls, in the same order, as when it was live.
/// With `until_ns`, entries after that instant (receive time, crew-action stamp, tick time) are
/// left out, which gives the map as it stood then (the UI timeline, `sarmap export --at-ns`).
/// `on_accept(robot, kind)` sees every observation the pipeline accepts again. Returns the
/// number of entries read. Build `fusion` with [`pipeline`], so that what live ingest refused
/// is refused again here.
pub fn replay_record(
    store: &Store,
    fusion: &mut Fusion,
    until_ns: Option<i64>,
    on_accept: impl FnMut(&str, &'static str),
) -> Result<u64, ServerError> {
    Ok(replay_from(store, fusion, 0, until_ns, None, on_accept, |_, _, _| {})?.0)
}

/// The mesh decisions a replay rebuilds: this station's id and the log they go into.
pub(crate) type MeshReplay<'a> = Option<(&'a str, &'a mut sarmap_federation::ActionLog)>;

/// The mesh decisions of the record up to `seq` (a start from a snapshot: the snapshot holds
/// their effect on the station's own fusion, not the log itself); empty without `[station]`.
pub(crate) fn mesh_log_upto(
    cfg: &ServerConfig,
    store: &Store,
    seq: i64,
) -> Result<sarmap_federation::ActionLog, ServerError> {
    let mut log = sarmap_federation::ActionLog::default();
    if cfg.station.is_some() {
        for (_, json) in store.crew_actions_upto(seq)? {
            if let Some(a) = mesh::MeshEntry::parse(&json) {
                log.insert(a);
            }
        }
    }
    Ok(log)
}

/// [`replay_record`] of the entries after `after_seq` only (`fusion` holds the map up to it);
/// `after_entry(fusion, seq, until)` runs after each entry is applied, with the latest entry
/// time so far. Returns the entries read and that latest time (`i64::MIN` for none).
fn replay_from(
    store: &Store,
    fusion: &mut Fusion,
    after_seq: i64,
    until_ns: Option<i64>,
    mut mesh: MeshReplay<'_>,
    mut on_accept: impl FnMut(&str, &'static str),
    mut after_entry: impl FnMut(&Fusion, i64, i64),
) -> Result<(u64, i64), ServerError> {
    let mut problems = 0u64;
    let mut latest = i64::MIN;
    let after = |t: i64| until_ns.is_some_and(|u| t > u);
    let mission = fusion.config().mission.clone();
    let n = store.replay_after(after_seq, |rec| {
        if let Some(t) = snapshot::entry_time(&rec.entry) {
            latest = latest.max(t);
        }
        match rec.entry {
            Entry::Observation(o) if after(o.recv_ns) => {}
            Entry::Observation(o) => {
                match decode_for_mission(&mission, &o.key, &o.payload, o.encoding) {
                    Ok(msg) => {
                        if let Ok(outcome) = fusion.ingest(&msg, o.recv_ns) {
                            on_accept(msg.robot(), outcome.kind);
                        }
                    }
                    Err((_, _, detail)) => {
                        problems += 1;
                        tracing::warn!(
                            seq = rec.seq,
                            "recorded observation refused on replay: {detail}"
                        );
                    }
                }
            }
            Entry::CrewAction { json, .. } if mesh::MeshEntry::is_mesh(&json) => {
                match mesh::MeshEntry::parse(&json) {
                    Some(a) if after(a.action.stamp_ns) => {}
                    Some(a) => {
                        if let Some((me, log)) = mesh.as_mut() {
                            mesh::take_decision(fusion, log, me, a);
                        } else {
                            tracing::debug!(
                                seq = rec.seq,
                                "mesh decision in a record read without [station]: skipped"
                            );
                        }
                    }
                    None => {
                        problems += 1;
                        tracing::warn!(seq = rec.seq, "recorded mesh decision unreadable");
                    }
                }
            }
            Entry::CrewAction { json, .. } => {
                match serde_json::from_str::<CrewAction>(&json).map_err(|e| e.to_string()) {
                    Ok(a) if after(a.stamp_ns) => {}
                    Ok(a) => {
                        if let Err(e) = fusion.apply_crew_action(&a) {
                            tracing::debug!(
                                seq = rec.seq,
                                "recorded crew action refused again: {e}"
                            );
                        }
                    }
                    Err(e) => {
                        problems += 1;
                        tracing::warn!(seq = rec.seq, "recorded crew action unreadable: {e}");
                    }
                }
            }
            Entry::Tick { now_ns } if after(now_ns) => {}
            Entry::Tick { now_ns } => {
                fusion.advance(now_ns);
            }
        }
        after_entry(fusion, rec.seq, latest);
    })?;
    if problems > 0 {
        tracing::warn!(problems, "replay skipped unreadable entries");
    }
    Ok((n, latest))
}

/// A fresh pipeline with the map rebuilt from the record at `cfg.store.path` up to `until_ns`
/// (all of it with `None`), accepting exactly what the live server accepted (see [`pipeline`]):
/// the timeline and `sarmap export` show no robot the live map refused. `cfg` must be the
/// configuration the server ran with; a record of another mission is refused. Starts from the
/// newest usable snapshot taken at or before `until_ns` (see [`SNAPSHOT_FORMAT`]), so the cost
/// is the replay of the entries after it, not of the whole record.
pub fn rebuild_from_record(
    cfg: &ServerConfig,
    until_ns: Option<i64>,
) -> Result<Fusion, ServerError> {
    Ok(rebuild_with(cfg, until_ns, &Metrics::default())?.0)
}

/// What [`rebuild_from_record`] replayed: entries after the snapshot, and that snapshot's
/// position (`None`: the whole record).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rebuilt {
    /// Entries read from the record.
    pub replayed: u64,
    /// Position of the snapshot it started from.
    pub from_snapshot: Option<i64>,
}

/// [`rebuild_from_record`], counting passed-over snapshots in `metrics` and saying where it
/// started from.
pub fn rebuild_with(
    cfg: &ServerConfig,
    until_ns: Option<i64>,
    metrics: &Metrics,
) -> Result<(Fusion, Rebuilt), ServerError> {
    let store = Store::open_for_reading(&cfg.store.path, cfg.store.durability)?;
    // Read-only here (no `ensure_mission`): exporting must not bind an empty file to a mission.
    if let Some(found) = store.meta("mission")?
        && found != cfg.mission
    {
        return Err(sarmap_store::StoreError::WrongMission {
            path: cfg.store.path.clone(),
            found,
            expected: cfg.mission.clone(),
        }
        .into());
    }
    let (mut fusion, from) = match snapshot::restore_newest(&store, cfg, until_ns, metrics)? {
        Some(r) => (r.fusion, Some(r.seq)),
        None => (pipeline(cfg)?, None),
    };
    let mut log = mesh_log_upto(cfg, &store, from.unwrap_or(0))?;
    let mesh = cfg.station.as_ref().map(|s| (s.id.as_str(), &mut log));
    let (n, _) = replay_from(
        &store,
        &mut fusion,
        from.unwrap_or(0),
        until_ns,
        mesh,
        |_, _| {},
        |_, _, _| {},
    )?;
    Ok((
        fusion,
        Rebuilt {
            replayed: n,
            from_snapshot: from,
        },
    ))
}

/// The configuration the server runs with: `cfg` plus the robots the built-in demo publishes
/// as that `cfg` does not list (when the demo is on). Applying it twice changes nothing.
pub fn effective_config(cfg: &ServerConfig) -> Result<ServerConfig, ServerError> {
    let mut c = cfg.clone();
    c.robots.extend(demo::robots(cfg)?);
    Ok(c)
}

/// A fresh pipeline with the server's one acceptance rule: the robots of [`effective_config`],
/// `ingest.accept_unknown_robots` and every `[fusion]` setting. Live ingest, the replay at
/// start, the timeline and `sarmap export` all build their pipeline here, so a message refused
/// live is refused wherever the record is read again.
pub fn pipeline(cfg: &ServerConfig) -> Result<Fusion, ServerError> {
    Ok(Fusion::new(fusion_config(&effective_config(cfg)?))?)
}

/// Builds the fusion configuration from the server's: `[fusion]` with the mission, origin,
/// robots and `ingest.accept_unknown_robots` (which `[fusion]` may not hold, see
/// [`ServerConfig::check`]).
pub fn fusion_config(cfg: &ServerConfig) -> sarmap_fusion::FusionConfig {
    let mut f = cfg.fusion.clone();
    f.mission = cfg.mission.clone();
    f.origin = cfg.origin;
    f.robots = cfg.robots.clone();
    f.accept_unknown_robots = cfg.ingest.accept_unknown_robots;
    f
}

/// A running server.
pub struct Server {
    /// Address the HTTP API listens on.
    pub http_addr: SocketAddr,
    /// Shared state (metrics, map access).
    pub shared: Arc<Shared>,
    /// The Zenoh session (the demo publisher and tests may reuse it).
    pub session: sarmap_bus::zenoh::Session,
    operator_token: Option<auth::OperatorToken>,
    shutdown: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
}

impl Server {
    /// Opens the record, replays it, subscribes, and starts serving.
    pub async fn start(mut cfg: ServerConfig) -> Result<Server, ServerError> {
        cfg.check()?;
        cfg = effective_config(&cfg)?;
        // The base map is checked first: a wrong file stops the start before the record opens.
        let tiles = match &cfg.map.tiles {
            Some(p) => {
                let t = tiles::Tiles::open(p)?;
                let i = t.info();
                tracing::info!(file = %p.display(), format = ?i.format, minzoom = i.minzoom, maxzoom = i.maxzoom, "base map tiles");
                Some(Arc::new(t))
            }
            None => None,
        };
        // Before anything heavy: a token file that cannot be read or made stops the start.
        let (auth, operator_token) = auth::Auth::start(&cfg.auth, &cfg.store.path)?;
        match &operator_token {
            auth::OperatorToken::Created(_) => tracing::info!(
                file = %auth.operator_token_path.display(),
                "operator token created (mode 0600)"
            ),
            auth::OperatorToken::Existing => tracing::info!(
                file = %auth.operator_token_path.display(),
                "operator token kept from an earlier start"
            ),
        }
        let demo_run = if cfg.demo.enabled {
            let c = cfg.clone();
            let run = tokio::task::spawn_blocking(move || demo::generate(&c))
                .await
                .map_err(|e| ServerError::Demo(format!("generator task: {e}")))??;
            Some(run)
        } else {
            None
        };
        let store_cfg = cfg.store.clone();
        let mission = cfg.mission.clone();
        let pcfg = cfg.clone();
        // Opening and replaying is blocking work (disk, CPU): off the async workers.
        let opened = tokio::task::spawn_blocking(move || -> Result<_, ServerError> {
            // A record that cannot be opened for writing (read-only file system or file, a
            // folder where the WAL cannot be created) is still the mission's map: serve it
            // read-only rather than leave the crew without one; writes are refused with why.
            let mut store = Store::open_for_reading(&store_cfg.path, store_cfg.durability)?;
            let unwritable = store.is_read_only().then(|| {
                let why = Store::open(&store_cfg.path, store_cfg.durability)
                    .err()
                    .map_or_else(|| "opened read-only".to_string(), |e| e.to_string());
                tracing::error!(
                    path = %store_cfg.path.display(),
                    "mission record cannot be written, serving it read-only (nothing new is \
                     accepted; restart once it is writable): {why}"
                );
                why
            });
            store.ensure_mission(&mission)?;
            if !store.is_read_only() {
                // The server is the one long-lived writer: keep WAL checkpoints out of its commits.
                store.checkpoint_in_background(Duration::from_millis(250))?;
            }
            let metrics = Metrics::default();
            let eff = effective_config(&pcfg)?;
            metrics.set_configured(eff.robots.iter().map(|r| r.id.as_str()));
            let t0 = Instant::now();
            let (mut fusion, from, until) =
                match snapshot::restore_newest(&store, &pcfg, None, &metrics)? {
                    Some(r) => {
                        // The counts of what the snapshot covers, as the replay of those entries
                        // would have made them (fusion counts accepted messages the same way).
                        for (robot, c) in &r.fusion.counters().robots {
                            for (kind, n) in &c.accepted {
                                metrics.accept_n(robot, kind, *n);
                            }
                        }
                        (r.fusion, r.seq, r.until_ns)
                    }
                    None => (pipeline(&pcfg)?, 0, i64::MIN),
                };
            let restore_ms = t0.elapsed().as_millis() as u64;
            // A long replay (a record from before snapshots, or written with them off) leaves
            // snapshots on its way, so the next start and the timeline need not repeat it.
            let every = if snapshot::Policy::enabled(&pcfg) {
                pcfg.store.snapshot_every_entries
            } else {
                0
            };
            let mut writer = match every {
                _ if store.is_read_only() => None,
                0 => None,
                _ => snapshot::open_or_warn(&pcfg, &metrics),
            };
            let mut since = 0u64;
            let mut log = mesh_log_upto(&pcfg, &store, from)?;
            let mesh_replay = pcfg.station.as_ref().map(|s| (s.id.as_str(), &mut log));
            let (n, latest) = replay_from(
                &store,
                &mut fusion,
                from,
                None,
                mesh_replay,
                |robot, kind| metrics.accept(robot, kind),
                |f, seq, latest| {
                    since += 1;
                    if let Some(w) = writer.as_mut()
                        && since >= every
                    {
                        since = 0;
                        match snapshot::write_now(&store, w, &pcfg, seq, until.max(latest), f) {
                            Ok(_) => {
                                metrics.snapshots_written.fetch_add(1, Ordering::Relaxed);
                            }
                            Err(e) => {
                                metrics.snapshot_errors.fetch_add(1, Ordering::Relaxed);
                                tracing::warn!("snapshot during the start's replay: {e}");
                            }
                        }
                    }
                },
            )?;
            let until = until.max(latest);
            let stats = store.stats()?;
            tracing::info!(
                entries = n,
                from_snapshot = from,
                restore_ms,
                observations = stats.observations,
                crew_actions = stats.crew_actions,
                ms = t0.elapsed().as_millis() as u64,
                victims = fusion.victims().len(),
                "mission record replayed from {}",
                store_cfg.path.display()
            );
            Ok((
                store,
                fusion,
                metrics,
                n,
                stats,
                (from, until, since),
                log,
                unwritable,
            ))
        })
        .await
        .map_err(|e| ServerError::Demo(format!("replay task: {e}")))??;
        let (store, fusion, metrics, replayed, stats, (from, until, since), log, unwritable) =
            opened;
        let mesh = cfg
            .station
            .clone()
            .map(|sc| mesh::Mesh::new(sc, &cfg.mission, log));
        metrics.replayed.store(replayed, Ordering::Relaxed);
        metrics
            .restored_seq
            .store(u64::try_from(from).unwrap_or(0), Ordering::Relaxed);

        let (cmd_tx, cmd_rx) = mpsc::channel(64);
        let (live_tx, _) = broadcast::channel(256);
        let shared = Arc::new(Shared {
            cfg: cfg.clone(),
            fusion: Mutex::new(fusion),
            metrics,
            live: live_tx,
            cmd: cmd_tx,
            record: Mutex::new(stats),
            record_error: Mutex::new(unwritable),
            queue: Mutex::new(None),
            started_ns: sarmap_bus::now_ns(),
            replayed,
            auth,
            tiles,
            tak: tak::TakStats::default(),
            mesh: mesh.clone(),
        });

        // The robots' access on Zenoh comes from the same list the fusion admits (`[[robots]]`);
        // Zenoh enforces it only with `zenoh.access_control.enabled`.
        let policy = sarmap_bus::AccessPolicy {
            mission: cfg.mission.clone(),
            robots: cfg.robots.iter().map(|r| r.id.clone()).collect(),
        };
        let session = sarmap_bus::open_with_access(&cfg.zenoh, Some(&policy)).await?;
        if cfg.zenoh.access_control.enabled {
            tracing::info!(
                robots = ?policy.robots,
                readers = ?cfg.zenoh.access_control.readers,
                "zenoh access control on: each robot publishes only under its own key space"
            );
        }
        let sh = shared.clone();
        let on_shed: sarmap_bus::ShedHook = Arc::new(move |robot: &str, reason: &'static str| {
            let robot = if sarmap_protocol::is_valid_id(robot) {
                robot
            } else {
                "_invalid"
            };
            sh.metrics.shed(robot, reason);
        });
        // A station of a mesh subscribes to its own robots only: the routers then forward it
        // nothing of the other stations' robots (traffic per link grows with its own robots).
        let selectors = match &cfg.station {
            Some(_) if !cfg.ingest.accept_unknown_robots => cfg
                .robots
                .iter()
                .map(|r| format!("sarmap/@v1/{}/{}/**", cfg.mission, r.id))
                .collect(),
            _ => vec![sarmap_protocol::mission_selector(&cfg.mission)],
        };
        let sub = sarmap_bus::subscribe_fair_many(
            &session,
            &selectors,
            sarmap_bus::FairLimits {
                capacity: cfg.ingest.queue_capacity,
                lane_capacity: cfg.ingest.lane_capacity,
                max_wait_ns: cfg.ingest.max_wait_ms as i64 * 1_000_000,
            },
            on_shed,
        )
        .await?;
        *shared.queue.lock().unwrap_or_else(|p| p.into_inner()) = Some(sub.stats.clone());

        let listener = tokio::net::TcpListener::bind(&cfg.http.bind)
            .await
            .map_err(|source| ServerError::Bind {
                addr: cfg.http.bind.clone(),
                source,
            })?;
        let http_addr = listener.local_addr().map_err(|source| ServerError::Bind {
            addr: cfg.http.bind.clone(),
            source,
        })?;

        let (shutdown, shutdown_rx) = watch::channel(false);
        let (dirty_tx, dirty_rx) = watch::channel(0u64);
        // A read-only record gets no new entries, so its snapshots could never change.
        let writer = if snapshot::Policy::enabled(&cfg) && !store.is_read_only() {
            snapshot::Writer::start(&cfg, shared.clone())
        } else {
            None
        };
        let core = Core {
            store,
            shared: shared.clone(),
            rejects: RejectLog {
                interval: Duration::from_secs(cfg.ingest.reject_log_interval_s),
                last: HashMap::new(),
            },
            snap: snapshot::Policy::new(&cfg, until, since, writer),
        };
        let mut tasks = Vec::new();
        // One decoded batch waits at most: a longer hand-over queue only adds latency.
        let (decoded_tx, decoded_rx) = mpsc::channel(1);
        tasks.push(tokio::spawn(decoder(
            Admission::new(&cfg)?,
            cfg.store.batch_max,
            sub,
            decoded_tx,
            shutdown_rx.clone(),
        )));
        tasks.push(tokio::spawn(sequencer(
            core,
            decoded_rx,
            cmd_rx,
            dirty_tx,
            shutdown_rx.clone(),
        )));
        tasks.push(tokio::spawn(publisher(
            shared.clone(),
            session.clone(),
            dirty_rx,
            shutdown_rx.clone(),
        )));
        let app = http::router(shared.clone());
        let mut srx = shutdown_rx.clone();
        tasks.push(tokio::spawn(async move {
            // The client address keys the failed-authentication budget.
            let r = axum::serve(
                listener,
                app.into_make_service_with_connect_info::<SocketAddr>(),
            )
            .with_graceful_shutdown(async move {
                stopped(&mut srx).await;
            })
            .await;
            if let Err(e) = r {
                tracing::error!("HTTP server stopped: {e}");
            }
        }));
        tasks.extend(tak::spawn(shared.clone(), shutdown_rx.clone())?);
        if let Some(m) = &mesh {
            tasks.extend(
                mesh::spawn(
                    shared.clone(),
                    m.clone(),
                    session.clone(),
                    shutdown_rx.clone(),
                )
                .await?,
            );
            tracing::info!(
                station = %m.cfg.id,
                number = m.cfg.number,
                decisions = m.log().len(),
                "one station of a shared mission: sharing its map under {}",
                mesh::station_key(&cfg.mission, &m.cfg.id, "map")
            );
        }
        if let Some(run) = demo_run {
            tasks.push(demo::spawn(&cfg, run, session.clone(), shutdown_rx.clone()));
        }
        // The engineers' Rerun view only reads the bus. A sink that cannot start (unwritable
        // file, no `rerun` binary) must not keep the crews' server down: logged, served without.
        let cams: Vec<_> = cfg.robots.iter().flat_map(|r| r.cameras.clone()).collect();
        let rerun = sarmap_rerun::spawn(
            &session,
            &cfg.mission,
            &cfg.rerun,
            &cams,
            shutdown_rx.clone(),
        );
        match rerun.await {
            Ok(Some(bridge)) => tasks.push(bridge.task),
            Ok(None) => {}
            Err(e) => tracing::error!("Rerun view not started, serving without it: {e}"),
        }
        tracing::info!(
            mission = %cfg.mission,
            http = %http_addr,
            db = %cfg.store.path.display(),
            demo = cfg.demo.enabled,
            "sarmap server started"
        );
        Ok(Server {
            http_addr,
            shared,
            session,
            operator_token: Some(operator_token),
            shutdown,
            tasks,
        })
    }

    /// The operator token if this start created it (`None` on later starts and after the first
    /// call): the one time the secret is handed out, for the console's login link.
    pub fn take_new_operator_token(&mut self) -> Option<String> {
        match self.operator_token.take() {
            Some(auth::OperatorToken::Created(t)) => Some(t),
            _ => None,
        }
    }

    /// Where the operator token is kept.
    pub fn operator_token_path(&self) -> &std::path::Path {
        &self.shared.auth.operator_token_path
    }

    /// Stops every task (the record is already durable; nothing is flushed here).
    pub async fn shutdown(self) {
        let _ = self.shutdown.send(true);
        for t in self.tasks {
            let _ = tokio::time::timeout(Duration::from_secs(5), t).await;
        }
        let _ = self.session.close().await;
    }
}

/// Resolves once shutdown is requested (or its sender is gone).
async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}

/// Runs `f` on the blocking pool with the core, returning it (the core moves in and out).
async fn blocking<R: Send + 'static>(
    core: Core,
    f: impl FnOnce(&mut Core) -> R + Send + 'static,
) -> Option<(Core, R)> {
    tokio::task::spawn_blocking(move || {
        let mut core = core;
        let r = f(&mut core);
        (core, r)
    })
    .await
    .ok()
}

/// Batches what the subscription queued (round-robin over robots, each robot's in arrival
/// order) and decodes it on the blocking pool, one batch ahead of the sequencer. The hand-over
/// queue is short: when the sequencer lags, the decoder waits and the subscription's fair queue
/// takes the backlog, shedding (and counting) the oldest frames of the robots sending most.
async fn decoder(
    admission: Admission,
    batch_max: usize,
    sub: sarmap_bus::FairSubscription,
    out: mpsc::Sender<Decoded>,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        let batch = tokio::select! {
            biased;
            _ = stopped(&mut shutdown) => return,
            b = sub.queue.batch(batch_max) => match b {
                Some(b) => b,
                None => return,
            },
        };
        let a = admission.clone();
        let Ok(decoded) = tokio::task::spawn_blocking(move || decode_batch(&a, batch)).await else {
            return;
        };
        if out.send(decoded).await.is_err() {
            return;
        }
    }
}

async fn sequencer(
    mut core: Core,
    mut decoded: mpsc::Receiver<Decoded>,
    mut cmds: mpsc::Receiver<Command>,
    dirty: watch::Sender<u64>,
    mut shutdown: watch::Receiver<bool>,
) {
    let tick_every = Duration::from_millis(core.shared.cfg.ingest.tick_ms);
    let mut tick = tokio::time::interval(tick_every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_advance = Instant::now();
    let mut generation = 0u64;
    loop {
        tokio::select! {
            biased;
            _ = stopped(&mut shutdown) => return,
            Some(cmd) = cmds.recv() => {
                match cmd {
                    Command::Crew { action, reply } => {
                        let Some((c, r)) = blocking(core, move |c| {
                            let r = c.process_crew(action);
                            c.maybe_snapshot();
                            r
                        })
                        .await else { return };
                        core = c;
                        let _ = reply.send(r);
                    }
                    Command::Mesh { action, reply } => {
                        let Some((c, r)) = blocking(core, move |c| {
                            let r = c.process_mesh(action);
                            c.maybe_snapshot();
                            r
                        })
                        .await else { return };
                        core = c;
                        let _ = reply.send(r);
                    }
                }
                generation += 1;
                let _ = dirty.send(generation);
            }
            Some(mut batch) = decoded.recv() => {
                // Whatever else is decoded goes in the same commit and the same advance.
                while let Ok(more) = decoded.try_recv() {
                    batch.append(more);
                }
                let now = sarmap_bus::now_ns();
                let Some((c, ())) = blocking(core, move |c| {
                    c.process_decoded(batch, now);
                    c.maybe_snapshot();
                })
                .await else { return };
                core = c;
                last_advance = Instant::now();
                generation += 1;
                let _ = dirty.send(generation);
            }
            _ = tick.tick() => {
                core.shared.sync_queue_metrics();
                // Batches advance the map themselves; an idle stream still needs time to pass
                // (reordering window, track deletion).
                if last_advance.elapsed() >= tick_every {
                    let now = sarmap_bus::now_ns();
                    let Some((c, ())) = blocking(core, move |c| {
                        c.process_tick(now);
                        c.maybe_snapshot();
                    })
                    .await else { return };
                    core = c;
                    last_advance = Instant::now();
                    generation += 1;
                    let _ = dirty.send(generation);
                }
            }
        }
    }
}

fn live_json(m: &LiveMessage) -> Option<Arc<str>> {
    serde_json::to_string(m).ok().map(Arc::from)
}

/// Pushes the map (Zenoh, live clients) when it changed, at most once per publish interval.
async fn publisher(
    shared: Arc<Shared>,
    session: sarmap_bus::zenoh::Session,
    mut dirty: watch::Receiver<u64>,
    mut shutdown: watch::Receiver<bool>,
) {
    let pubr = sarmap_bus::Publisher::new(
        session,
        &shared.cfg.mission,
        sarmap_protocol::Encoding::Json,
    );
    let interval = Duration::from_millis(shared.cfg.ingest.publish_interval_ms.max(1));
    let mut last_terrain: Option<i64> = None;
    loop {
        let mesh_changed = async {
            match &shared.mesh {
                Some(m) => m.changed.notified().await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = stopped(&mut shutdown) => return,
            changed = dirty.changed() => {
                if changed.is_err() {
                    return;
                }
            }
            _ = mesh_changed => {}
        }
        let sh = shared.clone();
        let Ok((victims, robots, terrain)) = tokio::task::spawn_blocking(move || {
            let v = sh.victims_snapshot();
            let f = sh.fusion();
            let r = snapshot_robots(&sh.cfg, &sh.metrics, &f);
            (v, r, f.terrain())
        })
        .await
        else {
            return;
        };
        let mission = &shared.cfg.mission;
        let send = |m: LiveMessage| {
            if let Some(j) = live_json(&m) {
                let _ = shared.live.send(j);
            }
        };
        if let Err(e) = pubr
            .publish_value(&server_key(mission, ServerTopic::Victims), &victims)
            .await
        {
            tracing::debug!("publishing victims: {e}");
        }
        let _ = pubr
            .publish_value(&server_key(mission, ServerTopic::Robots), &robots)
            .await;
        send(LiveMessage::Victims(victims));
        send(LiveMessage::Robots(robots));
        if let Some(t) = terrain
            && last_terrain != Some(t.stamp_ns)
        {
            last_terrain = Some(t.stamp_ns);
            let _ = pubr
                .publish_value(&server_key(mission, ServerTopic::Terrain), &t)
                .await;
            send(LiveMessage::Terrain(t));
        }
        tokio::select! {
            _ = stopped(&mut shutdown) => return,
            _ = tokio::time::sleep(interval) => {}
        }
    }
}

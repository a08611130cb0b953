//! Snapshots of the fused map, in a SQLite file beside the mission record
//! ([`SnapshotStore::path_for`]: `mission.db.snapshots`).
//!
//! A snapshot is the pipeline's [`FusionState`] after record entry `seq`, CBOR-encoded with the
//! digest of the fusion configuration it was built under. A restart restores the newest one
//! that is usable and replays only the entries after it; a timeline query starts from the
//! newest one whose `until_ns` is at or before its instant. A snapshot that cannot be used
//! (undecodable, another format version, another configuration, ahead of the record, taken
//! from another record) is passed
//! over with a logged and counted reason for the next older one, down to the full replay: a
//! snapshot saves time, it never changes the map. See docs/server.md, "Snapshots".

use crate::metrics::Metrics;
use crate::{ServerConfig, ServerError, Shared, effective_config, fusion_config};
use sarmap_fusion::{CrewAction, Fusion, FusionState};
use sarmap_store::{Entry, Snapshot, SnapshotStore, Store};
use serde::{Deserialize, Serialize};
use sha2::Digest;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

/// Format version of the snapshots this build writes; others are passed over (`format`).
/// Bump it with any change to what [`FusionState`] holds or how it is encoded.
pub const SNAPSHOT_FORMAT: i64 = 1;

/// What a snapshot's bytes hold.
#[derive(Serialize, Deserialize)]
struct Envelope {
    /// SHA-256 (hex) of the CBOR of the effective fusion configuration: a state built under
    /// another configuration (robots added, a tracker setting changed) is not the map this
    /// configuration would build from the record, so it is not used.
    config_sha256: String,
    state: FusionState,
}

/// Digest of the configuration a snapshot must have been taken under (see [`Envelope`]).
pub(crate) fn config_digest(cfg: &ServerConfig) -> Result<String, ServerError> {
    let mut bytes = Vec::new();
    ciborium::into_writer(&fusion_config(&effective_config(cfg)?), &mut bytes)
        .map_err(|e| ServerError::Snapshot(format!("encoding the fusion configuration: {e}")))?;
    let d = sha2::Sha256::digest(&bytes);
    Ok(d.iter().map(|b| format!("{b:02x}")).collect())
}

/// CBOR of a state with its configuration digest.
pub(crate) fn encode(config_sha256: &str, state: FusionState) -> Result<Vec<u8>, String> {
    let env = Envelope {
        config_sha256: config_sha256.to_owned(),
        state,
    };
    let mut out = Vec::new();
    ciborium::into_writer(&env, &mut out).map_err(|e| format!("encoding a snapshot: {e}"))?;
    Ok(out)
}

/// The time an entry counts at for "the map as it stood at t" (the rule of
/// [`crate::replay_record`]): receive time, tick time, the crew action's own stamp. `None`
/// for a crew action that does not parse (the replay skips it at every instant).
pub(crate) fn entry_time(e: &Entry) -> Option<i64> {
    match e {
        Entry::Observation(o) => Some(o.recv_ns),
        Entry::Tick { now_ns } => Some(*now_ns),
        Entry::CrewAction { json, .. } => serde_json::from_str::<CrewAction>(json)
            .ok()
            .map(|a| a.stamp_ns),
    }
}

/// A pipeline restored from a snapshot.
pub(crate) struct Restored {
    pub fusion: Fusion,
    /// The snapshot's position: replay the entries after it.
    pub seq: i64,
    /// See [`Snapshot::until_ns`].
    pub until_ns: i64,
}

/// The newest usable snapshot with `until_ns <= at` (any with `at = None`), restored under
/// `cfg`; `None`: there is none, replay the whole record. Every snapshot passed over is
/// logged and counted in `metrics` under its reason.
pub(crate) fn restore_newest(
    store: &Store,
    cfg: &ServerConfig,
    at: Option<i64>,
    metrics: &Metrics,
) -> Result<Option<Restored>, ServerError> {
    let skip = |seq: i64, reason: &'static str, detail: &dyn std::fmt::Display| {
        metrics.snapshot_skipped(reason);
        tracing::warn!(
            seq,
            reason,
            "snapshot not used, trying an older one: {detail}"
        );
    };
    let snaps = match SnapshotStore::open_existing(&cfg.store.path) {
        Ok(Some(s)) => s,
        Ok(None) => return Ok(None),
        Err(e) => {
            skip(0, "unreadable", &e);
            return Ok(None);
        }
    };
    let list = match snaps.list() {
        Ok(l) => l,
        Err(e) => {
            skip(0, "unreadable", &e);
            return Ok(None);
        }
    };
    if list.is_empty() {
        return Ok(None);
    }
    let digest = config_digest(cfg)?;
    let last_seq = store.stats()?.last_seq;
    for info in list {
        if at.is_some_and(|at| info.until_ns > at) {
            continue;
        }
        if info.format != SNAPSHOT_FORMAT {
            skip(
                info.seq,
                "format",
                &format!(
                    "format {} (this build reads {SNAPSHOT_FORMAT})",
                    info.format
                ),
            );
            continue;
        }
        if info.seq > last_seq {
            skip(
                info.seq,
                "ahead_of_record",
                &format!("the record ends at seq {last_seq}"),
            );
            continue;
        }
        match store.recv_ns_at(info.seq)? {
            Some(ns) if ns == info.record_ns => {}
            found => {
                skip(
                    info.seq,
                    "other_record",
                    &format!(
                        "taken from a record whose entry {} was received at {} ns, this record's at {found:?}",
                        info.seq, info.record_ns
                    ),
                );
                continue;
            }
        }
        let snap = match snaps.get(info.seq) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(e) => {
                skip(info.seq, "unreadable", &e);
                continue;
            }
        };
        let env: Envelope = match ciborium::from_reader(&snap.bytes[..]) {
            Ok(env) => env,
            Err(e) => {
                skip(info.seq, "undecodable", &e);
                continue;
            }
        };
        if env.config_sha256 != digest {
            skip(
                info.seq,
                "config_changed",
                &"taken under another fusion configuration (robots, [fusion])",
            );
            continue;
        }
        match Fusion::restore(fusion_config(&effective_config(cfg)?), env.state) {
            Ok(fusion) => {
                return Ok(Some(Restored {
                    fusion,
                    seq: snap.seq,
                    until_ns: snap.until_ns,
                }));
            }
            Err(e) => skip(info.seq, "refused", &e),
        }
    }
    Ok(None)
}

/// When the sequencer takes a snapshot, and where it goes.
pub(crate) struct Policy {
    every_entries: u64,
    every: Option<std::time::Duration>,
    since: u64,
    last_at: Instant,
    /// Latest [`entry_time`] over the record so far.
    pub until_ns: i64,
    writer: Option<Writer>,
}

impl Policy {
    /// The `[store]` settings, with `until_ns` of the record as replayed at start; `writer`
    /// `None` when snapshots are off.
    /// `since`: entries of the record after its newest snapshot.
    pub(crate) fn new(
        cfg: &ServerConfig,
        until_ns: i64,
        since: u64,
        writer: Option<Writer>,
    ) -> Self {
        Policy {
            every_entries: cfg.store.snapshot_every_entries,
            every: (cfg.store.snapshot_every_s > 0)
                .then(|| std::time::Duration::from_secs(cfg.store.snapshot_every_s)),
            since,
            last_at: Instant::now(),
            until_ns,
            writer,
        }
    }

    /// Whether snapshots are written at all.
    pub(crate) fn enabled(cfg: &ServerConfig) -> bool {
        cfg.store.snapshot_every_entries > 0 || cfg.store.snapshot_every_s > 0
    }

    /// Notes committed entries.
    pub(crate) fn committed(&mut self, entries: &[Entry]) {
        self.since += entries.len() as u64;
        for e in entries {
            if let Some(t) = entry_time(e) {
                self.until_ns = self.until_ns.max(t);
            }
        }
    }

    /// Whether a snapshot is due now.
    pub(crate) fn due(&self) -> bool {
        self.writer.is_some()
            && self.since > 0
            && ((self.every_entries > 0 && self.since >= self.every_entries)
                || self.every.is_some_and(|d| self.last_at.elapsed() >= d))
    }

    /// Hands `state` (the map after entry `seq`) to the writer. When the writer is still
    /// busy with the previous one the snapshot is left for the next batch, so ingest never
    /// waits for a snapshot to be encoded or written.
    pub(crate) fn hand_over(&mut self, seq: i64, state: FusionState) {
        let Some(w) = &self.writer else { return };
        let job = Job {
            seq,
            until_ns: self.until_ns,
            state,
        };
        match w.tx.try_send(job) {
            Ok(()) => {
                self.since = 0;
                self.last_at = Instant::now();
            }
            Err(std::sync::mpsc::TrySendError::Full(_)) => {}
            Err(std::sync::mpsc::TrySendError::Disconnected(_)) => {
                tracing::error!("snapshot writer gone; no more snapshots this run");
                self.writer = None;
            }
        }
    }
}

struct Job {
    seq: i64,
    until_ns: i64,
    state: FusionState,
}

/// Encodes and stores snapshots on its own thread, in the snapshot file (its own connection),
/// reading the record only for the entry each snapshot is tied to.
pub(crate) struct Writer {
    tx: std::sync::mpsc::SyncSender<Job>,
}

impl Writer {
    /// Starts the writer thread for `cfg`'s record; it ends when the [`Writer`] is dropped.
    /// `None` (logged, counted in `sarmap_snapshot_errors_total`) when the snapshot file cannot
    /// be opened: the station then runs without snapshots rather than not at all, since they
    /// only shorten a later start.
    pub(crate) fn start(cfg: &ServerConfig, shared: Arc<Shared>) -> Option<Writer> {
        let mut store = open_or_warn(cfg, &shared.metrics)?;
        let opened = Store::open(&cfg.store.path, cfg.store.durability)
            .map_err(ServerError::from)
            .and_then(|record| Ok((record, config_digest(cfg)?)));
        let (record, digest) = match opened {
            Ok(x) => x,
            Err(e) => {
                shared
                    .metrics
                    .snapshot_errors
                    .fetch_add(1, Ordering::Relaxed);
                tracing::error!("no snapshots this run (the record is unaffected): {e}");
                return None;
            }
        };
        let keep = cfg.store.snapshots_kept;
        // One waiting: a second would be older than the one the sequencer hands over next.
        let (tx, rx) = std::sync::mpsc::sync_channel::<Job>(1);
        std::thread::Builder::new()
            .name("sarmap-snapshot".into())
            .spawn(move || {
                let metrics = &shared.metrics;
                for job in rx {
                    let t0 = Instant::now();
                    let r = write(&record, &mut store, &digest, keep, job);
                    metrics
                        .snapshot_write
                        .observe_ns(t0.elapsed().as_nanos() as i64);
                    match r {
                        Ok((seq, len)) => {
                            metrics.snapshots_written.fetch_add(1, Ordering::Relaxed);
                            metrics.snapshot_bytes.store(len as u64, Ordering::Relaxed);
                            tracing::debug!(seq, bytes = len, "snapshot written");
                        }
                        Err(e) => {
                            metrics.snapshot_errors.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!("snapshot not written (the record is unaffected): {e}");
                        }
                    }
                }
            })
            .map_err(|e| {
                tracing::error!("no snapshots this run: starting the writer thread: {e}");
            })
            .ok()?;
        Some(Writer { tx })
    }
}

/// The snapshot file of `cfg`'s record, opened for writing; `None` (logged, counted) when it
/// cannot be: see [`Writer::start`].
pub(crate) fn open_or_warn(cfg: &ServerConfig, metrics: &Metrics) -> Option<SnapshotStore> {
    match SnapshotStore::open(&cfg.store.path, cfg.store.durability) {
        Ok(s) => Some(s),
        Err(e) => {
            metrics.snapshot_errors.fetch_add(1, Ordering::Relaxed);
            tracing::error!("no snapshots this run (the record is unaffected): {e}");
            None
        }
    }
}

fn write(
    record: &Store,
    store: &mut SnapshotStore,
    digest: &str,
    keep: usize,
    job: Job,
) -> Result<(i64, usize), String> {
    let record_ns = record
        .recv_ns_at(job.seq)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("the record has no entry {}", job.seq))?;
    let bytes = encode(digest, job.state)?;
    let len = bytes.len();
    store
        .put(
            &Snapshot {
                seq: job.seq,
                record_ns,
                until_ns: job.until_ns,
                format: SNAPSHOT_FORMAT,
                created_ns: sarmap_bus::now_ns(),
                bytes,
            },
            keep,
        )
        .map_err(|e| e.to_string())?;
    Ok((job.seq, len))
}

/// Stores a snapshot synchronously (the start's replay: nothing else runs yet).
pub(crate) fn write_now(
    record: &Store,
    store: &mut SnapshotStore,
    cfg: &ServerConfig,
    seq: i64,
    until_ns: i64,
    fusion: &Fusion,
) -> Result<usize, String> {
    let digest = config_digest(cfg).map_err(|e| e.to_string())?;
    write(
        record,
        store,
        &digest,
        cfg.store.snapshots_kept,
        Job {
            seq,
            until_ns,
            state: fusion.state(),
        },
    )
    .map(|(_, len)| len)
}

//! Durable mission record in SQLite (WAL mode).
//!
//! The record is one ordered sequence (`seq`, SQLite `AUTOINCREMENT`, never reused) of
//! everything that changed the base station's map:
//!
//! - every accepted robot observation **as received**: key expression, exact payload bytes,
//!   encoding, receive time, capture stamp, robot and message kind;
//! - every crew action (JSON, as the API received it);
//! - every pipeline tick (the `advance(now)` calls), so a replay makes the very same calls in the
//!   very same order and rebuilds the very same map.
//!
//! The server appends a batch, waits for the commit, and only then applies the batch to its
//! in-memory map: "accepted" means "durable".
//!
//! Durability: the database runs in WAL mode. With [`Durability::Normal`] (`synchronous=NORMAL`)
//! a commit is in the WAL file (the OS page cache) when [`Store::append`] returns, which survives
//! the process being killed (`kill -9`, panic, OOM killer) but not a power cut or kernel crash,
//! which can lose the last commits (never corrupt the file). [`Durability::Full`]
//! (`synchronous=FULL`) also fsyncs the WAL on every commit, surviving power loss at the cost of
//! one fsync per batch.

use rusqlite::{Connection, OptionalExtension, params};
use sarmap_protocol::Encoding;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;
use thiserror::Error;

mod snapshots;
pub use snapshots::{Snapshot, SnapshotInfo, SnapshotStore, thin};

/// Schema version written to SQLite's `user_version`.
pub const SCHEMA_VERSION: i64 = 1;

/// Errors of the mission record.
#[derive(Debug, Error)]
pub enum StoreError {
    /// SQLite refused an operation.
    #[error("sqlite {op} on {path}: {source}")]
    Sqlite {
        /// What was attempted.
        op: &'static str,
        /// Database file.
        path: PathBuf,
        /// SQLite's error.
        #[source]
        source: rusqlite::Error,
    },
    /// Creating the database's folder failed.
    #[error("creating folder {path}: {source}")]
    Io {
        /// Folder.
        path: PathBuf,
        /// OS error.
        #[source]
        source: std::io::Error,
    },
    /// The record was opened with [`Store::open_read_only`]: nothing can be appended.
    #[error(
        "record {path} is read-only (it could not be opened for writing); restart once it is writable"
    )]
    ReadOnly {
        /// Database file.
        path: PathBuf,
    },
    /// The file was written by a newer sarmap (or is another application's database).
    #[error("database {path} has schema version {found}; this build reads version {supported}")]
    SchemaVersion {
        /// Database file.
        path: PathBuf,
        /// `user_version` found.
        found: i64,
        /// Version this build writes.
        supported: i64,
    },
    /// A row of the record cannot be read back (unknown entry kind, missing column, bad JSON).
    #[error("record row seq={seq} in {path} is corrupt: {reason}")]
    Corrupt {
        /// Database file.
        path: PathBuf,
        /// Sequence number of the row.
        seq: i64,
        /// What is wrong.
        reason: String,
    },
    /// An entry given to [`Store::append`] is not storable.
    #[error("refusing to record entry {index} of the batch: {reason}")]
    InvalidEntry {
        /// Index in the batch.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// The database belongs to another mission.
    #[error("database {path} holds mission {found:?}, not {expected:?}")]
    WrongMission {
        /// Database file.
        path: PathBuf,
        /// Mission found in the file.
        found: String,
        /// Mission asked for.
        expected: String,
    },
}

/// How hard a commit tries to reach the disk (see the crate docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Durability {
    /// `synchronous=NORMAL`: survives process kill; the last commits may be lost on power loss.
    #[default]
    Normal,
    /// `synchronous=FULL`: fsync per commit; survives power loss.
    Full,
}

/// One accepted robot observation, exactly as it was received.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Zenoh key expression it arrived on.
    pub key: String,
    /// Exact payload bytes.
    pub payload: Vec<u8>,
    /// Encoding marked by the sender (`None`: unmarked, sniffed when decoded).
    pub encoding: Option<Encoding>,
    /// Receive time, ns since the Unix epoch.
    pub recv_ns: i64,
    /// Capture stamp from the payload, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// Robot id.
    pub robot: String,
    /// Message kind (`detections`, `pose`, …).
    pub kind: String,
}

/// One entry of the mission record.
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    /// A robot observation.
    Observation(Observation),
    /// A crew action, as JSON.
    CrewAction {
        /// Time the server received it, ns since the Unix epoch.
        recv_ns: i64,
        /// The action as JSON text (the server's `CrewAction` shape).
        json: String,
    },
    /// A pipeline tick: the map was advanced to `now_ns`.
    Tick {
        /// Time passed to the pipeline, ns since the Unix epoch.
        now_ns: i64,
    },
}

impl Entry {
    fn label(&self) -> &'static str {
        match self {
            Entry::Observation(_) => "observation",
            Entry::CrewAction { .. } => "crew_action",
            Entry::Tick { .. } => "tick",
        }
    }
}

/// An entry with its place in the record.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// Sequence number (strictly increasing, never reused).
    pub seq: i64,
    /// The entry.
    pub entry: Entry,
}

/// Counts of what the record holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordStats {
    /// Observations.
    pub observations: u64,
    /// Crew actions.
    pub crew_actions: u64,
    /// Ticks.
    pub ticks: u64,
    /// Highest sequence number (0 when empty).
    pub last_seq: i64,
}

/// A connection to the SQLite file at `path` (its folder created if needed) in WAL mode with
/// `durability`, waiting up to 5 s for another connection's lock.
/// Wraps SQLite's error with what was attempted on which file.
pub(crate) fn sql_err(
    op: &'static str,
    path: &Path,
) -> impl Fn(rusqlite::Error) -> StoreError + use<> {
    let path = path.to_path_buf();
    move |source| StoreError::Sqlite {
        op,
        path: path.clone(),
        source,
    }
}

/// A file whose schema this build does not read.
fn schema_mismatch(path: PathBuf, found: i64) -> StoreError {
    StoreError::SchemaVersion {
        path,
        found,
        supported: SCHEMA_VERSION,
    }
}

pub(crate) fn open_wal(path: &Path, durability: Durability) -> Result<Connection, StoreError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let sql = |op: &'static str| sql_err(op, path);
    let conn = Connection::open(path).map_err(sql("open"))?;
    conn.busy_timeout(Duration::from_secs(5))
        .map_err(sql("busy_timeout"))?;
    let mode: String = conn
        .query_row("PRAGMA journal_mode=WAL", [], |r| r.get(0))
        .map_err(sql("journal_mode=WAL"))?;
    if !mode.eq_ignore_ascii_case("wal") {
        return Err(StoreError::Sqlite {
            op: "journal_mode=WAL",
            path: path.to_path_buf(),
            source: rusqlite::Error::InvalidParameterName(format!("journal mode stayed {mode}")),
        });
    }
    let sync = match durability {
        Durability::Normal => "PRAGMA synchronous=NORMAL",
        Durability::Full => "PRAGMA synchronous=FULL",
    };
    conn.execute_batch(sync).map_err(sql("synchronous"))?;
    Ok(conn)
}

/// `file:` URI of `path` with `query`, for SQLite's URI parameters (`%`, `?` and `#` escaped).
fn file_uri(path: &Path, query: &str) -> String {
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut out = String::from("file:");
    for c in abs.to_string_lossy().chars() {
        match c {
            '%' => out.push_str("%25"),
            '?' => out.push_str("%3f"),
            '#' => out.push_str("%23"),
            c => out.push(c),
        }
    }
    out.push('?');
    out.push_str(query);
    out
}

/// The mission record: one SQLite database file.
pub struct Store {
    conn: Connection,
    path: PathBuf,
    checkpointer: Option<Checkpointer>,
    read_only: bool,
}

/// Copies the WAL back into the database on its own connection and thread, so the writer's
/// commits never wait for it. SQLite's automatic checkpoint runs inside the commit that crosses
/// the threshold: under a sustained 6 MB/s of observations that was a 40 ms stall every second.
struct Checkpointer {
    stop: std::sync::mpsc::Sender<()>,
    thread: Option<std::thread::JoinHandle<()>>,
    // Set when passive checkpoints cannot keep the WAL below the limit (a writer that never
    // pauses): the writer then restarts the WAL itself once, which bounds the file.
    overgrown: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Drop for Checkpointer {
    fn drop(&mut self) {
        let _ = self.stop.send(());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// WAL size (pages of 4 KiB, 8 MiB) above which the writer restarts the WAL itself: small, so
/// that each restart (which the writer waits for) has little left to copy.
const WAL_LIMIT_PAGES: i64 = 2_048;

fn encoding_label(e: Option<Encoding>) -> Option<&'static str> {
    e.map(|e| match e {
        Encoding::Json => "json",
        Encoding::Cbor => "cbor",
    })
}

/// One raw row: seq, entry, recv_ns, key, encoding, payload, stamp_ns, robot, kind, json.
type Row = (
    i64,
    String,
    i64,
    Option<String>,
    Option<String>,
    Option<Vec<u8>>,
    Option<i64>,
    Option<String>,
    Option<String>,
    Option<String>,
);

/// Rows read per query during [`Store::replay`]: bounds memory on a long mission.
const REPLAY_CHUNK: usize = 4096;

impl Store {
    /// Opens (creating if needed) the record at `path`, in WAL mode with `durability`.
    pub fn open(path: impl AsRef<Path>, durability: Durability) -> Result<Self, StoreError> {
        let path = path.as_ref().to_path_buf();
        let conn = open_wal(&path, durability)?;
        let sql = sql_err;
        let version: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(sql("user_version", &path))?;
        match version {
            0 => {
                conn.execute_batch(
                    "BEGIN;
                     CREATE TABLE IF NOT EXISTS meta (
                         key   TEXT PRIMARY KEY,
                         value TEXT NOT NULL
                     );
                     CREATE TABLE IF NOT EXISTS record (
                         seq      INTEGER PRIMARY KEY AUTOINCREMENT,
                         entry    TEXT    NOT NULL,
                         recv_ns  INTEGER NOT NULL,
                         key      TEXT,
                         encoding TEXT,
                         payload  BLOB,
                         stamp_ns INTEGER,
                         robot    TEXT,
                         kind     TEXT,
                         json     TEXT
                     );
                     PRAGMA user_version = 1;
                     COMMIT;",
                )
                .map_err(sql("create schema", &path))?;
            }
            SCHEMA_VERSION => {}
            found => return Err(schema_mismatch(path, found)),
        }
        Ok(Store::with(conn, path, false))
    }

    /// Whether `path` is an existing file this process cannot write (a read-only file, folder
    /// or file system), by trying what an append needs: opening it for writing.
    pub fn is_unwritable(path: impl AsRef<Path>) -> bool {
        let path = path.as_ref();
        path.is_file() && std::fs::OpenOptions::new().append(true).open(path).is_err()
    }

    /// Opens an existing record for reading only: for a record on a read-only file system or
    /// behind a read-only mode, which [`Store::open`] refuses (WAL mode and the schema need a
    /// write). Every append fails with SQLite's "readonly database" error.
    pub fn open_read_only(path: impl AsRef<Path>) -> Result<Self, StoreError> {
        let path = path.as_ref().to_path_buf();
        let sql = sql_err;
        let flags = rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY
            | rusqlite::OpenFlags::SQLITE_OPEN_URI
            | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let version =
            |conn: &Connection| conn.query_row("PRAGMA user_version", [], |r| r.get::<_, i64>(0));
        let plain =
            Connection::open_with_flags(&path, flags).map_err(sql("open read-only", &path))?;
        let conn = match version(&plain) {
            Ok(_) => plain,
            // A WAL record needs its `-shm` file to be read; a cleanly closed one has none, and
            // a read-only folder cannot get one. `immutable=1` reads it without: true of a file
            // nobody can write, which is why this path is taken.
            Err(_) => {
                drop(plain);
                Connection::open_with_flags(file_uri(&path, "immutable=1"), flags)
                    .map_err(sql("open immutable", &path))?
            }
        };
        conn.busy_timeout(Duration::from_secs(5))
            .map_err(sql("busy_timeout", &path))?;
        let found = version(&conn).map_err(sql("user_version", &path))?;
        if found != SCHEMA_VERSION {
            return Err(schema_mismatch(path, found));
        }
        Ok(Store::with(conn, path, true))
    }

    fn with(conn: Connection, path: PathBuf, read_only: bool) -> Self {
        Store {
            conn,
            path,
            checkpointer: None,
            read_only,
        }
    }

    /// For readers (timeline, export, a start that may find its record unwritable):
    /// [`Store::open`], or, when that fails on an existing file, [`Store::open_read_only`]
    /// (the first error is returned when both fail, being the one that says most).
    pub fn open_for_reading(
        path: impl AsRef<Path>,
        durability: Durability,
    ) -> Result<Self, StoreError> {
        let path = path.as_ref();
        Self::open(path, durability).or_else(|e| {
            if path.is_file() {
                Self::open_read_only(path).map_err(|_| e)
            } else {
                Err(e)
            }
        })
    }

    /// Opened by [`Store::open_read_only`].
    pub fn is_read_only(&self) -> bool {
        self.read_only
    }

    /// Moves WAL checkpoints off the commit path: the writer's automatic checkpoint is turned
    /// off and a thread with its own connection runs a passive checkpoint every `every`. For the
    /// long-lived writer (the server); short-lived readers need not call it.
    pub fn checkpoint_in_background(&mut self, every: Duration) -> Result<(), StoreError> {
        if self.checkpointer.is_some() {
            return Ok(());
        }
        let bg = Connection::open(&self.path).map_err(self.err("open checkpointer"))?;
        bg.busy_timeout(Duration::from_secs(5))
            .map_err(self.err("checkpointer busy_timeout"))?;
        self.conn
            .execute_batch("PRAGMA wal_autocheckpoint=0")
            .map_err(self.err("wal_autocheckpoint"))?;
        let (stop, rx) = std::sync::mpsc::channel::<()>();
        let overgrown = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = overgrown.clone();
        let path = self.path.clone();
        let thread = std::thread::Builder::new()
            .name("sarmap-checkpoint".into())
            .spawn(move || {
                while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(every) {
                    match bg.query_row("PRAGMA wal_checkpoint(PASSIVE)", [], |r| {
                        Ok((r.get::<_, i64>(1)?, r.get::<_, i64>(2)?))
                    }) {
                        Ok((log, _)) if log > WAL_LIMIT_PAGES => {
                            flag.store(true, std::sync::atomic::Ordering::Relaxed);
                        }
                        Ok(_) => {}
                        Err(e) => tracing::warn!(path = %path.display(), "WAL checkpoint: {e}"),
                    }
                }
            })
            .map_err(|source| StoreError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.checkpointer = Some(Checkpointer {
            stop,
            thread: Some(thread),
            overgrown,
        });
        Ok(())
    }

    /// Database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, op: &'static str) -> impl Fn(rusqlite::Error) -> StoreError + use<> {
        sql_err(op, &self.path)
    }

    /// Binds the record to `mission` on first use; refuses a file that holds another mission
    /// (mixing two missions' observations would fuse them into one map).
    pub fn ensure_mission(&mut self, mission: &str) -> Result<(), StoreError> {
        match self.meta("mission")? {
            Some(found) if found != mission => Err(StoreError::WrongMission {
                path: self.path.clone(),
                found,
                expected: mission.to_string(),
            }),
            Some(_) => Ok(()),
            // Nothing to bind: a read-only record without a mission has no entries to mix up.
            None if self.read_only => Ok(()),
            None => self.set_meta("mission", mission),
        }
    }

    /// Reads a metadata value.
    pub fn meta(&self, key: &str) -> Result<Option<String>, StoreError> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0))
            .optional()
            .map_err(self.err("read meta"))
    }

    /// Writes a metadata value.
    pub fn set_meta(&mut self, key: &str, value: &str) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO meta(key, value) VALUES (?1, ?2)
                 ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                params![key, value],
            )
            .map(|_| ())
            .map_err(self.err("write meta"))
    }

    /// Appends `entries` in one transaction and returns the sequence number of each.
    ///
    /// When this returns `Ok`, the entries are committed (see [`Durability`]); on `Err` none of
    /// them is.
    pub fn append(&mut self, entries: &[Entry]) -> Result<Vec<i64>, StoreError> {
        if self.read_only {
            return Err(StoreError::ReadOnly {
                path: self.path.clone(),
            });
        }
        for (index, e) in entries.iter().enumerate() {
            if let Entry::CrewAction { json, .. } = e
                && let Err(err) = serde_json::from_str::<serde_json::Value>(json)
            {
                return Err(StoreError::InvalidEntry {
                    index,
                    reason: format!("crew action is not JSON: {err}"),
                });
            }
        }
        let path = self.path.clone();
        let e = move |op: &'static str| {
            let path = path.clone();
            move |source| StoreError::Sqlite { op, path, source }
        };
        let tx = self.conn.transaction().map_err(e("begin"))?;
        let mut seqs = Vec::with_capacity(entries.len());
        {
            let mut stmt = tx
                .prepare_cached(
                    "INSERT INTO record(entry, recv_ns, key, encoding, payload, stamp_ns, robot, kind, json)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                )
                .map_err(e("prepare insert"))?;
            for entry in entries {
                let label = entry.label();
                match entry {
                    Entry::Observation(o) => stmt.execute(params![
                        label,
                        o.recv_ns,
                        o.key,
                        encoding_label(o.encoding),
                        o.payload,
                        o.stamp_ns,
                        o.robot,
                        o.kind,
                        Option::<String>::None
                    ]),
                    Entry::CrewAction { recv_ns, json } => stmt.execute(params![
                        label,
                        recv_ns,
                        Option::<String>::None,
                        Option::<String>::None,
                        Option::<Vec<u8>>::None,
                        Option::<i64>::None,
                        Option::<String>::None,
                        Option::<String>::None,
                        json
                    ]),
                    Entry::Tick { now_ns } => stmt.execute(params![
                        label,
                        now_ns,
                        Option::<String>::None,
                        Option::<String>::None,
                        Option::<Vec<u8>>::None,
                        Option::<i64>::None,
                        Option::<String>::None,
                        Option::<String>::None,
                        Option::<String>::None
                    ]),
                }
                .map_err(e("insert"))?;
                seqs.push(tx.last_insert_rowid());
            }
        }
        tx.commit().map_err(e("commit"))?;
        if let Some(c) = &self.checkpointer
            && c.overgrown
                .swap(false, std::sync::atomic::Ordering::Relaxed)
        {
            // Rare by design: one blocking restart bounds the WAL when passive checkpoints
            // never caught up with a writer that never pauses. The commit above stands either way.
            if let Err(err) = self
                .conn
                .query_row("PRAGMA wal_checkpoint(RESTART)", [], |_| Ok(()))
            {
                tracing::warn!(path = %self.path.display(), "WAL restart: {err}");
            }
        }
        Ok(seqs)
    }

    /// Reads up to `limit` records with `seq > after_seq`, in order.
    pub fn read_after(&self, after_seq: i64, limit: usize) -> Result<Vec<Record>, StoreError> {
        match self.read_chunk(after_seq, limit)? {
            (rows, None) => Ok(rows),
            (_, Some(e)) => Err(e),
        }
    }

    /// The readable rows up to the first unreadable one, and that row's error.
    fn read_chunk(
        &self,
        after_seq: i64,
        limit: usize,
    ) -> Result<(Vec<Record>, Option<StoreError>), StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT seq, entry, recv_ns, key, encoding, payload, stamp_ns, robot, kind, json
                 FROM record WHERE seq > ?1 ORDER BY seq LIMIT ?2",
            )
            .map_err(self.err("prepare read"))?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows = stmt
            .query_map(params![after_seq, limit], |r| -> rusqlite::Result<Row> {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                    r.get(7)?,
                    r.get(8)?,
                    r.get(9)?,
                ))
            })
            .map_err(self.err("read"))?;
        let mut out = Vec::new();
        for row in rows {
            match row
                .map_err(self.err("read row"))
                .and_then(|r| self.decode_row(r))
            {
                Ok(rec) => out.push(rec),
                Err(e) => return Ok((out, Some(e))),
            }
        }
        Ok((out, None))
    }

    fn decode_row(&self, row: Row) -> Result<Record, StoreError> {
        {
            let (seq, entry, recv_ns, key, encoding, payload, stamp_ns, robot, kind, json) = row;
            let corrupt = |reason: String| StoreError::Corrupt {
                path: self.path.clone(),
                seq,
                reason,
            };
            let need = |name: &str| corrupt(format!("{entry} row without `{name}`"));
            let entry = match entry.as_str() {
                "observation" => {
                    let encoding = match encoding.as_deref() {
                        None => None,
                        Some("json") => Some(Encoding::Json),
                        Some("cbor") => Some(Encoding::Cbor),
                        Some(other) => return Err(corrupt(format!("unknown encoding {other:?}"))),
                    };
                    Entry::Observation(Observation {
                        key: key.ok_or_else(|| need("key"))?,
                        payload: payload.ok_or_else(|| need("payload"))?,
                        encoding,
                        recv_ns,
                        stamp_ns: stamp_ns.ok_or_else(|| need("stamp_ns"))?,
                        robot: robot.ok_or_else(|| need("robot"))?,
                        kind: kind.ok_or_else(|| need("kind"))?,
                    })
                }
                "crew_action" => {
                    let json = json.ok_or_else(|| need("json"))?;
                    if let Err(e) = serde_json::from_str::<serde_json::Value>(&json) {
                        return Err(corrupt(format!("crew action is not JSON: {e}")));
                    }
                    Entry::CrewAction { recv_ns, json }
                }
                "tick" => Entry::Tick { now_ns: recv_ns },
                other => return Err(corrupt(format!("unknown entry kind {other:?}"))),
            };
            Ok(Record { seq, entry })
        }
    }

    /// Calls `f` on every record in sequence order, reading in chunks; returns how many.
    ///
    /// Stops at the first unreadable row with [`StoreError::Corrupt`] (what came before it has
    /// been handed to `f`).
    pub fn replay(&self, f: impl FnMut(Record)) -> Result<u64, StoreError> {
        self.replay_after(0, f)
    }

    /// Calls `f` on every record with `seq > after_seq`, in order (see [`Store::replay`]).
    pub fn replay_after(
        &self,
        after_seq: i64,
        mut f: impl FnMut(Record),
    ) -> Result<u64, StoreError> {
        let mut after = after_seq;
        let mut n = 0;
        loop {
            let (chunk, err) = self.read_chunk(after, REPLAY_CHUNK)?;
            if let Some(last) = chunk.last() {
                after = last.seq;
            }
            let empty = chunk.is_empty();
            for r in chunk {
                n += 1;
                f(r);
            }
            if let Some(e) = err {
                return Err(e);
            }
            if empty {
                return Ok(n);
            }
        }
    }

    /// The JSON of every crew action with `seq <= upto_seq`, in order, as `(seq, json)`: the crew
    /// decisions a snapshot covers (a few per minute of mission, so held whole), read without
    /// replaying the observations between them.
    pub fn crew_actions_upto(&self, upto_seq: i64) -> Result<Vec<(i64, String)>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT seq, json FROM record WHERE entry = 'crew_action' AND seq <= ?1 \
                 ORDER BY seq",
            )
            .map_err(self.err("prepare crew actions"))?;
        let rows = stmt
            .query_map(params![upto_seq], |r| {
                Ok((r.get::<_, i64>(0)?, r.get::<_, Option<String>>(1)?))
            })
            .map_err(self.err("read crew actions"))?;
        let mut out = Vec::new();
        for r in rows {
            let (seq, json) = r.map_err(self.err("read crew actions"))?;
            if let Some(j) = json {
                out.push((seq, j));
            }
        }
        Ok(out)
    }

    /// Receive time of entry `seq` (`None`: no such entry): what ties a snapshot to the record
    /// it was taken from (see [`Snapshot::record_ns`]).
    pub fn recv_ns_at(&self, seq: i64) -> Result<Option<i64>, StoreError> {
        self.conn
            .query_row("SELECT recv_ns FROM record WHERE seq = ?1", [seq], |r| {
                r.get(0)
            })
            .optional()
            .map_err(self.err("read entry time"))
    }

    /// Counts of the record's entries.
    pub fn stats(&self) -> Result<RecordStats, StoreError> {
        let mut s = RecordStats::default();
        let mut stmt = self
            .conn
            .prepare_cached("SELECT entry, COUNT(*), MAX(seq) FROM record GROUP BY entry")
            .map_err(self.err("prepare stats"))?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, i64>(2)?,
                ))
            })
            .map_err(self.err("stats"))?;
        for row in rows {
            let (entry, count, max) = row.map_err(self.err("stats row"))?;
            let count = u64::try_from(count).unwrap_or(0);
            match entry.as_str() {
                "observation" => s.observations = count,
                "crew_action" => s.crew_actions = count,
                "tick" => s.ticks = count,
                _ => {}
            }
            s.last_seq = s.last_seq.max(max);
        }
        Ok(s)
    }
}

//! Snapshots of what a reader builds from the record, in a SQLite file of their own beside it.
//!
//! Why a file of its own: SQLite lets one connection write to a database at a time, and a
//! snapshot is a multi-megabyte blob. In the record's file its insert held the write lock and
//! inflated the WAL while the server's sequencer waited to commit observations (a 130 ms stall
//! at 60 000 detections/s, docs/performance.md). In its own file the two writers never wait
//! for each other, and a snapshot file that is lost, corrupt or deleted costs a longer start,
//! never a record entry.

use crate::{Durability, StoreError, open_wal};
use rusqlite::{Connection, OpenFlags, OptionalExtension, params};
use std::path::{Path, PathBuf};

/// A saved state of whatever the record's reader builds from it (the server: its fused map),
/// as it stood after entry `seq`. The store keeps the bytes and never reads them.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Last record entry the state reflects: a restart replays only the entries after it.
    pub seq: i64,
    /// Receive time of the record's entry `seq` ([`crate::Store::recv_ns_at`]): a reader uses
    /// the snapshot only when the record it opens has that very entry, so snapshots left
    /// beside a record that was replaced (a new mission file at the same path) are never
    /// taken for its map.
    pub record_ns: i64,
    /// Latest instant of any entry up to `seq` (receive time, tick time, crew-action stamp):
    /// the state is the map "as it stood at t" for every `t >= until_ns` up to the next entry.
    pub until_ns: i64,
    /// Format version of `bytes`, decided by the writer (a reader skips versions it does not
    /// know).
    pub format: i64,
    /// When it was written, ns since the Unix epoch.
    pub created_ns: i64,
    /// The encoded state.
    pub bytes: Vec<u8>,
}

/// A snapshot's place and size, without its bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SnapshotInfo {
    /// See [`Snapshot::seq`].
    pub seq: i64,
    /// See [`Snapshot::record_ns`].
    pub record_ns: i64,
    /// See [`Snapshot::until_ns`].
    pub until_ns: i64,
    /// See [`Snapshot::format`].
    pub format: i64,
    /// See [`Snapshot::created_ns`].
    pub created_ns: i64,
    /// Bytes of the encoded state.
    pub len: usize,
}

/// Which snapshots (by `seq`, ascending) to delete so at most `keep` remain: never the newest
/// (a restart starts from it), and each time the one whose removal leaves the smallest gap
/// between its neighbours (the first gap from 0), so the survivors stay spread over the whole
/// record and a timeline query anywhere replays at most about `record / keep` entries.
pub fn thin(seqs: &[i64], keep: usize) -> Vec<i64> {
    let mut left: Vec<i64> = seqs.to_vec();
    left.sort_unstable();
    left.dedup();
    let mut gone = Vec::new();
    let keep = keep.max(1);
    while left.len() > keep {
        // Candidates exclude the newest; ties go to the older one.
        let mut best = 0;
        let mut best_gap = i64::MAX;
        for i in 0..left.len() - 1 {
            let before = if i == 0 { 0 } else { left[i - 1] };
            let gap = left[i + 1] - before;
            if gap < best_gap {
                best_gap = gap;
                best = i;
            }
        }
        gone.push(left.remove(best));
    }
    gone
}

/// The snapshots of one record: the SQLite file [`SnapshotStore::path_for`] names.
pub struct SnapshotStore {
    conn: Connection,
    path: PathBuf,
}

const SCHEMA: &str = "CREATE TABLE IF NOT EXISTS snapshot (
     seq        INTEGER PRIMARY KEY,
     record_ns  INTEGER NOT NULL,
     until_ns   INTEGER NOT NULL,
     format     INTEGER NOT NULL,
     created_ns INTEGER NOT NULL,
     bytes      BLOB    NOT NULL
 );";

impl SnapshotStore {
    /// The snapshot file of the record at `record`: its name with `.snapshots` appended
    /// (`var/mission.db` → `var/mission.db.snapshots`), so whatever moves or deletes
    /// `mission.db*` takes it along.
    pub fn path_for(record: &Path) -> PathBuf {
        let mut name = record.as_os_str().to_owned();
        name.push(".snapshots");
        PathBuf::from(name)
    }

    /// Opens (creating if needed) the snapshot file of the record at `record`, for writing.
    pub fn open(record: impl AsRef<Path>, durability: Durability) -> Result<Self, StoreError> {
        let path = Self::path_for(record.as_ref());
        let conn = open_wal(&path, durability)?;
        conn.execute_batch(SCHEMA)
            .map_err(|source| StoreError::Sqlite {
                op: "create snapshot table",
                path: path.clone(),
                source,
            })?;
        Ok(SnapshotStore { conn, path })
    }

    /// Opens the snapshot file of the record at `record` for reading, or `None` when there is
    /// none (a record written without snapshots, or whose snapshot file was deleted): a reader
    /// (an export, a timeline query) never creates one.
    pub fn open_existing(record: impl AsRef<Path>) -> Result<Option<Self>, StoreError> {
        let path = Self::path_for(record.as_ref());
        if !path.exists() {
            return Ok(None);
        }
        let err = |op: &'static str, path: &Path| {
            let path = path.to_path_buf();
            move |source| StoreError::Sqlite { op, path, source }
        };
        let conn = Connection::open_with_flags(
            &path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(err("open", &path))?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(err("busy_timeout", &path))?;
        // A file an older build of this store made differently is read as empty, not trusted.
        let has_table: bool = conn
            .query_row(
                "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = 'snapshot'",
                [],
                |r| r.get::<_, i64>(0),
            )
            .map(|n| n > 0)
            .map_err(err("read schema", &path))?;
        if !has_table {
            return Ok(None);
        }
        Ok(Some(SnapshotStore { conn, path }))
    }

    /// The file this store reads and writes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, op: &'static str) -> impl Fn(rusqlite::Error) -> StoreError + use<> {
        crate::sql_err(op, &self.path)
    }

    /// Stores a snapshot (replacing one at the same `seq`) and thins the file to at most
    /// `keep` snapshots (see [`thin`]), in one transaction.
    pub fn put(&mut self, snap: &Snapshot, keep: usize) -> Result<(), StoreError> {
        let path = self.path.clone();
        let e = move |op: &'static str| {
            let path = path.clone();
            move |source| StoreError::Sqlite { op, path, source }
        };
        let tx = self.conn.transaction().map_err(e("begin snapshot"))?;
        tx.execute(
            "INSERT OR REPLACE INTO snapshot(seq, record_ns, until_ns, format, created_ns, bytes)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![
                snap.seq,
                snap.record_ns,
                snap.until_ns,
                snap.format,
                snap.created_ns,
                snap.bytes
            ],
        )
        .map_err(e("insert snapshot"))?;
        let seqs: Vec<i64> = {
            let mut stmt = tx
                .prepare("SELECT seq FROM snapshot ORDER BY seq")
                .map_err(e("prepare snapshot list"))?;
            stmt.query_map([], |r| r.get(0))
                .map_err(e("list snapshots"))?
                .collect::<Result<_, _>>()
                .map_err(e("list snapshots"))?
        };
        for gone in thin(&seqs, keep) {
            tx.execute("DELETE FROM snapshot WHERE seq = ?1", [gone])
                .map_err(e("delete snapshot"))?;
        }
        tx.commit().map_err(e("commit snapshot"))
    }

    /// The snapshots held, newest first (without their bytes).
    pub fn list(&self) -> Result<Vec<SnapshotInfo>, StoreError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT seq, record_ns, until_ns, format, created_ns, length(bytes) FROM snapshot
                 ORDER BY seq DESC",
            )
            .map_err(self.err("prepare snapshot list"))?;
        stmt.query_map([], |r| {
            Ok(SnapshotInfo {
                seq: r.get(0)?,
                record_ns: r.get(1)?,
                until_ns: r.get(2)?,
                format: r.get(3)?,
                created_ns: r.get(4)?,
                len: r.get::<_, i64>(5)?.try_into().unwrap_or(0),
            })
        })
        .map_err(self.err("list snapshots"))?
        .collect::<Result<_, _>>()
        .map_err(self.err("list snapshots"))
    }

    /// The snapshot taken at `seq`, if held.
    pub fn get(&self, seq: i64) -> Result<Option<Snapshot>, StoreError> {
        self.conn
            .query_row(
                "SELECT seq, record_ns, until_ns, format, created_ns, bytes FROM snapshot
                 WHERE seq = ?1",
                [seq],
                |r| {
                    Ok(Snapshot {
                        seq: r.get(0)?,
                        record_ns: r.get(1)?,
                        until_ns: r.get(2)?,
                        format: r.get(3)?,
                        created_ns: r.get(4)?,
                        bytes: r.get(5)?,
                    })
                },
            )
            .optional()
            .map_err(self.err("read snapshot"))
    }
}

#![allow(clippy::unwrap_used)]
//! Snapshots beside the record, in their own file: stored, listed, thinned, reopened, and never
//! in the way of the record's writer.

use sarmap_store::{Durability, Entry, Snapshot, SnapshotStore, Store, thin};

fn snap(seq: i64, bytes: &[u8]) -> Snapshot {
    Snapshot {
        seq,
        record_ns: seq,
        until_ns: 10 * seq,
        format: 1,
        created_ns: 7,
        bytes: bytes.to_vec(),
    }
}

#[test]
fn snapshots_survive_reopen_and_the_replay_resumes_after_one() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    {
        let mut s = Store::open(&path, Durability::Normal).unwrap();
        let ticks: Vec<Entry> = (1..=20).map(|i| Entry::Tick { now_ns: i }).collect();
        s.append(&ticks).unwrap();
        let mut snaps = SnapshotStore::open(&path, Durability::Normal).unwrap();
        snaps.put(&snap(5, b"five"), 4).unwrap();
        snaps.put(&snap(12, b"twelve"), 4).unwrap();
        // The same position again replaces, never duplicates.
        snaps.put(&snap(12, b"twelve again"), 4).unwrap();
    }
    assert!(dir.path().join("m.db.snapshots").is_file());
    let s = Store::open(&path, Durability::Normal).unwrap();
    let snaps = SnapshotStore::open_existing(&path).unwrap().unwrap();
    let list = snaps.list().unwrap();
    assert_eq!(list.iter().map(|i| i.seq).collect::<Vec<_>>(), vec![12, 5]);
    assert_eq!(list[0].len, b"twelve again".len());
    assert_eq!(list[0].until_ns, 120);
    assert_eq!(list[0].record_ns, 12);
    assert_eq!(snaps.get(12).unwrap().unwrap().bytes, b"twelve again");
    assert_eq!(snaps.get(6).unwrap(), None);
    // What ties a snapshot to its record: the entry's receive time (a tick's is its time).
    assert_eq!(s.recv_ns_at(12).unwrap(), Some(12));
    assert_eq!(s.recv_ns_at(21).unwrap(), None);
    let mut after = Vec::new();
    let n = s.replay_after(12, |r| after.push(r.seq)).unwrap();
    assert_eq!(n, 8);
    assert_eq!(after, (13..=20).collect::<Vec<_>>());
    // The record itself is untouched by its snapshots.
    assert_eq!(s.stats().unwrap().ticks, 20);
}

#[test]
fn a_record_without_a_snapshot_file_reads_as_none_and_a_reader_creates_none() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.db");
    {
        let mut s = Store::open(&path, Durability::Normal).unwrap();
        s.append(&[Entry::Tick { now_ns: 1 }]).unwrap();
    }
    assert!(SnapshotStore::open_existing(&path).unwrap().is_none());
    assert!(
        !SnapshotStore::path_for(&path).exists(),
        "a reader made a file"
    );
    // Something that is not a snapshot file (another tool's database) is not trusted either.
    rusqlite::Connection::open(SnapshotStore::path_for(&path))
        .unwrap()
        .execute_batch("CREATE TABLE other (x)")
        .unwrap();
    assert!(SnapshotStore::open_existing(&path).unwrap().is_none());
    let mut w = SnapshotStore::open(&path, Durability::Normal).unwrap();
    w.put(&snap(1, b"x"), 2).unwrap();
    assert_eq!(w.list().unwrap().len(), 1);
    let s = Store::open(&path, Durability::Normal).unwrap();
    assert_eq!(s.stats().unwrap().ticks, 1);
}

#[test]
fn a_snapshot_being_written_never_holds_up_a_record_commit() {
    // The record's writer and the snapshot writer on two threads, as in the server: while a
    // snapshot transaction is open (it holds its file's write lock), the record still commits.
    // In one shared database file this commit waited for the snapshot (SQLite's one writer).
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    let mut record = Store::open(&path, Durability::Normal).unwrap();
    record.append(&[Entry::Tick { now_ns: 1 }]).unwrap();
    SnapshotStore::open(&path, Durability::Normal).unwrap();
    let hold = rusqlite::Connection::open(SnapshotStore::path_for(&path)).unwrap();
    hold.execute_batch(
        "BEGIN IMMEDIATE; INSERT INTO snapshot VALUES (1, 1, 1, 1, 1, zeroblob(4000000));",
    )
    .unwrap();
    // With the lock held, a commit to the record goes through (the store's busy timeout is
    // 5 s: a shared lock would have failed this append with "database is locked" or waited).
    let t = std::thread::spawn(move || record.append(&[Entry::Tick { now_ns: 2 }]).map(|_| record));
    let record = t.join().unwrap().unwrap();
    assert_eq!(record.stats().unwrap().ticks, 2);
    hold.execute_batch("COMMIT").unwrap();
    let snaps = SnapshotStore::open_existing(&path).unwrap().unwrap();
    assert_eq!(snaps.list().unwrap()[0].len, 4_000_000);
}

#[test]
fn the_file_is_thinned_to_the_limit_and_keeps_the_newest() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = SnapshotStore::open(dir.path().join("m.db"), Durability::Normal).unwrap();
    for k in 1..=50 {
        s.put(&snap(k * 100, b"s"), 6).unwrap();
        let list = s.list().unwrap();
        assert!(list.len() <= 6, "{} snapshots after {k}", list.len());
        assert_eq!(list[0].seq, k * 100, "the newest is kept");
    }
}

#[test]
fn thinning_keeps_the_survivors_spread_over_the_whole_record() {
    for keep in [2usize, 5, 8, 32] {
        let mut held = Vec::new();
        for k in 1..=2000i64 {
            held.push(k * 10);
            let gone = thin(&held, keep);
            held.retain(|s| !gone.contains(s));
            assert!(held.len() <= keep);
            assert_eq!(*held.last().unwrap(), k * 10);
            if k as usize >= keep {
                // No stretch of the record is further from a snapshot than twice the even
                // spacing: a timeline query anywhere replays a bounded share of the record.
                let mut prev = 0;
                for s in &held {
                    assert!(
                        (s - prev) as f64 <= 2.0 * (k * 10) as f64 / keep as f64,
                        "keep {keep} after {k}: gap {prev}..{s} in {held:?}"
                    );
                    prev = *s;
                }
            }
        }
    }
    assert_eq!(thin(&[3, 1, 2], 5), Vec::<i64>::new());
    assert_eq!(thin(&[1, 2, 3], 0), vec![1, 2], "at least the newest stays");
}

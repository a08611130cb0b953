#![allow(clippy::unwrap_used)]
//! Snapshots beside the record on a real database file: stored, listed, thinned, reopened.

use sarmap_store::{Durability, Entry, Snapshot, Store, thin};

fn snap(seq: i64, bytes: &[u8]) -> Snapshot {
    Snapshot {
        seq,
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
        s.put_snapshot(&snap(5, b"five"), 4).unwrap();
        s.put_snapshot(&snap(12, b"twelve"), 4).unwrap();
        // The same position again replaces, never duplicates.
        s.put_snapshot(&snap(12, b"twelve again"), 4).unwrap();
    }
    let s = Store::open(&path, Durability::Normal).unwrap();
    let list = s.snapshots().unwrap();
    assert_eq!(list.iter().map(|i| i.seq).collect::<Vec<_>>(), vec![12, 5]);
    assert_eq!(list[0].len, b"twelve again".len());
    assert_eq!(list[0].until_ns, 120);
    assert_eq!(s.snapshot(12).unwrap().unwrap().bytes, b"twelve again");
    assert_eq!(s.snapshot(6).unwrap(), None);
    let mut after = Vec::new();
    let n = s.replay_after(12, |r| after.push(r.seq)).unwrap();
    assert_eq!(n, 8);
    assert_eq!(after, (13..=20).collect::<Vec<_>>());
    // The record itself is untouched by the snapshot table.
    assert_eq!(s.stats().unwrap().ticks, 20);
}

#[test]
fn a_database_without_the_snapshot_table_gets_one_and_keeps_its_record() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.db");
    {
        let mut s = Store::open(&path, Durability::Normal).unwrap();
        s.append(&[Entry::Tick { now_ns: 1 }]).unwrap();
    }
    // As an earlier build left it.
    rusqlite::Connection::open(&path)
        .unwrap()
        .execute_batch("DROP TABLE snapshot")
        .unwrap();
    let mut s = Store::open(&path, Durability::Normal).unwrap();
    assert!(s.snapshots().unwrap().is_empty());
    s.put_snapshot(&snap(1, b"x"), 2).unwrap();
    assert_eq!(s.snapshots().unwrap().len(), 1);
    assert_eq!(s.stats().unwrap().ticks, 1);
}

#[test]
fn the_table_is_thinned_to_the_limit_and_keeps_the_newest() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Store::open(dir.path().join("m.db"), Durability::Normal).unwrap();
    for k in 1..=50 {
        s.put_snapshot(&snap(k * 100, b"s"), 6).unwrap();
        let list = s.snapshots().unwrap();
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

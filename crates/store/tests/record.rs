#![allow(clippy::unwrap_used)]
//! The mission record on a real database file: write, reopen, read back, refuse bad rows.

use proptest::prelude::*;
use sarmap_protocol::Encoding;
use sarmap_store::{Durability, Entry, Observation, SCHEMA_VERSION, Store, StoreError};

fn obs(i: i64, payload: Vec<u8>, encoding: Option<Encoding>) -> Entry {
    Entry::Observation(Observation {
        key: format!("sarmap/@v1/m1/r{}/pose", i % 3),
        payload,
        encoding,
        recv_ns: 1_000 + i,
        stamp_ns: 900 + i,
        robot: format!("r{}", i % 3),
        kind: "pose".into(),
    })
}

#[test]
fn write_reopen_read_back_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/mission.db");
    let mut written = Vec::new();
    {
        let mut s = Store::open(&path, Durability::Normal).unwrap();
        s.ensure_mission("m1").unwrap();
        for batch in 0..5 {
            let mut entries = Vec::new();
            for i in 0..7 {
                let n = batch * 7 + i;
                entries.push(obs(n, vec![n as u8, 0, 255, 7], Some(Encoding::Cbor)));
            }
            entries.push(Entry::CrewAction {
                recv_ns: 5_000 + batch,
                json: format!(r#"{{"victim":{batch},"action":"confirm"}}"#),
            });
            entries.push(Entry::Tick {
                now_ns: 6_000 + batch,
            });
            let seqs = s.append(&entries).unwrap();
            assert_eq!(seqs.len(), entries.len());
            assert!(seqs.windows(2).all(|w| w[1] > w[0]));
            written.extend(entries);
        }
    }
    let s = Store::open(&path, Durability::Full).unwrap();
    let mut read = Vec::new();
    let mut last = 0;
    let n = s
        .replay(|r| {
            assert!(r.seq > last, "seq {} after {}", r.seq, last);
            last = r.seq;
            read.push(r.entry);
        })
        .unwrap();
    assert_eq!(n as usize, written.len());
    assert_eq!(read, written);
    let st = s.stats().unwrap();
    assert_eq!((st.observations, st.crew_actions, st.ticks), (35, 5, 5));
    assert_eq!(st.last_seq, last);
    assert_eq!(s.meta("mission").unwrap().as_deref(), Some("m1"));
    // Paging from the middle returns exactly the tail.
    let tail = s.read_after(last - 3, 100).unwrap();
    assert_eq!(tail.len(), 3);
}

#[test]
fn wal_mode_is_on() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    let mut s = Store::open(&path, Durability::Normal).unwrap();
    s.append(&[Entry::Tick { now_ns: 1 }]).unwrap();
    let c = rusqlite::Connection::open(&path).unwrap();
    let mode: String = c
        .query_row("PRAGMA journal_mode", [], |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "wal");
    assert!(dir.path().join("m.db-wal").exists());
}

#[test]
fn other_mission_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    Store::open(&path, Durability::Normal)
        .unwrap()
        .ensure_mission("alpha")
        .unwrap();
    let mut s = Store::open(&path, Durability::Normal).unwrap();
    let e = s.ensure_mission("bravo").unwrap_err();
    assert!(
        matches!(e, StoreError::WrongMission { ref found, .. } if found == "alpha"),
        "{e}"
    );
}

#[test]
fn newer_schema_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    drop(Store::open(&path, Durability::Normal).unwrap());
    let c = rusqlite::Connection::open(&path).unwrap();
    c.execute_batch(&format!("PRAGMA user_version = {}", SCHEMA_VERSION + 1))
        .unwrap();
    drop(c);
    let e = Store::open(&path, Durability::Normal).err().unwrap();
    assert!(
        matches!(e, StoreError::SchemaVersion { found, .. } if found == SCHEMA_VERSION + 1),
        "{e}"
    );
}

#[test]
fn not_a_database_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    std::fs::write(
        &path,
        b"this is not sqlite, just some text that is long enough...........",
    )
    .unwrap();
    assert!(Store::open(&path, Durability::Normal).is_err());
}

#[test]
fn corrupt_rows_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    let mut s = Store::open(&path, Durability::Normal).unwrap();
    s.append(&[obs(1, b"{}".to_vec(), Some(Encoding::Json))])
        .unwrap();
    let c = rusqlite::Connection::open(&path).unwrap();
    let cases = [
        "INSERT INTO record(entry, recv_ns) VALUES ('teleport', 1)",
        "INSERT INTO record(entry, recv_ns, key) VALUES ('observation', 1, 'k')",
        "INSERT INTO record(entry, recv_ns, key, encoding, payload, stamp_ns, robot, kind) VALUES ('observation', 1, 'k', 'xml', x'00', 1, 'r', 'pose')",
        "INSERT INTO record(entry, recv_ns, json) VALUES ('crew_action', 1, '{not json')",
        "INSERT INTO record(entry, recv_ns) VALUES ('crew_action', 1)",
    ];
    for sql in cases {
        c.execute_batch("DELETE FROM record WHERE seq > 1").unwrap();
        c.execute_batch(sql).unwrap();
        let mut seen = 0;
        let e = s.replay(|_| seen += 1).unwrap_err();
        assert!(matches!(e, StoreError::Corrupt { .. }), "{sql}: {e}");
        assert_eq!(
            seen, 1,
            "{sql}: the good row before the bad one is still handed over"
        );
    }
}

#[test]
fn crew_action_must_be_json() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Store::open(dir.path().join("m.db"), Durability::Normal).unwrap();
    let e = s
        .append(&[
            Entry::Tick { now_ns: 1 },
            Entry::CrewAction {
                recv_ns: 2,
                json: "nope".into(),
            },
        ])
        .unwrap_err();
    assert!(
        matches!(e, StoreError::InvalidEntry { index: 1, .. }),
        "{e}"
    );
    assert_eq!(
        s.stats().unwrap().ticks,
        0,
        "a refused batch commits nothing"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn payload_bytes_round_trip(payloads in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 1..20)) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.db");
        let entries: Vec<Entry> = payloads.iter().enumerate().map(|(i, p)| obs(i as i64, p.clone(), None)).collect();
        Store::open(&path, Durability::Normal).unwrap().append(&entries).unwrap();
        let s = Store::open(&path, Durability::Normal).unwrap();
        let back: Vec<Entry> = s.read_after(0, 1000).unwrap().into_iter().map(|r| r.entry).collect();
        prop_assert_eq!(back, entries);
    }
}

#[test]
fn background_checkpoints_move_the_wal_into_the_database_and_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    let mut s = Store::open(&path, Durability::Normal).unwrap();
    s.checkpoint_in_background(std::time::Duration::from_millis(5))
        .unwrap();
    let payload = vec![7u8; 2048];
    let mut n = 0i64;
    for _ in 0..100 {
        let batch: Vec<Entry> = (0..50)
            .map(|_| {
                n += 1;
                obs(n, payload.clone(), Some(Encoding::Cbor))
            })
            .collect();
        s.append(&batch).unwrap();
    }
    // ~10 MB went through the WAL. The writer's own automatic checkpoint is off, so only the
    // background thread can have copied it into the main file.
    let main_len = || std::fs::metadata(&path).unwrap().len();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while main_len() < 8_000_000 && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(
        main_len() >= 8_000_000,
        "checkpointed into the database file: {} bytes",
        main_len()
    );
    drop(s);
    let s = Store::open(&path, Durability::Normal).unwrap();
    let mut count = 0i64;
    s.replay(|r| {
        count += 1;
        match r.entry {
            Entry::Observation(o) => assert_eq!(o.recv_ns, 1_000 + count),
            other => panic!("unexpected {other:?}"),
        }
    })
    .unwrap();
    assert_eq!(count, n);
}

#[test]
fn with_background_checkpoints_commits_never_checkpoint_themselves() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.db");
    let mut s = Store::open(&path, Durability::Normal).unwrap();
    // A checkpointer that never gets to run during the test.
    s.checkpoint_in_background(std::time::Duration::from_secs(3600))
        .unwrap();
    let payload = vec![7u8; 2048];
    for b in 0..100i64 {
        let batch: Vec<Entry> = (0..50)
            .map(|i| obs(b * 50 + i, payload.clone(), None))
            .collect();
        s.append(&batch).unwrap();
    }
    // SQLite's own automatic checkpoint (every 1000 pages, inside a commit) would have copied
    // most of these 10 MB into the main file by now.
    let main = std::fs::metadata(&path).unwrap().len();
    let wal = std::fs::metadata(dir.path().join("m.db-wal"))
        .unwrap()
        .len();
    assert!(main < 1_000_000, "main file {main} bytes");
    assert!(wal > 8_000_000, "WAL {wal} bytes");
}

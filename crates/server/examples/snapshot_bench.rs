//! Snapshot benchmark: builds a mission record of at least N entries (default 10^6) through the
//! store API from the `disaster-site` simulation looped in time, then times
//!
//! - restart to HTTP-ready (`GET /healthz` answered) without snapshots (full replay), the first
//!   start with snapshots on that record (full replay, writing snapshots on its way), and a
//!   restart from the newest snapshot;
//! - `GET /api/v1/timeline?at=` rebuilds at several instants, from the nearest snapshot and from
//!   the whole record;
//! - a snapshot's size, the copy the sequencer makes (ingest waits for this only) and its
//!   encoding.
//!
//! `cargo run --release -p sarmap-server --example snapshot_bench -- [entries] [dir]`
//! (the record is kept in `dir`, default a temporary folder, and reused when it is long enough).

#![allow(clippy::unwrap_used)]

use sarmap_protocol::{Encoding, KeyExpr, encode_message};
use sarmap_server::{RobotConfig, RobotKind, Server, ServerConfig, pipeline, rebuild_with};
use sarmap_store::{Durability, Entry, Observation, SnapshotStore, Store};
use std::time::{Duration, Instant};

fn config(db: &std::path::Path, robots: Vec<RobotConfig>) -> ServerConfig {
    let mut cfg = ServerConfig {
        mission: "bench".into(),
        ..ServerConfig::default()
    };
    cfg.robots = robots;
    cfg.zenoh = sarmap_bus::BusConfig::loopback(sarmap_bus::free_loopback_port().unwrap(), &[]);
    cfg.http.bind = "127.0.0.1:0".into();
    cfg.store.path = db.to_path_buf();
    cfg
}

/// Appends the looped simulation until the record holds `want` entries; one tick per 100 ms
/// of mission time after that window's observations, as the live sequencer records them.
fn build_record(cfg: &ServerConfig, sc: &sarmap_sim::Scenario, want: u64) -> u64 {
    let mut store = Store::open(&cfg.store.path, Durability::Normal).unwrap();
    store.ensure_mission(&cfg.mission).unwrap();
    let have = store.stats().unwrap().last_seq as u64;
    if have >= want {
        return have;
    }
    assert_eq!(
        have, 0,
        "a shorter record is in the way: remove {:?}",
        cfg.store.path
    );
    let run = sc.generate(5).unwrap();
    let span = run.end_ns - run.start_ns + 1_000_000_000;
    let t0 = Instant::now();
    let mut n = 0u64;
    let mut rep = 0i64;
    while n < want {
        let r = run.shifted(rep * span, rep as u64 * 1_000_000);
        rep += 1;
        let mut batch = Vec::with_capacity(4096);
        let mut window_end = r.start_ns + 100_000_000;
        for (t, m) in &r.messages {
            while *t > window_end {
                batch.push(Entry::Tick { now_ns: window_end });
                window_end += 100_000_000;
            }
            batch.push(Entry::Observation(Observation {
                key: KeyExpr::for_message(&cfg.mission, m).unwrap().to_string(),
                payload: encode_message(m, Encoding::Cbor).unwrap(),
                encoding: Some(Encoding::Cbor),
                recv_ns: *t + 5_000_000,
                stamp_ns: m.stamp_ns(),
                robot: m.robot().to_string(),
                kind: m.kind().to_string(),
            }));
            if batch.len() >= 4096 {
                n += batch.len() as u64;
                store.append(&batch).unwrap();
                batch.clear();
            }
        }
        batch.push(Entry::Tick {
            now_ns: r.end_ns + 500_000_000,
        });
        n += batch.len() as u64;
        store.append(&batch).unwrap();
    }
    println!(
        "record: {n} entries ({rep} loops of {:.0} s of {}) written in {:.1} s",
        span as f64 * 1e-9,
        sc.name,
        t0.elapsed().as_secs_f64()
    );
    n
}

/// Starts a server on the record and returns (seconds to HTTP-ready, entries replayed).
async fn restart(cfg: &ServerConfig) -> (f64, u64) {
    let t0 = Instant::now();
    let server = Server::start(cfg.clone()).await.unwrap();
    let mut s = tokio::net::TcpStream::connect(server.http_addr)
        .await
        .unwrap();
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    assert!(
        buf.starts_with(b"HTTP/1.1 200"),
        "{}",
        String::from_utf8_lossy(&buf)
    );
    let ready = t0.elapsed().as_secs_f64();
    let replayed = server.shared.replayed;
    server.shutdown().await;
    (ready, replayed)
}

/// Snapshots held beside the record at `db`.
fn held(db: &std::path::Path) -> usize {
    SnapshotStore::open_existing(db)
        .unwrap()
        .map_or(0, |s| s.list().unwrap().len())
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let want: u64 = args
        .get(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1_000_000);
    let tmp = tempfile::tempdir().unwrap();
    let dir = args
        .get(2)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| tmp.path().to_path_buf());
    let db = dir.join("bench.db");
    let mut sc = sarmap_sim::Scenario::builtin("disaster-site").unwrap();
    sc.mission = "bench".into();
    let robots = sc
        .robots
        .iter()
        .map(|r| RobotConfig {
            id: r.id.clone(),
            kind: if r.hover.is_some() {
                RobotKind::Drone
            } else {
                RobotKind::Ground
            },
            cameras: vec![],
            noise: None,
        })
        .collect();
    let mut cfg = config(&db, robots);
    let n = build_record(&cfg, &sc, want);
    let bytes = std::fs::metadata(&db).map(|m| m.len()).unwrap_or(0);
    println!(
        "record file: {:.0} MiB, {n} entries",
        bytes as f64 / (1024.0 * 1024.0)
    );
    {
        // Snapshots from an earlier run of this benchmark would make the first start fast.
        assert!(
            held(&db) == 0 || args.get(2).is_some(),
            "fresh record expected"
        );
    }

    // (a) Restart to HTTP-ready.
    let mut off = cfg.clone();
    off.store.snapshot_every_entries = 0;
    off.store.snapshot_every_s = 0;
    let had = held(&db);
    if had == 0 {
        let (s, r) = restart(&off).await;
        println!(
            "restart without snapshots (full replay): {s:.2} s to HTTP-ready, {r} entries replayed"
        );
        let (s, r) = restart(&cfg).await;
        println!(
            "first start with snapshots on (full replay, writing one per {} entries): {s:.2} s, {r} entries replayed",
            cfg.store.snapshot_every_entries
        );
    }
    for _ in 0..2 {
        cfg.zenoh = sarmap_bus::BusConfig::loopback(sarmap_bus::free_loopback_port().unwrap(), &[]);
        let (s, r) = restart(&cfg).await;
        println!("restart from the newest snapshot: {s:.2} s to HTTP-ready, {r} entries replayed");
    }

    // Snapshot size and cost.
    let store = Store::open(&db, Durability::Normal).unwrap();
    let snaps = SnapshotStore::open_existing(&db)
        .unwrap()
        .map(|s| s.list().unwrap())
        .unwrap_or_default();
    println!(
        "snapshots held: {} (sizes {} .. {} bytes)",
        snaps.len(),
        snaps.iter().map(|s| s.len).min().unwrap_or(0),
        snaps.iter().map(|s| s.len).max().unwrap_or(0)
    );
    let metrics = sarmap_server::Metrics::default();
    let (f, _) = rebuild_with(&cfg, None, &metrics).unwrap();
    let t0 = Instant::now();
    let state = f.state();
    let copy = t0.elapsed();
    let t0 = Instant::now();
    let mut enc = Vec::new();
    ciborium::into_writer(&state, &mut enc).unwrap();
    let encode = t0.elapsed();
    let t0 = Instant::now();
    let back: sarmap_fusion::FusionState = ciborium::from_reader(&enc[..]).unwrap();
    let decode = t0.elapsed();
    let t0 = Instant::now();
    let _ = sarmap_fusion::Fusion::restore(sarmap_server::fusion_config(&cfg), back).unwrap();
    let restore = t0.elapsed();
    println!(
        "snapshot of the final map: {} victims, {} bytes; copy {:.1} ms, encode {:.1} ms, decode {:.1} ms, restore {:.1} ms",
        f.victims().len(),
        enc.len(),
        ms(copy),
        ms(encode),
        ms(decode),
        ms(restore)
    );

    // (b) Timeline queries.
    let time = |r: &sarmap_store::Record| match &r.entry {
        Entry::Observation(o) => o.recv_ns,
        Entry::Tick { now_ns } => *now_ns,
        Entry::CrewAction { recv_ns, .. } => *recv_ns,
    };
    let start = time(&store.read_after(0, 1).unwrap()[0]);
    // The benchmark's own restarts appended ticks stamped now: the mission ends before them.
    let end = time(&store.read_after(n as i64 - 1, 1).unwrap()[0]);
    for frac in [0.1, 0.5, 0.9, 1.0] {
        let at = start + ((end - start) as f64 * frac) as i64;
        let t0 = Instant::now();
        let (fs, how) = rebuild_with(&cfg, Some(at), &metrics).unwrap();
        let with = t0.elapsed();
        let t0 = Instant::now();
        let mut full = pipeline(&cfg).unwrap();
        let replayed =
            sarmap_server::replay_record(&store, &mut full, Some(at), |_, _| {}).unwrap();
        let without = t0.elapsed();
        assert_eq!(fs.victims(), full.victims(), "timeline at {frac}");
        println!(
            "timeline at {:>3.0}% of the record: {:.2} s from snapshot {:?} ({} entries replayed); {:.2} s from the start ({} entries read)",
            frac * 100.0,
            with.as_secs_f64(),
            how.from_snapshot,
            how.replayed,
            without.as_secs_f64(),
            replayed
        );
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

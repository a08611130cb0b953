//! Snapshots of the fused map on a real record: a restart from one serves the map of the full
//! replay; the timeline from one equals the timeline from the whole record; snapshots that
//! cannot be used are passed over, counted, and never change the map.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use sarmap_server::{SNAPSHOT_FORMAT, ServerConfig, pipeline, rebuild_with, replay_record};
use sarmap_store::{Snapshot, SnapshotStore, Store};

/// The snapshot file beside `cfg`'s record (the server wrote it).
fn snapshots_of(cfg: &ServerConfig) -> SnapshotStore {
    SnapshotStore::open_existing(&cfg.store.path)
        .unwrap()
        .expect("the server wrote a snapshot file")
}

/// The map of `cfg`'s whole record replayed from its first entry, snapshots ignored:
/// (victims, robots) as JSON.
fn full_replay(cfg: &ServerConfig, at: Option<i64>) -> (serde_json::Value, serde_json::Value) {
    let store = Store::open(&cfg.store.path, cfg.store.durability).unwrap();
    let mut f = pipeline(cfg).unwrap();
    replay_record(&store, &mut f, at, |_, _| {}).unwrap();
    (
        serde_json::to_value(f.victims()).unwrap(),
        serde_json::to_value(f.robots()).unwrap(),
    )
}

/// Robot states as the server serves them, less what only the live process counts (decoder
/// refusals) and `stamp_ns` of the list.
fn robots_core(v: &serde_json::Value) -> Vec<serde_json::Value> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            serde_json::json!({
                "robot": r["robot"], "position_enu": r["position_enu"],
                "orientation": r["orientation"], "last_seen_ns": r["last_seen_ns"],
                "accepted": r["accepted"], "cameras": r["cameras"],
                "dropped_by_reason": r["dropped_by_reason"],
            })
        })
        .collect()
}

fn accepted_lines(metrics: &str) -> Vec<String> {
    metrics
        .lines()
        .filter(|l| l.starts_with("sarmap_messages_accepted_total{"))
        .map(str::to_owned)
        .collect()
}

/// Runs the CyberZoo mission with crew actions into a fresh record that takes a snapshot
/// every `every` entries; returns the config and the victims, robots and metrics served last.
async fn mission_with_snapshots(
    dir: &std::path::Path,
    every: u64,
) -> (ServerConfig, serde_json::Value, serde_json::Value, String) {
    let port = free_port();
    let mut cfg = config("snap", port, &dir.join("m.db"));
    cfg.store.snapshot_every_entries = every;
    cfg.store.snapshots_kept = 8;
    let server = start(cfg.clone()).await;
    let pubs = publisher_session(port, "snap").await;
    let run = cyberzoo_run("snap", 4.0, true);
    play(&pubs, "snap", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let addr = server.http_addr;
    let v = get_json(addr, "/api/v1/victims").await;
    let id = v["victims"][0]["id"].as_u64().unwrap();
    for body in [
        r#"{"action":"priority","priority":"urgent","author":"medic1"}"#,
        r#"{"action":"confirm","author":"medic1"}"#,
        r#"{"action":"note","text":"under the table","author":"medic1"}"#,
    ] {
        let (st, b) = http(
            addr,
            "POST",
            &format!("/api/v1/victims/{id}/actions"),
            Some(body),
        )
        .await;
        assert_eq!(st, 200, "{b}");
    }
    // A few ticks after the crew actions, so the newest snapshot may come after them.
    let t0 = tokio::time::Instant::now();
    loop {
        let (_, m) = http(addr, "GET", "/metrics", None).await;
        if metric(&m, "sarmap_snapshots_written_total ") >= 3.0 {
            break;
        }
        assert!(t0.elapsed() < WAIT, "no snapshots written:\n{m}");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    let victims = get_json(addr, "/api/v1/victims").await;
    let robots = get_json(addr, "/api/v1/robots").await;
    let (_, metrics) = http(addr, "GET", "/metrics", None).await;
    server.shutdown().await;
    drop(pubs);
    (cfg, victims, robots, metrics)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_from_a_snapshot_serves_the_map_of_the_full_replay() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, live_victims, live_robots, live_metrics) =
        mission_with_snapshots(dir.path(), 200).await;
    let (full_victims, full_robots) = full_replay(&cfg, None);
    assert!(
        full_victims.as_array().unwrap().len() >= 2,
        "{full_victims}"
    );
    // The crew's record is part of what the snapshot must carry.
    assert!(
        full_victims
            .as_array()
            .unwrap()
            .iter()
            .any(|v| v["status"] == "confirmed" && v["note"] == "under the table"),
        "{full_victims}"
    );
    assert_eq!(live_victims["victims"], full_victims);

    let store = Store::open(&cfg.store.path, cfg.store.durability).unwrap();
    let snaps = snapshots_of(&cfg).list().unwrap();
    let total = store.stats().unwrap();
    assert!(!snaps.is_empty() && snaps.len() <= 8, "{snaps:?}");
    assert!(snaps.iter().all(|s| s.format == SNAPSHOT_FORMAT));
    drop(store);

    let mut restart = cfg.clone();
    restart.zenoh = sarmap_bus::BusConfig::loopback(free_port(), &[]);
    let server = start(restart).await;
    let addr = server.http_addr;
    let (_, m) = http(addr, "GET", "/metrics", None).await;
    let from = metric(&m, "sarmap_restored_snapshot_seq ") as i64;
    assert_eq!(from, snaps[0].seq, "started from the newest snapshot");
    let mi = get_json(addr, "/api/v1/mission").await;
    let replayed = mi["replayed_entries"].as_i64().unwrap();
    assert_eq!(replayed, total.last_seq - from, "only the entries after it");
    let after = get_json(addr, "/api/v1/victims").await;
    assert_eq!(
        after["victims"], full_victims,
        "same victims, positions, crew states"
    );
    let robots = get_json(addr, "/api/v1/robots").await;
    assert_eq!(robots_core(&robots["robots"]), robots_core(&full_robots));
    assert_eq!(
        robots_core(&robots["robots"]),
        robots_core(&live_robots["robots"])
    );
    // Accepted counts cover the entries the snapshot stands for, as a full replay counts them.
    assert_eq!(accepted_lines(&m), accepted_lines(&live_metrics));
    assert!(!accepted_lines(&m).is_empty());

    // The timeline from the nearest snapshot equals the one from the whole record.
    let span = get_json(addr, "/api/v1/timeline").await;
    let t0 = span["start_ns"].as_i64().unwrap();
    let store = Store::open(&cfg.store.path, cfg.store.durability).unwrap();
    let snaps = snapshots_of(&cfg).list().unwrap();
    let mut used = 0;
    let metrics = sarmap_server::Metrics::default();
    let mut instants: Vec<i64> = snaps.iter().map(|s| s.until_ns).collect();
    instants.extend(snaps.iter().map(|s| s.until_ns + 150_000_000));
    // Only instants before the restart: the running server's own ticks come after them.
    instants.extend([t0 - 1, t0 + 1_000_000_000]);
    for at in instants {
        let (f, how) = rebuild_with(&cfg, Some(at), &metrics).unwrap();
        let now_last = store.stats().unwrap().last_seq;
        let (want, _) = full_replay(&cfg, Some(at));
        assert_eq!(serde_json::to_value(f.victims()).unwrap(), want, "at {at}");
        if let Some(seq) = how.from_snapshot {
            used += 1;
            let s = snaps.iter().find(|s| s.seq == seq).unwrap();
            assert!(s.until_ns <= at);
            assert!(
                how.replayed as i64 <= now_last - seq,
                "at {at}: {} entries replayed after snapshot {seq}",
                how.replayed
            );
        }
        let http_at = get_json(addr, &format!("/api/v1/timeline?at={at}")).await;
        assert_eq!(http_at["victims"]["victims"], want, "HTTP timeline at {at}");
    }
    assert!(
        used >= snaps.len(),
        "snapshots used by the timeline: {used}"
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unusable_snapshots_are_passed_over_counted_and_never_change_the_map() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, _, _, _) = mission_with_snapshots(dir.path(), 150).await;
    let (full_victims, _) = full_replay(&cfg, None);
    let store = Store::open(&cfg.store.path, cfg.store.durability).unwrap();
    let mut file = snapshots_of(&cfg);
    let snaps = file.list().unwrap();
    assert!(snaps.len() >= 3, "{snaps:?}");
    let last_seq = store.stats().unwrap().last_seq;
    let good = file.get(snaps[2].seq).unwrap().unwrap();
    assert_eq!(store.recv_ns_at(good.seq).unwrap(), Some(good.record_ns));
    // Newest: garbage bytes; next: a format this build does not read; one claiming to be
    // ahead of the record; one taken from another record (its entry at that position was
    // received at another time: a new mission file put where this one was).
    let mut bad = file.get(snaps[0].seq).unwrap().unwrap();
    bad.bytes.truncate(bad.bytes.len() / 2);
    file.put(&bad, 100).unwrap();
    let mut other = file.get(snaps[1].seq).unwrap().unwrap();
    other.format = SNAPSHOT_FORMAT + 1;
    file.put(&other, 100).unwrap();
    file.put(
        &Snapshot {
            seq: last_seq + 10,
            ..good.clone()
        },
        100,
    )
    .unwrap();
    file.put(
        &Snapshot {
            seq: good.seq + 1,
            record_ns: good.record_ns - 1,
            ..good.clone()
        },
        100,
    )
    .unwrap();
    drop((store, file));

    let mut restart = cfg.clone();
    restart.zenoh = sarmap_bus::BusConfig::loopback(free_port(), &[]);
    restart.store.snapshot_every_entries = 0;
    restart.store.snapshot_every_s = 0;
    let server = start(restart.clone()).await;
    let (_, m) = http(server.http_addr, "GET", "/metrics", None).await;
    for reason in ["undecodable", "format", "ahead_of_record", "other_record"] {
        assert_eq!(
            metric(
                &m,
                &format!("sarmap_snapshots_skipped_total{{reason=\"{reason}\"}} ")
            ),
            1.0,
            "{reason}:\n{m}"
        );
    }
    assert_eq!(
        metric(&m, "sarmap_restored_snapshot_seq ") as i64,
        good.seq,
        "fell back to the next usable one"
    );
    let after = get_json(server.http_addr, "/api/v1/victims").await;
    assert_eq!(after["victims"], full_victims);
    server.shutdown().await;
    let last_seq = Store::open(&cfg.store.path, cfg.store.durability)
        .unwrap()
        .stats()
        .unwrap()
        .last_seq;

    // Another fusion configuration builds another map: every snapshot is passed over and the
    // start replays the whole record under the new one.
    let mut changed = restart.clone();
    changed.zenoh = sarmap_bus::BusConfig::loopback(free_port(), &[]);
    changed.fusion.tracker.confirm_hits += 1;
    let (changed_victims, _) = full_replay(&changed, None);
    let server = start(changed).await;
    let (_, m) = http(server.http_addr, "GET", "/metrics", None).await;
    assert!(
        metric(
            &m,
            "sarmap_snapshots_skipped_total{reason=\"config_changed\"} "
        ) >= 1.0,
        "{m}"
    );
    assert_eq!(metric(&m, "sarmap_restored_snapshot_seq "), 0.0);
    let mi = get_json(server.http_addr, "/api/v1/mission").await;
    assert_eq!(mi["replayed_entries"].as_i64().unwrap(), last_seq);
    let after = get_json(server.http_addr, "/api/v1/victims").await;
    assert_eq!(after["victims"], changed_victims);
    server.shutdown().await;
}

/// A snapshot file that cannot be opened (here a directory stands where it belongs: unlike a
/// read-only mode, root cannot write through that) costs the station its snapshots, never a
/// record entry: the error is counted, the mission is recorded and fused whole.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_snapshot_file_that_cannot_be_opened_loses_no_record_entry() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut cfg = config("nosnap", port, &dir.path().join("m.db"));
    cfg.store.snapshot_every_entries = 100;
    std::fs::create_dir(SnapshotStore::path_for(&cfg.store.path)).unwrap();
    let server = start(cfg.clone()).await;
    let pubs = publisher_session(port, "nosnap").await;
    let run = cyberzoo_run("nosnap", 4.0, false);
    play(&pubs, "nosnap", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let addr = server.http_addr;
    let (_, m) = http(addr, "GET", "/metrics", None).await;
    assert!(metric(&m, "sarmap_snapshot_errors_total ") >= 1.0, "{m}");
    assert_eq!(metric(&m, "sarmap_snapshots_written_total "), 0.0, "{m}");
    let live = get_json(addr, "/api/v1/victims").await;
    server.shutdown().await;
    drop(pubs);
    let store = Store::open(&cfg.store.path, cfg.store.durability).unwrap();
    let recorded = store.stats().unwrap().observations;
    let accepted: f64 = accepted_lines(&m)
        .iter()
        .map(|l| l.rsplit(' ').next().unwrap().parse::<f64>().unwrap())
        .sum();
    assert!(accepted as usize * 10 >= run.messages.len() * 9, "{m}");
    assert_eq!(
        recorded, accepted as u64,
        "every accepted message is recorded"
    );
    let (full, _) = full_replay(&cfg, None);
    assert!(!full.as_array().unwrap().is_empty());
    assert_eq!(live["victims"], full);
}

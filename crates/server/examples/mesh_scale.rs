//! The mesh at scale, in code: measures here what one station sends and stores per victim,
//! decision and detection frame, and how long the mission-map merge takes, then extrapolates
//! traffic per backbone link, record growth per hour and catch-up time to a site of S stations
//! with R robots each (docs/deployment.md, "At scale", explains the formulas).
//!
//! `cargo run --release -p sarmap-server --example mesh_scale -- [stations] [robots per
//! station] [victims per station] [fps] [detections per frame] [heartbeat ms] [sync ms]
//! [decisions per hour per station] [backbone Mbit/s]` (defaults 10 100 50 15 5 1000 3000 120 10).

#![allow(clippy::unwrap_used)]

use sarmap_federation::{
    ActionLog, AssociationConfig, MeshAction, StationMap, TrackRef, mission_map, shareable,
};
use sarmap_fusion::{CrewAction, CrewActionKind};
use sarmap_protocol::{
    BBox, Detection, DetectionFrame, Encoding, GeoPoint, Keypoint, Message, SkeletonPoint, Victim,
    VictimStatus, encode_message,
};
use sarmap_store::{Durability, Entry, Observation, Store};
use std::time::Instant;

fn arg(i: usize, default: f64) -> f64 {
    std::env::args()
        .nth(i)
        .and_then(|a| a.parse().ok())
        .unwrap_or(default)
}

/// A person as a station shares it: WGS84, skeleton, three robots, a note.
fn victim(id: u64, x: f64, y: f64) -> Victim {
    Victim {
        id,
        status: VictimStatus::Confirmed,
        priority: None,
        class: "person".into(),
        position_enu: [x, y, 0.4],
        velocity_enu: [0.01, -0.02],
        covariance_xy: [0.04, 0.001, 0.001, 0.05],
        geodetic: Some(GeoPoint {
            lat_deg: 51.990_123_4,
            lon_deg: 4.375_678_9,
            alt_m: 43.4,
        }),
        first_seen_ns: 1_790_000_000_000_000_000,
        last_seen_ns: 1_790_000_100_000_000_000,
        seen_by: vec!["drone-n1".into(), "ugv-n1".into(), "ugv-n2".into()],
        observations: 1234,
        score: 0.87,
        posture: None,
        skeleton: Some(
            (0..17)
                .map(|k| {
                    Some(SkeletonPoint {
                        x: 400.0 + 3.0 * k as f64,
                        y: 200.0 + 9.0 * k as f64,
                        observed: k % 3 != 0,
                        confidence: 0.7,
                    })
                })
                .collect(),
        ),
        note: Some("conscious, leg trapped".into()),
        stations: Vec::new(),
    }
}

fn frame(robot: &str, n: u64, detections: usize) -> Message {
    let det = |j: usize| Detection {
        class: "person".into(),
        class_id: Some(0),
        score: 0.91,
        bbox: BBox {
            x_min: 100.0 + j as f64 * 50.0,
            y_min: 200.0,
            x_max: 140.0 + j as f64 * 50.0,
            y_max: 320.0,
        },
        obb: None,
        keypoints: Some(
            (0..17)
                .map(|k| Some(Keypoint(110.0 + k as f64, 210.0 + 6.0 * k as f64, 0.8)))
                .collect(),
        ),
    };
    Message::Detections(DetectionFrame {
        v: 1,
        robot: robot.into(),
        camera: "front".into(),
        stamp_ns: 1_790_000_000_000_000_000 + n as i64 * 66_666_667,
        frame: n,
        image_width: 1280,
        image_height: 720,
        detections: (0..detections).map(det).collect(),
    })
}

fn main() {
    let stations = arg(1, 10.0);
    let robots = arg(2, 100.0);
    let victims = arg(3, 50.0) as usize;
    let fps = arg(4, 15.0);
    let dets = arg(5, 5.0) as usize;
    let heartbeat_s = arg(6, 1000.0) / 1000.0;
    let sync_s = arg(7, 3000.0) / 1000.0;
    let decisions_h = arg(8, 120.0);
    let mbit = arg(9, 10.0);

    // What one station shares: its map, per victim.
    let map = |station: &str, number: u32, n: usize, dx: f64| StationMap {
        v: 1,
        mission: "site".into(),
        station: station.into(),
        number,
        sent_ns: 0,
        victims: (0..n)
            .map(|i| {
                shareable(&victim(
                    i as u64 + 1,
                    dx + (i % 10) as f64 * 7.0,
                    (i / 10) as f64 * 7.0,
                ))
            })
            .collect(),
    };
    let one = serde_json::to_vec(&map("north", 1, victims, 0.0))
        .unwrap()
        .len() as f64;
    let empty = serde_json::to_vec(&map("north", 1, 0, 0.0)).unwrap().len() as f64;
    let per_victim = (one - empty) / victims.max(1) as f64;
    let action = MeshAction {
        origin: "north".into(),
        seq: 1234,
        hlc: 1_790_000_000_000_000_000,
        targets: vec![
            TrackRef {
                station: "north".into(),
                track: 17,
            },
            TrackRef {
                station: "south".into(),
                track: 4,
            },
        ],
        action: CrewAction {
            victim: 1_000_000_017,
            stamp_ns: 1_790_000_000_000_000_000,
            author: "medic-north-2".into(),
            kind: CrewActionKind::Note("conscious, leg trapped, needs stretcher".into()),
        },
    };
    let decision = serde_json::to_vec(&action).unwrap().len() as f64;

    // What one station stores per detection frame (SQLite, as the server writes it).
    let dir = std::env::temp_dir().join(format!("sarmap-mesh-scale-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("record.db");
    let mut store = Store::open(&db, Durability::Normal).unwrap();
    store.ensure_mission("site").unwrap();
    let frames = 20_000u64;
    for chunk in 0..(frames / 500) {
        let entries: Vec<Entry> = (0..500)
            .map(|i| {
                let n = chunk * 500 + i;
                let msg = frame("ugv-n1", n, dets);
                Entry::Observation(Observation {
                    key: "sarmap/@v1/site/ugv-n1/detections/front".into(),
                    payload: encode_message(&msg, Encoding::Cbor).unwrap(),
                    encoding: Some(Encoding::Cbor),
                    recv_ns: msg.stamp_ns(),
                    stamp_ns: msg.stamp_ns(),
                    robot: "ugv-n1".into(),
                    kind: "detections".into(),
                })
            })
            .collect();
        store.append(&entries).unwrap();
    }
    drop(store);
    let size = |p: &std::path::Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    let bytes = size(&db) + size(&db.with_extension("db-wal"));
    let per_frame = bytes as f64 / frames as f64;
    let _ = std::fs::remove_dir_all(&dir);

    // The merge every station runs per push and per GET: all stations' victims, half of them
    // seen by two stations.
    let s = stations as usize;
    let maps: Vec<StationMap> = (0..s)
        .map(|k| {
            map(
                &format!("s{k}"),
                k as u32 + 1,
                victims,
                (k / 2) as f64 * 100.0 + 0.3 * (k % 2) as f64,
            )
        })
        .collect();
    let refs: Vec<&StationMap> = maps.iter().collect();
    let log = ActionLog::default();
    let t0 = Instant::now();
    let reps = 20;
    let mut n_out = 0;
    for _ in 0..reps {
        n_out = mission_map(&refs, &log, &AssociationConfig::default()).len();
    }
    let merge_ms = t0.elapsed().as_secs_f64() * 1e3 / reps as f64;

    // Extrapolation (docs/deployment.md, "At scale").
    let map_bytes = empty + per_victim * victims as f64;
    // Each station's map crosses each backbone link toward the stations beyond it once per
    // heartbeat (a sync reply carries it only to a station that lacks a recent copy); on a full
    // router mesh a link between two sectors carries the two stations' maps, one each way.
    let link_bps = map_bytes / heartbeat_s;
    // The worst link of a chain (a line of sectors): the middle link carries half the site's maps
    // each way.
    let chain_bps = link_bps * (stations / 2.0).floor().max(1.0);
    let station_in_bps = link_bps * (stations - 1.0);
    let decisions_bps = decision * decisions_h * stations / 3600.0;
    let record_h = per_frame * robots * fps * 3600.0;
    // A station back after 12 h lacks 12 h of the site's decisions and the others' maps; each
    // sync round brings at most SYNC_ACTIONS_MAX (2,000) decisions per reply (the server's
    // src/mesh.rs), one round per sync interval, the first at once.
    // Every other station answers with the same missing decisions (the asker takes each once,
    // but each crosses the link): the bytes are (S - 1) times the log's.
    let missing = decisions_h * stations * 12.0;
    let backlog = (decision * missing + map_bytes) * (stations - 1.0);
    let rounds = (missing / 2000.0).ceil().max(1.0);
    let catch_up = (rounds - 1.0) * sync_s + backlog * 8.0 / (mbit * 1e6);

    println!("measured here (one station)");
    println!(
        "  map per victim                 {per_victim:>10.0} B   (as shared: WGS84, note, 3 robots, no skeleton)"
    );
    println!("  decision                       {decision:>10.0} B");
    println!(
        "  stored detection frame         {per_frame:>10.0} B   ({dets} persons with keypoints, CBOR in SQLite)"
    );
    println!(
        "  merge of {s} maps × {victims} victims   {merge_ms:>8.2} ms  ({n_out} mission victims)"
    );
    println!(
        "extrapolated: {s} stations × {robots} robots, {victims} victims each, {fps} fps × {dets} persons"
    );
    println!(
        "  station's own map              {:>10.1} kB",
        map_bytes / 1e3
    );
    println!(
        "  backbone link, full mesh       {:>10.1} kbit/s each way (a map every {heartbeat_s} s per station)",
        link_bps * 8.0 / 1e3
    );
    println!(
        "  backbone link, chain (middle)  {:>10.1} kbit/s each way",
        chain_bps * 8.0 / 1e3
    );
    println!(
        "  into each station              {:>10.1} kbit/s (all other maps)",
        station_in_bps * 8.0 / 1e3
    );
    println!(
        "  decisions, whole site          {:>10.3} kbit/s ({decisions_h} per station per hour)",
        decisions_bps * 8.0 / 1e3
    );
    println!(
        "  record growth per station      {:>10.1} GB/h ({} detection frames/s)",
        record_h / 1e9,
        robots * fps
    );
    println!(
        "  catch-up after 12 h away       {:>10.1} s at {mbit} Mbit/s ({:.1} MB: {missing:.0} decisions in {rounds:.0} sync rounds, from each of {} stations, with their maps)",
        catch_up,
        backlog / 1e6,
        stations - 1.0
    );
}

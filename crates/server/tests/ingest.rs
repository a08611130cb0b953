#![allow(clippy::unwrap_used)]
//! The server end to end over real Zenoh sessions on loopback and real HTTP.

mod common;

use common::*;
use sarmap_bus::Publisher;
use sarmap_protocol::{Encoding, Message};
use std::time::Duration;

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_robots_one_ball_over_zenoh_and_http() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let server = start(config("zoo", port, &dir.path().join("m.db"))).await;
    let pubs = publisher_session(port, "zoo").await;
    let run = cyberzoo_run("zoo", 8.0, false);
    play(&pubs, "zoo", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;

    let v = get_json(server.http_addr, "/api/v1/victims").await;
    let victims = v["victims"].as_array().unwrap();
    let balls: Vec<_> = victims
        .iter()
        .filter(|v| v["class"] == "sports ball")
        .collect();
    assert_eq!(balls.len(), 1, "one ball, one victim: {v}");
    let b = balls[0];
    let seen: Vec<&str> = b["seen_by"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert!(
        seen.contains(&"ugv") && seen.contains(&"drone"),
        "seen by both robots: {seen:?}"
    );
    let last = b["last_seen_ns"].as_i64().unwrap();
    let pos: Vec<f64> = b["position_enu"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let truth = run.truth.position_at("ball", last).unwrap();
    let err = dist([pos[0], pos[1], 0.0], truth);
    println!("victim at {pos:?}, truth {truth:?}, error {err:.3} m");
    assert!(err < 0.25, "position error {err:.3} m to truth");
    // Detail with history.
    let id = b["id"].as_u64().unwrap();
    let d = get_json(server.http_addr, &format!("/api/v1/victims/{id}")).await;
    assert!(
        d["history"].as_array().unwrap().len() > 10,
        "track history: {d}"
    );
    // Robots: both, with counters and poses.
    let r = get_json(server.http_addr, "/api/v1/robots").await;
    for robot in r["robots"].as_array().unwrap() {
        assert!(robot["accepted"].as_u64().unwrap() > 10, "{robot}");
        assert!(robot["position_enu"].is_array(), "{robot}");
    }
    // Metrics show the traffic.
    let (_, m) = http(server.http_addr, "GET", "/metrics", None).await;
    assert!(metric(&m, "sarmap_detections_total") > 100.0, "{m}");
    // The record holds every accepted observation.
    let mi = get_json(server.http_addr, "/api/v1/mission").await;
    let accepted: u64 = r["robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["accepted"].as_u64().unwrap())
        .sum();
    assert_eq!(
        mi["record"]["observations"].as_u64().unwrap(),
        accepted + rejected_by_fusion(&m)
    );
    // GeoJSON has the victim, named as `sarmap export --format geojson` names it.
    let g = get_json(server.http_addr, "/api/v1/map.geojson").await;
    let f = g["features"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["properties"]["id"] == id)
        .unwrap_or_else(|| panic!("victim {id} not in {g}"))
        .clone();
    let victims: sarmap_protocol::VictimsSnapshot =
        serde_json::from_value(get_json(server.http_addr, "/api/v1/victims").await).unwrap();
    let robots: sarmap_protocol::RobotsSnapshot =
        serde_json::from_value(get_json(server.http_addr, "/api/v1/robots").await).unwrap();
    let export =
        sarmap_export::geojson(&sarmap_export::MapView::new(&victims).with_robots(&robots))
            .unwrap();
    let keys = |v: &serde_json::Value| -> Vec<String> {
        v["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect()
    };
    let exported = export["features"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["properties"]["id"] == id)
        .unwrap();
    assert_eq!(keys(&f), keys(exported), "live and exported GeoJSON differ");
    assert_eq!(g["sarmap:frame"], export["sarmap:frame"]);
    assert!(f["properties"]["name"].is_string() && f["properties"]["last_seen"].is_string());
    server.shutdown().await;
}

/// Messages that decoded but the pipeline refused (late, duplicate, …): recorded, not accepted.
fn rejected_by_fusion(metrics: &str) -> u64 {
    let decode = [
        "malformed",
        "oversized",
        "version",
        "not_finite",
        "out_of_range",
        "invalid",
        "bad_id",
        "bad_key",
        "key_mismatch",
        "wrong_mission",
    ];
    metrics
        .lines()
        .filter(|l| l.starts_with("sarmap_messages_rejected_total{"))
        .filter(|l| {
            !decode
                .iter()
                .any(|r| l.contains(&format!("reason=\"{r}\"")))
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_victims_keep_three_stable_ids() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let server = start(config("zoo3", port, &dir.path().join("m.db"))).await;
    let pubs = publisher_session(port, "zoo3").await;
    let run = cyberzoo_run("zoo3", 8.0, true);
    let addr = server.http_addr;
    let poll = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_secs(4)).await;
        get_json(addr, "/api/v1/victims").await
    });
    play(&pubs, "zoo3", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let mid = poll.await.unwrap();
    let end = get_json(addr, "/api/v1/victims").await;
    let ids = |v: &serde_json::Value| -> Vec<u64> {
        let mut ids: Vec<u64> = v["victims"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|v| v["class"] == "sports ball")
            .map(|v| v["id"].as_u64().unwrap())
            .collect();
        ids.sort();
        ids
    };
    assert_eq!(ids(&mid).len(), 3, "three victims mid-run: {mid}");
    assert_eq!(ids(&mid), ids(&end), "same ids at the end");
    // Each victim matches a different target.
    let mut matched = std::collections::BTreeSet::new();
    for v in end["victims"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|v| v["class"] == "sports ball")
    {
        let p: Vec<f64> = v["position_enu"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let t = v["last_seen_ns"].as_i64().unwrap();
        let (best, d) = ["ball", "ball2", "ball3"]
            .iter()
            .map(|id| {
                (
                    *id,
                    dist([p[0], p[1], 0.0], run.truth.position_at(id, t).unwrap()),
                )
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!(d < 0.3, "victim {} is {d:.3} m from {best}", v["id"]);
        matched.insert(best);
    }
    assert_eq!(matched.len(), 3);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_messages_are_counted_and_change_nothing() {
    use sarmap_bus::zenoh::qos::CongestionControl::Block;
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let server = start(config("h", port, &dir.path().join("m.db"))).await;
    let pubs = publisher_session(port, "h").await;
    let run = cyberzoo_run("h", 3.0, false);
    play(&pubs, "h", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let addr = server.http_addr;
    let before = get_json(addr, "/api/v1/victims").await;
    let rec_before = get_json(addr, "/api/v1/mission").await["record"]["observations"].clone();

    let p = Publisher::new(pubs.clone(), "h", Encoding::Json);
    // A valid pose to mutate.
    let pose = run
        .messages
        .iter()
        .find_map(|(_, m)| match m {
            Message::Pose(p) if p.robot == "drone" => Some(p.clone()),
            _ => None,
        })
        .unwrap();
    let mut nan = pose.clone();
    nan.orientation[0] = f64::NAN;
    let nan_cbor = sarmap_protocol::encode(&nan, Encoding::Cbor).unwrap();
    let mut intruder = pose.clone();
    intruder.robot = "intruder".into();
    let sends: Vec<(String, Vec<u8>, Encoding)> = vec![
        (
            "sarmap/@v1/h/drone/detections/down".into(),
            b"{not json".to_vec(),
            Encoding::Json,
        ),
        ("sarmap/@v1/h/drone/pose".into(), nan_cbor, Encoding::Cbor),
        (
            "sarmap/@v1/h/drone/pose".into(),
            vec![b' '; 300 * 1024],
            Encoding::Json,
        ),
        (
            "sarmap/@v1/h/intruder/pose".into(),
            serde_json::to_vec(&intruder).unwrap(),
            Encoding::Json,
        ),
        // The drone's pose on the ground robot's key: a robot speaking for another.
        (
            "sarmap/@v1/h/ugv/pose".into(),
            serde_json::to_vec(&pose).unwrap(),
            Encoding::Json,
        ),
        (
            "sarmap/@v1/h/drone/teleport".into(),
            serde_json::to_vec(&pose).unwrap(),
            Encoding::Json,
        ),
    ];
    // A well-formed frame of a class the server does not know: accepted, its detection dropped.
    let last_frame = run
        .messages
        .iter()
        .rev()
        .find_map(|(_, m)| match m {
            Message::Detections(d) if d.robot == "drone" && !d.detections.is_empty() => {
                Some(d.clone())
            }
            _ => None,
        })
        .unwrap();
    for i in 0..3u64 {
        for (k, b, e) in &sends {
            p.put_raw(k, b.clone(), *e, Block).await.unwrap();
        }
        let mut cone = last_frame.clone();
        cone.frame += 1000 + i;
        cone.stamp_ns += 1_000_000 * (i as i64 + 1);
        cone.detections.truncate(1);
        cone.detections[0].class = "traffic cone".into();
        p.publish(&Message::Detections(cone)).await.unwrap();
    }
    // Until every hostile message has been dealt with (18 more than the run, and 3 cone frames).
    let t0 = tokio::time::Instant::now();
    let m = loop {
        let (_, m) = http(addr, "GET", "/metrics", None).await;
        if handled(&m) >= (run.messages.len() + 3 * sends.len() + 3) as u64 || t0.elapsed() > WAIT {
            break m;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(
        metric(
            &m,
            "sarmap_detections_dropped_total{robot=\"drone\",reason=\"unknown_class\"}"
        ),
        3.0,
        "{m}"
    );
    let robots = get_json(addr, "/api/v1/robots").await;
    let drone = robots["robots"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["robot"] == "drone")
        .unwrap()
        .clone();
    assert_eq!(drone["dropped_by_reason"]["unknown_class"], 3, "{drone}");
    assert_eq!(drone["rejected_by_reason"]["malformed"], 3, "{drone}");
    // Each refusal once: malformed, not_finite, oversized and bad_key, three times each.
    assert_eq!(drone["rejected"], 12, "{drone}");
    for (robot, reason) in [
        ("drone", "malformed"),
        ("drone", "not_finite"),
        ("drone", "oversized"),
        ("intruder", "unknown_robot"),
        ("ugv", "key_mismatch"),
        ("drone", "bad_key"),
    ] {
        let series =
            format!("sarmap_messages_rejected_total{{robot=\"{robot}\",reason=\"{reason}\"}}");
        assert_eq!(metric(&m, &series), 3.0, "{series} in\n{m}");
    }
    let after = get_json(addr, "/api/v1/victims").await;
    let summary = |v: &serde_json::Value| -> Vec<(u64, u64)> {
        v["victims"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| {
                (
                    v["id"].as_u64().unwrap(),
                    v["observations"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    assert!(!summary(&before).is_empty());
    assert_eq!(
        summary(&before),
        summary(&after),
        "hostile traffic changed the map"
    );
    let rec_after = get_json(addr, "/api/v1/mission").await["record"]["observations"].clone();
    // Only the cone frames reach the record: the intruder is refused before it (no row for a
    // robot the mission does not have).
    assert_eq!(
        rec_after.as_u64().unwrap(),
        rec_before.as_u64().unwrap() + 3
    );
    server.shutdown().await;
}

/// A peer publishing poses under 300 made-up robot ids: each refused and counted, none recorded,
/// and `/metrics` grows by a bounded number of series (the ids past the first few share
/// `robot="_other"`), not one per id.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn made_up_robot_ids_are_refused_before_the_record_with_bounded_series() {
    use sarmap_bus::zenoh::qos::CongestionControl::Block;
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let server = start(config("g", port, &dir.path().join("m.db"))).await;
    let pubs = publisher_session(port, "g").await;
    let pose = cyberzoo_run("g", 1.0, false)
        .messages
        .iter()
        .find_map(|(_, m)| match m {
            Message::Pose(p) => Some(p.clone()),
            _ => None,
        })
        .unwrap();
    let p = Publisher::new(pubs.clone(), "g", Encoding::Json);
    let n = 300;
    for i in 0..n {
        let mut ghost = pose.clone();
        ghost.robot = format!("ghost{i}");
        let key = format!("sarmap/@v1/g/ghost{i}/pose");
        p.put_raw(
            &key,
            serde_json::to_vec(&ghost).unwrap(),
            Encoding::Json,
            Block,
        )
        .await
        .unwrap();
    }
    let addr = server.http_addr;
    let t0 = tokio::time::Instant::now();
    let m = loop {
        let (_, m) = http(addr, "GET", "/metrics", None).await;
        if handled(&m) >= n || t0.elapsed() > WAIT {
            break m;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let series: Vec<&str> = m
        .lines()
        .filter(|l| l.starts_with("sarmap_messages_rejected_total{"))
        .collect();
    let refused: f64 = series
        .iter()
        .filter(|l| l.contains("reason=\"unknown_robot\""))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum();
    assert_eq!(refused, n as f64, "{m}");
    assert!(
        series.len() <= sarmap_server::MAX_UNCONFIGURED_LABELS + 1,
        "{} rejection series for {n} made-up ids",
        series.len()
    );
    assert!(
        metric(
            &m,
            "sarmap_messages_rejected_total{robot=\"_other\",reason=\"unknown_robot\"}"
        ) > 0.0
    );
    let record = get_json(addr, "/api/v1/mission").await["record"]["observations"].clone();
    assert_eq!(
        record.as_u64(),
        Some(0),
        "refused robots wrote to the record"
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn crew_actions_are_recorded_pushed_and_replayed() {
    use futures::StreamExt;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("m.db");
    let port = free_port();
    let server = start(config("c", port, &db)).await;
    let pubs = publisher_session(port, "c").await;
    let run = cyberzoo_run("c", 3.0, false);
    play(&pubs, "c", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let addr = server.http_addr;
    let v = get_json(addr, "/api/v1/victims").await;
    let id = v["victims"][0]["id"].as_u64().unwrap();

    // A live client connected before the action gets the snapshot, then the change.
    let (mut ws, _) = live_socket(addr, &[]).await.unwrap();
    let first = ws.next().await.unwrap().unwrap().into_text().unwrap();
    let first: serde_json::Value = serde_json::from_str(&first).unwrap();
    assert_eq!(first["type"], "victims");

    let (st, body) = http(
        addr,
        "POST",
        &format!("/api/v1/victims/{id}/actions"),
        Some(r#"{"action":"priority","priority":"urgent","author":"medic1"}"#),
    )
    .await;
    assert_eq!(st, 200, "{body}");
    let (st, _) = http(
        addr,
        "POST",
        &format!("/api/v1/victims/{id}/actions"),
        Some(r#"{"action":"confirm"}"#),
    )
    .await;
    assert_eq!(st, 200);
    let (st, _) = http(
        addr,
        "POST",
        &format!("/api/v1/victims/{id}/actions"),
        Some(r#"{"action":"note","text":"under the table"}"#),
    )
    .await;
    assert_eq!(st, 200);
    let (st, _) = http(
        addr,
        "POST",
        "/api/v1/victims/999999/actions",
        Some(r#"{"action":"confirm"}"#),
    )
    .await;
    assert_eq!(st, 404);
    let (st, _) = http(
        addr,
        "POST",
        &format!("/api/v1/victims/{id}/actions"),
        Some(r#"{"action":"teleport"}"#),
    )
    .await;
    assert_eq!(st, 422);
    let (st, _) = http(
        addr,
        "POST",
        &format!("/api/v1/victims/{id}/actions"),
        Some("nope"),
    )
    .await;
    assert_eq!(st, 400);

    let pushed = tokio::time::timeout(WAIT, async {
        while let Some(Ok(m)) = ws.next().await {
            let Ok(t) = m.into_text() else { continue };
            let j: serde_json::Value = serde_json::from_str(&t).unwrap();
            if j["type"] == "victims"
                && let Some(v) = j["data"]["victims"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|v| v["id"] == id)
                && v["status"] == "confirmed"
                && v["note"] == "under the table"
            {
                return v.clone();
            }
        }
        panic!("live stream closed");
    })
    .await
    .expect("crew action pushed live");
    assert_eq!(pushed["priority"], "urgent");

    let before = get_json(addr, "/api/v1/victims").await;
    server.shutdown().await;
    drop(pubs);
    // Restart on the same record: same victims, same crew state.
    let server = start(config("c", free_port(), &db)).await;
    let after = get_json(server.http_addr, "/api/v1/victims").await;
    assert_eq!(before["victims"], after["victims"]);
    let mi = get_json(server.http_addr, "/api/v1/mission").await;
    assert_eq!(mi["record"]["crew_actions"], 3);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_health_and_static_files() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("hello.txt"), "hi crew").unwrap();
    let mut cfg = config("o", free_port(), &dir.path().join("m.db"));
    cfg.http.web_root = dir.path().to_path_buf();
    let server = start(cfg).await;
    let addr = server.http_addr;
    let doc = get_json(addr, "/api/v1/openapi.json").await;
    for p in [
        "/api/v1/victims",
        "/api/v1/victims/{id}",
        "/api/v1/victims/{id}/actions",
        "/api/v1/robots",
        "/api/v1/map.geojson",
        "/api/v1/map.kml",
        "/api/v1/live",
    ] {
        assert!(
            doc["paths"][p].is_object(),
            "{p} missing from the OpenAPI document"
        );
    }
    let victim = &doc["components"]["schemas"]["Victim"];
    assert!(
        victim["properties"]["position_enu"].is_object(),
        "protocol schemas merged: {victim}"
    );
    let s = serde_json::to_string(&doc).unwrap();
    assert!(
        !s.contains("#/$defs/"),
        "every reference resolves inside the document"
    );
    assert_eq!(get_json(addr, "/healthz").await["status"], "ok");
    let (st, body) = http(addr, "GET", "/hello.txt", None).await;
    assert_eq!((st, body.as_str()), (200, "hi crew"));
    let (st, _) = http(addr, "GET", "/api/v1/victims/12345", None).await;
    assert_eq!(st, 404);
    // A malformed id gets the documented JSON error, not axum's plain text.
    let (st, body) = http(addr, "GET", "/api/v1/victims/abc", None).await;
    assert_eq!(st, 400, "{body}");
    let e: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert!(e["error"].as_str().unwrap().contains("victim id"), "{body}");
    // /healthz's body is documented.
    let health = &doc["paths"]["/healthz"]["get"]["responses"]["200"]["content"]["application/json"]
        ["schema"];
    assert!(health.is_object(), "{}", doc["paths"]["/healthz"]);
    assert!(doc["components"]["schemas"]["Health"]["properties"]["record_last_seq"].is_object());
    let (st, _) = http(addr, "GET", "/api/v1/terrain", None).await;
    assert_eq!(st, 404, "no markers, no terrain");
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn map_kml_needs_an_origin_and_places_every_victim() {
    let dir = tempfile::tempdir().unwrap();
    // Without a WGS84 origin KML cannot be written: a clear 409, not an empty document.
    let server = start(config("k0", free_port(), &dir.path().join("a.db"))).await;
    let (status, body) = http(server.http_addr, "GET", "/api/v1/map.kml", None).await;
    assert_eq!(status, 409, "{body}");
    assert!(body.contains("origin"), "{body}");
    server.shutdown().await;

    let port = free_port();
    let mut cfg = config("k1", port, &dir.path().join("b.db"));
    cfg.origin = Some(sarmap_protocol::GeoPoint {
        lat_deg: 51.99,
        lon_deg: 4.37,
        alt_m: 0.0,
    });
    let server = start(cfg).await;
    let pubs = publisher_session(port, "k1").await;
    let run = cyberzoo_run("k1", 3.0, false);
    play(&pubs, "k1", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let victims = get_json(server.http_addr, "/api/v1/victims").await;
    let n = victims["victims"].as_array().unwrap().len();
    assert!(n >= 1, "{victims}");
    let (status, kml) = http(server.http_addr, "GET", "/api/v1/map.kml", None).await;
    assert_eq!(status, 200, "{kml}");
    assert!(kml.starts_with("<?xml") && kml.contains("<kml"), "{kml}");
    // A ball near the ENU origin lies within ~20 m of the configured latitude/longitude.
    let placemark_coords: Vec<(f64, f64)> = kml
        .split("<coordinates>")
        .skip(1)
        .filter_map(|c| {
            let c = c.split("</coordinates>").next()?;
            let mut it = c.trim().split(',');
            Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
        })
        .collect();
    assert!(placemark_coords.len() >= n, "{kml}");
    for (lon, lat) in placemark_coords {
        assert!(
            (lat - 51.99).abs() < 2e-4 && (lon - 4.37).abs() < 3e-4,
            "({lat}, {lon})"
        );
    }
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn timeline_rebuilds_the_map_as_it_stood() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let server = start(config("tl", port, &dir.path().join("m.db"))).await;
    let pubs = publisher_session(port, "tl").await;
    let run = cyberzoo_run("tl", 4.0, false);
    play(&pubs, "tl", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let addr = server.http_addr;
    let span = get_json(addr, "/api/v1/timeline").await;
    let (t0, t1) = (
        span["start_ns"].as_i64().unwrap(),
        span["end_ns"].as_i64().unwrap(),
    );
    assert!(t0 < t1, "{span}");
    let live = get_json(addr, "/api/v1/victims").await;
    let ids = |v: &serde_json::Value| -> Vec<u64> {
        v["victims"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v["id"].as_u64().unwrap())
            .collect()
    };
    assert!(!ids(&live).is_empty(), "{live}");
    // Before anything was recorded the map was empty; at the end it is the live map.
    let before = get_json(addr, &format!("/api/v1/timeline?at={}", t0 - 1)).await;
    assert_eq!(ids(&before["victims"]), Vec::<u64>::new());
    let end = get_json(addr, &format!("/api/v1/timeline?at={t1}")).await;
    assert_eq!(ids(&end["victims"]), ids(&live));
    assert_eq!(end["at_ns"].as_i64().unwrap(), t1);
    // Half-way the ball was already a victim, with fewer observations than at the end.
    let mid = get_json(addr, &format!("/api/v1/timeline?at={}", t0 + (t1 - t0) / 2)).await;
    let obs = |v: &serde_json::Value| {
        v["victims"]["victims"][0]["observations"]
            .as_u64()
            .unwrap_or(0)
    };
    assert!(
        obs(&mid) > 0 && obs(&mid) < obs(&end),
        "mid {} end {}",
        obs(&mid),
        obs(&end)
    );
    server.shutdown().await;
}

//! Overload: a robot flooding the server sheds its own oldest frames; every robot keeps frames
//! on the map, what is admitted reaches the tracks (none skipped as late), and every shed
//! message is counted where an operator sees it.
#![allow(clippy::unwrap_used)]

mod common;
use common::*;
use sarmap_bus::Publisher;
use sarmap_protocol::{Encoding, Message};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_robot_sheds_its_own_frames_and_both_stay_on_the_map() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut cfg = config("flood", port, &dir.path().join("m.db"));
    cfg.robots = fixed_robots(&["flood", "steady"]);
    // A tiny queue, so that a burst overloads it on any machine.
    cfg.ingest.queue_capacity = 16;
    cfg.ingest.lane_capacity = 4;
    let server = start(cfg).await;
    let session = publisher_session(port, "flood").await;
    let p = Publisher::new(session, "flood", Encoding::Cbor);
    let cams = [fixed_camera("flood", 0.0), fixed_camera("steady", 50.0)];
    for c in &cams {
        p.publish(&Message::Camera(c.clone())).await.unwrap();
    }

    // The steady robot: 30 fps for 3 s. The flooding one: bursts of 200 frames as fast as Zenoh
    // takes them, 10 ms apart, over the same 3 s (far beyond what a debug build applies).
    let steady_cam = cams[1].clone();
    let ps = p.clone();
    let steady = tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(33));
        for n in 1..=90u64 {
            tick.tick().await;
            ps.publish(&people_frame(
                "steady",
                &steady_cam,
                n,
                sarmap_bus::now_ns(),
            ))
            .await
            .unwrap();
        }
        90u64
    });
    let mut flood_sent = 0u64;
    let t0 = tokio::time::Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        for _ in 0..200 {
            flood_sent += 1;
            p.publish(&people_frame(
                "flood",
                &cams[0],
                flood_sent,
                sarmap_bus::now_ns(),
            ))
            .await
            .unwrap();
        }
        // Stays reachable while flooded: /healthz does not wait on the pipeline.
        let (status, _) = http(server.http_addr, "GET", "/healthz", None).await;
        assert_eq!(status, 200);
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let steady_sent = steady.await.unwrap();

    // Every message is accounted for: accepted (camera included) or shed, nothing else.
    let t0 = tokio::time::Instant::now();
    let robots = loop {
        let r = get_json(server.http_addr, "/api/v1/robots").await;
        let done = [("flood", flood_sent), ("steady", steady_sent)]
            .iter()
            .all(|(id, sent)| {
                let x = robot_entry(&r, id);
                count(x, "accepted") + count(x, "shed") + count(x, "rejected") == sent + 1
            });
        if done {
            break r;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "not every message was accounted for (sent flood {flood_sent}, steady {steady_sent}): {r}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let (f, s) = (
        robot_entry(&robots, "flood"),
        robot_entry(&robots, "steady"),
    );
    println!("flood sent {flood_sent}: {f}\nsteady sent {steady_sent}: {s}");
    assert_eq!(count(f, "rejected") + count(s, "rejected"), 0, "{robots}");
    assert!(count(f, "shed") > 0, "the flood overloaded the queue: {f}");
    for r in [f, s] {
        let by = reasons(r, "shed_by_reason");
        assert_eq!(by.values().sum::<u64>(), count(r, "shed"), "{r}");
        assert!(
            by.keys()
                .all(|k| ["lane_full", "queue_full", "superseded"].contains(&k.as_str())),
            "{r}"
        );
        // Admitted frames reach the tracker: none skipped as late.
        let dropped = reasons(r, "dropped_by_reason");
        assert!(!dropped.contains_key("tracker_late"), "{r}");
        assert!(count(r, "accepted") > 1, "some frames admitted: {r}");
    }

    // Shed messages are never recorded: the record holds exactly what was accepted.
    let mission = get_json(server.http_addr, "/api/v1/mission").await;
    assert_eq!(
        mission["record"]["observations"].as_u64().unwrap(),
        count(f, "accepted") + count(s, "accepted"),
        "{mission}"
    );
    // The operator sees the same counts in /metrics.
    let (_, m) = http(server.http_addr, "GET", "/metrics", None).await;
    let shed_series = |robot: &str| -> u64 {
        m.lines()
            .filter(|l| l.starts_with(&format!("sarmap_messages_shed_total{{robot=\"{robot}\"")))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
            .sum()
    };
    assert_eq!(shed_series("flood"), count(f, "shed"), "{m}");
    assert_eq!(shed_series("steady"), count(s, "shed"), "{m}");
    tokio::time::sleep(Duration::from_millis(150)).await;
    let (_, m) = http(server.http_addr, "GET", "/metrics", None).await;
    assert_eq!(
        metric(&m, "sarmap_queue_dropped_total ") as u64,
        count(f, "shed") + count(s, "shed"),
        "{m}"
    );

    // Both robots keep people on the map.
    let t0 = tokio::time::Instant::now();
    loop {
        let v = get_json(server.http_addr, "/api/v1/victims").await;
        let seen = |id: &str| {
            v["victims"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|x| x["seen_by"].as_array().unwrap().iter().any(|r| r == id))
                .count()
        };
        if seen("flood") > 0 && seen("steady") > 0 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "both robots' people on the map: {v}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    server.shutdown().await;
}

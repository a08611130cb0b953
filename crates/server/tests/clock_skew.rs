//! Robot clock skew: a clock ahead within `fusion.max_future_s` still maps (later, when the
//! server's time reaches its stamps), one further ahead is refused as `future_stamp`, one behind
//! by more than the reordering window has its detections counted as `tracker_late`; each is
//! counted per robot, none disturbs the robots with a correct clock.
#![allow(clippy::unwrap_used)]

mod common;
use common::*;
use sarmap_bus::Publisher;
use sarmap_protocol::{Encoding, Message};
use std::time::Duration;

const SEC: i64 = 1_000_000_000;
const SLOW_FROM: u64 = 10;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn skewed_robot_clocks_are_counted_and_do_not_disturb_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut cfg = config("skew", port, &dir.path().join("m.db"));
    let robots = [
        ("ok", 0),
        ("fast", 2 * SEC),
        ("ahead", 30 * SEC),
        ("slow", -3 * SEC),
    ];
    let ids: Vec<&str> = robots.iter().map(|(id, _)| *id).collect();
    cfg.robots = fixed_robots(&ids);
    let server = start(cfg).await;
    let session = publisher_session(port, "skew").await;
    let p = Publisher::new(session, "skew", Encoding::Cbor);
    let cams: Vec<_> = robots
        .iter()
        .enumerate()
        .map(|(i, (id, skew))| {
            let mut c = fixed_camera(id, 50.0 * i as f64);
            c.stamp_ns += skew;
            c
        })
        .collect();
    for c in &cams {
        p.publish(&Message::Camera(c.clone())).await.unwrap();
    }
    let frames = 45u64;
    let mut tick = tokio::time::interval(Duration::from_millis(33));
    for n in 1..=frames {
        tick.tick().await;
        for ((id, skew), cam) in robots.iter().zip(&cams) {
            // The slow clock starts once the tracker has run: its very first frame could
            // otherwise meet a tracker that has never advanced and so has no horizon yet.
            if *id == "slow" && n <= SLOW_FROM {
                continue;
            }
            let f = people_frame(id, cam, n, sarmap_bus::now_ns() + skew);
            p.publish(&f).await.unwrap();
        }
    }

    // The fast clock's stamps are 2 s ahead: its frames reach the tracks once the server's clock
    // has caught up with them.
    let t0 = tokio::time::Instant::now();
    let (r, v) = loop {
        let r = get_json(server.http_addr, "/api/v1/robots").await;
        let v = get_json(server.http_addr, "/api/v1/victims").await;
        let seen = |id: &str| {
            v["victims"]
                .as_array()
                .unwrap()
                .iter()
                .any(|x| x["seen_by"].as_array().unwrap().iter().any(|r| r == id))
        };
        let handled = robots.iter().all(|(id, _)| {
            let x = robot_entry(&r, id);
            let sent = if *id == "slow" {
                frames - SLOW_FROM
            } else {
                frames
            };
            count(x, "accepted") + count(x, "rejected") + count(x, "shed") == sent + 1
        });
        if handled && seen("ok") && seen("fast") {
            break (r, v);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "robots {r}\nvictims {v}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    println!("{r}");
    let on_map = |id: &str| {
        v["victims"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|x| x["seen_by"].as_array().unwrap().iter().any(|r| r == id))
            .count()
    };
    for id in ["ok", "fast"] {
        let x = robot_entry(&r, id);
        assert_eq!(count(x, "rejected"), 0, "{x}");
        assert!(
            !reasons(x, "dropped_by_reason").contains_key("tracker_late"),
            "{x}"
        );
    }
    assert_eq!(on_map("ok"), 3, "{v}");
    assert_eq!(on_map("fast"), 3, "{v}");

    // 30 s ahead: every message refused before the map, each counted under its reason.
    let ahead = robot_entry(&r, "ahead");
    assert_eq!(count(ahead, "accepted"), 0, "{ahead}");
    assert_eq!(
        reasons(ahead, "rejected_by_reason")
            .get("future_stamp")
            .copied(),
        Some(frames + 1),
        "{ahead}"
    );
    assert_eq!(on_map("ahead"), 0);

    // 3 s behind: the frames are accepted (recorded) but every detection is older than the
    // tracker's reordering window allows; counted as late, none on the map.
    let slow = robot_entry(&r, "slow");
    let shed = count(slow, "shed");
    assert_eq!(
        count(slow, "accepted") + shed,
        frames - SLOW_FROM + 1,
        "{slow}"
    );
    assert_eq!(
        reasons(slow, "dropped_by_reason")
            .get("tracker_late")
            .copied(),
        Some(3 * (count(slow, "accepted") - 1)),
        "{slow}"
    );
    assert_eq!(on_map("slow"), 0);
    let (_, m) = http(server.http_addr, "GET", "/metrics", None).await;
    assert!(
        m.contains("sarmap_detections_dropped_total{robot=\"slow\",reason=\"tracker_late\"}"),
        "{m}"
    );
    assert!(
        m.contains("sarmap_messages_rejected_total{robot=\"ahead\",reason=\"future_stamp\"}"),
        "{m}"
    );
    server.shutdown().await;
}

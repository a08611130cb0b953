//! Real Zenoh sessions on loopback: what one peer publishes, another receives intact.
#![allow(clippy::unwrap_used)]

use sarmap_bus::{BusConfig, Publisher, open, subscribe};
use sarmap_protocol::*;
use std::sync::atomic::Ordering;
use std::time::Duration;

fn pose(i: i64) -> Message {
    Message::Pose(RobotPose {
        v: 1,
        robot: "ugv1".into(),
        stamp_ns: 1_000 + i,
        position_enu: Some([i as f64, 0.0, 0.0]),
        geodetic: None,
        height_agl_m: None,
        orientation: [0.0, 0.0, 0.0, 1.0],
        covariance: None,
        source: PoseSource::Static,
        fix: None,
        quality: None,
    })
}

async fn pair() -> (zenoh::Session, zenoh::Session) {
    let (a, b) = (
        sarmap_bus::free_loopback_port().unwrap(),
        sarmap_bus::free_loopback_port().unwrap(),
    );
    let sa = open(&BusConfig::loopback(a, &[])).await.unwrap();
    let sb = open(&BusConfig::loopback(b, &[a])).await.unwrap();
    (sa, sb)
}

/// Until the robot's session knows the server's subscription (declarations cross the link after
/// it is up, later the more loaded the machine is).
async fn wait_connected(robot: &zenoh::Session) {
    let key = "sarmap/@v1/m1/ugv1/pose";
    let known = sarmap_bus::wait_for_subscriber(robot, key, Duration::from_secs(60))
        .await
        .unwrap();
    assert!(
        known,
        "no subscriber for {key} reached the robot's session in 60 s"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_cross_between_two_peers_in_both_encodings() {
    let (server, robot) = pair().await;
    let mut sub = subscribe(&server, &mission_selector("m1"), 64)
        .await
        .unwrap();
    wait_connected(&robot).await;
    for (i, enc) in [Encoding::Json, Encoding::Cbor].into_iter().enumerate() {
        let publisher = Publisher::new(robot.clone(), "m1", enc);
        publisher.publish(&pose(i as i64)).await.unwrap();
        let s = tokio::time::timeout(Duration::from_secs(60), sub.rx.recv())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(s.key, "sarmap/@v1/m1/ugv1/pose");
        assert_eq!(s.encoding, Some(enc));
        let (_, msg) = decode_message(&s.key, &s.payload, s.encoding).unwrap();
        assert_eq!(msg, pose(i as i64));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn server_output_is_invisible_to_the_robot_selector() {
    let (server, robot) = pair().await;
    let mut sub = subscribe(&server, &mission_selector("m1"), 64)
        .await
        .unwrap();
    wait_connected(&robot).await;
    let p = Publisher::new(robot.clone(), "m1", Encoding::Json);
    p.publish_value(
        &server_key("m1", ServerTopic::Victims),
        &serde_json::json!({"v": 1}),
    )
    .await
    .unwrap();
    p.publish(&pose(7)).await.unwrap();
    let s = tokio::time::timeout(Duration::from_secs(60), sub.rx.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        s.key, "sarmap/@v1/m1/ugv1/pose",
        "the @server key must not match the ** selector"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_consumer_drops_and_counts_instead_of_blocking() {
    let (server, robot) = pair().await;
    let sub = subscribe(&server, &mission_selector("m1"), 4)
        .await
        .unwrap();
    wait_connected(&robot).await;
    let p = Publisher::new(robot.clone(), "m1", Encoding::Cbor);
    for i in 0..50 {
        p.publish(&pose(i)).await.unwrap();
    }
    // Never read: the queue holds 4, the rest are counted as dropped, and publishing never stalled.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    while sub.stats.received.load(Ordering::Relaxed) < 50 && tokio::time::Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(sub.stats.received.load(Ordering::Relaxed), 50);
    assert_eq!(sub.stats.dropped.load(Ordering::Relaxed), 46);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn waiting_for_a_subscriber_tells_whether_one_reached_the_session() {
    let (server, robot) = pair().await;
    let key = "sarmap/@v1/m1/ugv1/pose";
    // Nobody subscribes: false once the bound has passed.
    let t0 = tokio::time::Instant::now();
    let known = sarmap_bus::wait_for_subscriber(&robot, key, Duration::from_millis(300))
        .await
        .unwrap();
    assert!(!known);
    assert!(t0.elapsed() >= Duration::from_millis(300));
    // A subscription on the other peer reaches the robot's session.
    let _sub = subscribe(&server, &mission_selector("m1"), 4)
        .await
        .unwrap();
    wait_connected(&robot).await;
}

//! The link to the base station drops and returns: the agent keeps running, and the returning
//! server gets fresh detections, the camera model and the pose within a republish period,
//! without a backlog of what was published while it was gone.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use sarmap_agent::config::AgentConfig;
use sarmap_protocol::Message;
use serde_json::json;

/// What a base-station session on `port` hears within `for_s` seconds, or until it has
/// `want_dets` detection frames, a camera model and a pose.
async fn listen(port: u16, for_s: f64, want_dets: usize) -> (Vec<Message>, f64) {
    let t0 = tokio::time::Instant::now();
    let session = sarmap_bus::open(&sarmap_bus::BusConfig::loopback(port, &[]))
        .await
        .unwrap();
    let mut sub = sarmap_bus::subscribe(
        &session,
        &sarmap_protocol::keys::mission_selector("m1"),
        256,
    )
    .await
    .unwrap();
    let deadline = t0 + Duration::from_secs_f64(for_s);
    let mut msgs = Vec::new();
    let complete = |m: &[Message]| {
        m.iter()
            .filter(|m| matches!(m, Message::Detections(_)))
            .count()
            >= want_dets
            && m.iter().any(|m| matches!(m, Message::Camera(_)))
            && m.iter().any(|m| matches!(m, Message::Pose(_)))
    };
    while !complete(&msgs) {
        let Ok(Some(s)) = tokio::time::timeout_at(deadline, sub.rx.recv()).await else {
            break;
        };
        msgs.push(
            sarmap_protocol::decode_message(&s.key, &s.payload, s.encoding)
                .unwrap()
                .1,
        );
    }
    let took = t0.elapsed().as_secs_f64();
    session.close().await.unwrap();
    (msgs, took)
}

fn frames(msgs: &[Message]) -> Vec<u64> {
    msgs.iter()
        .filter_map(|m| match m {
            Message::Detections(d) => Some(d.frame),
            _ => None,
        })
        .collect()
}

#[test]
fn base_station_goes_away_and_comes_back() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let frames_dir = dir.path().join("frames");
    std::fs::create_dir(&frames_dir).unwrap();
    image::RgbImage::from_fn(320, 240, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 60])
    })
    .save(frames_dir.join("000.png"))
    .unwrap();
    let out = common::output_json(
        6,
        3,
        &[(0, vec![320.0, 320.0, 100.0, 200.0, 0.9, 0.1])],
        0.0,
    );
    let model = common::spec_model(
        &py,
        dir.path(),
        "detect",
        &json!({"task": "detect", "names": ["person", "car"], "output": out}),
    );
    let (base_port, agent_port) = (common::free_port(), common::free_port());
    let cfg = AgentConfig::from_toml(
        &format!(
            r#"
robot = "ugv1"
mission = "m1"
encoding = "cbor"
republish_period_s = 0.3
connect_wait_s = 0.0
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{agent_port}"]
connect = ["tcp/127.0.0.1:{base_port}"]
[model]
path = "{}"
ort_library = "{}"
[camera_model]
hfov_deg = 90.0
[source]
kind = "directory"
path = "{}"
fps = 20.0
realtime = true
repeat = 2000
clock = "capture"
[pose]
kind = "static"
position_enu = [4.0, 5.0, 0.5]
"#,
            model.display(),
            lib.display(),
            frames_dir.display()
        ),
        "test",
    )
    .unwrap();

    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let agent = tokio::spawn(sarmap_agent::run::run(cfg, async move {
            let _ = stop_rx.await;
        }));

        // First contact (the agent started before the base station: it must find it).
        let (first, _) = listen(base_port, 30.0, 5).await;
        let first_frames = frames(&first);
        assert!(first_frames.len() >= 5, "before the drop: {first:?}");

        // The base station is gone for 2 s (its session closed, port free).
        tokio::time::sleep(Duration::from_secs(2)).await;

        let (second, took) = listen(base_port, 30.0, 5).await;
        let second_frames = frames(&second);
        assert!(
            second_frames.len() >= 5
                && second.iter().any(|m| matches!(m, Message::Camera(_)))
                && second.iter().any(
                    |m| matches!(m, Message::Pose(p) if p.position_enu == Some([4.0, 5.0, 0.5]))
                ),
            "after the link returned ({took:.1} s): {second:?}"
        );
        // Fresh frames only: nothing published while the link was down is replayed, and the
        // frames heard span the gap (the agent kept capturing at 20 fps throughout).
        let last_before = *first_frames.iter().max().unwrap();
        let first_after = *second_frames.iter().min().unwrap();
        assert!(
            first_after >= last_before + 20,
            "frame {first_after} after the gap, {last_before} before it"
        );
        assert!(
            second_frames.windows(2).all(|w| w[0] < w[1]),
            "{second_frames:?}"
        );
        eprintln!("heard again after {took:.2} s; frames {last_before} -> {first_after}");
        // Back within a few seconds (Zenoh's reconnect backoff plus one republish period).
        assert!(took < 10.0, "took {took:.1} s to hear the agent again");

        stop_tx.send(()).unwrap();
        let stats = agent.await.unwrap().unwrap();
        assert_eq!(stats.frame_errors, 0);
        assert!(stats.processed > last_before + 20, "{stats:?}");
    });
}

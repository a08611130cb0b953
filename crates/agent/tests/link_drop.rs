//! The link to the base station drops and returns: the agent keeps running, and the returning
//! server gets fresh detections, the camera model and the pose again, without a backlog of what
//! was published while it was gone. Nothing here depends on how fast the machine is: the waits
//! are for conditions (with deadlines far beyond a loaded machine's), and "no backlog" is judged
//! by capture stamps against a bound from the agent's structure, not by frame counts per second.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use sarmap_agent::AgentConfig;
use sarmap_protocol::Message;
use serde_json::json;

/// What a base-station session on `port` hears within `for_s` seconds, or until it has
/// `want_dets` detection frames, a camera model and a pose.
async fn listen(port: u16, for_s: f64, want_dets: usize) -> (Vec<Message>, f64) {
    let t0 = tokio::time::Instant::now();
    let session = sarmap_bus::open(&sarmap_bus::BusConfig::loopback(port, &[]))
        .await
        .unwrap();
    let mut sub = sarmap_bus::subscribe(&session, &sarmap_protocol::mission_selector("m1"), 256)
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

/// The detection frames heard, as (frame number, capture stamp).
fn frames(msgs: &[Message]) -> Vec<(u64, i64)> {
    msgs.iter()
        .filter_map(|m| match m {
            Message::Detections(d) => Some((d.frame, d.stamp_ns)),
            _ => None,
        })
        .collect()
}

/// How many frames the agent can hold between capture and publication at any moment: the
/// newest-wins mailbox (1), the frame in inference (1), the channel to the publisher (8) and
/// the frame being published (1). Only these can have been captured before the base station
/// came back and still reach it; a backlog of the 2 s gap (40 frames at 20 fps) could not.
const IN_FLIGHT: usize = 11;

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
        let agent = tokio::spawn(sarmap_agent::run(cfg, async move {
            let _ = stop_rx.await;
        }));

        // First contact (the agent started before the base station: it must find it).
        let (first, _) = listen(base_port, 60.0, 5).await;
        let first_frames = frames(&first);
        assert!(first_frames.len() >= 5, "before the drop: {first:?}");

        // The base station is gone for 2 s (its session closed, port free). The length of the
        // gap is the scenario, not a wait for something to happen.
        tokio::time::sleep(Duration::from_secs(2)).await;

        // Until it has heard more frames than the agent could have had in flight when it came
        // back, so that a backlog would show in what it heard.
        let back_ns = sarmap_bus::now_ns();
        let (second, took) = listen(base_port, 60.0, IN_FLIGHT + 5).await;
        let second_frames = frames(&second);
        assert!(
            second_frames.len() >= IN_FLIGHT + 5
                && second.iter().any(|m| matches!(m, Message::Camera(_)))
                && second.iter().any(
                    |m| matches!(m, Message::Pose(p) if p.position_enu == Some([4.0, 5.0, 0.5]))
                ),
            "after the link returned ({took:.1} s): {second:?}"
        );
        // Fresh frames only: of what the returning base station heard, no more was captured
        // before it came back than the agent's pipeline holds (nothing published while the link
        // was down is replayed); the rest was captured afterwards (the agent kept running).
        let stale = second_frames.iter().filter(|f| f.1 < back_ns).count();
        assert!(
            stale <= IN_FLIGHT,
            "{stale} of the frames heard after the gap were captured before it ended: {second_frames:?}"
        );
        let last_before = first_frames.iter().map(|f| f.0).max().unwrap();
        let first_after = second_frames.iter().map(|f| f.0).min().unwrap();
        assert!(
            first_after > last_before,
            "frame {first_after} after the gap, {last_before} before it"
        );
        assert!(
            second_frames.windows(2).all(|w| w[0].0 < w[1].0),
            "{second_frames:?}"
        );
        // Printed, not asserted: how soon it is heard again depends on the machine.
        eprintln!(
            "heard again after {took:.2} s; frames {last_before} -> {first_after}; {stale} captured before the return"
        );

        stop_tx.send(()).unwrap();
        let stats = agent.await.unwrap().unwrap();
        assert_eq!(stats.frame_errors, 0);
        // Every frame either base station heard was processed and published by this run
        // (how many more depends on the machine's speed: frames drop when inference is busy).
        let heard = (first_frames.len() + second_frames.len()) as u64;
        assert!(stats.published >= heard, "heard {heard}: {stats:?}");
    });
}

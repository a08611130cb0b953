//! End to end: the agent on a folder of photos -> Zenoh -> a subscriber decoding the messages.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use sarmap_agent::AgentConfig;
use sarmap_protocol::Message;
use serde_json::json;

/// The Ultralytics photos when the lead's install script unpacked them, else generated images
/// of the same sizes (810x1080 and 1280x720).
fn frames_dir(dir: &std::path::Path) -> Vec<(u32, u32)> {
    let assets = common::repo().join(".venv/share/ultralytics-assets");
    let mut sizes = Vec::new();
    for (i, name) in ["bus.jpg", "zidane.jpg"].iter().enumerate() {
        let src = assets.join(name);
        let dst = dir.join(format!("{i:03}.jpg"));
        if src.is_file() {
            std::fs::copy(&src, &dst).unwrap();
        } else {
            eprintln!("note: {} missing, using a generated image", src.display());
            let (w, h) = if i == 0 { (810, 1080) } else { (1280, 720) };
            let img = image::RgbImage::from_fn(w, h, |x, y| {
                image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
            });
            img.save(&dst).unwrap();
        }
        let img = image::open(&dst).unwrap();
        sizes.push((img.width(), img.height()));
    }
    sizes
}

#[test]
fn folder_of_photos_to_zenoh_subscriber() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    let sizes = frames_dir(&frames);
    let mut col = vec![320.0f32, 320.0, 100.0, 200.0, 0.9];
    for k in 0..17 {
        col.extend([300.0 + k as f32, 250.0 + k as f32, 0.8]);
    }
    let out = common::output_json(56, 3, &[(0, col)], 0.0);
    let model = common::spec_model(
        &py,
        dir.path(),
        "pose",
        &json!({"task": "pose", "names": ["person"], "kpt_shape": [17, 3], "output": out}),
    );

    let (sub_port, agent_port) = (common::free_port(), common::free_port());
    let cfg_text = format!(
        r#"
robot = "drone1"
camera = "cam0"
mission = "m1"
encoding = "cbor"
connect_wait_s = 60.0
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{agent_port}"]
connect = ["tcp/127.0.0.1:{sub_port}"]
[model]
path = "{}"
ort_library = "{}"
[detect]
classes = ["person"]
[camera_model]
hfov_deg = 90.0
[source]
kind = "directory"
path = "{}"
fps = 10.0
[pose]
kind = "static"
position_enu = [1.0, 2.0, 30.0]
"#,
        model.display(),
        lib.display(),
        frames.display()
    );
    let cfg = AgentConfig::from_toml(&cfg_text, "test").unwrap();

    let rt = tokio::runtime::Runtime::new().unwrap();
    let msgs = rt.block_on(async {
        let session = sarmap_bus::open(&sarmap_bus::BusConfig::loopback(sub_port, &[]))
            .await
            .unwrap();
        let mut sub = sarmap_bus::subscribe(&session, &sarmap_protocol::mission_selector("m1"), 64)
            .await
            .unwrap();
        let stats = sarmap_agent::run(cfg, std::future::pending())
            .await
            .unwrap();
        assert_eq!((stats.processed, stats.dropped, stats.published), (2, 0, 2));
        let mut msgs = Vec::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        while msgs
            .iter()
            .filter(|m| matches!(m, Message::Detections(_)))
            .count()
            < 2
        {
            let Ok(Some(s)) = tokio::time::timeout_at(deadline, sub.rx.recv()).await else {
                break;
            };
            let (_, m) = sarmap_protocol::decode_message(&s.key, &s.payload, s.encoding).unwrap();
            msgs.push(m);
        }
        msgs
    });
    let dets: Vec<_> = msgs
        .iter()
        .filter_map(|m| {
            if let Message::Detections(d) = m {
                Some(d)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(dets.len(), 2, "got {msgs:?}");
    let cams: Vec<_> = msgs
        .iter()
        .filter_map(|m| {
            if let Message::Camera(c) = m {
                Some((c.width, c.height))
            } else {
                None
            }
        })
        .collect();
    assert!(
        cams.contains(&sizes[0]) && cams.contains(&sizes[1]),
        "camera model on start and on size change: {cams:?}"
    );
    assert!(
        msgs.iter()
            .any(|m| matches!(m, Message::Pose(p) if p.position_enu == Some([1.0, 2.0, 30.0])))
    );
    for (i, d) in dets.iter().enumerate() {
        assert_eq!(d.frame, i as u64);
        assert_eq!((d.image_width, d.image_height), sizes[i]);
        // Independent letterbox: gain = min(640/w, 640/h), centred padding.
        let (w, h) = (sizes[i].0 as f64, sizes[i].1 as f64);
        let g = (640.0 / w).min(640.0 / h);
        let px = ((640.0 - (w * g).round()) / 2.0 - 0.1).round();
        let py = ((640.0 - (h * g).round()) / 2.0 - 0.1).round();
        let det = &d.detections[0];
        assert_eq!(d.detections.len(), 1);
        let want = [
            (270.0 - px) / g,
            (220.0 - py) / g,
            (370.0 - px) / g,
            (420.0 - py) / g,
        ];
        let got = [
            det.bbox.x_min,
            det.bbox.y_min,
            det.bbox.x_max,
            det.bbox.y_max,
        ];
        for (a, b) in got.iter().zip(want) {
            assert!((a - b).abs() < 1e-3, "{got:?} vs {want:?}");
        }
        let k5 = det.keypoints.as_ref().unwrap()[5].unwrap();
        assert!((k5.0 - (305.0 - px) / g).abs() < 1e-3 && (k5.1 - (255.0 - py) / g).abs() < 1e-3);
        // 10 fps stamps from the first file's mtime.
        assert_eq!(d.stamp_ns - dets[0].stamp_ns, i as i64 * 100_000_000);
    }
}

//! Agent pipeline benchmark: per-frame decode / preprocess / inference / postprocess / publish
//! times and frames/s for a model with YOLOv8n-pose's I/O and cost, against the same model run
//! through Python onnxruntime + numpy + OpenCV (tests/models/python_pipeline.py).
//!
//! `cargo bench -p sarmap-agent --bench pipeline` (env: SARMAP_BENCH_FRAMES, default 30;
//! SARMAP_BENCH_THREADS, default 0 = ONNX Runtime's choice). Prints figures; asserts nothing.
#![allow(clippy::unwrap_used, missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use sarmap_agent::DecodeConfig;
use sarmap_agent::{Model, ModelConfig};
use sarmap_agent::{Pipeline, PipelineConfig};
use sarmap_protocol::Message;

fn main() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let frames: usize = std::env::var("SARMAP_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let threads: usize = std::env::var("SARMAP_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    // SARMAP_BENCH_SPINNING=1: ONNX Runtime's default spin-waiting intra-op threads.
    let spinning = std::env::var("SARMAP_BENCH_SPINNING").is_ok_and(|v| v == "1");
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("cost.onnx");
    let o = std::process::Command::new(&py)
        .arg(common::repo().join("tests/models/make_models.py"))
        .arg("cost")
        .arg(&model_path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    print!("{}", String::from_utf8_lossy(&o.stdout));

    let assets = common::repo().join(".venv/share/ultralytics-assets");
    let mut images: Vec<std::path::PathBuf> = ["bus.jpg", "zidane.jpg"]
        .iter()
        .map(|n| assets.join(n))
        .filter(|p| p.is_file())
        .collect();
    if images.is_empty() {
        let p = dir.path().join("gen.jpg");
        image::RgbImage::from_fn(1280, 720, |x, y| {
            image::Rgb([(x % 256) as u8, (y % 256) as u8, 90])
        })
        .save(&p)
        .unwrap();
        images.push(p);
    }
    let raw: Vec<Vec<u8>> = images.iter().map(|p| std::fs::read(p).unwrap()).collect();

    let model = Model::load(&ModelConfig {
        path: model_path.clone(),
        ort_library: Some(lib.clone()),
        threads,
        spinning,
        ..ModelConfig::default()
    })
    .unwrap();
    let mut pipe = Pipeline::new(
        model,
        PipelineConfig {
            robot: "r1".into(),
            camera: "cam0".into(),
            decode: DecodeConfig::default(),
            keypoint_min_conf: 0.0,
            undistort: None,
        },
    );
    // Zenoh needs the multi-thread scheduler (it panics on a current-thread runtime); one
    // worker, as the agent binary uses.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let port = common::free_port();
    let session = rt
        .block_on(sarmap_bus::open(&sarmap_bus::BusConfig::loopback(
            port,
            &[],
        )))
        .unwrap();
    let publisher = sarmap_bus::Publisher::new(session, "bench", sarmap_protocol::Encoding::Cbor)
        .drop_detections_when_congested(true);

    // Warm-up (first run allocates ONNX Runtime's arena).
    let f = sarmap_agent::decode_image(&raw[0], "warm", 0, 0).unwrap();
    pipe.process(&f).unwrap();

    let mut sum = [0f64; 5];
    let mut dets = 0usize;
    let t_all = Instant::now();
    for i in 0..frames {
        let f =
            sarmap_agent::decode_image(&raw[i % raw.len()], "bench", i as u64, i as i64).unwrap();
        let (df, t) = pipe.process(&f).unwrap();
        dets += df.detections.len();
        let t0 = Instant::now();
        rt.block_on(publisher.publish(&Message::Detections(df)))
            .unwrap();
        let publish_ns = t0.elapsed().as_nanos() as f64;
        for (s, v) in sum.iter_mut().zip([
            t.decode_ns as f64,
            t.preprocess_ns as f64,
            t.inference_ns as f64,
            t.postprocess_ns as f64,
            publish_ns,
        ]) {
            *s += v / 1e6;
        }
    }
    let wall = t_all.elapsed().as_secs_f64();
    let m = sum.map(|s| s / frames as f64);
    let non_inf = m[1] + m[3] + m[4];
    println!(
        "rust: decode {:.2} ms, preprocess {:.2} ms, inference {:.2} ms, postprocess {:.3} ms, publish {:.3} ms; \
         pre+post+publish = {:.2}% of inference ({:.2}% with decode); {:.2} frames/s serial; {:.1} detections/frame",
        m[0],
        m[1],
        m[2],
        m[3],
        m[4],
        100.0 * non_inf / m[2],
        100.0 * (non_inf + m[0]) / m[2],
        frames as f64 / wall,
        dets as f64 / frames as f64
    );

    // The agent as the binary runs it: frames read and decoded on the capture thread, the
    // network on the inference thread, publishing on the runtime; lossless folder source.
    drop(pipe);
    let frames_dir = dir.path().join("frames");
    std::fs::create_dir(&frames_dir).unwrap();
    for (i, p) in images.iter().enumerate() {
        std::fs::copy(p, frames_dir.join(format!("{i:03}.jpg"))).unwrap();
    }
    let cfg_path = dir.path().join("agent.toml");
    std::fs::write(
        &cfg_path,
        format!(
            r#"
robot = "bench"
mission = "bench"
connect_wait_s = 0.0
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{port}"]
multicast_scouting = false
[model]
path = "{model}"
ort_library = "{lib}"
threads = {threads}
spinning = {spinning}
[source]
kind = "directory"
path = "{frames}"
repeat = {repeat}
[pose]
kind = "static"
position_enu = [0.0, 0.0, 2.0]
orientation = [0.0, 0.0, 0.0, 1.0]
"#,
            model = model_path.display(),
            lib = lib.display(),
            port = common::free_port(),
            frames = frames_dir.display(),
            repeat = frames.div_ceil(images.len()),
        ),
    )
    .unwrap();
    let cfg = sarmap_agent::AgentConfig::load(&cfg_path).unwrap();
    let stats = rt
        .block_on(sarmap_agent::run(cfg, std::future::pending()))
        .unwrap();
    let m = stats.mean_ms();
    println!(
        "agent run: decode {:.2} ms (capture thread), preprocess {:.2} ms, inference {:.2} ms, postprocess {:.3} ms, publish {:.3} ms; \
         inference-thread work besides the network = {:.2}% of inference; {:.2} frames/s steady ({} frames, {} dropped)",
        m[0],
        m[1],
        m[2],
        m[3],
        m[4],
        100.0 * (m[1] + m[3]) / m[2],
        stats.steady_fps(),
        stats.processed,
        stats.dropped
    );

    let mut cmd = std::process::Command::new(&py);
    cmd.arg(common::repo().join("tests/models/python_pipeline.py"))
        .arg(&model_path)
        .args(&images)
        .args(["--frames", &frames.to_string()]);
    if threads > 0 {
        cmd.args(["--threads", &threads.to_string()]);
    }
    match cmd.output() {
        Ok(o) if o.status.success() => print!("python: {}", String::from_utf8_lossy(&o.stdout)),
        Ok(o) => println!(
            "python pipeline failed (needs opencv-python-headless): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => println!("python pipeline not run: {e}"),
    }
    println!(
        "load average: {}",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
}

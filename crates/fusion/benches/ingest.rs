//! Ingest + localize + track throughput: one drone frame of K ball detections (homography) and
//! one ground-robot frame (homography + pinhole), advanced after each frame.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sarmap_fusion::{Fusion, FusionConfig, RobotConfig, RobotKind};
use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, Intrinsics, Message, PROTOCOL_VERSION,
    Transform,
};

const T0: i64 = 1_760_000_000_000_000_000;

fn drone_camera() -> CameraInfo {
    // Looking straight down from 3 m: u = 960 + 1000 x / 3, v = 540 - 1000 y / 3.
    let s = 3.0 / 1000.0;
    CameraInfo {
        v: PROTOCOL_VERSION,
        robot: "drone".into(),
        camera: "cam0".into(),
        stamp_ns: T0 - 1,
        width: 1920,
        height: 1080,
        intrinsics: Intrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 960.0,
            cy: 540.0,
            skew: 0.0,
        },
        distortion: Distortion::default(),
        camera_to_body: Transform {
            translation: [0.0; 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
        },
        ground_homography: Some([[s, 0.0, -960.0 * s], [0.0, -s, 540.0 * s], [0.0, 0.0, 1.0]]),
        ground_z_m: 0.0,
    }
}

fn frame(k: u64, n: usize) -> Message {
    let detections = (0..n)
        .map(|i| {
            let x = 100.0 + 80.0 * (i % 20) as f64 + (k % 7) as f64;
            let y = 100.0 + 200.0 * (i / 20) as f64;
            Detection {
                class: "sports ball".into(),
                class_id: None,
                score: 0.9,
                bbox: BBox {
                    x_min: x,
                    y_min: y,
                    x_max: x + 70.0,
                    y_max: y + 70.0,
                },
                obb: None,
                keypoints: None,
            }
        })
        .collect();
    Message::Detections(DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: "drone".into(),
        camera: "cam0".into(),
        stamp_ns: T0 + k as i64 * 33_333_333,
        frame: k,
        image_width: 1920,
        image_height: 1080,
        detections,
    })
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("fusion");
    for n in [1usize, 20] {
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("drone_frame_{n}_detections"), |b| {
            let cfg = FusionConfig {
                robots: vec![RobotConfig {
                    id: "drone".into(),
                    kind: RobotKind::Drone,
                    cameras: vec![drone_camera()],
                }],
                ..FusionConfig::default()
            };
            let mut f = Fusion::new(cfg).unwrap();
            let mut k = 0u64;
            b.iter(|| {
                k += 1;
                let m = frame(k, n);
                f.ingest(&m, m.stamp_ns()).unwrap();
                f.advance(m.stamp_ns())
            });
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

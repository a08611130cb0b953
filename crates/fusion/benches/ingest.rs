//! Ingest + localize + track throughput: one drone frame of K ball detections (homography),
//! advanced after each frame; and the server load benchmark's shape without the transport: 100
//! fixed cameras 50 m apart, 20 people each (2000 confirmed tracks), one frame per robot per round.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sarmap_fusion::{Fusion, FusionConfig, KeypointCompleter, RobotConfig, RobotKind};
use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, Intrinsics, Keypoint, Message,
    PROTOCOL_VERSION, Transform,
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
                    noise: None,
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
    many_robots(c);
}

/// The drone camera moved `dx` metres east (pre-multiplying the homography by a translation).
fn shifted_camera(robot: &str, dx: f64) -> CameraInfo {
    let mut c = drone_camera();
    c.robot = robot.into();
    if let Some(h) = c.ground_homography.as_mut() {
        let last = h[2];
        for (x, w) in h[0].iter_mut().zip(last) {
            *x += dx * w;
        }
    }
    c
}

/// A standing person facing the camera, COCO-17 order, as fractions of the box (x right, y down).
const STANDING: [(f64, f64); 17] = [
    (0.50, 0.06),
    (0.53, 0.04),
    (0.47, 0.04),
    (0.57, 0.05),
    (0.43, 0.05),
    (0.72, 0.20),
    (0.28, 0.20),
    (0.80, 0.37),
    (0.20, 0.37),
    (0.82, 0.52),
    (0.18, 0.52),
    (0.64, 0.53),
    (0.36, 0.53),
    (0.63, 0.76),
    (0.37, 0.76),
    (0.62, 0.97),
    (0.38, 0.97),
];

/// `keypoints`: 17 COCO keypoints per person, the legs hidden on even persons and the left arm
/// on odd ones, so every detection is completed.
fn people_frame(robot: &str, k: u64, n: usize, stamp_ns: i64, keypoints: bool) -> Message {
    let detections = (0..n)
        .map(|j| {
            let cx =
                1920.0 * (0.05 + 0.9 * (j as f64 + 0.5) / n as f64) + ((k + j as u64) % 3) as f64;
            let keypoints = keypoints.then(|| {
                STANDING
                    .iter()
                    .enumerate()
                    .map(|(i, (u, v))| {
                        let hidden = if j % 2 == 0 {
                            (13..17).contains(&i)
                        } else {
                            i == 7 || i == 9
                        };
                        (!hidden).then_some(Keypoint(cx - 40.0 + 80.0 * u, 300.0 + 270.0 * v, 0.9))
                    })
                    .collect()
            });
            Detection {
                class: "person".into(),
                class_id: Some(0),
                score: 0.9,
                bbox: BBox {
                    x_min: cx - 40.0,
                    y_min: 300.0,
                    x_max: cx + 40.0,
                    y_max: 570.0,
                },
                obb: None,
                keypoints,
            }
        })
        .collect();
    Message::Detections(DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: robot.into(),
        camera: "cam0".into(),
        stamp_ns,
        frame: k,
        image_width: 1920,
        image_height: 1080,
        detections,
    })
}

fn many_robots(c: &mut Criterion) {
    for (name, keypoints, completer) in [
        ("boxes", false, KeypointCompleter::Gaussian),
        (
            "keypoints_affine_rules",
            true,
            KeypointCompleter::AffineRules,
        ),
        ("keypoints_gaussian", true, KeypointCompleter::Gaussian),
    ] {
        many_robots_with(c, name, keypoints, completer);
    }
}

fn many_robots_with(c: &mut Criterion, name: &str, keypoints: bool, completer: KeypointCompleter) {
    const ROBOTS: usize = 100;
    const PEOPLE: usize = 20;
    let ids: Vec<String> = (0..ROBOTS).map(|i| format!("r{i}")).collect();
    let cfg = FusionConfig {
        robots: ids
            .iter()
            .enumerate()
            .map(|(i, id)| RobotConfig {
                id: id.clone(),
                kind: RobotKind::Fixed,
                cameras: vec![shifted_camera(id, 50.0 * i as f64)],
                noise: None,
            })
            .collect(),
        keypoint_completer: completer,
        ..FusionConfig::default()
    };
    let mut f = Fusion::new(cfg).unwrap();
    let mut k = 0u64;
    // One round = every robot's frame at 30 fps, stamps staggered by 10 µs inside the round as
    // they are when published one after the other; advanced after every frame like a busy server.
    let round = |f: &mut Fusion, k: &mut u64| {
        *k += 1;
        for (i, id) in ids.iter().enumerate() {
            let stamp = T0 + *k as i64 * 33_333_333 + i as i64 * 10_000;
            let m = people_frame(id, *k, PEOPLE, stamp, keypoints);
            f.ingest(&m, stamp).unwrap();
            f.advance(stamp);
        }
    };
    for _ in 0..30 {
        round(&mut f, &mut k);
    }
    assert!(
        f.victims().len() >= ROBOTS * PEOPLE * 9 / 10,
        "the load shape must have its victims confirmed before timing, got {}",
        f.victims().len()
    );
    let mut g = c.benchmark_group("fusion_load_shape");
    g.throughput(Throughput::Elements((ROBOTS * PEOPLE) as u64));
    g.sample_size(10);
    g.bench_function(format!("round_100_robots_x_20_people/{name}"), |b| {
        b.iter(|| round(&mut f, &mut k))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

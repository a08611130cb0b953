//! Decode, NMS, letterbox mapping and keypoints through a real ONNX Runtime session on models
//! with the exact I/O layout and metadata of Ultralytics YOLOv8/11 exports.
#![allow(clippy::unwrap_used)]

mod common;

use std::f32::consts::FRAC_PI_4;

use sarmap_agent::{DecodeConfig, Task};
use sarmap_agent::{Model, ModelConfig, Provider};
use sarmap_agent::{Pipeline, PipelineConfig};
use serde_json::json;

fn load(lib: &std::path::Path, model: std::path::PathBuf) -> Model {
    Model::load(&ModelConfig {
        path: model,
        ort_library: Some(lib.to_path_buf()),
        ..ModelConfig::default()
    })
    .unwrap()
}

fn pipeline(model: Model, decode: DecodeConfig, kpt_min: f32) -> Pipeline {
    Pipeline::new(
        model,
        PipelineConfig {
            robot: "r1".into(),
            camera: "cam0".into(),
            decode,
            keypoint_min_conf: kpt_min,
            undistort: None,
        },
    )
}

/// Network px -> original px for a 1280x720 frame in a 640x640 input: gain 0.5, pad_y 140.
fn orig(x: f64, y: f64) -> (f64, f64) {
    (x / 0.5, (y - 140.0) / 0.5)
}

fn assert_box(b: &sarmap_protocol::BBox, want: [f64; 4]) {
    let got = [b.x_min, b.y_min, b.x_max, b.y_max];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-3, "box {got:?} != {want:?}");
    }
}

fn detect_spec() -> serde_json::Value {
    // Rows: cx, cy, w, h, person, car, dog.
    let out = common::output_json(
        7,
        8,
        &[
            (0, vec![320.0, 320.0, 100.0, 200.0, 0.9, 0.0, 0.0]),
            (1, vec![325.0, 322.0, 100.0, 200.0, 0.8, 0.0, 0.0]), // IoU 0.888 with a0: suppressed
            (2, vec![320.0, 320.0, 100.0, 200.0, 0.0, 0.85, 0.0]), // same box, other class: kept
            (3, vec![100.0, 300.0, 50.0, 50.0, 0.45, 0.0, 0.0]),  // below 0.5
            (4, vec![500.0, 300.0, 60.0, 60.0, 0.0, 0.0, 0.95]),  // dog: filtered out
            (5, vec![600.0, 250.0, 120.0, 100.0, 0.6, 0.0, 0.0]), // crosses the right edge
            (6, vec![200.0, 200.0, 40.0, 40.0, 0.7, 0.65, 0.0]),  // best class: person
        ],
        0.0,
    );
    json!({"task": "detect", "names": ["person", "car", "dog"], "output": out})
}

#[test]
fn detect_decode_nms_class_filter_and_mapping() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let path = common::spec_model(&py, dir.path(), "detect", &detect_spec());
    let model = load(&lib, path.clone());
    assert_eq!(model.info.task, Task::Detect);
    assert_eq!(model.info.names, vec!["person", "car", "dog"]);
    assert_eq!(model.info.imgsz, (640, 640));
    let cfg = DecodeConfig {
        classes: Some(vec![0, 1]),
        ..DecodeConfig::default()
    };
    let mut p = pipeline(model, cfg, 0.0);
    let (df, _) = p.process(&common::frame(1280, 720, 7)).unwrap();
    assert_eq!((df.frame, df.image_width, df.image_height), (7, 1280, 720));
    let got: Vec<(&str, f64)> = df
        .detections
        .iter()
        .map(|d| (d.class.as_str(), d.score))
        .collect();
    let want = [
        ("person", 0.9),
        ("car", 0.85),
        ("person", 0.7),
        ("person", 0.6),
    ];
    assert_eq!(got.len(), want.len(), "{got:?}");
    for ((gc, gs), (wc, ws)) in got.iter().zip(want) {
        assert_eq!(*gc, wc);
        assert!((gs - ws).abs() < 1e-6);
    }
    let b = |x1: f64, y1: f64, x2: f64, y2: f64| {
        let (a, b) = orig(x1, y1);
        let (c, d) = orig(x2, y2);
        [
            a.clamp(0.0, 1280.0),
            b.clamp(0.0, 720.0),
            c.clamp(0.0, 1280.0),
            d.clamp(0.0, 720.0),
        ]
    };
    assert_box(&df.detections[0].bbox, b(270.0, 220.0, 370.0, 420.0));
    assert_box(&df.detections[1].bbox, b(270.0, 220.0, 370.0, 420.0));
    assert_box(&df.detections[2].bbox, b(180.0, 180.0, 220.0, 220.0));
    assert_box(&df.detections[3].bbox, b(540.0, 200.0, 660.0, 300.0));
    assert_eq!(df.detections[3].bbox.x_max, 1280.0, "clipped to the image");
    assert_eq!(df.detections[1].class_id, Some(1));

    // Class-agnostic NMS removes the car on the person's box; max_det cuts the tail.
    let model = load(&lib, path.clone());
    let mut p = pipeline(
        model,
        DecodeConfig {
            agnostic: true,
            max_det: 2,
            ..DecodeConfig::default()
        },
        0.0,
    );
    let (df, _) = p.process(&common::frame(1280, 720, 8)).unwrap();
    let got: Vec<&str> = df.detections.iter().map(|d| d.class.as_str()).collect();
    assert_eq!(got, vec!["dog", "person"]);
}

#[test]
fn pose_keypoints_map_back_and_low_confidence_points_are_null() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let mut a0 = vec![320.0f32, 320.0, 100.0, 200.0, 0.9];
    let mut a1 = vec![322.0f32, 318.0, 100.0, 200.0, 0.8];
    for k in 0..17 {
        let (x, y) = if k == 16 {
            (330.0, 100.0)
        } else {
            (300.0 + k as f32, 250.0 + 2.0 * k as f32)
        };
        a0.extend([x, y, k as f32 / 16.0]);
        a1.extend([0.0, 0.0, 1.0]);
    }
    let out = common::output_json(56, 4, &[(0, a0), (1, a1)], 0.0);
    let spec = json!({"task": "pose", "names": ["person"], "kpt_shape": [17, 3], "output": out});
    let dir = tempfile::tempdir().unwrap();
    let model = load(&lib, common::spec_model(&py, dir.path(), "pose", &spec));
    assert_eq!(model.info.kpt_shape, Some((17, 3)));
    let mut p = pipeline(model, DecodeConfig::default(), 0.1);
    let (df, _) = p.process(&common::frame(1280, 720, 0)).unwrap();
    assert_eq!(
        df.detections.len(),
        1,
        "the overlapping person is suppressed"
    );
    let kps = df.detections[0].keypoints.as_ref().unwrap();
    assert_eq!(kps.len(), 17);
    assert!(
        kps[0].is_none() && kps[1].is_none(),
        "conf 0 and 1/16 are below 0.1"
    );
    for (k, kp) in kps.iter().enumerate().take(16).skip(2) {
        let kp = kp.unwrap();
        let (x, y) = orig(300.0 + k as f64, 250.0 + 2.0 * k as f64);
        assert!(
            (kp.0 - x).abs() < 1e-3 && (kp.1 - y).abs() < 1e-3,
            "kp {k}: {kp:?} vs ({x}, {y})"
        );
        assert!((kp.2 - k as f64 / 16.0).abs() < 1e-6);
    }
    let k16 = kps[16].unwrap();
    assert!(
        (k16.0 - 660.0).abs() < 1e-3 && k16.1 == 0.0,
        "a point in the top padding clips to y = 0: {k16:?}"
    );
    let v = serde_json::to_value(&df).unwrap();
    assert!(
        sarmap_protocol::decode::<sarmap_protocol::DetectionFrame>(
            &serde_json::to_vec(&v).unwrap(),
            Some(sarmap_protocol::Encoding::Json),
            "DetectionFrame"
        )
        .is_ok()
    );
}

fn rotated_half_extents(w: f64, h: f64, a: f64) -> (f64, f64) {
    let (s, c) = a.sin_cos();
    (
        (c.abs() * w + s.abs() * h) / 2.0,
        (s.abs() * w + c.abs() * h) / 2.0,
    )
}

#[test]
fn obb_rotated_nms_regularisation_and_hull_box() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    // Rows: cx, cy, w, h, plane, ship, angle.
    let out = common::output_json(
        7,
        5,
        &[
            (0, vec![300.0, 300.0, 100.0, 100.0, 0.9, 0.0, 0.0]),
            // Same square turned 45°: rotated IoU = oct / (2 - oct) = 0.7071 (suppressed at 0.7);
            // the axis-aligned hulls' IoU would be 0.5 (kept).
            (1, vec![300.0, 300.0, 100.0, 100.0, 0.8, 0.0, FRAC_PI_4]),
            (2, vec![100.0, 500.0, 80.0, 40.0, 0.0, 0.7, 0.3]),
            (3, vec![500.0, 100.0, 40.0, 80.0, 0.0, 0.6, 0.2]), // w < h: swapped, angle + pi/2
        ],
        0.0,
    );
    let spec = json!({"task": "obb", "names": ["plane", "ship"], "output": out});
    let dir = tempfile::tempdir().unwrap();
    let path = common::spec_model(&py, dir.path(), "obb", &spec);
    let mut p = pipeline(load(&lib, path.clone()), DecodeConfig::default(), 0.0);
    let (df, _) = p.process(&common::frame(640, 640, 0)).unwrap();
    let scores: Vec<f64> = df
        .detections
        .iter()
        .map(|d| (d.score * 100.0).round())
        .collect();
    assert_eq!(scores, vec![90.0, 70.0, 60.0]);
    let ship = df.detections[1].obb.unwrap();
    assert!((ship.cx - 100.0).abs() < 1e-4 && (ship.cy - 500.0).abs() < 1e-4);
    assert!(
        (ship.width - 80.0).abs() < 1e-4
            && (ship.height - 40.0).abs() < 1e-4
            && (ship.angle_rad - 0.3).abs() < 1e-6
    );
    let (ex, ey) = rotated_half_extents(80.0, 40.0, 0.3);
    assert_box(
        &df.detections[1].bbox,
        [100.0 - ex, 500.0 - ey, 100.0 + ex, 500.0 + ey],
    );
    let reg = df.detections[2].obb.unwrap();
    assert!((reg.width - 80.0).abs() < 1e-4 && (reg.height - 40.0).abs() < 1e-4);
    assert!((reg.angle_rad - (0.2 + std::f64::consts::FRAC_PI_2)).abs() < 1e-6);

    let mut p = pipeline(
        load(&lib, path),
        DecodeConfig {
            iou: 0.72,
            ..DecodeConfig::default()
        },
        0.0,
    );
    let (df, _) = p.process(&common::frame(640, 640, 0)).unwrap();
    assert_eq!(
        df.detections.len(),
        4,
        "IoU 0.7071 is below 0.72: both squares kept"
    );
}

#[test]
fn gpu_provider_on_a_cpu_only_runtime_falls_back_to_cpu_with_the_same_output() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let path = common::spec_model(&py, dir.path(), "detect", &detect_spec());
    let frame = common::frame(1280, 720, 3);
    let cpu = pipeline(load(&lib, path.clone()), DecodeConfig::default(), 0.0)
        .process(&frame)
        .unwrap()
        .0;
    assert!(!cpu.detections.is_empty());
    // PyPI's `onnxruntime` wheel has neither provider: the agent must keep running on CPU.
    for want in [Provider::Cuda, Provider::Tensorrt] {
        let model = Model::load(&ModelConfig {
            path: path.clone(),
            ort_library: Some(lib.clone()),
            provider: want,
            ..ModelConfig::default()
        })
        .unwrap();
        assert_eq!(model.provider, Provider::Cpu, "{want:?}");
        let got = pipeline(model, DecodeConfig::default(), 0.0)
            .process(&frame)
            .unwrap()
            .0;
        assert_eq!(got.detections, cpu.detections, "{want:?}");
    }
}

#[test]
fn missing_runtime_error_names_the_fix() {
    let err = Model::load(&ModelConfig {
        path: "x.onnx".into(),
        ort_library: Some("/nonexistent/libonnxruntime.so.1.32.0".into()),
        ..ModelConfig::default()
    })
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("pip install onnxruntime") && msg.contains("ORT_DYLIB_PATH"),
        "{msg}"
    );
}

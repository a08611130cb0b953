//! `sarmap altitude` end to end: protocol detection frames of cars rendered from known heights go
//! through the real binary; the printed heights and the fitted focal length match the truth.
#![allow(clippy::unwrap_used)]

use sarmap_geometry::PinholeCamera;
use sarmap_navigation::{CameraAttitude, GroundVehicle, obb_of_quad, project_vehicle};
use sarmap_protocol::*;
use std::process::Command;

const F_TRUE: f64 = 1416.0;

fn camera_info(f: f64) -> CameraInfo {
    CameraInfo {
        v: 1,
        robot: "uav1".into(),
        camera: "down".into(),
        stamp_ns: 0,
        width: 1920,
        height: 1080,
        intrinsics: Intrinsics {
            fx: f,
            fy: f,
            cx: 960.0,
            cy: 540.0,
            skew: 0.0,
        },
        distortion: Distortion::default(),
        camera_to_body: Transform::default(),
        ground_homography: None,
        ground_z_m: 0.0,
    }
}

/// One frame of six parked cars seen straight down from `height` m, as a JSON line carrying the
/// known height the way `--fit-focal` expects it.
fn frame_line(frame: u64, height: f64) -> String {
    let cam = PinholeCamera::ideal(1920, 1080, F_TRUE, F_TRUE, 960.0, 540.0).unwrap();
    let att = CameraAttitude {
        pitch_from_nadir_rad: 0.0,
        roll_rad: 0.0,
    };
    let mut detections = Vec::new();
    for (i, (fw, left, yaw)) in [
        (-6.0, -8.0, 0.1),
        (-3.0, 4.0, 1.2),
        (0.0, 0.0, 0.0),
        (3.0, -5.0, 2.0),
        (6.0, 7.0, 0.6),
        (2.0, 10.0, 1.5),
    ]
    .into_iter()
    .enumerate()
    {
        let v = GroundVehicle {
            forward_m: fw,
            left_m: left,
            length_m: 4.5,
            width_m: 1.85,
            plane_height_m: 0.8,
            yaw_rad: yaw,
        };
        let Some(quad) = project_vehicle(&cam, &att, height, &v) else {
            continue;
        };
        let obb = obb_of_quad(&quad, "car", 0.9);
        let xs = quad.iter().map(|p| p.x);
        let ys = quad.iter().map(|p| p.y);
        let bbox = BBox {
            x_min: xs.clone().fold(f64::INFINITY, f64::min),
            x_max: xs.fold(f64::NEG_INFINITY, f64::max),
            y_min: ys.clone().fold(f64::INFINITY, f64::min),
            y_max: ys.fold(f64::NEG_INFINITY, f64::max),
        };
        if bbox.x_min < 0.0 || bbox.y_min < 0.0 || bbox.x_max > 1920.0 || bbox.y_max > 1080.0 {
            continue;
        }
        detections.push(Detection {
            class: "car".into(),
            class_id: Some(i as u32),
            score: 0.9,
            bbox,
            obb: Some(OrientedBox {
                cx: obb.cx,
                cy: obb.cy,
                width: obb.w,
                height: obb.h,
                angle_rad: obb.angle_rad,
            }),
            keypoints: None,
        });
    }
    assert!(
        detections.len() >= 4,
        "scene must keep most cars in view at {height} m"
    );
    let f = DetectionFrame {
        v: 1,
        robot: "uav1".into(),
        camera: "down".into(),
        stamp_ns: 1_000_000_000 * frame as i64,
        frame,
        image_width: 1920,
        image_height: 1080,
        detections,
    };
    let mut v = serde_json::to_value(f).unwrap();
    v["known_height_m"] = height.into();
    v.to_string()
}

fn sarmap(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "sarmap {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn heights_and_focal_are_recovered_through_the_binary() {
    let dir = tempfile_dir();
    let heights = [30.0, 36.0, 45.0];
    let lines: Vec<String> = heights
        .iter()
        .enumerate()
        .map(|(i, h)| frame_line(i as u64, *h))
        .collect();
    let frames = dir.join("frames.jsonl");
    std::fs::write(&frames, lines.join("\n") + "\n").unwrap();
    let cam_true = dir.join("cam.json");
    std::fs::write(
        &cam_true,
        serde_json::to_string(&camera_info(F_TRUE)).unwrap(),
    )
    .unwrap();

    let out = sarmap(&[
        "altitude",
        frames.to_str().unwrap(),
        "--camera",
        cam_true.to_str().unwrap(),
        "--json",
    ]);
    let rows: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 3);
    for (row, h) in rows.iter().zip(heights) {
        let est = row["estimate"]["height_m"].as_f64().unwrap();
        let sigma = row["estimate"]["sigma_m"].as_f64().unwrap();
        assert!((est - h).abs() < 0.05 * h, "estimated {est} m for {h} m");
        assert!(sigma > 0.0 && sigma < 0.1 * h, "sigma {sigma} at {h} m");
    }

    // A camera model that is 15 % off: the fit brings the focal length back to the true one.
    let cam_wrong = dir.join("cam_wrong.json");
    std::fs::write(
        &cam_wrong,
        serde_json::to_string(&camera_info(1200.0)).unwrap(),
    )
    .unwrap();
    let out = sarmap(&[
        "altitude",
        frames.to_str().unwrap(),
        "--camera",
        cam_wrong.to_str().unwrap(),
        "--fit-focal",
        "--json",
    ]);
    let fit: serde_json::Value = serde_json::from_str(&out).unwrap();
    let f = fit["focal_px"].as_f64().unwrap();
    assert!((f - F_TRUE).abs() < 0.01 * F_TRUE, "fitted {f} px");
    assert_eq!(fit["used"].as_u64().unwrap(), 3);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let dir = tempfile_dir();
    let frames = dir.join("bad.jsonl");
    std::fs::write(&frames, "{\"v\": 1, \"robot\": \"uav1\"}\n").unwrap();
    let cam = dir.join("cam.json");
    std::fs::write(&cam, serde_json::to_string(&camera_info(F_TRUE)).unwrap()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args([
            "altitude",
            frames.to_str().unwrap(),
            "--camera",
            cam.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("line 1") && err.contains("missing field"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!(
        "sarmap-altitude-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

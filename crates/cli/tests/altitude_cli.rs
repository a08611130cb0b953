//! `sarmap altitude` end to end: protocol detection frames of cars rendered from known heights go
//! through the real binary; the printed heights and the fitted focal length match the truth.
#![allow(clippy::unwrap_used)]

use sarmap_geometry::PinholeCamera;
use sarmap_navigation::{
    AxisBox, CameraAttitude, GroundVehicle, axis_box_of_vehicle, obb_of_quad, project_vehicle,
};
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
        "--pitch-from-nadir-deg",
        "0",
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

/// Axis-aligned boxes of cars parked over the image seen from `height` m at `pitch_deg`, the
/// last one cut by the bottom border.
fn axis_scene(height: f64, pitch_deg: f64, cars: usize) -> Vec<AxisBox> {
    let cam = PinholeCamera::ideal(1920, 1080, F_TRUE, F_TRUE, 960.0, 540.0).unwrap();
    let att = CameraAttitude {
        pitch_from_nadir_rad: pitch_deg.to_radians(),
        roll_rad: 0.0,
    };
    let mut out = Vec::new();
    for k in 1..200 {
        if out.len() >= cars {
            break;
        }
        let px = nalgebra::Point2::new(
            200.0 + 1500.0 * (k as f64 * 0.618_034).fract(),
            120.0 + 840.0 * (k as f64 * 0.754_878).fract(),
        );
        let rl = att.camera_to_level() * cam.pixel_to_ray(&px).unwrap().into_inner();
        let t = (height - 0.8) / -rl.z;
        let v = GroundVehicle {
            forward_m: t * rl.x,
            left_m: t * rl.y,
            length_m: 4.5,
            width_m: 1.85,
            plane_height_m: 0.8,
            yaw_rad: 0.5 * k as f64,
        };
        if let Some(b) = axis_box_of_vehicle(&cam, &att, height, &v, 1.5, "car", 0.9)
            .filter(|b| b.x_min > 3.0 && b.y_min > 3.0 && b.x_max < 1917.0 && b.y_max < 1077.0)
        {
            out.push(b);
        }
    }
    // A car half out of the image: its box ends on the border.
    let mut cut = out[0].clone();
    let bh = cut.y_max - cut.y_min;
    cut.y_max = 1080.0;
    cut.y_min = 1080.0 - 0.4 * bh;
    out.push(cut);
    out
}

#[test]
fn axis_aligned_coco_and_voc_annotations() {
    let dir = tempfile_dir().join("axis");
    std::fs::create_dir_all(&dir).unwrap();
    let cam = dir.join("cam.json");
    std::fs::write(&cam, serde_json::to_string(&camera_info(F_TRUE)).unwrap()).unwrap();
    let heights = [12.0, 25.0, 40.0];
    let mut images = Vec::new();
    let mut annotations = Vec::new();
    for (i, h) in heights.iter().enumerate() {
        images.push(serde_json::json!({
            "id": i + 1, "file_name": format!("{i}.jpg"), "width": 1920, "height": 1080,
            "known_height_m": h,
        }));
        for b in axis_scene(*h, 0.0, 6) {
            annotations.push(serde_json::json!({
                "id": annotations.len() + 1, "image_id": i + 1, "category_id": 3, "iscrowd": 0,
                "bbox": [b.x_min, b.y_min, b.x_max - b.x_min, b.y_max - b.y_min],
            }));
        }
    }
    let coco = serde_json::json!({
        "images": images, "annotations": annotations,
        "categories": [{"id": 1, "name": "person"}, {"id": 3, "name": "car"}],
    });
    let coco_file = dir.join("cars.json");
    std::fs::write(&coco_file, coco.to_string()).unwrap();
    let out = sarmap(&[
        "altitude",
        coco_file.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--pitch-from-nadir-deg",
        "0",
        "--json",
    ]);
    let rows: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 3);
    for (row, h) in rows.iter().zip(heights) {
        let e = &row["estimate"];
        let (est, sigma) = (
            e["height_m"].as_f64().unwrap(),
            e["sigma_m"].as_f64().unwrap(),
        );
        assert!((est - h).abs() < 0.06 * h, "{row}");
        assert!((est - h).abs() < 2.0 * sigma, "{row}");
        // Six whole cars used; the cut one skipped.
        assert_eq!(
            (e["used"].as_u64(), e["filtered"].as_u64()),
            (Some(6), Some(1)),
            "{row}"
        );
    }

    // Pascal VOC, a folder of files; the annotator's truncated flag is honoured.
    let voc = dir.join("voc");
    std::fs::create_dir_all(&voc).unwrap();
    let objects: String = axis_scene(25.0, 0.0, 4)
        .iter()
        .enumerate()
        .map(|(k, b)| {
            // The first car is flagged truncated although its box looks whole.
            format!(
                "<object><name>car</name><truncated>{}</truncated><bndbox><xmin>{}</xmin><ymin>{}</ymin><xmax>{}</xmax><ymax>{}</ymax></bndbox></object>",
                u8::from(k == 0), b.x_min, b.y_min, b.x_max, b.y_max
            )
        })
        .collect();
    std::fs::write(
        voc.join("a.xml"),
        format!("<annotation><filename>a.jpg</filename><size><width>1920</width><height>1080</height><depth>3</depth></size>{objects}</annotation>"),
    )
    .unwrap();
    let out = sarmap(&[
        "altitude",
        voc.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--pitch-from-nadir-deg",
        "0",
        "--json",
    ]);
    let row: serde_json::Value = serde_json::from_str(out.lines().next().unwrap()).unwrap();
    let e = &row["estimate"];
    assert!(
        (e["height_m"].as_f64().unwrap() - 25.0).abs() < 1.5,
        "{row}"
    );
    assert_eq!(
        (e["used"].as_u64(), e["filtered"].as_u64()),
        (Some(3), Some(2)),
        "{row}"
    );

    // Boxes drawn on another image size than the camera's: refused, not mis-read.
    std::fs::write(
        voc.join("b.xml"),
        "<annotation><size><width>1280</width><height>720</height></size></annotation>",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args([
            "altitude",
            voc.to_str().unwrap(),
            "--camera",
            cam.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("1280x720") && err.contains("1920x1080"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn oblique_frames_of_unknown_tilt_are_refused_or_covered_and_do_not_bend_the_focal() {
    let dir = tempfile_dir().join("oblique");
    std::fs::create_dir_all(&dir).unwrap();
    let cam = dir.join("cam.json");
    std::fs::write(&cam, serde_json::to_string(&camera_info(F_TRUE)).unwrap()).unwrap();
    // Two cars per frame at 35° from nadir, the tilt not given: too few to tell the tilt.
    let heights = [10.0, 18.0, 30.0];
    let lines: String = heights
        .iter()
        .enumerate()
        .map(|(i, h)| {
            let detections: Vec<Detection> = axis_scene(*h, 35.0, 2)[..2]
                .iter()
                .map(|b| Detection {
                    class: "car".into(),
                    class_id: None,
                    score: 0.9,
                    bbox: BBox {
                        x_min: b.x_min,
                        y_min: b.y_min,
                        x_max: b.x_max,
                        y_max: b.y_max,
                    },
                    obb: None,
                    keypoints: None,
                })
                .collect();
            let f = DetectionFrame {
                v: 1,
                robot: "uav1".into(),
                camera: "down".into(),
                stamp_ns: i as i64,
                frame: i as u64,
                image_width: 1920,
                image_height: 1080,
                detections,
            };
            let mut v = serde_json::to_value(f).unwrap();
            v["known_height_m"] = (*h).into();
            v.to_string() + "\n"
        })
        .collect();
    let file = dir.join("oblique.jsonl");
    std::fs::write(&file, lines).unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "altitude",
            file.to_str().unwrap(),
            "--camera",
            cam.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_sarmap"))
            .args(&args)
            .output()
            .unwrap()
    };
    let out = run(&["--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for (line, h) in String::from_utf8(out.stdout).unwrap().lines().zip(heights) {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        match r["estimate"].as_object() {
            Some(e) => {
                let (est, s) = (
                    e["height_m"].as_f64().unwrap(),
                    e["sigma_m"].as_f64().unwrap(),
                );
                assert!((est - h).abs() <= 2.0 * s, "a wrong confident number: {r}");
            }
            None => assert!(r["reason"].is_string(), "{r}"),
        }
    }
    // The tally names what was refused.
    let tally = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(tally.contains("3 frames:"), "{tally}");
    // Told nadir, they are confidently wrong: the reason the tilt must not be assumed.
    let out = run(&["--json", "--pitch-from-nadir-deg", "0"]);
    let worst = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .zip(heights)
        .filter_map(|(l, h)| {
            let r: serde_json::Value = serde_json::from_str(l).unwrap();
            r["estimate"]["height_m"]
                .as_f64()
                .map(|e| (e - h).abs() / h)
        })
        .fold(0.0, f64::max);
    assert!(worst > 0.15, "{worst}");
    // A focal fit on them refuses: tilt and focal length cannot be separated.
    let out = run(&["--fit-focal"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot be separated"), "{err}");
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

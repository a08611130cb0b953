#![allow(clippy::unwrap_used)]
//! The foreign-streams importer and metrics on the real files of
//! `shared/data/cyberzoo-foreign` (skipped with a message when `shared/` is absent), and the
//! Rust port of its metrics.py checked against metrics.py itself (numpy + shapely).

use sarmap_eval::*;
use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use sarmap_fusion::RobotKind;
use sarmap_protocol::{Message, Validate};

fn data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/cyberzoo-foreign");
    if p.join("README.md").is_file() {
        return Some(p);
    }
    assert!(
        std::env::var_os("SARMAP_REQUIRE_EXTERNAL").is_none(),
        "shared/data/cyberzoo-foreign is missing"
    );
    eprintln!("SKIP: shared/data/cyberzoo-foreign not found beside the repository");
    None
}

fn quat(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]))
}

#[test]
fn real_clip_becomes_valid_protocol_messages_with_the_files_calibration() {
    let Some(d) = data() else { return };
    let dir = d.join("r1.00/seed100");
    let clip = load_clip(&dir).unwrap();
    assert_eq!((clip.scenario.as_str(), clip.seed), ("r1.00", Some(100)));
    assert_eq!(clip.radius_m, Some(1.0));
    assert_eq!(clip.truth.len(), 3001);
    assert_eq!(clip.ids_of(RobotKind::Ground), vec!["ground".to_string()]);
    assert_eq!(clip.ids_of(RobotKind::Drone), vec!["air".to_string()]);
    assert_eq!(clip.robot("ground").unwrap().frames.len(), 450);
    assert_eq!(clip.robot("air").unwrap().frames.len(), 900);

    for r in &clip.robots {
        let raw: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{}.calib.json", r.calib.robot))).unwrap(),
        )
        .unwrap();
        let info = camera_info(&r.calib, 5);
        // The homography is passed on bit for bit.
        let h: [[f64; 3]; 3] =
            serde_json::from_value(raw["homography_image_to_ground"].clone()).unwrap();
        assert_eq!(info.ground_homography, Some(h));
        assert_eq!(info.intrinsics.fx, raw["fx"].as_f64().unwrap());
        assert_eq!(info.intrinsics.cx, raw["cx"].as_f64().unwrap());
        assert_eq!((info.width, info.height), (r.calib.width, r.calib.height));
        // It maps the clicked pixels to the clicked floor points (a check on the file, so the
        // server's reading of it is the only thing left to get right).
        let hm = Matrix3::from_row_slice(&h.concat());
        let img: Vec<[f64; 2]> = serde_json::from_value(raw["calib_points_image"].clone()).unwrap();
        let world: Vec<[f64; 2]> =
            serde_json::from_value(raw["calib_points_world"].clone()).unwrap();
        for (p, w) in img.iter().zip(&world) {
            let q = hm * Vector3::new(p[0], p[1], 1.0);
            assert!((q.x / q.z - w[0]).abs() < 1e-6 && (q.y / q.z - w[1]).abs() < 1e-6);
        }
        // Body pose · camera → body = R_wc, the body level (yaw only) and at the camera.
        let pose = robot_pose(&r.calib, 5);
        let body = quat(pose.orientation);
        let c2w = body * quat(info.camera_to_body.rotation);
        let want = Matrix3::from_row_slice(&r.calib.r_wc.concat());
        assert!((c2w.to_rotation_matrix().matrix() - want).abs().max() < 1e-12);
        let up = body * Vector3::z();
        assert!((up - Vector3::z()).norm() < 1e-12, "body not level: {up}");
        assert_eq!(pose.position_enu, Some(r.calib.position));
        // Both robots look north (+y): the ground robot along it, the drone's image top.
        let fwd = body * Vector3::x();
        assert!(
            (fwd - Vector3::y()).norm() < 1e-12,
            "{}: {fwd}",
            r.calib.robot
        );
    }

    let opts = ImportOptions::default();
    let msgs = messages(&clip, &[], &opts).unwrap();
    assert!(msgs.windows(2).all(|w| w[0].0 <= w[1].0));
    let mut frames = 0;
    for (t, m) in &msgs {
        m.validate().unwrap_or_else(|e| panic!("{}: {e}", m.kind()));
        assert_eq!(*t, m.stamp_ns());
        if let Message::Detections(f) = m {
            frames += 1;
            assert_eq!(f.camera, CAMERA_ID);
        }
    }
    assert_eq!(frames, 1350);
    // The second ground frame, by hand from the file.
    let f = msgs
        .iter()
        .find_map(|(_, m)| match m {
            Message::Detections(f) if f.robot == "ground" && f.frame == 1 => Some(f),
            _ => None,
        })
        .unwrap();
    assert_eq!(f.stamp_ns, opts.epoch_ns + 87_831_000);
    assert_eq!(f.detections[0].class, "sports ball");
    assert_eq!(f.detections[0].score, 0.769);
    assert_eq!(
        [
            f.detections[0].bbox.x_min,
            f.detections[0].bbox.y_min,
            f.detections[0].bbox.x_max,
            f.detections[0].bbox.y_max
        ],
        [444.58, 225.49, 468.07, 250.8]
    );
    // Every frame is preceded by a camera model and a pose of its robot.
    let first_frame = msgs
        .iter()
        .position(|(_, m)| matches!(m, Message::Detections(_)))
        .unwrap();
    let before: Vec<&str> = msgs[..first_frame].iter().map(|(_, m)| m.kind()).collect();
    assert!(
        before.iter().filter(|k| **k == "camera").count() == 2,
        "{before:?}"
    );
    assert!(
        before.iter().filter(|k| **k == "pose").count() == 2,
        "{before:?}"
    );
    // A robot subset and a duration cut.
    let short = messages(
        &clip,
        &["air".to_string()],
        &ImportOptions {
            duration_s: Some(5.0),
            ..opts
        },
    )
    .unwrap();
    assert!(short.iter().all(|(_, m)| m.robot() == "air"));
    assert_eq!(
        short
            .iter()
            .filter(|(_, m)| matches!(m, Message::Detections(_)))
            .count(),
        150
    );
    assert!(messages(&clip, &["ugv".to_string()], &opts).is_err());
}

#[test]
fn every_clip_is_listed_and_the_reference_table_is_read() {
    let Some(d) = data() else { return };
    let clips = list_clips(&d, None).unwrap();
    assert_eq!(clips.len(), 15, "{clips:?}");
    assert!(clips.iter().all(|c| c.0 != "calibration"));
    let some = list_clips(&d, Some(&[101])).unwrap();
    assert_eq!(some.len(), 5);
    assert_eq!(
        list_clips(&d.join("r0.75/seed102"), None).unwrap()[0].0,
        "r0.75"
    );
    assert_eq!(list_clips(&d.join("r0.75"), None).unwrap().len(), 3);
    let rows = parse_reference_table(&std::fs::read_to_string(d.join("README.md")).unwrap());
    assert_eq!(rows.len(), 15);
    let ss = rows
        .iter()
        .find(|r| r.scenario == "r1.00" && r.tracker == "stonesoup")
        .unwrap();
    assert_eq!(ss.rmse_r_pct, (10.6, 0.4));
    assert_eq!(ss.max_err_m, (0.26, 0.0));
    assert_eq!(ss.mean_err_m, (0.093, 0.004));
    assert_eq!(ss.area_pct, (99.8, 0.3));
}

#[test]
fn malformed_files_get_errors_naming_file_and_line() {
    let good = r#"{"robot":"x","width":10,"height":10,"fps":15,"fx":5,"fy":5,"cx":5,"cy":5,
        "position":[0,0,1],"R_wc":[[1,0,0],[0,1,0],[0,0,1]],
        "homography_image_to_ground":[[1,0,0],[0,1,0],[0,0,1]]}"#;
    assert!(parse_calib(good, "x.calib.json").is_ok());
    let euler = good.replace(
        "[[1,0,0],[0,1,0],[0,0,1]],\n",
        "[[1,0,0],[0,1,0],[0,0,2]],\n",
    );
    let e = parse_calib(&euler, "x.calib.json").unwrap_err().to_string();
    assert!(e.contains("x.calib.json") && e.contains("R_wc"), "{e}");
    let e = parse_calib(&good.replace("\"fx\":5", "\"fx\":-5"), "c")
        .unwrap_err()
        .to_string();
    assert!(e.contains("fx"), "{e}");
    let lines = "{\"robot\":\"x\",\"stamp\":0.1,\"frame\":0,\"width\":10,\"height\":10,\"detections\":[]}\n{\"robot\":\"x\",\"stamp\":\"late\"}\n";
    let e = parse_frames(lines, "x.jsonl").unwrap_err().to_string();
    assert!(e.contains("x.jsonl line 2"), "{e}");
    let e = parse_truth("stamp,x,y\n0.0,1,2\n0.0,1,2\n", "gt.csv")
        .unwrap_err()
        .to_string();
    assert!(e.contains("gt.csv line 3"), "{e}");
    assert!(parse_truth("stamp,x,y\n0.0,1\n", "gt.csv").is_err());
    assert!(load_clip(Path::new("/nonexistent/seed1")).is_err());
}

/// Python with numpy and shapely: `SARMAP_PYTHON`, else the repository's `.venv`.
fn python() -> Option<PathBuf> {
    let candidates: Vec<PathBuf> = std::env::var_os("SARMAP_PYTHON")
        .map(PathBuf::from)
        .into_iter()
        .chain([Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python")])
        .collect();
    for p in candidates {
        let ok = Command::new(&p)
            .args(["-c", "import numpy, shapely"])
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            return Some(p);
        }
    }
    assert!(
        std::env::var_os("SARMAP_REQUIRE_EXTERNAL").is_none(),
        "no Python with numpy and shapely (pip install -r tests/requirements.txt)"
    );
    eprintln!(
        "SKIP: no Python with numpy and shapely (set SARMAP_PYTHON or run deploy/test-all.sh)"
    );
    None
}

/// metrics.py's `evaluate` on an estimate sequence and a clip's gt.csv.
fn metrics_py(
    py: &Path,
    data: &Path,
    est: &[(f64, [f64; 2])],
    gt: &Path,
    r: f64,
) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let ef = dir.path().join("est.json");
    std::fs::write(&ef, serde_json::to_string(est).unwrap()).unwrap();
    let script = r#"
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import metrics
est = json.load(open(sys.argv[2]))
t = np.array([e[0] for e in est], dtype=float)
xy = np.array([e[1] for e in est], dtype=float).reshape(-1, 2)
gt = np.loadtxt(sys.argv[3], delimiter=",", skiprows=1)
print(json.dumps(metrics.evaluate(t, xy, gt, float(sys.argv[4]), 2.0)))
"#;
    let out = Command::new(py)
        .arg("-c")
        .arg(script)
        .arg(data)
        .arg(&ef)
        .arg(gt)
        .arg(r.to_string())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "metrics.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn rel_close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * b.abs().max(1e-9)
}

#[test]
fn rust_metrics_equal_metrics_py_on_the_same_estimates() {
    let Some(d) = data() else { return };
    let Some(py) = python() else { return };
    let clip = load_clip(&d.join("r1.25-cluttered/seed101")).unwrap();
    let gt = d.join("r1.25-cluttered/seed101/gt.csv");
    // The pipeline's own display samples (whatever they are today), and two hostile sequences:
    // every raw box centre pushed through the air homography (noisy, many self-crossings, a
    // clutter jump or two), and a second "victim" alternating far outside the circle.
    let (_, shown) = evaluate_clip(&clip, "both", None, &Default::default()).unwrap();
    let pipeline = estimates(&shown, OFFLINE_EPOCH_NS, Clock::Capture);
    let air = clip.robot("air").unwrap();
    let h = Matrix3::from_row_slice(&air.calib.homography_image_to_ground.concat());
    let raw: Vec<(f64, [f64; 2])> = air
        .frames
        .iter()
        .flat_map(|f| {
            f.detections.iter().map(move |d| {
                let q = h * Vector3::new(
                    (d.bbox[0] + d.bbox[2]) / 2.0,
                    (d.bbox[1] + d.bbox[3]) / 2.0,
                    1.0,
                );
                (f.stamp, [q.x / q.z, q.y / q.z])
            })
        })
        .collect();
    let two: Vec<(f64, [f64; 2])> = raw
        .iter()
        .enumerate()
        .map(|(i, (t, p))| {
            if i % 7 == 3 {
                (*t, [p[0] + 3.0, p[1] - 2.5])
            } else {
                (*t, *p)
            }
        })
        .collect();
    let mut checked = 0;
    for (name, est) in [
        ("pipeline", pipeline),
        ("raw air", raw),
        ("two victims", two),
    ] {
        let want = metrics_py(&py, &d, &est, &gt, 1.25);
        let got = evaluate(&est, &clip.truth, 1.25, 2.0).unwrap();
        assert!(
            rel_close(got.coverage_pct, want["coverage"].as_f64().unwrap()),
            "{name}: coverage {} vs {want}",
            got.coverage_pct
        );
        let Some(e) = got.errors else {
            assert!(want.get("rmse_r").is_none(), "{name}: {want}");
            continue;
        };
        for (what, a, b) in [
            ("rmse_r", e.rmse_r_pct, &want["rmse_r"]),
            ("max_err", e.max_err_m, &want["max_err"]),
            ("mean_err", e.mean_err_m, &want["mean_err"]),
        ] {
            assert!(
                rel_close(a, b.as_f64().unwrap()),
                "{name}: {what} {a} vs {b}"
            );
        }
        let area = want["area"].as_f64().unwrap();
        assert!(
            (e.area_pct - area).abs() <= 0.1,
            "{name}: area {} vs metrics.py {area}",
            e.area_pct
        );
        eprintln!(
            "{name}: {} samples, rust {e:?}, metrics.py {want}",
            est.len()
        );
        checked += 1;
    }
    assert!(checked >= 2, "too few sequences had errors to compare");
}

/// The foreign-stream aim on the three development seeds of every scenario: both robots fused,
/// with each robot's detector noise measured on the folder's calibration clip, at or below Stone
/// Soup's RMSE/r and extreme deviation (means over the same seeds, from the README), and exactly
/// one victim for the one ball in every run. Before the homography-sign, low-camera and noise
/// fixes: 16-27 % RMSE/r and two victims in some runs of r1.00 and r1.25.
#[test]
fn fused_foreign_streams_beat_stone_soup_with_one_victim() {
    let Some(d) = data() else { return };
    let noise = estimate_noise(&load_clip(&find_calibration(&d).unwrap()).unwrap());
    let refs = parse_reference_table(&std::fs::read_to_string(d.join("README.md")).unwrap());
    for scenario in [
        "r0.75",
        "r1.00",
        "r1.25",
        "r1.25-obstacles",
        "r1.25-cluttered",
    ] {
        let (mut rmse, mut max) = (0.0, 0.0);
        let seeds = [100, 101, 102];
        for seed in seeds {
            let clip = load_clip(&d.join(scenario).join(format!("seed{seed}"))).unwrap();
            let (score, _) = evaluate_clip(&clip, "both", None, &noise).unwrap();
            assert_eq!(score.victims, 1, "{scenario}/seed{seed}");
            let e = score.held.errors.unwrap();
            rmse += e.rmse_r_pct / seeds.len() as f64;
            max += e.max_err_m / seeds.len() as f64;
        }
        let ss = refs
            .iter()
            .find(|r| r.scenario == scenario && r.tracker == "stonesoup")
            .unwrap();
        eprintln!(
            "{scenario}: RMSE/r {rmse:.1} % (Stone Soup {:.1}), max {max:.2} m ({:.2})",
            ss.rmse_r_pct.0, ss.max_err_m.0
        );
        assert!(rmse <= ss.rmse_r_pct.0, "{scenario}: {rmse} vs {ss:?}");
        assert!(max <= ss.max_err_m.0, "{scenario}: {max} vs {ss:?}");
    }
}

//! The two real EuRoC stereo pairs (../shared/data/euroc-stereo, no ground truth): the
//! rectification from their YAML calibration aligns rows, disparity depths agree between the
//! pairs after the estimated motion, and the motion is small and reversible.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use sarmap_vo::{
    CalibratedCamera, GrayImage, OrbConfig, Rectifier, StereoConfig, TrackingState, Vo, VoConfig,
    extract, hamming, match_stereo,
};

fn data() -> Option<PathBuf> {
    let d = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/euroc-stereo"
    ));
    if d.join("left_img_0.png").exists() {
        Some(d)
    } else {
        eprintln!("skipped: {} not found", d.display());
        None
    }
}

fn load(d: &Path, name: &str) -> GrayImage {
    let img = image::open(d.join(name)).expect("png").to_luma8();
    let (w, h) = img.dimensions();
    GrayImage::new(w as usize, h as usize, img.into_raw()).expect("image")
}

fn rectifier(d: &Path) -> Rectifier {
    let read = |n: &str| std::fs::read_to_string(d.join(n)).expect("yaml");
    let l = CalibratedCamera::from_euroc_yaml(&read("sensorLeft.yaml")).expect("left calibration");
    let r =
        CalibratedCamera::from_euroc_yaml(&read("sensorRight.yaml")).expect("right calibration");
    Rectifier::new(&l, &r).expect("rectifier")
}

/// Row offsets of unconstrained (brute-force, ratio-tested) left/right matches.
fn row_offsets(l: &GrayImage, r: &GrayImage) -> Vec<f64> {
    let cfg = OrbConfig {
        n_features: 600,
        ..OrbConfig::default()
    };
    let (fl, fr) = (
        extract(l, &cfg).expect("orb"),
        extract(r, &cfg).expect("orb"),
    );
    let mut dy = Vec::new();
    for (kl, dl) in fl
        .keypoints
        .iter()
        .zip(&fl.descriptors)
        .filter(|(k, _)| k.level <= 1)
    {
        let mut best = (u32::MAX, u32::MAX, 0usize);
        for (j, (kr, dr)) in fr.keypoints.iter().zip(&fr.descriptors).enumerate() {
            if kr.level != kl.level {
                continue;
            }
            let h = hamming(dl, dr);
            if h < best.0 {
                best = (h, best.0, j);
            } else if h < best.1 {
                best.1 = h;
            }
        }
        if best.0 < 50 && (best.0 as f64) < 0.8 * best.1 as f64 {
            let kr = &fr.keypoints[best.2];
            if kl.x - kr.x > 0.0 && kl.x - kr.x < 120.0 {
                dy.push((kl.y - kr.y).abs());
            }
        }
    }
    dy.sort_by(f64::total_cmp);
    dy
}

#[test]
fn calibration_gives_the_known_rig_and_rectified_rows_match() {
    let Some(d) = data() else { return };
    let rect = rectifier(&d);
    let rig = rect.rig();
    assert!(
        (rig.baseline - 0.110).abs() < 0.002,
        "baseline {}",
        rig.baseline
    );
    assert!((rig.fx - 457.5).abs() < 2.0);
    let (l, r) = (load(&d, "left_img_0.png"), load(&d, "right_img_0.png"));
    let (rl, rr) = rect.rectify(&l, &r).expect("rectify");
    let dy = row_offsets(&rl, &rr);
    assert!(dy.len() > 40, "{} matches", dy.len());
    let median = dy[dy.len() / 2];
    let p90 = dy[dy.len() * 9 / 10];
    eprintln!(
        "EuRoC rectified rows: {} matches, |dy| median {median:.2} px, p90 {p90:.2} px",
        dy.len()
    );
    assert!(
        median < 0.6 && p90 < 1.5,
        "rectified row offsets: median {median} px, p90 {p90} px"
    );
    // Without rectification the rows are measurably off (the check can fail).
    let raw = row_offsets(&l, &r);
    eprintln!(
        "EuRoC raw rows: {} matches, |dy| median {:.2} px",
        raw.len(),
        raw[raw.len() / 2]
    );
    assert!(
        raw[raw.len() / 2] > median,
        "raw median {} vs rectified {median}",
        raw[raw.len() / 2]
    );
    let wrong = rect.rectify(&GrayImage::new(10, 10, vec![0; 100]).expect("img"), &r);
    assert!(wrong.is_err(), "a wrong-size image is refused");
}

#[test]
fn depths_agree_across_the_pairs_after_the_estimated_motion() {
    let Some(d) = data() else { return };
    let rect = rectifier(&d);
    let rig = rect.rig();
    let p0 = rect
        .rectify(&load(&d, "left_img_0.png"), &load(&d, "right_img_0.png"))
        .expect("rectify 0");
    let p1 = rect
        .rectify(&load(&d, "left_img_1.png"), &load(&d, "right_img_1.png"))
        .expect("rectify 1");
    let mut vo = Vo::stereo(rig, VoConfig::default(), nalgebra::Isometry3::identity()).expect("vo");
    let e0 = vo.track_stereo(&p0.0, &p0.1, 0.0).expect("pair 0");
    let e1 = vo.track_stereo(&p1.0, &p1.1, 0.05).expect("pair 1");
    assert_eq!(e1.state, TrackingState::Tracking);
    assert!(
        e0.inliers > 150 && e1.inliers > 100,
        "{} / {} inliers",
        e0.inliers,
        e1.inliers
    );
    // Small motion between consecutive 20 Hz frames of a hand-flown MAV.
    let t = e1.pose.translation.vector.norm();
    let a = e1.pose.rotation.angle().to_degrees();
    assert!(t < 0.15 && a < 5.0, "motion {t} m, {a}°");
    // Back to pair 0: the pose returns to the start (reversible, so not a lucky fit).
    let back = vo.track_stereo(&p0.0, &p0.1, 0.1).expect("back");
    assert!(
        back.pose.translation.vector.norm() < 0.01 + 0.1 * t,
        "back at {:?}",
        back.pose.translation
    );

    // Depth consistency: points with stereo depth in pair 0, moved by the estimated motion,
    // predict the depth pair 1's own disparity gives for the same feature.
    let cfg = StereoConfig::default();
    let orb = OrbConfig::default();
    let f0 = (
        extract(&p0.0, &orb).expect("orb"),
        extract(&p0.1, &orb).expect("orb"),
    );
    let f1 = (
        extract(&p1.0, &orb).expect("orb"),
        extract(&p1.1, &orb).expect("orb"),
    );
    let u0 = match_stereo(&f0.0, &f0.1, &rig, &cfg);
    let u1 = match_stereo(&f1.0, &f1.1, &rig, &cfg);
    let c1_from_c0 = e1.pose.inverse();
    let mut rel = Vec::new();
    for (i, k) in f0.0.keypoints.iter().enumerate() {
        let Some(ur) = u0[i] else { continue };
        let z0 = rig.bf() / (k.x - ur);
        let p = c1_from_c0 * Point3::from(rig.unproject(k.x, k.y, z0));
        let Some(uv) = rig.project(&Vector3::new(p.x, p.y, p.z)) else {
            continue;
        };
        let best =
            f1.0.keypoints
                .iter()
                .enumerate()
                .filter(|(j, k1)| u1[*j].is_some() && (k1.x - uv.x).hypot(k1.y - uv.y) < 3.0)
                .min_by_key(|(j, _)| hamming(&f0.0.descriptors[i], &f1.0.descriptors[*j]));
        let Some((j, k1)) = best else { continue };
        if hamming(&f0.0.descriptors[i], &f1.0.descriptors[j]) > 50 {
            continue;
        }
        let z1 = rig.bf() / (k1.x - u1[j].unwrap_or(k1.x - 1.0));
        rel.push((z1 - p.z).abs() / p.z);
    }
    rel.sort_by(f64::total_cmp);
    assert!(
        rel.len() > 80,
        "{} features with depth in both pairs",
        rel.len()
    );
    let median = rel[rel.len() / 2];
    let within5 = rel.iter().filter(|&&r| r < 0.05).count() as f64 / rel.len() as f64;
    assert!(
        median < 0.02 && within5 > 0.75,
        "depth disagreement: median {median}, {within5} within 5 %"
    );
    eprintln!(
        "EuRoC: motion {t:.4} m {a:.3}°, {} depth pairs, median rel. depth diff {median:.4}, within 5 %: {within5:.2}",
        rel.len()
    );
}

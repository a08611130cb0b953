//! Agreement with reference results from OpenCV and pymap3d.
//!
//! The fixtures are committed data produced by `tests/fixtures/geometry/make_fixtures.py`
//! (OpenCV `findHomography`, `projectPoints`, `undistortPoints`; pymap3d `geodetic2enu`,
//! `enu2geodetic`, `geodetic2ecef`); these tests need no Python.

// Test helpers outside #[test] fns may unwrap too: a broken fixture should fail loudly.
#![allow(clippy::unwrap_used)]

use nalgebra::{Matrix3, Point2, Point3, Vector3};
use sarmap_geometry::{
    Distortion, EnuFrame, Geodetic, Homography, Intrinsics, PinholeCamera, geodetic_to_ecef,
};
use serde_json::Value;

const HOMOGRAPHY: &str = include_str!("../../../tests/fixtures/geometry/homography.json");
const CAMERA: &str = include_str!("../../../tests/fixtures/geometry/camera.json");
const GEODESY: &str = include_str!("../../../tests/fixtures/geometry/geodesy.json");

fn cases(text: &str) -> Vec<Value> {
    let v: Value = serde_json::from_str(text).unwrap();
    v["cases"].as_array().unwrap().clone()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn points2(v: &Value) -> Vec<Point2<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| Point2::new(f(&p[0]), f(&p[1])))
        .collect()
}

fn mat3(v: &Value) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| f(&v[r][c]))
}

/// Relative Frobenius distance after fixing the projective scale (h33 = 1).
fn rel_diff(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let (a, b) = (a / a[(2, 2)], b / b[(2, 2)]);
    (a - b).norm() / b.norm()
}

/// Largest distance between the two maps over `pts`, relative to the extent of the images.
fn rel_map_diff(a: &Homography, b: &Homography, pts: &[Point2<f64>]) -> f64 {
    let imgs: Vec<_> = pts.iter().map(|p| b.apply(p).unwrap()).collect();
    let extent = imgs
        .iter()
        .flat_map(|p| imgs.iter().map(move |q| (p - q).norm()))
        .fold(0.0, f64::max);
    pts.iter()
        .map(|p| (a.apply(p).unwrap() - b.apply(p).unwrap()).norm())
        .fold(0.0, f64::max)
        / extent
}

fn transfer_cost(h: &Homography, src: &[Point2<f64>], dst: &[Point2<f64>]) -> f64 {
    src.iter()
        .zip(dst)
        .map(|(a, b)| (h.apply(a).unwrap() - b).norm_squared())
        .sum()
}

#[test]
fn homography_matches_opencv_find_homography_method_0() {
    let mut checked = 0;
    for c in cases(HOMOGRAPHY) {
        let kind = c["kind"].as_str().unwrap();
        if kind == "ransac" {
            continue;
        }
        let name = &c["name"];
        let (src, dst) = (points2(&c["src"]), points2(&c["dst"]));
        let cv = Homography {
            m: mat3(&c["opencv"]),
        };
        let truth = Homography {
            m: mat3(&c["truth"]),
        };
        let h = Homography::from_correspondences(&src, &dst).unwrap();
        let rel_cv = rel_diff(&h.m, &cv.m);
        let map_cv = rel_map_diff(&h, &cv, &src);
        let (ours, theirs) = (
            transfer_cost(&h, &src, &dst),
            transfer_cost(&cv, &src, &dst),
        );
        println!(
            "{name}: vs OpenCV matrix {rel_cv:e}, map {map_cv:e}; vs truth {:e}; cost ours/OpenCV {:.6}",
            rel_diff(&h.m, &truth.m),
            ours / theirs
        );
        match kind {
            // Exactly representable, noise-free data: the answer is known.
            "exact" => {
                let rel_truth = rel_diff(&h.m, &truth.m);
                assert!(rel_truth < 1e-9, "{name}: vs truth {rel_truth:e}");
                assert!(rel_cv < 1e-9, "{name}: vs OpenCV {rel_cv:e}");
            }
            // Noise-free up to float32 rounding of dst (~1e-5 px). The perspective entries are
            // then weakly determined and OpenCV's 10-step LM is not fully converged (its cost is
            // up to 1.3 % higher), so compare the maps to 1e-8 of the image extent and require
            // a fit at least as good as OpenCV's.
            "f32" => {
                assert!(map_cv < 1e-8, "{name}: map vs OpenCV {map_cv:e}");
                assert!(
                    ours <= theirs * (1.0 + 1e-6) + 1e-18,
                    "{name}: cost {ours:e} > OpenCV {theirs:e}"
                );
            }
            "noisy" => {
                assert!(map_cv < 1e-6, "{name}: map vs OpenCV {map_cv:e}");
                assert!(
                    ours <= theirs * (1.0 + 1e-12),
                    "{name}: cost {ours:e} > OpenCV {theirs:e}"
                );
            }
            other => panic!("unknown fixture kind {other}"),
        }
        checked += 1;
    }
    assert!(checked >= 11);
}

#[test]
fn ransac_with_30_percent_outliers_matches_opencv_and_truth() {
    let c = cases(HOMOGRAPHY)
        .into_iter()
        .find(|c| c["kind"] == "ransac")
        .unwrap();
    let (src, dst) = (points2(&c["src"]), points2(&c["dst"]));
    let thr = f(&c["threshold"]);
    let bools = |v: &Value| -> Vec<bool> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|b| b.as_bool().unwrap())
            .collect()
    };
    let truth_inlier: Vec<bool> = bools(&c["outlier"]).iter().map(|o| !o).collect();
    let cv_inlier = bools(&c["opencv_inlier"]);
    for seed in [1, 42, 12345] {
        let (h, mask) = Homography::ransac(&src, &dst, thr, 2000, seed).unwrap();
        assert_eq!(
            mask, truth_inlier,
            "seed {seed}: inliers differ from the planted ones"
        );
        assert_eq!(mask, cv_inlier, "seed {seed}: inliers differ from OpenCV's");
        // Inlier noise is 0.3 units (1 sigma): the refit stays within 3 sigma of the true map.
        let truth = Homography {
            m: mat3(&c["truth"]),
        };
        let cv = Homography {
            m: mat3(&c["opencv"]),
        };
        let (si, di): (Vec<_>, Vec<_>) = src
            .iter()
            .zip(&dst)
            .zip(&mask)
            .filter(|(_, k)| **k)
            .map(|((a, b), _)| (*a, *b))
            .unzip();
        for p in &si {
            assert!((h.apply(p).unwrap() - truth.apply(p).unwrap()).norm() < 0.9);
        }
        let (ours, theirs) = (transfer_cost(&h, &si, &di), transfer_cost(&cv, &si, &di));
        assert!(
            ours <= theirs * (1.0 + 1e-9),
            "inlier cost {ours} > OpenCV {theirs}"
        );
    }
}

fn camera_of(c: &Value) -> PinholeCamera {
    let k = mat3(&c["k"]);
    let d: Vec<f64> = c["d"].as_array().unwrap().iter().map(f).collect();
    PinholeCamera::new(
        c["width"].as_u64().unwrap() as u32,
        c["height"].as_u64().unwrap() as u32,
        Intrinsics {
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
            skew: k[(0, 1)],
        },
        Distortion::from_slice(&d).unwrap(),
    )
    .unwrap()
}

#[test]
fn projection_matches_opencv_project_points() {
    for c in cases(CAMERA) {
        let cam = camera_of(&c);
        for (p, q) in c["points_cam"]
            .as_array()
            .unwrap()
            .iter()
            .zip(points2(&c["projected"]))
        {
            let px = cam
                .project(&Point3::new(f(&p[0]), f(&p[1]), f(&p[2])))
                .unwrap();
            assert!((px - q).norm() < 1e-9, "{}: {px} vs OpenCV {q}", c["name"]);
        }
    }
}

#[test]
fn undistortion_matches_opencv_undistort_points() {
    for c in cases(CAMERA) {
        let cam = camera_of(&c);
        for (d, u) in points2(&c["distorted"])
            .iter()
            .zip(points2(&c["undistorted"]))
        {
            let ours = cam.undistort_pixel(d).unwrap();
            // OpenCV iterated to a 1e-12 px reprojection error; ours converges to ~1e-9 px.
            assert!(
                (ours - u).norm() < 1e-6,
                "{}: {d} -> {ours} vs OpenCV {u}",
                c["name"]
            );
            let back = cam.distort_pixel(&ours).unwrap();
            assert!(
                (back - d).norm() < 1e-8,
                "{}: round trip {d} -> {back}",
                c["name"]
            );
        }
    }
}

#[test]
fn enu_matches_pymap3d_to_1mm_at_10km() {
    let mut worst: f64 = 0.0;
    for c in cases(GEODESY) {
        let o = &c["origin"];
        let frame = EnuFrame::new(Geodetic::new(f(&o[0]), f(&o[1]), f(&o[2])).unwrap());
        let enu = c["enu"].as_array().unwrap();
        let geo = c["geodetic"].as_array().unwrap();
        let ecef = c["ecef"].as_array().unwrap();
        for ((e, g), x) in enu.iter().zip(geo).zip(ecef) {
            let e = Vector3::new(f(&e[0]), f(&e[1]), f(&e[2]));
            let g = Geodetic {
                lat_deg: f(&g[0]),
                lon_deg: f(&g[1]),
                alt_m: f(&g[2]),
            };
            let x = Vector3::new(f(&x[0]), f(&x[1]), f(&x[2]));
            let ours_enu = frame.to_enu(&g);
            let ours_geo = frame.to_geodetic(&e);
            // Geodetic differences measured as metres between the ECEF points they denote.
            let geo_err = (geodetic_to_ecef(&ours_geo) - geodetic_to_ecef(&g)).norm();
            let ecef_err = (geodetic_to_ecef(&g) - x).norm();
            let enu_err = (ours_enu - e).norm();
            worst = worst.max(geo_err).max(ecef_err).max(enu_err);
            assert!(enu_err < 1e-3, "to_enu off by {enu_err} m at {e}");
            assert!(geo_err < 1e-3, "to_geodetic off by {geo_err} m at {e}");
            assert!(ecef_err < 1e-3, "geodetic_to_ecef off by {ecef_err} m");
            assert!((ours_geo.alt_m - g.alt_m).abs() < 1e-3);
        }
    }
    println!("worst geodesy disagreement with pymap3d: {worst:e} m");
}

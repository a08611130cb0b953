//! Property tests: round trips and degenerate inputs.

// Test helpers outside #[test] fns may unwrap too: a broken fixture should fail loudly.
#![allow(clippy::unwrap_used)]

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sarmap_geometry::intersect_ground;
use sarmap_geometry::{
    Distortion, EnuFrame, Geodetic, GeometryError, Homography, Intrinsics, PinholeCamera,
    ecef_to_geodetic, geodetic_to_ecef,
};

fn camera() -> impl Strategy<Value = PinholeCamera> {
    (
        400.0..1500.0f64,
        0.9..1.1f64,
        -0.3..0.1f64,
        -0.05..0.1f64,
        -0.002..0.002f64,
        -0.002..0.002f64,
    )
        .prop_map(|(f, aspect, k1, k2, p1, p2)| {
            PinholeCamera::new(
                1280,
                720,
                Intrinsics {
                    fx: f,
                    fy: f * aspect,
                    cx: 640.0,
                    cy: 360.0,
                    skew: 0.0,
                },
                Distortion {
                    k1,
                    k2,
                    p1,
                    p2,
                    k3: 0.0,
                },
            )
            .unwrap()
        })
        // Strong barrel distortion can fold over inside the image (no pre-image exists there,
        // and undistortion rightly errors); keep lenses invertible out to the corners.
        .prop_filter("distortion folds over inside the image", |cam| {
            [(0.0, 0.0), (1280.0, 0.0), (0.0, 720.0), (1280.0, 720.0)]
                .iter()
                .all(|&(x, y)| cam.undistort_pixel(&Point2::new(x, y)).is_ok())
        })
}

/// A homography of the kind a tilted camera produces, with the image rectangle well inside
/// its valid side.
fn homography() -> impl Strategy<Value = Matrix3<f64>> {
    (
        proptest::array::uniform4(-0.3..0.3f64),
        proptest::array::uniform2(-100.0..100.0f64),
        proptest::array::uniform2(-3e-4..3e-4f64),
    )
        .prop_map(|(a, t, g)| {
            Matrix3::new(
                1.0 + a[0],
                a[1],
                t[0],
                a[2],
                1.0 + a[3],
                t[1],
                g[0],
                g[1],
                1.0,
            )
        })
}

fn apply(m: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    let v = m * Vector3::new(p.x, p.y, 1.0);
    Point2::new(v.x / v.z, v.y / v.z)
}

fn image_point() -> impl Strategy<Value = Point2<f64>> {
    (0.0..1280.0f64, 0.0..720.0f64).prop_map(|(x, y)| Point2::new(x, y))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn project_then_undistort_recovers_the_ray(cam in camera(), x in -0.5..0.5f64, y in -0.3..0.3f64, z in 0.5..50.0f64) {
        let p = Point3::new(x * z, y * z, z);
        let px = cam.project(&p).unwrap();
        let ray = cam.pixel_to_ray(&px).unwrap();
        let expect = p.coords.normalize();
        prop_assert!((ray.into_inner() - expect).norm() < 1e-10, "{} vs {}", ray.into_inner(), expect);
    }

    #[test]
    fn undistort_then_distort_is_identity_in_image(cam in camera(), px in image_point()) {
        let u = cam.undistort_pixel(&px).unwrap();
        let back = cam.distort_pixel(&u).unwrap();
        prop_assert!((back - px).norm() < 1e-8, "{px} -> {u} -> {back}");
    }

    #[test]
    fn geodetic_enu_round_trip(lat0 in -89.0..89.0f64, lon0 in -180.0..180.0f64, h0 in -400.0..5000.0f64,
                               e in -20_000.0..20_000.0f64, n in -20_000.0..20_000.0f64, u in -1000.0..5000.0f64) {
        let frame = EnuFrame::new(Geodetic::new(lat0, lon0, h0).unwrap());
        let enu = Vector3::new(e, n, u);
        let g = frame.to_geodetic(&enu);
        let back = frame.to_enu(&g);
        prop_assert!((back - enu).norm() < 1e-6, "{enu} -> {back}");
        let ecef = geodetic_to_ecef(&g);
        let g2 = ecef_to_geodetic(&ecef);
        prop_assert!((geodetic_to_ecef(&g2) - ecef).norm() < 1e-6);
    }

    #[test]
    fn homography_apply_inverse_round_trip(m in homography(), p in image_point()) {
        let h = Homography::from_matrix(m).unwrap();
        let inv = h.inverse().unwrap();
        let q = h.apply(&p).unwrap();
        let back = inv.apply(&q).unwrap();
        prop_assert!((back - p).norm() < 1e-9 * (1.0 + p.coords.norm()), "{p} -> {q} -> {back}");
    }

    #[test]
    fn homography_fit_recovers_truth(m in homography(), pts in proptest::collection::vec(image_point(), 4..30)) {
        let dst: Vec<_> = pts.iter().map(|p| apply(&m, p)).collect();
        match Homography::from_correspondences(&pts, &dst) {
            Ok(h) => {
                for p in &pts {
                    let d = (h.apply(p).unwrap() - apply(&m, p)).norm();
                    prop_assert!(d < 1e-6, "fitted map off by {d} at {p}");
                }
            }
            // Random points may be (near) collinear; that must be the reported reason.
            Err(e) => prop_assert!(matches!(e, GeometryError::DegenerateConfiguration { .. }), "{e}"),
        }
    }

    #[test]
    fn collinear_points_are_rejected(a in -1e3..1e3f64, b in -1e3..1e3f64, dir in 0.0..std::f64::consts::TAU,
                                     ts in proptest::collection::vec(-500.0..500.0f64, 4..20),
                                     m in homography()) {
        let src: Vec<_> = ts.iter().map(|t| Point2::new(a + t * dir.cos(), b + t * dir.sin())).collect();
        let dst: Vec<_> = (0..src.len()).map(|i| Point2::new((i * 37 % 11) as f64 * 10.0, (i * 17 % 7) as f64 * 13.0)).collect();
        prop_assert!(Homography::from_correspondences(&src, &dst).is_err());
        prop_assert!(Homography::from_correspondences(&dst, &src).is_err());
        // Mapped through a real homography, collinear points stay collinear on both sides.
        let mapped: Vec<_> = src.iter().map(|p| apply(&m, p)).collect();
        prop_assert!(Homography::from_correspondences(&src, &mapped).is_err());
    }

    #[test]
    fn non_finite_points_are_rejected(idx in 0usize..6, bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)]) {
        let mut src: Vec<_> = (0..6).map(|i| Point2::new((i % 3) as f64 * 100.0, (i / 3) as f64 * 90.0 + i as f64)).collect();
        let dst = src.clone();
        src[idx].y = bad;
        prop_assert!(
            matches!(Homography::from_correspondences(&src, &dst), Err(GeometryError::NonFinite { .. })),
            "expected a NonFinite error"
        );
    }

    #[test]
    fn ransac_recovers_homography_with_30_percent_outliers(m in homography(), seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 100;
        let src: Vec<_> = (0..n).map(|_| Point2::new(rng.random_range(0.0..1280.0), rng.random_range(0.0..720.0))).collect();
        let mut dst: Vec<_> = src.iter().map(|p| {
            let q = apply(&m, p);
            Point2::new(q.x + rng.random_range(-0.2..0.2), q.y + rng.random_range(-0.2..0.2))
        }).collect();
        let outliers: Vec<usize> = rand::seq::index::sample(&mut rng, n, 30).into_vec();
        for &i in &outliers {
            dst[i].x += rng.random_range(20.0..300.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            dst[i].y += rng.random_range(20.0..300.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        }
        let (h, mask) = Homography::ransac(&src, &dst, 1.5, 2000, seed).unwrap();
        for (i, inlier) in mask.iter().enumerate() {
            prop_assert_eq!(*inlier, !outliers.contains(&i), "point {}", i);
        }
        for p in &src {
            prop_assert!((h.apply(p).unwrap() - apply(&m, p)).norm() < 0.5);
        }
    }

    #[test]
    fn ground_hit_projects_back_to_its_pixel(cam in camera(), px in image_point(), h in 1.0..120.0f64,
                                             pitch in 0.2..1.5f64, yaw in -3.0..3.0f64) {
        // Camera looking `pitch` rad below the horizon: optical z = forward-down, y = down.
        let pose = Isometry3::from_parts(
            Translation3::new(5.0, -3.0, h),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
                * UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2 - pitch, 0.0, 0.0),
        );
        let ray = cam.pixel_to_ray(&px).unwrap();
        match intersect_ground(&pose, &ray, 0.0) {
            Ok(g) => {
                prop_assert!(g.z.abs() < 1e-9 * (1.0 + g.coords.norm()));
                let back = cam.project(&(pose.inverse() * g)).unwrap();
                prop_assert!((back - px).norm() < 1e-6, "{px} -> {g} -> {back}");
            }
            Err(e) => prop_assert!(matches!(e, GeometryError::BehindCamera { .. } | GeometryError::RayParallel { .. }), "{e}"),
        }
    }
}

//! Criterion benchmarks for the hot geometry paths.

// Setup failures in a bench should abort loudly, as in tests.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Matrix3, Point2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sarmap_geometry::{Distortion, EnuFrame, Geodetic, Homography, Intrinsics, PinholeCamera};

fn truth() -> Matrix3<f64> {
    Matrix3::new(0.9, 0.05, 12.0, -0.08, 1.1, -7.0, 2e-4, -1e-4, 1.0)
}

fn map(p: &Point2<f64>) -> Point2<f64> {
    let v = truth() * Vector3::new(p.x, p.y, 1.0);
    Point2::new(v.x / v.z, v.y / v.z)
}

fn bench_homography(c: &mut Criterion) {
    let src4 = [
        Point2::new(10.0, 10.0),
        Point2::new(600.0, 20.0),
        Point2::new(620.0, 470.0),
        Point2::new(5.0, 460.0),
    ];
    let dst4: Vec<_> = src4.iter().map(map).collect();
    c.bench_function("homography_dlt_4pt", |b| {
        b.iter(|| Homography::from_correspondences(black_box(&src4), black_box(&dst4)))
    });

    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let src: Vec<_> = (0..100)
        .map(|_| Point2::new(rng.random_range(0.0..1280.0), rng.random_range(0.0..720.0)))
        .collect();
    let dst: Vec<_> = src
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = map(p);
            let noise = Point2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
            // 30 % gross outliers.
            if i % 10 < 3 {
                Point2::new(q.x + rng.random_range(50.0..300.0), q.y - 80.0)
            } else {
                Point2::new(q.x + noise.x, q.y + noise.y)
            }
        })
        .collect();
    c.bench_function("homography_lsq_lm_70pt", |b| {
        let (s, d): (Vec<_>, Vec<_>) = src
            .iter()
            .zip(&dst)
            .enumerate()
            .filter(|(i, _)| i % 10 >= 3)
            .map(|(_, (a, b))| (*a, *b))
            .unzip();
        b.iter(|| Homography::from_correspondences(black_box(&s), black_box(&d)))
    });
    c.bench_function("homography_ransac_100pt_30pct_outliers", |b| {
        b.iter(|| Homography::ransac(black_box(&src), black_box(&dst), 2.0, 2000, 7))
    });
    let h = Homography::from_correspondences(&src4, &dst4).unwrap();
    c.bench_function("homography_apply", |b| {
        b.iter(|| h.apply(black_box(&Point2::new(320.0, 240.0))))
    });
}

fn bench_camera(c: &mut Criterion) {
    let cam = PinholeCamera::new(
        1920,
        1080,
        Intrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 960.0,
            cy: 540.0,
            skew: 0.0,
        },
        Distortion {
            k1: -0.27,
            k2: 0.08,
            p1: 0.001,
            p2: 0.0015,
            k3: -0.01,
        },
    )
    .unwrap();
    c.bench_function("undistort_pixel_corner", |b| {
        b.iter(|| cam.undistort_pixel(black_box(&Point2::new(1800.0, 1000.0))))
    });
    c.bench_function("pixel_to_ray", |b| {
        b.iter(|| cam.pixel_to_ray(black_box(&Point2::new(700.0, 300.0))))
    });
}

fn bench_geodesy(c: &mut Criterion) {
    let frame = EnuFrame::new(Geodetic::new(46.5197, 6.6323, 372.0).unwrap());
    let g = Geodetic::new(46.55, 6.70, 500.0).unwrap();
    let e = frame.to_enu(&g);
    c.bench_function("geodetic_to_enu", |b| {
        b.iter(|| frame.to_enu(black_box(&g)))
    });
    c.bench_function("enu_to_geodetic", |b| {
        b.iter(|| frame.to_geodetic(black_box(&e)))
    });
}

criterion_group!(benches, bench_homography, bench_camera, bench_geodesy);
criterion_main!(benches);

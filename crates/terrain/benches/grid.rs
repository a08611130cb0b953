//! Benchmarks: one marker estimate, grid insert, GP refresh, height lookup, ray intersection.
#![allow(clippy::unwrap_used)] // Bench setup: any failure should abort the run.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Point2, Point3, Unit, Vector3};
use sarmap_terrain::{
    DroneRange, ElevationGrid, GridConfig, MarkerRays, MarkerSpec, ObservationNoise, Occlusion,
    estimate_marker,
};
use sarmap_terrain::{Pinhole, level_camera_pose};
use std::hint::black_box;

fn grid_with(n_side: usize) -> ElevationGrid {
    let mut g = ElevationGrid::new(GridConfig::new(0.0, 0.0, 0.25, 80, 80)).unwrap();
    let step = 20.0 / n_side as f64;
    for i in 0..n_side {
        for j in 0..n_side {
            let (x, y) = ((i as f64 + 0.5) * step, (j as f64 + 0.5) * step);
            g.insert(x, y, 0.05 * x + 0.1 * (y * 0.7).sin(), 0.01)
                .unwrap();
        }
    }
    g
}

fn benches(c: &mut Criterion) {
    let cam = Pinhole::from_hfov(640, 480, 90f64.to_radians());
    let pose = level_camera_pose(Point3::new(0.0, 0.0, 0.25), 0.0, 0.0);
    let bbox = cam
        .sphere_box(&pose, &Point3::new(3.0, 0.3, 0.5335), 0.0335)
        .unwrap();
    let rays = MarkerRays::from_box(&bbox, Occlusion::None, |p: Point2<f64>| {
        cam.pixel_to_ray(&p)
    })
    .unwrap();
    let noise = ObservationNoise {
        common_shift_sigma_px: 0.5,
        ..ObservationNoise::pixels(0.7, cam.f)
    };
    let drone = DroneRange {
        horizontal_m: 3.015,
        sigma_m: 0.02,
    };
    let spec = MarkerSpec::tennis_ball();
    c.bench_function("estimate_marker (4 rays + drone)", |b| {
        b.iter(|| estimate_marker(black_box(&rays), &spec, &pose, &noise, Some(&drone)).unwrap())
    });
    c.bench_function("grid insert", |b| {
        let mut g = grid_with(1);
        b.iter(|| g.insert(black_box(7.3), black_box(4.1), 0.3, 0.01).unwrap())
    });
    for n_side in [5, 10] {
        let g = grid_with(n_side);
        c.bench_function(
            &format!("grid refresh 80x80, {} markers", n_side * n_side),
            |b| {
                b.iter_batched(
                    || g.clone(),
                    |mut g| g.refresh().unwrap(),
                    criterion::BatchSize::LargeInput,
                )
            },
        );
    }
    // The server's default grid (100 x 100 m at 0.5 m) with 100 markers over a 40 x 40 m site.
    let mut site = ElevationGrid::new(GridConfig::new(-50.0, -50.0, 0.5, 200, 200)).unwrap();
    for i in 0..10 {
        for j in 0..10 {
            let (x, y) = (-20.0 + 4.0 * i as f64 + 1.3, -20.0 + 4.0 * j as f64 + 0.7);
            site.insert(x, y, 0.05 * x + 0.1 * (y * 0.7).sin(), 0.01)
                .unwrap();
        }
    }
    c.bench_function("grid refresh 200x200 (0.5 m), 100 markers over 40 m", |b| {
        b.iter_batched(
            || site.clone(),
            |mut g| g.refresh().unwrap(),
            criterion::BatchSize::LargeInput,
        )
    });
    let mut g = grid_with(10);
    g.refresh().unwrap();
    c.bench_function("height_at", |b| {
        b.iter(|| g.height_at(black_box(7.31), black_box(12.7)))
    });
    let dir = Unit::new_normalize(Vector3::new(1.0, 0.2, -0.15));
    let origin = Point3::new(1.0, 1.0, 1.5);
    c.bench_function("intersect_ray (terrain, 20 m)", |b| {
        b.iter(|| g.intersect_ray(black_box(&origin), &dir, 20.0).unwrap())
    });
}

criterion_group!(terrain, benches);
criterion_main!(terrain);

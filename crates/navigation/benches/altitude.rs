//! Per-frame cost of the altitude estimator: 10 car boxes + 2 false boxes, tilted camera, as
//! oriented boxes with the tilt known, and as axis-aligned boxes with the tilt known and unknown.

use criterion::{Criterion, criterion_group, criterion_main};
use sarmap_geometry::PinholeCamera;
use sarmap_navigation::{
    AltitudeConfig, AxisBox, CameraAttitude, GroundVehicle, ObbBox, Tilt, axis_box_of_vehicle,
    estimate_altitude, estimate_altitude_tilt, obb_of_quad, project_vehicle,
};
use std::hint::black_box;

fn frame(cam: &PinholeCamera, att: &CameraAttitude, h: f64) -> Vec<ObbBox> {
    let mut boxes: Vec<ObbBox> = (0..10)
        .filter_map(|k| {
            let v = GroundVehicle {
                forward_m: 0.4 * h + 2.0 * f64::from(k),
                left_m: -8.0 + 1.7 * f64::from(k),
                length_m: 4.5,
                width_m: 1.8 + 0.01 * f64::from(k),
                plane_height_m: 0.8,
                yaw_rad: 0.3 * f64::from(k),
            };
            project_vehicle(cam, att, h, &v).map(|q| obb_of_quad(&q, "car", 0.8))
        })
        .collect();
    let mut big = boxes[0].clone();
    big.w *= 3.0;
    big.h *= 3.0;
    boxes.push(big);
    let mut square = boxes[1].clone();
    square.w = square.h;
    boxes.push(square);
    boxes
}

fn bench(c: &mut Criterion) {
    let cam = PinholeCamera::ideal(1920, 1080, 1416.0, 1416.0, 960.0, 540.0).expect("camera");
    let att = CameraAttitude {
        pitch_from_nadir_rad: 15f64.to_radians(),
        roll_rad: 0.02,
    };
    let cfg = AltitudeConfig::default();
    let boxes = frame(&cam, &att, 40.0);
    c.bench_function("altitude_frame_12_boxes", |b| {
        b.iter(|| estimate_altitude(black_box(&boxes[..]), &cam, &att, &cfg))
    });
    let axis: Vec<AxisBox> = (0..10)
        .filter_map(|k| {
            let v = GroundVehicle {
                forward_m: 0.4 * 40.0 + 2.0 * f64::from(k),
                left_m: -8.0 + 1.7 * f64::from(k),
                length_m: 4.5,
                width_m: 1.8 + 0.01 * f64::from(k),
                plane_height_m: 0.8,
                yaw_rad: 0.3 * f64::from(k),
            };
            axis_box_of_vehicle(&cam, &att, 40.0, &v, 1.5, "car", 0.8)
        })
        .collect();
    c.bench_function("altitude_frame_10_axis_boxes", |b| {
        b.iter(|| estimate_altitude(black_box(&axis[..]), &cam, &att, &cfg))
    });
    c.bench_function("altitude_frame_10_axis_boxes_unknown_tilt", |b| {
        b.iter(|| estimate_altitude_tilt(black_box(&axis[..]), &cam, &Tilt::UNKNOWN, &cfg))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);

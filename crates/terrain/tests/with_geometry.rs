//! The ray contract with the real camera model: boxes from a distorted `sarmap-geometry` camera,
//! rays from its `pixel_to_ray` (undistortion), elevation still right.

use nalgebra::{Isometry3, Point2, Point3, Vector3};
use sarmap_geometry::{Distortion, Intrinsics, PinholeCamera};
use sarmap_terrain::level_camera_pose;
use sarmap_terrain::{
    MarkerRays, MarkerSpec, ObservationNoise, Occlusion, PixelBox, estimate_marker,
};

/// Box of the distorted image of a sphere: project many silhouette points and take extremes.
fn distorted_box(
    cam: &PinholeCamera,
    pose: &Isometry3<f64>,
    centre: &Point3<f64>,
    r: f64,
) -> PixelBox {
    let c = (pose.inverse() * centre).coords;
    let d = c.norm();
    let axis = c / d;
    let alpha = (r / d).asin();
    let t1 = axis.cross(&Vector3::x()).normalize();
    let t2 = axis.cross(&t1);
    let mut b = PixelBox {
        x_min: f64::MAX,
        y_min: f64::MAX,
        x_max: f64::MIN,
        y_max: f64::MIN,
    };
    for k in 0..20_000 {
        let phi = k as f64 / 20_000.0 * std::f64::consts::TAU;
        let v = axis * alpha.cos() + (t1 * phi.cos() + t2 * phi.sin()) * alpha.sin();
        let p: Point2<f64> = cam
            .project(&Point3::from(v))
            .expect("silhouette point in front of the camera");
        b.x_min = b.x_min.min(p.x);
        b.x_max = b.x_max.max(p.x);
        b.y_min = b.y_min.min(p.y);
        b.y_max = b.y_max.max(p.y);
    }
    b
}

#[test]
fn distorted_wide_angle_camera_gives_right_elevation() {
    let f = 320.0;
    let cam = PinholeCamera::new(
        640,
        480,
        Intrinsics {
            fx: f,
            fy: f,
            cx: 320.0,
            cy: 240.0,
            skew: 0.0,
        },
        Distortion {
            k1: -0.28,
            k2: 0.07,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
    )
    .unwrap();
    let pose = level_camera_pose(Point3::new(0.0, 0.0, 0.25), 0.0, 0.0);
    let spec = MarkerSpec::tennis_ball();
    let r = 0.5 * spec.diameter_m;
    for (dist, bearing_deg, elev) in [(2.0, 0.0, 0.5), (3.0, 30.0, 0.25), (1.5, -35.0, 0.6)] {
        let b: f64 = f64::to_radians(bearing_deg);
        let centre = Point3::new(dist * b.cos(), dist * b.sin(), elev + r);
        let bbox = distorted_box(&cam, &pose, &centre, r);
        let rays = MarkerRays::from_box(&bbox, Occlusion::None, |p: Point2<f64>| {
            cam.pixel_to_ray(&p)
        })
        .unwrap();
        let est = estimate_marker(
            &rays,
            &spec,
            &pose,
            &ObservationNoise::pixels(0.5, cam.focal_px()),
            None,
        )
        .unwrap();
        let err = est.ground.z - elev;
        // Box midpoints are not exact tangent points under distortion; a few mm remain.
        assert!(err.abs() < 0.01, "{dist} m, {bearing_deg} deg: error {err}");
        // Ignoring distortion (ideal pinhole rays) is clearly worse off-axis.
        if bearing_deg != 0.0 {
            let ideal = PinholeCamera::from_hfov(640, 480, 2.0 * (320.0f64 / f).atan()).unwrap();
            let naive = MarkerRays::from_box(&bbox, Occlusion::None, |p: Point2<f64>| {
                ideal.pixel_to_ray(&p)
            })
            .unwrap();
            let bad = estimate_marker(
                &naive,
                &spec,
                &pose,
                &ObservationNoise::pixels(0.5, f),
                None,
            )
            .unwrap();
            assert!(
                (bad.ground.z - elev).abs() > 2.0 * err.abs(),
                "naive {}",
                bad.ground.z
            );
        }
    }
}

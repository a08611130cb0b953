//! A drone that measures its height above the ground (known-size altitude, rangefinder) is ray
//! cast onto the ground it measured, not onto the configured flat `ground_z`.
#![allow(clippy::unwrap_used)]

use sarmap_fusion::{Fusion, FusionConfig, Method, RobotConfig, RobotKind};
use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, Intrinsics, Message, PROTOCOL_VERSION,
    PoseSource, RobotPose, Transform,
};

const T0: i64 = 1_760_000_000_000_000_000;

fn camera() -> CameraInfo {
    // Optical axis straight down: optical x -> body -y, y -> body -x, z -> body -z (180° about
    // (1, -1, 0)/√2).
    let h = std::f64::consts::FRAC_1_SQRT_2;
    CameraInfo {
        v: PROTOCOL_VERSION,
        robot: "drone".into(),
        camera: "down".into(),
        stamp_ns: T0 - 1,
        width: 1280,
        height: 720,
        intrinsics: Intrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 640.0,
            cy: 360.0,
            skew: 0.0,
        },
        distortion: Distortion::default(),
        camera_to_body: Transform {
            translation: [0.0; 3],
            rotation: [h, -h, 0.0, 0.0],
        },
        ground_homography: None,
        ground_z_m: 0.0,
    }
}

/// Where the drone at 30 m (ENU z) puts a person 300 px right and 150 px below the image centre,
/// with or without a measured height above ground.
fn localize(height_agl_m: Option<f64>) -> [f64; 3] {
    let mut f = Fusion::new(FusionConfig {
        robots: vec![RobotConfig {
            id: "drone".into(),
            kind: RobotKind::Drone,
            cameras: vec![camera()],
            noise: None,
        }],
        ..FusionConfig::default()
    })
    .unwrap();
    let pose = Message::Pose(RobotPose {
        v: PROTOCOL_VERSION,
        robot: "drone".into(),
        stamp_ns: T0,
        position_enu: Some([0.0, 0.0, 30.0]),
        geodetic: None,
        height_agl_m,
        orientation: [0.0, 0.0, 0.0, 1.0],
        covariance: None,
        source: PoseSource::KnownSize,
        fix: None,
        quality: None,
    });
    f.ingest(&pose, T0).unwrap();
    let (u, v) = (940.0, 510.0);
    let frame = Message::Detections(DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: "drone".into(),
        camera: "down".into(),
        stamp_ns: T0 + 1_000_000,
        frame: 1,
        image_width: 1280,
        image_height: 720,
        detections: vec![Detection {
            class: "person".into(),
            class_id: Some(0),
            score: 0.9,
            bbox: BBox {
                x_min: u - 15.0,
                y_min: v - 40.0,
                x_max: u + 15.0,
                y_max: v,
            },
            obb: None,
            keypoints: None,
        }],
    });
    f.ingest(&frame, T0 + 1_000_000).unwrap();
    let l: Vec<_> = f.drain_localizations();
    assert_eq!(l.len(), 1);
    assert_eq!(l[0].method, Method::RayCast);
    l[0].position
}

#[test]
fn measured_height_above_ground_sets_the_ground_for_ray_casting() {
    let flat = localize(None);
    let measured = localize(Some(25.0));
    assert!(flat[2].abs() < 1e-9, "configured ground_z 0: {}", flat[2]);
    assert!(
        (measured[2] - 5.0).abs() < 1e-9,
        "30 m − 25 m: {}",
        measured[2]
    );
    // The same ray meets ground 25 m below the camera instead of 30 m: the offset from the nadir
    // shrinks by 25/30 (a little less for a reference point raised above the ground).
    let r = |p: [f64; 3]| p[0].hypot(p[1]);
    assert!(r(flat) > 5.0, "off-nadir: {}", r(flat));
    let ratio = r(measured) / r(flat);
    assert!((0.82..0.84).contains(&ratio), "ratio {ratio}");
}

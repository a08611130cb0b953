// Scenes shared by the Rust test trees that publish robots' messages (included with `#[path]`
// by the server's and the CLI's tests): a fixed camera with a calibrated homography and people
// standing where it sees them.
#![allow(dead_code, clippy::unwrap_used)]

use sarmap_protocol::{BBox, CameraInfo, Detection, DetectionFrame, Message};

/// The CyberZoo ground camera (calibrated homography), moved `dx` metres east, for `robot`.
pub fn fixed_camera(robot: &str, dx: f64) -> CameraInfo {
    let mut sc = sarmap_sim::Scenario::builtin("cyberzoo-1.0").unwrap();
    sc.duration_s = 1.0;
    let run = sc.generate(1).unwrap();
    let mut c = run
        .messages
        .iter()
        .find_map(|(_, m)| match m {
            Message::Camera(c) if c.ground_homography.is_some() => Some(c.clone()),
            _ => None,
        })
        .unwrap();
    c.robot = robot.into();
    c.stamp_ns = sarmap_bus::now_ns();
    if let Some(h) = c.ground_homography.as_mut() {
        // Pre-multiplying by a translation moves the whole ground plane: x' = x + dx.
        let last = h[2];
        for (x, w) in h[0].iter_mut().zip(last) {
            *x += dx * w;
        }
    }
    c
}

/// Frame `n` of `robot`: three people standing in a row across the image, stamped `stamp_ns`.
pub fn people_frame(robot: &str, cam: &CameraInfo, n: u64, stamp_ns: i64) -> Message {
    let (w, h) = (cam.width as f64, cam.height as f64);
    let detections = (0..3)
        .map(|j| {
            let cx = w * (0.2 + 0.3 * j as f64);
            let bh = h * 0.25;
            Detection {
                class: "person".into(),
                class_id: Some(0),
                score: 0.9,
                bbox: BBox {
                    x_min: cx - bh * 0.15,
                    y_min: h * 0.6 - bh,
                    x_max: cx + bh * 0.15,
                    y_max: h * 0.6,
                },
                obb: None,
                keypoints: None,
            }
        })
        .collect();
    Message::Detections(DetectionFrame {
        v: 1,
        robot: robot.into(),
        camera: cam.camera.clone(),
        stamp_ns,
        frame: n,
        image_width: cam.width,
        image_height: cam.height,
        detections,
    })
}

//! Re-identification with negative information: a lost victim whose place a high camera has
//! since looked at, frame after frame, without a detection there has left it, and a person who
//! turns up metres away soon after is that victim walking; one whose place nobody looked at
//! stays put, and the same newcomer is a second victim (a neighbour is as likely).
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, Vector3};
use sarmap_body::SplitMix64;
use sarmap_fusion::{Fusion, FusionEvent};
use sarmap_geometry::PinholeCamera;
use sarmap_protocol::{Detection, DetectionFrame, Message, PROTOCOL_VERSION};

/// Seen at A for 4 s, then nowhere for 10 s (walking behind cover), then at B, 4 m north of
/// A, for 4 s: farther than a still person's re-identification radius after 10 s (1.5 + 0.2
/// × 10 = 3.5 m), well inside a walker's.
const A: [f64; 2] = [0.0, -2.0];
const B: [f64; 2] = [0.0, 2.0];
const SEEN_UNTIL_S: f64 = 4.0;
const BACK_AT_S: f64 = 14.0;
const END_S: f64 = 18.0;

/// A drone hovering 12 m up, looking straight down (1920×1080, fx 1000: ±11 m by ±6 m on the
/// ground, both places in view the whole time).
fn high_drone() -> Cam {
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::x(),
        -Vector3::y(),
        -Vector3::z(),
    ]));
    Cam {
        robot: "drone",
        model: PinholeCamera::ideal(1920, 1080, 1000.0, 1000.0, 960.0, 540.0).unwrap(),
        cam_to_world: Isometry3::from_parts(Translation3::new(0.0, 0.0, 12.0), rot.into()),
        fps: 10.0,
    }
}

/// The drone's stream; `frames_in_gap`: whether it sends its (empty) frames while the person
/// is out of sight, i.e. whether it looked at A meanwhile.
fn stream(frames_in_gap: bool) -> Vec<(Message, i64)> {
    let c = high_drone();
    let mut rng = SplitMix64::new(7);
    let mut msgs = vec![(Message::Camera(camera_info(&c, false)), T0 - 1_000_000_000)];
    let n = (END_S * c.fps) as u64;
    for k in 0..n {
        let t = k as f64 / c.fps;
        let stamp = T0 + (t * 1e9) as i64;
        if k % 2 == 0 {
            msgs.push((Message::Pose(pose(&c, stamp)), stamp + 20_000_000));
        }
        let at = if t < SEEN_UNTIL_S {
            Some(A)
        } else if t >= BACK_AT_S {
            Some(B)
        } else {
            None
        };
        if at.is_none() && !frames_in_gap {
            continue;
        }
        let detections = at
            .and_then(|p| ball_box(&c, &Point3::new(p[0], p[1], BALL_R), BALL_R, 0.5, &mut rng))
            .map(|b| Detection {
                class: "sports ball".into(),
                class_id: Some(32),
                score: 0.9,
                bbox: b,
                obb: None,
                keypoints: None,
            })
            .into_iter()
            .collect();
        msgs.push((
            Message::Detections(DetectionFrame {
                v: PROTOCOL_VERSION,
                robot: c.robot.into(),
                camera: "cam0".into(),
                stamp_ns: stamp,
                frame: k + 1,
                image_width: c.model.width,
                image_height: c.model.height,
                detections,
            }),
            stamp + 20_000_000,
        ));
    }
    msgs
}

fn feed(msgs: &[(Message, i64)]) -> (Fusion, Vec<FusionEvent>) {
    let mut f = Fusion::new(config()).unwrap();
    let mut events = Vec::new();
    for (m, recv) in msgs {
        f.ingest(m, *recv).unwrap();
        events.extend(f.advance(m.stamp_ns()));
    }
    events.extend(f.flush());
    (f, events)
}

#[test]
fn a_victim_looked_for_and_not_found_at_its_place_is_reidentified_where_it_walked() {
    let (f, events) = feed(&stream(true));
    let lost_at = events
        .iter()
        .find_map(|e| match e {
            FusionEvent::VictimLost { stamp_ns, .. } => Some(*stamp_ns),
            _ => None,
        })
        .expect("the track at A is lost during the gap");
    assert!(
        lost_at < T0 + (BACK_AT_S * 1e9) as i64,
        "lost before the person is back: {events:?}"
    );
    let reacquired: Vec<f64> = events
        .iter()
        .filter_map(|e| match e {
            FusionEvent::VictimReacquired { unseen_s, .. } => Some(*unseen_s),
            _ => None,
        })
        .collect();
    assert_eq!(reacquired.len(), 1, "{events:?}");
    assert!(
        (9.5..11.0).contains(&reacquired[0]),
        "unseen {} s",
        reacquired[0]
    );
    let victims = f.victims();
    assert_eq!(victims.len(), 1, "one person, one victim: {victims:?}");
    let v = &victims[0];
    assert!(v.first_seen_ns < T0 + 1_000_000_000, "first sighting kept");
    assert!(
        (v.position_enu[0] - B[0]).hypot(v.position_enu[1] - B[1]) < 0.3,
        "at B: {:?}",
        v.position_enu
    );
}

#[test]
fn a_victim_whose_place_nobody_looked_at_keeps_the_slow_radius() {
    let (f, events) = feed(&stream(false));
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, FusionEvent::VictimReacquired { .. })),
        "{events:?}"
    );
    let victims = f.victims();
    assert_eq!(victims.len(), 2, "{victims:?}");
}

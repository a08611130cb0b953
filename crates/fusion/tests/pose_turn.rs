//! A robot that turns faster than its pose stream shows (a corner taken on the spot between two
//! pose samples): detections between those samples cannot be placed from an interpolated
//! attitude. They are refused, counted by robot and reason (`pose_turning`) and explained once,
//! and the rest of the stream places the target where it is.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use sarmap_body::SplitMix64;
use sarmap_fusion::Fusion;
use sarmap_protocol::{Message, RobotPose};

/// The ball stays at (3, 1), 12 m below a hovering drone that yaws by `turn_deg` at once at
/// 1.95 s; poses at 10 Hz (so the samples at 1.9 and 2.0 s bracket the turn) arriving 5 ms after
/// capture, frames at 30 fps arriving 100 ms after (the detector's latency), so each frame finds
/// the pose after it already there.
const BALL: [f64; 2] = [3.0, 1.0];
const TURN_AT_S: f64 = 1.95;

fn yaw_at(t: f64, turn_deg: f64) -> f64 {
    if t < TURN_AT_S {
        0.0
    } else {
        turn_deg.to_radians()
    }
}

fn stream(turn_deg: f64) -> Vec<(Message, i64)> {
    let level = drone_cam_at([0.0, 0.0, 12.0], 30.0);
    let mut rng = SplitMix64::new(3);
    // The body carries the yaw; the camera looks down from it (camera_info's mounting).
    let mut msgs = vec![(
        Message::Camera(camera_info(&level, false)),
        T0 - 1_000_000_000,
    )];
    let body_at = |t: f64| {
        Isometry3::from_parts(
            level.cam_to_world.translation,
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_at(t, turn_deg)),
        )
    };
    for k in 0..=40 {
        let t = k as f64 * 0.1;
        let stamp = T0 + (t * 1e9).round() as i64;
        let q = body_at(t).rotation;
        msgs.push((
            Message::Pose(RobotPose {
                orientation: [q.i, q.j, q.k, q.w],
                ..pose(&level, stamp)
            }),
            stamp + 5_000_000,
        ));
    }
    for k in 0..120u64 {
        let t = k as f64 / 30.0;
        let stamp = T0 + (t * 1e9).round() as i64;
        let cam = Cam {
            cam_to_world: body_at(t) * level.cam_to_world.rotation,
            ..drone_cam_at([0.0, 0.0, 12.0], 30.0)
        };
        let detections = ball_box(
            &cam,
            &Point3::new(BALL[0], BALL[1], BALL_R),
            BALL_R,
            0.3,
            &mut rng,
        )
        .map(ball_detection)
        .into_iter()
        .collect();
        msgs.push((frame(&cam, k + 1, stamp, detections), stamp + 100_000_000));
    }
    msgs.sort_by_key(|(_, recv)| *recv);
    msgs
}

fn feed(turn_deg: f64) -> Fusion {
    let mut f = Fusion::new(config()).unwrap();
    for (m, recv) in stream(turn_deg) {
        f.ingest(&m, recv).unwrap();
        f.advance(m.stamp_ns());
    }
    f.flush();
    f
}

#[test]
fn detections_between_poses_that_straddle_a_sharp_turn_are_refused_and_counted() {
    let mut f = feed(90.0);
    let dropped = f.counters().robots["drone"].dropped.clone();
    // Frames at 1.933 and 1.967 s lie strictly between the samples at 1.9 and 2.0 s.
    assert_eq!(dropped.get("pose_turning"), Some(&2), "{dropped:?}");
    let notice = f
        .take_drop_notices()
        .into_iter()
        .find(|n| n.reason == "pose_turning")
        .expect("explained once");
    assert!(
        notice.detail.contains("turned 90.0°") && notice.detail.contains("limit 10°"),
        "{}",
        notice.detail
    );
    let locs = f.drain_localizations();
    assert_eq!(locs.len(), 118);
    for l in &locs {
        let e = (l.position[0] - BALL[0]).hypot(l.position[1] - BALL[1]);
        assert!(e < 0.1, "{:.2} m off at {}", e, l.stamp_ns - T0);
    }
}

#[test]
fn a_turn_the_pose_stream_follows_is_interpolated() {
    // 6° between samples (60°/s at 10 Hz, within the limit): every detection is placed. The
    // snap is still instant here, so those two frames are placed from a pose 1–5° off.
    let mut f = feed(6.0);
    assert_eq!(
        f.counters().robots["drone"].dropped.get("pose_turning"),
        None
    );
    let locs = f.drain_localizations();
    assert_eq!(locs.len(), 120);
    let worst = locs
        .iter()
        .map(|l| (l.position[0] - BALL[0]).hypot(l.position[1] - BALL[1]))
        .fold(0.0, f64::max);
    assert!(worst < 0.4, "worst {worst:.2} m");
}

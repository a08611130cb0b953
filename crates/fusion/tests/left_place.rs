//! Re-identification with negative information: a lost victim whose place a high camera has
//! since looked at, frame after frame, without a detection there has left it, and a person who
//! turns up metres away soon after is that victim walking (re-identified, or folded in when the
//! newcomer was on the map before the looks were complete); one whose place nobody looked at
//! stays put, and the same newcomer is a second victim (a neighbour is as likely).
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use nalgebra::Point3;
use sarmap_body::SplitMix64;
use sarmap_fusion::{Fusion, FusionEvent};
use sarmap_protocol::Message;

/// Seen at A for 4 s, then nowhere for 8 s (walking behind cover), then at B, 3.6 m north of
/// A, for 6 s: farther than a still person's re-identification radius after 8 s (1.5 + 0.2
/// × 8 = 3.1 m), inside the bound of 4 m that a victim that has left reaches at a walking pace.
const A: [f64; 2] = [0.0, -2.0];
const B: [f64; 2] = [0.0, 1.6];
const SEEN_UNTIL_S: f64 = 4.0;
const BACK_AT_S: f64 = 12.0;
const END_S: f64 = 18.0;

/// A drone hovering 12 m up over `y`, looking straight down (1920×1080, fx 1000: ±11.5 m by
/// ±6.5 m on the ground; over y = 0 both places are in view, over y = 7 only B).
fn high_drone(y: f64) -> Cam {
    drone_cam_at([0.0, y, 12.0], 10.0)
}

/// The drone's stream; `frames_in_gap`: whether it sends its (empty) frames while the person
/// is out of sight, i.e. whether it looked at A meanwhile; `then_y`: where it hovers from the
/// person's return on.
fn stream(frames_in_gap: bool, then_y: f64) -> Vec<(Message, i64)> {
    let first = high_drone(0.0);
    let then = high_drone(then_y);
    let mut rng = SplitMix64::new(7);
    let mut msgs = vec![(
        Message::Camera(camera_info(&first, false)),
        T0 - 1_000_000_000,
    )];
    let n = (END_S * first.fps) as u64;
    for k in 0..n {
        let t = k as f64 / first.fps;
        let c = if t < BACK_AT_S { &first } else { &then };
        let stamp = T0 + (t * 1e9) as i64;
        if k % 2 == 0 {
            msgs.push((Message::Pose(pose(c, stamp)), stamp + 20_000_000));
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
            .and_then(|p| ball_box(c, &Point3::new(p[0], p[1], BALL_R), BALL_R, 0.5, &mut rng))
            .map(ball_detection)
            .into_iter()
            .collect();
        msgs.push((frame(c, k + 1, stamp, detections), stamp + 20_000_000));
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
    let (f, events) = feed(&stream(true, 0.0));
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
        (7.5..9.0).contains(&reacquired[0]),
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
fn a_newcomer_on_the_map_before_the_looks_were_complete_takes_the_departed_victim_over() {
    // Nobody looked during the gap: the newcomer's track is confirmed (a new victim) within a
    // few frames of the drone's return, and the looks at A complete a second later.
    let (f, events) = feed(&stream(false, 0.0));
    let born = events
        .iter()
        .filter(|e| matches!(e, FusionEvent::VictimBorn { .. }))
        .count();
    assert_eq!(born, 2, "{events:?}");
    let merged: Vec<(u64, u64)> = events
        .iter()
        .filter_map(|e| match e {
            FusionEvent::VictimMerged { id, into, .. } => Some((*id, *into)),
            _ => None,
        })
        .collect();
    assert_eq!(merged.len(), 1, "{events:?}");
    let victims = f.victims();
    assert_eq!(victims.len(), 1, "one person, one victim: {victims:?}");
    let v = &victims[0];
    assert_eq!(v.id, merged[0].1);
    assert_eq!(f.resolve_victim_id(merged[0].0), v.id);
    assert!(v.first_seen_ns < T0 + 1_000_000_000, "first sighting kept");
    assert!((v.position_enu[0] - B[0]).hypot(v.position_enu[1] - B[1]) < 0.3);
}

#[test]
fn a_victim_whose_place_nobody_looked_at_keeps_the_slow_radius() {
    // The drone comes back over B with A out of its image: nothing says the person left A.
    let (f, events) = feed(&stream(false, 7.0));
    assert!(
        !events.iter().any(|e| matches!(
            e,
            FusionEvent::VictimReacquired { .. } | FusionEvent::VictimMerged { .. }
        )),
        "{events:?}"
    );
    let victims = f.victims();
    assert_eq!(victims.len(), 2, "{victims:?}");
}

#[test]
fn a_state_saved_while_the_looks_are_counted_continues_exactly() {
    // Saved half a second before the person is back (the victim lost, its place looked at for
    // seconds): the restored pipeline counts on from there and reaches the same
    // re-identification and map as the uninterrupted one; one that forgot the count would see
    // only five more looks before the newcomer's track is confirmed.
    let msgs = stream(true, 0.0);
    let (whole, whole_events) = feed(&msgs);
    let cut = msgs
        .iter()
        .position(|(m, _)| m.stamp_ns() > T0 + 11_500_000_000)
        .unwrap();
    let mut f = Fusion::new(config()).unwrap();
    let mut events = Vec::new();
    for (m, recv) in &msgs[..cut] {
        f.ingest(m, *recv).unwrap();
        events.extend(f.advance(m.stamp_ns()));
    }
    assert!(
        events
            .iter()
            .any(|e| matches!(e, FusionEvent::VictimLost { .. })),
        "lost before the cut: {events:?}"
    );
    let mut bytes = Vec::new();
    ciborium::into_writer(&f.state(), &mut bytes).unwrap();
    let state: sarmap_fusion::FusionState = ciborium::from_reader(&bytes[..]).unwrap();
    let mut f = Fusion::restore(config(), state).unwrap();
    for (m, recv) in &msgs[cut..] {
        f.ingest(m, *recv).unwrap();
        events.extend(f.advance(m.stamp_ns()));
    }
    events.extend(f.flush());
    assert_eq!(
        format!("{events:?}"),
        format!("{whole_events:?}"),
        "same events"
    );
    assert_eq!(
        serde_json::to_string(&f.victims()).unwrap(),
        serde_json::to_string(&whole.victims()).unwrap()
    );
}

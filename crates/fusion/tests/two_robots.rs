//! Two-robot stream tests: accuracy per robot and fused, blind spell, many victims, bad input, determinism.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use sarmap_fusion::{
    CrewAction, CrewActionKind, Fusion, FusionConfig, FusionEvent, Method, RaisedPoint,
};
use sarmap_protocol::{
    BBox, Detection, DetectionFrame, Message, PROTOCOL_VERSION, Priority, VictimStatus,
};

fn single_victim(f: &Fusion) -> u64 {
    let v = f.victims();
    assert_eq!(v.len(), 1, "expected one victim, got {v:?}");
    v[0].id
}

#[test]
fn each_robot_alone_and_fused() {
    let mut results = Vec::new();
    for (drone, ground) in [(true, false), (false, true), (true, true)] {
        let s = Scenario {
            use_drone: drone,
            use_ground: ground,
            ..Scenario::default()
        };
        let mut f = Fusion::new(FusionConfig {
            localization_log: 100_000,
            ..config()
        })
        .unwrap();
        run(&mut f, &stream(&s));
        let id = single_victim(&f);
        let err = track_error(&f, id, &s, 0);
        let v = f.victim(id).unwrap();
        let mut seen = v.seen_by.clone();
        seen.sort();
        let mut expect = Vec::new();
        if drone {
            expect.push("drone".to_owned());
            let (e, n) = localization_error(&f, &s, "drone");
            println!("drone localization: mean {e:.4} m over {n}");
            assert!(n > 500);
            assert!(e < 0.03, "drone localization error {e}");
        }
        if ground {
            expect.push("ugv".to_owned());
            let (e, n) = localization_error(&f, &s, "ugv");
            println!("ugv localization: mean {e:.4} m over {n}");
            assert!(n > 250);
            assert!(e < 0.25, "ugv localization error {e}");
            let methods: Vec<Method> = f
                .last_localizations()
                .filter(|l| l.robot == "ugv")
                .map(|l| l.method)
                .collect();
            assert!(
                methods.iter().all(|m| *m == Method::HomographyPinhole),
                "ground robot fuses pinhole distance"
            );
        }
        assert_eq!(seen, expect);
        println!("drone={drone} ground={ground}: track error {err:.4} m");
        results.push(err);
    }
    // The drone alone is millimetre-accurate here; the ground robot's ~9 cm measurements may
    // only cost a little (their covariance is ~80x larger), never a lot.
    let best = results[0].min(results[1]);
    assert!(
        results[2] <= best * 1.2,
        "fused {} vs best single {best}",
        results[2]
    );
}

#[test]
fn pinhole_fusion_improves_ground_robot() {
    let s = Scenario {
        use_drone: false,
        ..Scenario::default()
    };
    let msgs = stream(&s);
    let mut fused = Fusion::new(FusionConfig {
        localization_log: 100_000,
        ..config()
    })
    .unwrap();
    run(&mut fused, &msgs);
    // Same robot declared a drone: homography only.
    let mut cfg = config();
    cfg.robots[1].kind = sarmap_fusion::RobotKind::Drone;
    cfg.localization_log = 100_000;
    let mut plain = Fusion::new(cfg).unwrap();
    run(&mut plain, &msgs);
    let (ef, _) = localization_error(&fused, &s, "ugv");
    let (ep, _) = localization_error(&plain, &s, "ugv");
    println!("ugv homography only {ep:.4} m, with pinhole distance {ef:.4} m");
    assert!(
        ef < ep,
        "pinhole fusion {ef} should beat homography alone {ep}"
    );
}

#[test]
fn blind_spell_keeps_the_victim() {
    let s = Scenario {
        drone_blind: Some((6.0, 11.0)),
        ..Scenario::default()
    };
    let mut f = Fusion::new(config()).unwrap();
    let events = run(&mut f, &stream(&s));
    let id = single_victim(&f);
    let born = events
        .iter()
        .filter(|e| matches!(e, FusionEvent::VictimBorn { .. }))
        .count();
    assert_eq!(
        born,
        1,
        "one victim born, events: {:?}",
        &events[..events.len().min(5)]
    );
    let h = f.victim_history(id).unwrap();
    // During the blind spell only the ground robot updates the track: it must still follow.
    let blind: Vec<f64> = h
        .iter()
        .filter(|(t, _)| *t > T0 + 7_000_000_000 && *t < T0 + 11_000_000_000)
        .map(|(t, p)| {
            let q = ball_at([0.0, 0.0], 0.0, (*t - T0) as f64 * 1e-9);
            (q.x - p[0]).hypot(q.y - p[1])
        })
        .collect();
    assert!(
        blind.len() > 40,
        "ground robot kept updating: {}",
        blind.len()
    );
    let mean = blind.iter().sum::<f64>() / blind.len() as f64;
    println!("blind spell: mean error {mean:.4} m");
    assert!(mean < 0.25);
}

#[test]
fn three_victims_keep_three_ids() {
    let s = Scenario {
        balls: vec![([-1.5, 1.0], 0.0), ([1.5, 1.0], 2.0), ([0.0, 2.5], 4.0)],
        noise_px: 1.0,
        duration_s: 12.0,
        ..Scenario::default()
    };
    let mut f = Fusion::new(config()).unwrap();
    let events = run(&mut f, &stream(&s));
    let born: Vec<u64> = events
        .iter()
        .filter_map(|e| {
            if let FusionEvent::VictimBorn { id, .. } = e {
                Some(*id)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(born.len(), 3, "born {born:?}");
    let v = f.victims();
    assert_eq!(v.len(), 3);
    // Each victim stays on its own circle (no identity swaps).
    for victim in &v {
        let h = f.victim_history(victim.id).unwrap();
        let (_, p0) = h[0];
        let ball = s
            .balls
            .iter()
            .enumerate()
            .min_by(|a, b| {
                let d = |c: &[f64; 2]| ((p0[0] - c[0]).hypot(p0[1] - c[1]) - 1.0).abs();
                d(&a.1.0).total_cmp(&d(&b.1.0))
            })
            .unwrap()
            .0;
        let err = track_error(&f, victim.id, &s, ball);
        println!("victim {} on ball {ball}: mean error {err:.4} m", victim.id);
        assert!(err < 0.3, "victim {} error {err}", victim.id);
    }
}

#[test]
fn raised_point_correction_removes_bias() {
    let s = Scenario {
        use_ground: false,
        ..Scenario::default()
    };
    let msgs = stream(&s);
    let mut errs = Vec::new();
    for mode in [RaisedPoint::CentreCorrected, RaisedPoint::CentreUncorrected] {
        let mut f = Fusion::new(FusionConfig {
            raised_point: mode,
            localization_log: 100_000,
            ..config()
        })
        .unwrap();
        run(&mut f, &msgs);
        let (e, _) = localization_error(&f, &s, "drone");
        println!("{mode:?}: mean error {e:.4} m");
        errs.push(e);
    }
    assert!(
        errs[0] < errs[1] * 0.5,
        "corrected {} vs uncorrected {}",
        errs[0],
        errs[1]
    );
}

fn bad_messages() -> Vec<(Message, i64, &'static str)> {
    let frame = |robot: &str, frame: u64, stamp: i64, b: BBox| {
        Message::Detections(DetectionFrame {
            v: PROTOCOL_VERSION,
            robot: robot.into(),
            camera: "cam0".into(),
            stamp_ns: stamp,
            frame,
            image_width: 1920,
            image_height: 1080,
            detections: vec![Detection {
                class: "sports ball".into(),
                class_id: None,
                score: 0.9,
                bbox: b,
                obb: None,
                keypoints: None,
            }],
        })
    };
    let good = BBox {
        x_min: 900.0,
        y_min: 500.0,
        x_max: 970.0,
        y_max: 570.0,
    };
    let nan = BBox {
        x_min: f64::NAN,
        ..good
    };
    let t = T0 + 5_000_000_000;
    let small = BBox {
        x_min: 100.0,
        y_min: 100.0,
        x_max: 170.0,
        y_max: 170.0,
    };
    let mut wrong_size = frame("drone", 90_001, t, small);
    if let Message::Detections(f) = &mut wrong_size {
        f.image_width = 640;
        f.image_height = 480;
    }
    let mut nocam = frame("drone", 90_002, t, good);
    if let Message::Detections(f) = &mut nocam {
        f.camera = "cam9".into();
    }
    vec![
        (frame("intruder", 1, t, good), t, "unknown_robot"),
        (frame("drone", 90_000, t, nan), t, "not_finite"),
        (frame("drone", 10, t, good), t, "duplicate_frame"),
        (frame("drone", 90_003, T0, good), t, "late_frame"),
        (wrong_size, t, "image_size_mismatch"),
        (nocam, t, "no_camera_model"),
        (
            frame("drone", 90_004, t + 60_000_000_000, good),
            t,
            "future_stamp",
        ),
    ]
}

/// The default two-robot stream for 10 s, and the map fusion makes of it untouched: the
/// reference the bad-input and restart tests compare against.
fn ten_seconds_and_their_clean_map() -> (Vec<(Message, i64)>, Fusion) {
    let s = Scenario {
        duration_s: 10.0,
        ..Scenario::default()
    };
    let msgs = stream(&s);
    let mut clean = Fusion::new(config()).unwrap();
    run(&mut clean, &msgs);
    (msgs, clean)
}

#[test]
fn bad_messages_are_counted_and_change_nothing() {
    let (msgs, clean) = ten_seconds_and_their_clean_map();

    let mut dirty = Fusion::new(config()).unwrap();
    let bad = bad_messages();
    let at = T0 + 5_000_000_000;
    for (m, recv) in &msgs {
        if m.stamp_ns() == at && matches!(m, Message::Detections(d) if d.robot == "drone") {
            let _ = dirty.ingest(m, *recv);
            for (b, brecv, reason) in &bad {
                let r = dirty.ingest(b, *brecv).unwrap_err();
                assert_eq!(r.reason, *reason, "{r}");
            }
        } else {
            let _ = dirty.ingest(m, *recv);
        }
        dirty.advance(m.stamp_ns());
    }
    dirty.flush();
    let c = dirty.counters();
    for (_, _, reason) in &bad {
        let robot = if *reason == "unknown_robot" {
            "intruder"
        } else {
            "drone"
        };
        assert_eq!(c.rejected_for(robot, reason), 1, "{reason}: {c:?}");
    }
    assert_eq!(clean.victims(), dirty.victims());
    assert_eq!(clean.counters().localized, dirty.counters().localized);
}

/// A drone whose clock jumps 4.5 s ahead for one frame (inside `max_future_s`): that frame is
/// accepted, and the correct frames after it are not refused as late (they were, for the 2.5 s
/// until real time caught up with the fast stamp).
#[test]
fn one_frame_from_a_fast_clock_does_not_make_the_next_frames_late() {
    let (msgs, clean) = ten_seconds_and_their_clean_map();
    let at = T0 + 5_000_000_000;
    let mut f = Fusion::new(config()).unwrap();
    let mut fast_accepted = false;
    for (m, recv) in &msgs {
        let _ = f.ingest(m, *recv);
        if m.stamp_ns() == at
            && let Message::Detections(d) = m
            && d.robot == "drone"
        {
            let mut fast = d.clone();
            fast.frame = 90_000;
            fast.stamp_ns = *recv + 4_500_000_000;
            fast_accepted = f.ingest(&Message::Detections(fast), *recv).is_ok();
        }
        f.advance(m.stamp_ns());
    }
    f.flush();
    assert!(fast_accepted, "a stamp 4.5 s ahead is inside max_future_s");
    let c = f.counters();
    assert_eq!(c.rejected_for("drone", "late_frame"), 0, "{c:?}");
    let accepted = |f: &Fusion| f.counters().robots["drone"].accepted["detections"];
    assert_eq!(accepted(&f), accepted(&clean) + 1);
}

#[test]
fn pose_extrapolation_is_refused() {
    // Drone without homography: ray casting needs its pose; poses stop after 2 s.
    let s = Scenario {
        use_ground: false,
        duration_s: 4.0,
        ..Scenario::default()
    };
    let mut f = Fusion::new(config()).unwrap();
    for (m, recv) in stream(&s) {
        let m = match m {
            Message::Camera(mut c) => {
                c.ground_homography = None;
                Message::Camera(c)
            }
            Message::Pose(p) if p.stamp_ns > T0 + 2_000_000_000 => continue,
            other => other,
        };
        let _ = f.ingest(&m, recv);
    }
    let ray = f.counters().localized.get("ray_cast").copied().unwrap_or(0);
    let refused = f
        .counters()
        .localization_failures
        .get("no_pose")
        .copied()
        .unwrap_or(0);
    // 0..2.5 s localized (2 s of poses + 0.5 s hold), the rest refused.
    assert!((70..=80).contains(&ray), "ray_cast {ray}");
    assert!((40..=50).contains(&refused), "refused {refused}");
    let (e, _) = localization_error(&f, &s, "drone");
    assert!(e < 0.03, "ray cast error {e}");
}

#[test]
fn determinism_same_input_same_output() {
    let s = Scenario {
        balls: vec![([0.0, 0.0], 0.0), ([1.5, 1.5], 1.0)],
        duration_s: 8.0,
        ..Scenario::default()
    };
    let msgs = stream(&s);
    let mut a = Fusion::new(config()).unwrap();
    let mut b = Fusion::new(config()).unwrap();
    let ea = run(&mut a, &msgs);
    let eb = run(&mut b, &msgs);
    assert_eq!(ea, eb);
    assert!(!a.victims().is_empty());
    assert_eq!(a.victims(), b.victims());
    for v in a.victims() {
        assert_eq!(a.victim_history(v.id), b.victim_history(v.id));
    }
}

#[test]
fn crew_actions_merge_into_victims() {
    let s = Scenario {
        duration_s: 3.0,
        ..Scenario::default()
    };
    let mut f = Fusion::new(config()).unwrap();
    run(&mut f, &stream(&s));
    let id = single_victim(&f);
    let act = |kind| CrewAction {
        victim: id,
        stamp_ns: T0,
        author: "medic-1".into(),
        kind,
    };
    f.apply_crew_action(&act(CrewActionKind::Confirm)).unwrap();
    f.apply_crew_action(&act(CrewActionKind::SetPriority(Priority::Urgent)))
        .unwrap();
    f.apply_crew_action(&act(CrewActionKind::Note("conscious, leg trapped".into())))
        .unwrap();
    let v = f.victim(id).unwrap();
    assert_eq!(v.status, VictimStatus::Confirmed);
    assert_eq!(v.priority, Some(Priority::Urgent));
    assert_eq!(v.note.as_deref(), Some("conscious, leg trapped"));
    assert!(
        f.apply_crew_action(&CrewAction {
            victim: 999,
            ..act(CrewActionKind::Rescued)
        })
        .is_err()
    );
    assert!(
        f.apply_crew_action(&CrewAction {
            author: " ".into(),
            ..act(CrewActionKind::Rescued)
        })
        .is_err()
    );
    f.apply_crew_action(&act(CrewActionKind::FalseAlarm))
        .unwrap();
    assert_eq!(f.victim(id).unwrap().status, VictimStatus::FalseAlarm);
}

#[test]
fn ball_reference_point_choice_per_robot() {
    // The experiment behind the default (docs/fusion.md): box centre with the raised-point
    // correction against the uncorrected centre and the box bottom, per robot.
    for (drone, robot) in [(true, "drone"), (false, "ugv")] {
        let s = Scenario {
            use_drone: drone,
            use_ground: !drone,
            noise_px: 1.5,
            ..Scenario::default()
        };
        let msgs = stream(&s);
        let mut errs = Vec::new();
        for mode in [
            RaisedPoint::CentreCorrected,
            RaisedPoint::CentreUncorrected,
            RaisedPoint::Bottom,
        ] {
            let mut cfg = FusionConfig {
                raised_point: mode,
                localization_log: 100_000,
                ..config()
            };
            // Homography alone, so the reference point is what is measured.
            cfg.robots[1].kind = sarmap_fusion::RobotKind::Drone;
            let mut f = Fusion::new(cfg).unwrap();
            run(&mut f, &msgs);
            let (e, _) = localization_error(&f, &s, robot);
            println!("{robot} {mode:?}: mean error {e:.4} m");
            errs.push(e);
        }
        assert!(
            errs[0] < errs[1],
            "{robot}: corrected {} vs uncorrected {}",
            errs[0],
            errs[1]
        );
        if drone {
            // From above, the box bottom is not the contact point at all.
            assert!(
                errs[0] * 5.0 < errs[2],
                "{robot}: corrected {} vs bottom {}",
                errs[0],
                errs[2]
            );
        } else {
            // From the side both are the same point to within the noise.
            assert!(
                errs[0] < errs[2] * 1.1,
                "{robot}: corrected {} vs bottom {}",
                errs[0],
                errs[2]
            );
        }
    }
}

#[test]
fn delayed_robot_within_the_reorder_window_is_fused_in_capture_order() {
    // The ground robot's messages arrive 60 ms late (its link is slower); the tracker's 0.1 s
    // reordering window must put them back in capture-time order without losing any.
    let s = Scenario {
        duration_s: 6.0,
        ..Scenario::default()
    };
    let mut msgs: Vec<(Message, i64)> = stream(&s)
        .into_iter()
        .map(|(m, recv)| {
            let late = if m.robot() == "ugv" { 60_000_000 } else { 0 };
            (m, recv + late)
        })
        .collect();
    msgs.sort_by_key(|(_, recv)| *recv);
    let mut f = Fusion::new(config()).unwrap();
    let mut newest = i64::MIN;
    for (m, recv) in &msgs {
        f.ingest(m, *recv).unwrap();
        newest = newest.max(m.stamp_ns());
        f.advance(newest);
    }
    f.flush();
    let skipped = &f.counters().detections_skipped;
    assert!(skipped.get("tracker_late").is_none(), "{skipped:?}");
    let id = single_victim(&f);
    assert_eq!(
        f.victim(id).unwrap().seen_by,
        vec!["drone".to_owned(), "ugv".to_owned()]
    );
    let h = f.victim_history(id).unwrap();
    assert!(
        h.windows(2).all(|w| w[0].0 <= w[1].0),
        "history in capture order"
    );
}

#[test]
fn a_restarted_agent_counting_frames_from_the_start_again_is_not_refused() {
    // Halfway through, both agents restart: their frame numbers start again from 1 (where the
    // stream began, so the first ones collide with numbers already received) while their stamps
    // go on. Every frame must still count, as if numbering had never restarted.
    let (msgs, clean) = ten_seconds_and_their_clean_map();

    let restart_at = T0 + 5_000_000_000;
    let mut first_after: std::collections::HashMap<String, u64> = Default::default();
    let renumbered: Vec<(Message, i64)> = msgs
        .iter()
        .map(|(m, recv)| match m {
            Message::Detections(d) if d.stamp_ns >= restart_at => {
                let base = *first_after.entry(d.robot.clone()).or_insert(d.frame);
                let mut d = d.clone();
                d.frame = d.frame - base + 1;
                (Message::Detections(d), *recv)
            }
            _ => (m.clone(), *recv),
        })
        .collect();
    assert!(first_after.values().all(|&b| b > 1), "{first_after:?}");
    let mut restarted = Fusion::new(config()).unwrap();
    run(&mut restarted, &renumbered);

    for robot in ["drone", "ugv"] {
        assert_eq!(
            restarted.counters().rejected_for(robot, "duplicate_frame"),
            0,
            "{robot}: {:?}",
            restarted.counters()
        );
    }
    assert_eq!(clean.counters().localized, restarted.counters().localized);
    assert_eq!(clean.victims(), restarted.victims());

    // A frame sent again after the restart (same number, same stamp) is still a duplicate.
    let again = renumbered
        .iter()
        .rev()
        .find(|(m, _)| matches!(m, Message::Detections(d) if d.robot == "drone"))
        .unwrap();
    let err = restarted.ingest(&again.0, again.1).unwrap_err();
    assert_eq!(err.reason, "duplicate_frame", "{err}");
}

#[test]
fn a_victim_lost_and_seen_again_keeps_its_id_and_crew_record() {
    // Drone only, blind from 6 s to 14 s: longer than `max_coast_s`, so the track is deleted and
    // a new one confirmed when the drone sees the ball again. The crew confirmed and annotated
    // the victim before the gap; after it the map must show the same victim, not a second one.
    let s = Scenario {
        use_ground: false,
        drone_blind: Some((6.0, 14.0)),
        ..Scenario::default()
    };
    let msgs = stream(&s);
    let feed = |cfg: FusionConfig| {
        let mut f = Fusion::new(cfg).unwrap();
        let mut events = Vec::new();
        let mut acted = false;
        for (m, recv) in &msgs {
            let _ = f.ingest(m, *recv);
            events.extend(f.advance(m.stamp_ns()));
            if !acted && m.stamp_ns() > T0 + 4_000_000_000 {
                let id = single_victim(&f);
                for kind in [
                    CrewActionKind::Confirm,
                    CrewActionKind::Note("under the slab".into()),
                ] {
                    f.apply_crew_action(&CrewAction {
                        victim: id,
                        stamp_ns: m.stamp_ns(),
                        author: "medic-1".into(),
                        kind,
                    })
                    .unwrap();
                }
                acted = true;
            }
        }
        events.extend(f.flush());
        (f, events)
    };
    let count =
        |ev: &[FusionEvent], pick: fn(&FusionEvent) -> bool| ev.iter().filter(|e| pick(e)).count();

    let (f, events) = feed(config());
    assert_eq!(
        count(&events, |e| matches!(e, FusionEvent::VictimBorn { .. })),
        1,
        "{events:?}"
    );
    assert_eq!(
        count(&events, |e| matches!(e, FusionEvent::VictimLost { .. })),
        1
    );
    let unseen: Vec<f64> = events
        .iter()
        .filter_map(|e| match e {
            FusionEvent::VictimReacquired { unseen_s, .. } => Some(*unseen_s),
            _ => None,
        })
        .collect();
    assert_eq!(unseen.len(), 1, "{events:?}");
    assert!((7.5..9.0).contains(&unseen[0]), "unseen {} s", unseen[0]);
    let id = single_victim(&f);
    let v = f.victim(id).unwrap();
    assert_eq!(f.is_live(id), Some(true));
    assert_eq!(v.status, VictimStatus::Confirmed);
    assert_eq!(v.note.as_deref(), Some("under the slab"));
    assert!(
        v.first_seen_ns < T0 + 1_000_000_000,
        "first seen kept: {}",
        v.first_seen_ns
    );
    assert!(v.last_seen_ns > T0 + 19_000_000_000);
    // Observations span both tracks: ~6 s before the gap and ~6 s after at 30 fps.
    assert!(v.observations > 300, "{}", v.observations);
    let q = ball_at([0.0, 0.0], 0.0, (v.last_seen_ns - T0) as f64 * 1e-9);
    assert!((q.x - v.position_enu[0]).hypot(q.y - v.position_enu[1]) < 0.3);

    // Re-identification off: the same stream gives a second victim and the crew's record stays
    // with the first, lost one.
    let (f, events) = feed(FusionConfig {
        reacquire_radius_m: 0.0,
        ..config()
    });
    assert_eq!(
        count(&events, |e| matches!(e, FusionEvent::VictimBorn { .. })),
        2
    );
    assert_eq!(
        count(&events, |e| matches!(
            e,
            FusionEvent::VictimReacquired { .. }
        )),
        0
    );
    assert_eq!(f.victims().len(), 2);
}

/// CBOR bytes of a pipeline's state (what the server's snapshots hold).
fn state_bytes(f: &Fusion) -> Vec<u8> {
    let mut out = Vec::new();
    ciborium::into_writer(&f.state(), &mut out).unwrap();
    out
}

#[test]
fn a_state_saved_and_restored_continues_exactly_as_the_uninterrupted_run() {
    let s = Scenario {
        balls: vec![([0.0, 0.0], 0.0), ([1.5, 1.5], 1.0)],
        duration_s: 8.0,
        drone_blind: Some((3.0, 4.5)),
        ..Scenario::default()
    };
    let msgs = stream(&s);
    let mut whole = Fusion::new(config()).unwrap();
    let mut whole_events = Vec::new();
    // Split points: early (tracks tentative, reordering buffers full), mid-blind spell, late.
    let cuts = [msgs.len() / 10, msgs.len() / 2, msgs.len() * 9 / 10];
    let mut restored: Vec<(usize, Fusion, Vec<Vec<FusionEvent>>)> = Vec::new();
    for (i, (m, recv)) in msgs.iter().enumerate() {
        if cuts.contains(&i) {
            let bytes = state_bytes(&whole);
            let state: sarmap_fusion::FusionState = ciborium::from_reader(&bytes[..]).unwrap();
            let f = Fusion::restore(config(), state).unwrap();
            // Decoding loses nothing: the restored state encodes to the very same bytes.
            assert_eq!(
                state_bytes(&f),
                bytes,
                "state at message {i} changed on restore"
            );
            restored.push((i, f, Vec::new()));
        }
        if i == msgs.len() / 2 + 5 {
            let id = whole.victims()[0].id;
            let a = CrewAction {
                victim: id,
                stamp_ns: m.stamp_ns(),
                author: "medic".into(),
                kind: CrewActionKind::SetPriority(Priority::Urgent),
            };
            whole.apply_crew_action(&a).unwrap();
            for (_, f, _) in &mut restored {
                f.apply_crew_action(&a).unwrap();
            }
        }
        let _ = whole.ingest(m, *recv);
        whole_events.push(whole.advance(m.stamp_ns()));
        for (_, f, ev) in &mut restored {
            let _ = f.ingest(m, *recv);
            ev.push(f.advance(m.stamp_ns()));
        }
    }
    let tail = whole.flush();
    assert!(whole.victims().len() >= 2, "{:?}", whole.victims());
    assert_eq!(restored.len(), 3);
    for (cut, mut f, ev) in restored {
        assert_eq!(ev, whole_events[cut..], "events after a restore at {cut}");
        assert_eq!(f.flush(), tail);
        assert_eq!(f.victims(), whole.victims(), "restore at {cut}");
        for v in whole.victims() {
            assert_eq!(f.victim_history(v.id), whole.victim_history(v.id));
        }
        assert_eq!(f.robots(), whole.robots());
        assert_eq!(f.counters(), whole.counters());
        assert_eq!(f.tracker_counters(), whole.tracker_counters());
        assert_eq!(state_bytes(&f), state_bytes(&whole), "restore at {cut}");
    }
}

#[test]
fn a_state_is_refused_under_another_tracker_configuration() {
    let s = Scenario {
        duration_s: 2.0,
        ..Scenario::default()
    };
    let mut f = Fusion::new(config()).unwrap();
    run(&mut f, &stream(&s));
    let mut other = config();
    other.tracker.reorder_window_s *= 2.0;
    let e = Fusion::restore(other, f.state()).err().expect("refused");
    assert!(e.to_string().contains("tracker"), "{e}");
    assert!(Fusion::restore(config(), f.state()).is_ok());
}

//! Behaviour of the tracker on simulated streams.

mod common;

use common::*;
use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use sarmap_tracking::{
    CvKalman, DeleteReason, TrackEvent, TrackId, Tracker, TrackerConfig, TrackingError,
};

fn drone() -> Sensor {
    Sensor {
        name: "drone",
        hz: 30.0,
        cov: Matrix2::new(0.0025, 0.0, 0.0, 0.0025),
        offset: 0.0,
    }
}

fn ground() -> Sensor {
    // The ground robot at (0, -3) sees range (north) worse than bearing (east).
    Sensor {
        name: "ugv",
        hz: 15.0,
        cov: Matrix2::new(0.004, 0.0, 0.0, 0.0225),
        offset: 0.011,
    }
}

fn rmse(errs: &[f64]) -> f64 {
    (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt()
}

/// Truth drawn from the filter's own model: the average NEES of the position must be its dof (2).
/// This pins the steady-state error to the one the filter claims, in both directions.
#[test]
fn constant_velocity_target_has_consistent_steady_state_error() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (q, dt, r) = (0.2, 1.0 / 30.0, Matrix2::identity() * 0.01);
    let qm = {
        let (a, b, c) = (q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt);
        Matrix4::new(
            a, 0.0, b, 0.0, 0.0, a, 0.0, b, b, 0.0, c, 0.0, 0.0, b, 0.0, c,
        )
    };
    let lq = qm.cholesky().unwrap().l();
    let mut x = Vector4::new(0.0, 0.0, 0.5, -0.3);
    let mut kf =
        CvKalman::new(0.0, Vector2::new(0.0, 0.0) + gauss2(&mut rng, &r), &r, 1.0).unwrap();
    let (mut nees, mut sq, mut n) = (0.0, 0.0, 0);
    for k in 1..6000 {
        let t = f64::from(k) * dt;
        let w = Vector4::from_fn(|_, _| {
            rand_distr::Distribution::<f64>::sample(&rand_distr::StandardNormal, &mut rng)
        });
        x = Vector4::new(x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]) + lq * w;
        kf.predict_to(t, q).unwrap();
        kf.update(&(Vector2::new(x[0], x[1]) + gauss2(&mut rng, &r)), &r)
            .unwrap();
        if k > 200 {
            let e = kf.position() - Vector2::new(x[0], x[1]);
            nees += (e.transpose() * kf.position_covariance().try_inverse().unwrap() * e)[(0, 0)];
            sq += e.norm_squared();
            n += 1;
        }
    }
    let nees = nees / f64::from(n);
    assert!(
        (1.8..2.2).contains(&nees),
        "average NEES {nees}, expected 2"
    );
    // The steady-state variance per axis (the filter's own number) predicts the empirical RMSE.
    let p_ss = kf.position_covariance()[(0, 0)];
    let emp = sq / f64::from(n) / 2.0;
    assert!(
        (emp / p_ss - 1.0).abs() < 0.1,
        "empirical {emp} vs steady state {p_ss}"
    );
    // Filtering beats the raw measurement noise by a wide margin at this q.
    assert!(p_ss < 0.01 / 3.0);
}

#[test]
fn noise_free_constant_velocity_target_is_tracked_without_bias() {
    let cfg = TrackerConfig::default();
    let s = drone();
    let ms: Vec<_> = frames(&s, 20.0)
        .into_iter()
        .map(|t| {
            meas(
                t,
                "drone",
                Vector2::new(-5.0 + 0.8 * t, 1.0 - 0.4 * t),
                s.cov,
            )
        })
        .collect();
    let (tr, _) = run(cfg, &ms);
    let tracks: Vec<_> = tr.confirmed().collect();
    assert_eq!(tracks.len(), 1);
    let t = tracks[0];
    assert!((t.position - Vector2::new(-5.0 + 0.8 * t.t, 1.0 - 0.4 * t.t)).norm() < 1e-3);
    assert!((t.velocity - Vector2::new(0.8, -0.4)).norm() < 1e-3);
}

#[test]
fn out_of_order_arrival_gives_the_in_order_result() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let truth = |k: usize, t: f64| circle(t, 1.0 + k as f64 * 2.0, 6.0);
    let ms = simulate(
        &[drone(), ground()],
        &truth,
        2,
        10.0,
        &|_, _| true,
        &mut rng,
    );
    let cfg = TrackerConfig::default();
    let (a, ev_a) = run(cfg.clone(), &ms);

    // Same measurements, each delayed by up to 80 ms (< the 100 ms window) and shuffled by arrival.
    let mut arrivals: Vec<(f64, usize)> = ms
        .iter()
        .enumerate()
        .map(|(i, m)| (m.t + uniform(&mut rng, 0.0, 0.08), i))
        .collect();
    arrivals.shuffle(&mut rng);
    arrivals.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut b = Tracker::new(cfg).unwrap();
    let mut ev_b = Vec::new();
    for (arr, i) in arrivals {
        b.push(ms[i].clone()).unwrap();
        ev_b.extend(b.advance_to(arr).unwrap());
    }
    ev_b.extend(b.flush());
    assert_eq!(b.counters().late, 0);
    let (ta, tb): (Vec<_>, Vec<_>) = (a.tracks().collect(), b.tracks().collect());
    assert_eq!(ta.len(), tb.len());
    for (x, y) in ta.iter().zip(&tb) {
        assert_eq!(x.id, y.id);
        assert_eq!(x.hits, y.hits);
        assert_eq!(x.history.len(), y.history.len());
        assert!((x.position - y.position).norm() < 1e-9);
        assert!((x.covariance - y.covariance).abs().max() < 1e-9);
    }
    let (ua, ub) = (updates(&ev_a), updates(&ev_b));
    assert_eq!(ua.len(), ub.len());
    for (x, y) in ua.iter().zip(&ub) {
        assert_eq!((x.0, x.1), (y.0, y.1));
        assert!((x.2 - y.2).norm() < 1e-9);
    }
}

/// The defaults with the 0.1 s reordering window these timing tests are written for (the
/// default window is longer, to cover detectors' latency).
fn window_0_1() -> TrackerConfig {
    TrackerConfig {
        reorder_window_s: 0.1,
        ..TrackerConfig::default()
    }
}

#[test]
fn late_and_duplicate_measurements_are_rejected_and_counted() {
    let cov = Matrix2::identity() * 0.01;
    let mut tr = Tracker::new(window_0_1()).unwrap();
    let m = meas(1.0, "drone", Vector2::new(1.0, 1.0), cov);
    tr.push(m.clone()).unwrap();
    // Same measurement again while buffered.
    assert!(matches!(
        tr.push(m.clone()),
        Err(TrackingError::Duplicate { .. })
    ));
    // A second detection of the same frame is part of the scan, not a duplicate.
    tr.push(meas(1.0, "drone", Vector2::new(4.0, 1.0), cov))
        .unwrap();
    tr.advance_to(1.2).unwrap();
    assert_eq!(tr.horizon(), 1.2 - 0.1);
    assert_eq!(tr.tracks().count(), 2);
    // The released frame re-sent: duplicate, even though it is also behind the horizon.
    assert!(matches!(
        tr.push(m.clone()),
        Err(TrackingError::Duplicate { .. })
    ));
    // Another robot's frame captured before the horizon: late.
    let late = meas(1.05, "ugv", Vector2::new(1.0, 1.0), cov);
    assert!(matches!(tr.push(late), Err(TrackingError::Late { .. })));
    // Inside the window: fine.
    tr.push(meas(1.15, "ugv", Vector2::new(1.0, 1.0), cov))
        .unwrap();
    // Bad input is an error, not a panic, and is counted.
    let mut bad = meas(1.16, "ugv", Vector2::new(1.0, 1.0), cov);
    bad.covariance[(1, 1)] = f64::NAN;
    assert!(tr.push(bad).is_err());
    let c = tr.counters();
    assert_eq!((c.accepted, c.duplicate, c.late, c.invalid), (3, 2, 1, 1));
    // Time never goes back: an older advance releases nothing and keeps the horizon.
    tr.advance_to(0.5).unwrap();
    assert_eq!(tr.horizon(), 1.2 - 0.1);
    assert_eq!(tr.buffered(), 1);
}

fn single_id(events: &[TrackEvent]) -> Vec<TrackId> {
    let mut ids: Vec<_> = updates(events).into_iter().map(|u| u.1).collect();
    ids.sort();
    ids.dedup();
    ids
}

#[test]
fn one_robot_blind_for_three_seconds_does_not_drag_the_track() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let truth = |_: usize, t: f64| circle(t, 1.0, 6.0);
    let blind = |name: &str, t: f64| !(name == "drone" && (10.0..13.0).contains(&t));
    let ms = simulate(&[drone(), ground()], &truth, 1, 20.0, &blind, &mut rng);
    let (tr, events) = run(TrackerConfig::default(), &ms);
    assert_eq!(single_id(&events), vec![TrackId(1)]);
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, TrackEvent::Deleted { .. }))
    );
    let during: Vec<f64> = updates(&events)
        .iter()
        .filter(|u| (10.0..13.0).contains(&u.0))
        .map(|u| (u.2 - truth(0, u.0)).norm())
        .collect();
    assert!(
        during.len() > 40,
        "the ground robot kept updating: {}",
        during.len()
    );
    let max = during.iter().copied().fold(0.0, f64::max);
    assert!(max < 0.35, "max error while the drone was blind: {max}");
    assert!(rmse(&during) < 0.12, "rmse while blind {}", rmse(&during));
    assert_eq!(tr.track(TrackId(1)).unwrap().sources.len(), 2);
}

#[test]
fn all_robots_blind_track_coasts_with_growing_covariance_and_is_reacquired() {
    let cov = Matrix2::identity() * 0.0025;
    let victim = Vector2::new(3.0, 4.0);
    let mut tr = Tracker::new(window_0_1()).unwrap();
    let mut events = Vec::new();
    let mut var_during = Vec::new();
    for k in 0..300 {
        let t = f64::from(k) / 30.0;
        let blind = (3.0..6.0).contains(&t);
        if !blind {
            tr.push(meas(t, "drone", victim, cov)).unwrap();
        }
        events.extend(tr.advance_to(t).unwrap());
        if blind && t > 3.2 {
            var_during.push(tr.track(TrackId(1)).unwrap().covariance[(0, 0)]);
        }
    }
    assert!(
        var_during.windows(2).all(|w| w[1] > w[0]),
        "covariance grows while coasting"
    );
    assert!(var_during.last().unwrap() > &(var_during[0] * 10.0));
    assert_eq!(single_id(&events), vec![TrackId(1)]);
    let t = tr.track(TrackId(1)).unwrap();
    assert!((t.position - victim).norm() < 0.02);
    assert!(t.last_seen > 9.0);
}

#[test]
fn a_track_not_seen_for_longer_than_the_coasting_limit_is_deleted() {
    let cov = Matrix2::identity() * 0.0025;
    let mut tr = Tracker::new(window_0_1()).unwrap();
    for k in 0..30 {
        let t = f64::from(k) / 30.0;
        tr.push(meas(t, "drone", Vector2::new(0.0, 0.0), cov))
            .unwrap();
        tr.advance_to(t).unwrap();
    }
    assert_eq!(tr.confirmed().count(), 1);
    let ev = tr.advance_to(1.0 + 4.5).unwrap();
    assert!(!ev.iter().any(|e| matches!(e, TrackEvent::Deleted { .. })));
    let ev = tr.advance_to(1.0 + 5.2).unwrap();
    assert!(matches!(
        ev.as_slice(),
        [TrackEvent::Deleted {
            id: TrackId(1),
            reason: DeleteReason::Coasted,
            was_confirmed: true,
            ..
        }]
    ));
    assert_eq!(tr.counters().deletions, 1);
}

#[test]
fn three_crossing_targets_keep_three_stable_ids() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // Three walkers on straight lines through the origin, all at it at t = 10 s.
    let dirs = [0.0_f64, 2.1, 4.2];
    let truth = move |k: usize, t: f64| {
        let d = Vector2::new(dirs[k].cos(), dirs[k].sin());
        d * (0.6 * (t - 10.0))
    };
    let ms = simulate(
        &[drone(), ground()],
        &truth,
        3,
        20.0,
        &|_, _| true,
        &mut rng,
    );
    let (tr, events) = run(TrackerConfig::default(), &ms);
    assert_eq!(single_id(&events).len(), 3);
    assert_eq!(tr.confirmed().count(), 3);
    // Each track follows one target before and after the crossing.
    let mut owner = std::collections::BTreeMap::new();
    for (t, id, p, _) in updates(&events) {
        if (t - 10.0).abs() < 0.5 {
            continue; // at the crossing everyone is nearest to everyone
        }
        let k = (0..3)
            .min_by(|&a, &b| {
                (p - truth(a, t))
                    .norm()
                    .total_cmp(&(p - truth(b, t)).norm())
            })
            .unwrap();
        let prev = owner.insert(id, k);
        assert!(
            prev.is_none() || prev == Some(k),
            "track {id} switched from {prev:?} to {k} at t = {t}"
        );
    }
    assert_eq!(owner.len(), 3);
}

#[test]
fn false_positives_are_never_confirmed() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let truth = |_: usize, t: f64| circle(t, 1.0, 6.0);
    let mut ms = simulate(
        &[drone(), ground()],
        &truth,
        1,
        30.0,
        &|_, _| true,
        &mut rng,
    );
    // One clutter detection per frame on average, anywhere in a 10 × 10 m lab.
    let mut clutter = Vec::new();
    for s in [drone(), ground()] {
        for t in frames(&s, 30.0) {
            if uniform(&mut rng, 0.0, 1.0) < 0.5 {
                continue;
            }
            let p = Vector2::new(uniform(&mut rng, -5.0, 5.0), uniform(&mut rng, -5.0, 5.0));
            clutter.push(meas(t, s.name, p, s.cov));
        }
    }
    let n_clutter = clutter.len();
    ms.extend(clutter);
    ms.sort_by(|a, b| a.t.total_cmp(&b.t));
    let (tr, events) = run(TrackerConfig::default(), &ms);
    assert!(n_clutter > 500);
    assert!(
        tr.counters().births > 300,
        "clutter did start tentative tracks"
    );
    let confirmed: Vec<TrackId> = events
        .iter()
        .filter_map(|e| match e {
            TrackEvent::Confirmed { id, .. } => Some(*id),
            _ => None,
        })
        .collect();
    assert_eq!(
        confirmed,
        vec![TrackId(1)],
        "only the real target is ever confirmed"
    );
    let errs: Vec<f64> = updates(&events)
        .iter()
        .map(|u| (u.2 - truth(0, u.0)).norm())
        .collect();
    assert!(
        rmse(&errs) < 0.08,
        "clutter does not pull the real track: {}",
        rmse(&errs)
    );
}

/// The research setting: a ball on a 1 m circle at 6 rpm, ground robot at 15 Hz and drone at 30 Hz.
#[test]
fn circle_at_six_rpm_two_rates_fused_beats_each_robot() {
    let truth = |_: usize, t: f64| circle(t, 1.0, 6.0);
    let score = |sensors: &[Sensor], seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let ms = simulate(sensors, &truth, 1, 60.0, &|_, _| true, &mut rng);
        let (_, events) = run(TrackerConfig::default(), &ms);
        assert_eq!(single_id(&events), vec![TrackId(1)]);
        let u: Vec<_> = updates(&events).into_iter().filter(|u| u.0 > 2.0).collect();
        let f: Vec<f64> = u.iter().map(|u| (u.2 - truth(0, u.0)).norm()).collect();
        let s: Vec<f64> = u.iter().map(|u| (u.3 - truth(0, u.0)).norm()).collect();
        (rmse(&f), rmse(&s))
    };
    let (fused, fused_s) = score(&[drone(), ground()], 1);
    let (d, _) = score(&[drone()], 1);
    let (g, _) = score(&[ground()], 1);
    eprintln!("rmse fused {fused:.4} (smoothed {fused_s:.4}) drone {d:.4} ugv {g:.4}");
    // Raw measurement RMSE is 0.071 m (drone) and 0.161 m (ugv).
    assert!(fused < 0.04, "fused rmse {fused}");
    assert!(fused_s < 0.04, "smoothed rmse {fused_s}");
    assert!(fused < d && fused < g, "fused {fused} drone {d} ugv {g}");
}

#[test]
fn missed_detections_and_outliers_keep_one_id() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = |_: usize, t: f64| circle(t, 1.0, 6.0);
    let ms = simulate(
        &[drone(), ground()],
        &truth,
        1,
        60.0,
        &|_, _| true,
        &mut rng,
    );
    // 30 % of frames miss the target; 1 % of detections are 1 m off (a bad ground contact point).
    let mut kept = Vec::new();
    for mut m in ms {
        if uniform(&mut rng, 0.0, 1.0) < 0.3 {
            continue;
        }
        if uniform(&mut rng, 0.0, 1.0) < 0.01 {
            m.position += Vector2::new(0.8, -0.6);
        }
        kept.push(m);
    }
    let (tr, events) = run(TrackerConfig::default(), &kept);
    assert_eq!(single_id(&events), vec![TrackId(1)]);
    let errs: Vec<f64> = updates(&events)
        .iter()
        .filter(|u| u.0 > 2.0)
        .map(|u| (u.2 - truth(0, u.0)).norm())
        .collect();
    assert!(rmse(&errs) < 0.06, "rmse {}", rmse(&errs));
    assert!(
        tr.counters().gated_out > 5,
        "outliers were gated out: {:?}",
        tr.counters()
    );
}

#[test]
fn invalid_config_is_rejected_with_the_field() {
    let cfg = TrackerConfig {
        ema_alpha: 0.0,
        ..TrackerConfig::default()
    };
    assert!(matches!(
        Tracker::new(cfg),
        Err(TrackingError::InvalidConfig {
            field: "ema_alpha",
            ..
        })
    ));
    let cfg = TrackerConfig {
        confirm_hits: 6,
        confirm_window: 5,
        ..TrackerConfig::default()
    };
    assert!(matches!(
        Tracker::new(cfg),
        Err(TrackingError::InvalidConfig {
            field: "confirm_hits",
            ..
        })
    ));
    let cfg = TrackerConfig {
        gate_probability: 1.0,
        ..TrackerConfig::default()
    };
    assert!(Tracker::new(cfg).is_err());
    let cfg = TrackerConfig {
        reorder_window_s: f64::NAN,
        ..TrackerConfig::default()
    };
    assert!(Tracker::new(cfg).is_err());
}

#[test]
fn config_and_snapshots_round_trip_through_serde() {
    let cfg: TrackerConfig = serde_json::from_str(r#"{"ema_alpha": 0.3}"#).unwrap();
    assert_eq!(cfg.ema_alpha, 0.3);
    assert_eq!(
        cfg.reorder_window_s,
        TrackerConfig::default().reorder_window_s
    );
    assert!(serde_json::from_str::<TrackerConfig>(r#"{"ema_alfa": 0.3}"#).is_err());
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let ms = simulate(
        &[drone()],
        &|_, t| circle(t, 1.0, 6.0),
        1,
        2.0,
        &|_, _| true,
        &mut rng,
    );
    let (tr, events) = run(cfg, &ms);
    let t = tr.track(TrackId(1)).unwrap();
    let back: sarmap_tracking::Track =
        serde_json::from_str(&serde_json::to_string(t).unwrap()).unwrap();
    assert_eq!(&back, t);
    let ev: Vec<TrackEvent> =
        serde_json::from_str(&serde_json::to_string(&events).unwrap()).unwrap();
    assert_eq!(ev, events);
    assert_eq!(t.class, "person");
    assert_eq!(t.sources.get(&"drone".into()), Some(&t.hits));
}

#[test]
fn majority_class_and_scores_are_kept_per_track() {
    let cov = Matrix2::identity() * 0.0025;
    let mut tr = Tracker::new(TrackerConfig::default()).unwrap();
    for k in 0..10u32 {
        let t = f64::from(k) / 30.0;
        let mut m = meas(t, "drone", Vector2::new(1.0, 1.0), cov);
        m.class = if k % 3 == 0 {
            "backpack".into()
        } else {
            "person".into()
        };
        m.score = 0.5 + 0.05 * k as f32;
        m.meta = Some(u64::from(k));
        tr.push(m).unwrap();
        tr.advance_to(t).unwrap();
    }
    tr.flush();
    let t = tr.track(TrackId(1)).unwrap();
    assert_eq!(t.class, "person");
    assert!((t.max_score - 0.95).abs() < 1e-6);
    assert!((t.mean_score - 0.725).abs() < 1e-5);
    assert_eq!(t.last_meta, Some(9));
    assert_eq!(t.hits, 10);
    assert_eq!(t.history.len(), 10);
}

/// Feeds `ms` frame by frame (one source, one capture time), calling `note_source` after each
/// frame unless `silent(source, t)`, and `advance_to` at each capture time. Returns the tracker,
/// events, and the mean wait (capture time minus horizon) right after each frame.
#[allow(clippy::unwrap_used)] // a test helper: a failed unwrap is a failed test
fn run_with_completion(
    ms: &[sarmap_tracking::Measurement],
    silent: &dyn Fn(&str, f64) -> bool,
) -> (Tracker, Vec<TrackEvent>, f64) {
    let mut tr = Tracker::new(TrackerConfig::default()).unwrap();
    let mut events = Vec::new();
    let (mut wait, mut n) = (0.0, 0.0);
    let mut i = 0;
    while i < ms.len() {
        let (t, src) = (ms[i].t, ms[i].source.clone());
        while i < ms.len() && ms[i].t == t && ms[i].source == src {
            tr.push(ms[i].clone()).unwrap();
            i += 1;
        }
        if !silent(&src.0, t) {
            tr.note_source(&src, t);
        }
        events.extend(tr.advance_to(t).unwrap());
        wait += t - tr.horizon();
        n += 1.0;
    }
    events.extend(tr.flush());
    (tr, events, wait / n)
}

#[test]
fn completed_frames_are_released_before_the_window_with_the_in_order_result() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = |k: usize, t: f64| circle(t, 1.0 + k as f64 * 2.0, 6.0);
    let ms = simulate(
        &[drone(), ground()],
        &truth,
        2,
        10.0,
        &|_, _| true,
        &mut rng,
    );
    let (a, ev_a) = run(TrackerConfig::default(), &ms);
    let (b, ev_b, wait) = run_with_completion(&ms, &|_, _| false);
    assert_eq!(b.counters().late, 0);
    // In capture order either way, so the same filter steps: identical tracks.
    let (ta, tb): (Vec<_>, Vec<_>) = (a.tracks().collect(), b.tracks().collect());
    assert_eq!(ta.len(), tb.len());
    for (x, y) in ta.iter().zip(&tb) {
        assert_eq!((x.id, x.hits), (y.id, y.hits));
        assert!((x.position - y.position).norm() < 1e-9);
    }
    assert_eq!(updates(&ev_a).len(), updates(&ev_b).len());
    // The window alone holds every scan 100 ms; with completion a drone scan waits only for the
    // 15 fps robot's next frame (at most 67 ms, 33 ms on average), a ground scan for nothing.
    assert!(wait < 0.05, "mean wait {wait} s");
}

#[test]
fn a_silent_source_is_waited_for_only_until_its_timeout() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let truth = |_: usize, t: f64| circle(t, 1.0, 6.0);
    // The ground robot's link is down from 3 s to 7 s: it sends nothing.
    let link_down = |s: &str, t: f64| s == "ugv" && (3.0..7.0).contains(&t);
    let ms = simulate(
        &[drone(), ground()],
        &truth,
        1,
        10.0,
        &|s, t| !link_down(s, t),
        &mut rng,
    );
    let mut tr = Tracker::new(window_0_1()).unwrap();
    let mut waits = Vec::new();
    let mut i = 0;
    while i < ms.len() {
        let (t, src) = (ms[i].t, ms[i].source.clone());
        while i < ms.len() && ms[i].t == t && ms[i].source == src {
            // The first ground frame after the outage may be behind the drone's newest: late.
            let _ = tr.push(ms[i].clone());
            i += 1;
        }
        tr.note_source(&src, t);
        tr.advance_to(t).unwrap();
        waits.push((t, t - tr.horizon()));
    }
    let wait_in = |a: f64, b: f64| {
        let w: Vec<f64> = waits
            .iter()
            .filter(|(t, _)| (a..b).contains(t))
            .map(|x| x.1)
            .collect();
        w.iter().sum::<f64>() / w.len() as f64
    };
    // Within the 2 s timeout the silent robot holds the release to the full window...
    assert!(
        (wait_in(3.2, 4.9) - 0.1).abs() < 1e-6,
        "{}",
        wait_in(3.2, 4.9)
    );
    // ...after it, the drone alone sets the pace (its own frames are complete on arrival).
    assert!(wait_in(5.1, 7.0) < 1e-6, "{}", wait_in(5.1, 7.0));
    // The robot is waited for again once back, and at most its first frame was lost.
    assert!(wait_in(7.2, 10.0) < 0.05);
    assert!(tr.counters().late <= 1, "late {}", tr.counters().late);
}

#[test]
fn robots_watching_far_apart_areas_do_not_wait_for_each_other() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    // Target 0 near the origin seen by the drone only, target 1 100 m east seen by the UGV only.
    let truth = |k: usize, t: f64| circle(t, 1.0, 6.0) + Vector2::new(100.0 * k as f64, 0.0);
    let drone_ms = simulate(
        &[drone()],
        &|_, t| truth(0, t),
        1,
        6.0,
        &|_, _| true,
        &mut rng,
    );
    let ugv_ms = simulate(
        &[ground()],
        &|_, t| truth(1, t),
        1,
        6.0,
        &|_, _| true,
        &mut rng,
    );
    let mut ms: Vec<_> = drone_ms.into_iter().chain(ugv_ms).collect();
    ms.sort_by(|a, b| a.t.total_cmp(&b.t).then(a.source.cmp(&b.source)));
    let (a, _) = run(TrackerConfig::default(), &ms);

    let mut tr = Tracker::new(TrackerConfig::default()).unwrap();
    let mut i = 0;
    let mut waiting_after_frames = 0;
    while i < ms.len() {
        let (t, src) = (ms[i].t, ms[i].source.clone());
        while i < ms.len() && ms[i].t == t && ms[i].source == src {
            tr.push(ms[i].clone()).unwrap();
            i += 1;
        }
        tr.note_source(&src, t);
        tr.advance_to(t).unwrap();
        waiting_after_frames += tr.buffered();
    }
    tr.flush();
    // Every completed frame is applied at once: neither robot's data concerns the other's.
    assert_eq!(waiting_after_frames, 0);
    assert_eq!(tr.counters().out_of_sequence, 0);
    let (ta, tb): (Vec<_>, Vec<_>) = (a.tracks().collect(), tr.tracks().collect());
    assert_eq!(ta.len(), 2);
    assert_eq!(ta.len(), tb.len());
    for (x, y) in ta.iter().zip(&tb) {
        assert_eq!(x.hits, y.hits);
        assert!(
            (x.position - y.position).norm() < 1e-9,
            "{} {} vs {} {} at {} / {}",
            x.position,
            x.t,
            y.position,
            y.t,
            x.last_seen,
            y.last_seen
        );
    }
}

/// One person, first seen as two: for 1 s a camera reports two detections 1 m apart (a split
/// box, a reflection), so two tracks are confirmed; from then on one detection per frame, midway,
/// inside both gates. `people_side_by_side` keeps two detections throughout.
fn split_then_single(people_side_by_side: bool) -> Vec<sarmap_tracking::Measurement> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let cov = Matrix2::new(0.04, 0.0, 0.0, 0.04);
    let mut ms = Vec::new();
    for k in 0..60 {
        let t = k as f64 / 10.0;
        if t < 1.0 || people_side_by_side {
            for x in [0.0, 1.0] {
                let p = Vector2::new(x, 0.0) + gauss2(&mut rng, &cov) * 0.25;
                ms.push(meas(t, "drone", p, cov));
            }
        } else {
            let p = Vector2::new(0.5, 0.0) + gauss2(&mut rng, &cov) * 0.25;
            ms.push(meas(t, "drone", p, cov));
        }
    }
    ms
}

#[test]
fn two_tracks_taking_turns_on_one_target_are_merged_into_the_older() {
    let ms = split_then_single(false);
    let (tr, events) = run(TrackerConfig::default(), &ms);
    let merged: Vec<(TrackId, TrackId, f64)> = events
        .iter()
        .filter_map(|e| match e {
            TrackEvent::Merged { id, into, t } => Some((*id, *into, *t)),
            _ => None,
        })
        .collect();
    assert_eq!(merged.len(), 1, "{events:?}");
    let (gone, into, t) = merged[0];
    assert!(
        into < gone,
        "the older track carries on: {gone} into {into}"
    );
    // Eight scans of one detection after the split ended at 1 s.
    assert!((1.7..2.5).contains(&t), "merged at {t} s");
    assert_eq!(tr.confirmed().count(), 1);
    assert!(tr.track(gone).is_none());
    let kept = tr.track(into).unwrap();
    assert_eq!(kept.hits, 70, "both tracks' hits: {kept:?}");
    assert_eq!(tr.counters().merges, 1);
    // Nothing about the gone track after the merge.
    let after = events
        .iter()
        .skip_while(|e| !matches!(e, TrackEvent::Merged { .. }))
        .any(|e| matches!(e, TrackEvent::Updated { id, .. } if *id == gone));
    assert!(!after);

    // Off: both tracks stay, taking turns.
    let cfg = TrackerConfig {
        merge_after_scans: 0,
        ..TrackerConfig::default()
    };
    let (tr, events) = run(cfg, &ms);
    assert_eq!(tr.confirmed().count(), 2);
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, TrackEvent::Merged { .. }))
    );
}

#[test]
fn two_people_side_by_side_are_never_merged() {
    // Both detected in every frame: every scan updates both tracks, whatever their gates share.
    let (tr, events) = run(TrackerConfig::default(), &split_then_single(true));
    assert_eq!(tr.confirmed().count(), 2);
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, TrackEvent::Merged { .. }))
    );
    assert_eq!(tr.counters().merges, 0);
}

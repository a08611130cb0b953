//! Simulation helpers shared by the integration tests.
#![allow(dead_code)]
// Test helpers outside #[test] functions; a failed unwrap here is a failed test.
#![allow(clippy::unwrap_used)]

use nalgebra::{Matrix2, Vector2};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use sarmap_tracking::{Measurement, SourceId, TrackEvent, TrackId, Tracker, TrackerConfig};

/// Sample from N(0, cov) with a 2×2 covariance.
pub fn gauss2(rng: &mut ChaCha8Rng, cov: &Matrix2<f64>) -> Vector2<f64> {
    let l = cov.cholesky().unwrap().l();
    let z = Vector2::new(StandardNormal.sample(rng), StandardNormal.sample(rng));
    l * z
}

/// A sensor: name, rate, noise covariance, first-frame offset.
#[derive(Clone)]
pub struct Sensor {
    pub name: &'static str,
    pub hz: f64,
    pub cov: Matrix2<f64>,
    pub offset: f64,
}

pub fn meas(t: f64, source: &str, p: Vector2<f64>, cov: Matrix2<f64>) -> Measurement {
    Measurement {
        t,
        source: SourceId::from(source),
        position: p,
        covariance: cov,
        class: "person".into(),
        score: 0.8,
        meta: None,
    }
}

/// Frame times of a sensor over [0, duration).
pub fn frames(s: &Sensor, duration: f64) -> Vec<f64> {
    let n = ((duration - s.offset) * s.hz).floor() as i64;
    (0..n).map(|k| s.offset + k as f64 / s.hz).collect()
}

/// Point on a circle of radius r centred at the origin, counter-clockwise at `rpm`.
pub fn circle(t: f64, r: f64, rpm: f64) -> Vector2<f64> {
    let w = rpm / 60.0 * std::f64::consts::TAU;
    Vector2::new(r * (w * t).cos(), r * (w * t).sin())
}

/// Noisy measurements of each target by each sensor, sorted by capture time; `visible(sensor, t)`
/// decides whether a frame happens at all (a blind robot sends nothing).
pub fn simulate(
    sensors: &[Sensor],
    truth: &dyn Fn(usize, f64) -> Vector2<f64>,
    n_targets: usize,
    duration: f64,
    visible: &dyn Fn(&str, f64) -> bool,
    rng: &mut ChaCha8Rng,
) -> Vec<Measurement> {
    let mut out = Vec::new();
    for s in sensors {
        for t in frames(s, duration) {
            if !visible(s.name, t) {
                continue;
            }
            for k in 0..n_targets {
                let p = truth(k, t) + gauss2(rng, &s.cov);
                out.push(meas(t, s.name, p, s.cov));
            }
        }
    }
    out.sort_by(|a, b| a.t.total_cmp(&b.t).then(a.source.cmp(&b.source)));
    out
}

/// Feeds measurements in capture order with advance_to at every capture time, then flushes.
pub fn run(cfg: TrackerConfig, ms: &[Measurement]) -> (Tracker, Vec<TrackEvent>) {
    let mut tr = Tracker::new(cfg).unwrap();
    let mut events = Vec::new();
    for m in ms {
        tr.push(m.clone()).unwrap();
        events.extend(tr.advance_to(m.t).unwrap());
    }
    events.extend(tr.flush());
    (tr, events)
}

/// Filtered (and smoothed) positions of confirmed updates per track: (t, id, pos, smoothed).
pub fn updates(events: &[TrackEvent]) -> Vec<(f64, TrackId, Vector2<f64>, Vector2<f64>)> {
    events
        .iter()
        .filter_map(|e| match e {
            TrackEvent::Updated {
                id,
                t,
                position,
                smoothed_position,
                ..
            } => Some((*t, *id, *position, *smoothed_position)),
            _ => None,
        })
        .collect()
}

pub fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

//! Cost of one measurement update (push + release + gate + assign + filter) with 1, 10 and 100
//! confirmed tracks; each scan carries one detection per track.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Matrix2, Vector2};
use sarmap_tracking::{Measurement, Tracker, TrackerConfig};
use std::hint::black_box;

fn grid(k: usize) -> Vec<Vector2<f64>> {
    (0..k)
        .map(|i| Vector2::new((i % 10) as f64 * 3.0, (i / 10) as f64 * 3.0))
        .collect()
}

fn scan(t: f64, pts: &[Vector2<f64>], jitter: f64) -> Vec<Measurement> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| Measurement {
            t,
            source: "drone".into(),
            // Deterministic small offsets: the bench measures cost, not accuracy.
            position: p + Vector2::new(
                jitter * ((i % 7) as f64 - 3.0),
                jitter * ((i % 5) as f64 - 2.0),
            ),
            covariance: Matrix2::identity() * 0.0025,
            class: "person".into(),
            score: 0.9,
            meta: None,
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("update_per_measurement");
    for k in [1usize, 10, 100] {
        let pts = grid(k);
        let cfg = TrackerConfig {
            reorder_window_s: 0.0,
            ..TrackerConfig::default()
        };
        let mut tr = Tracker::new(cfg).expect("config");
        let mut t = 0.0;
        for _ in 0..10 {
            for m in scan(t, &pts, 0.01) {
                tr.push(m).expect("push");
            }
            tr.advance_to(t).expect("advance");
            t += 1.0 / 30.0;
        }
        assert_eq!(tr.confirmed().count(), k);
        g.throughput(Throughput::Elements(k as u64));
        g.bench_with_input(BenchmarkId::from_parameter(k), &k, |b, _| {
            b.iter(|| {
                for m in scan(t, &pts, 0.01) {
                    tr.push(m).expect("push");
                }
                black_box(tr.advance_to(t).expect("advance"));
                t += 1.0 / 30.0;
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! Hostile input never panics; invalid measurements are rejected and counted.

use nalgebra::{Matrix2, Vector2};
use proptest::prelude::*;
use sarmap_tracking::{Measurement, Tracker, TrackerConfig};

fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -10.0..10.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(1e300),
        1 => Just(-1e300),
        1 => Just(1e-300),
        1 => Just(0.0),
        1 => any::<f64>(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn wild_measurements_never_panic(
        ms in proptest::collection::vec((wild(), wild(), wild(), wild(), wild(), wild(), wild(), 0u8..3), 1..40),
        advances in proptest::collection::vec(wild(), 1..10),
    ) {
        let mut tr = Tracker::new(TrackerConfig::default()).unwrap();
        let mut rejected = 0u64;
        for (i, (t, x, y, a, b, d, s, src)) in ms.iter().enumerate() {
            let m = Measurement {
                t: *t,
                source: format!("r{src}").into(),
                position: Vector2::new(*x, *y),
                covariance: Matrix2::new(*a, *b, *b, *d),
                class: "person".into(),
                score: *s as f32,
                meta: Some(i as u64),
            };
            if tr.push(m).is_err() {
                rejected += 1;
            }
            let _ = tr.advance_to(advances[i % advances.len()]);
        }
        let _ = tr.flush();
        let c = tr.counters();
        prop_assert_eq!(c.invalid + c.late + c.duplicate + c.buffer_full, rejected);
        prop_assert_eq!(c.accepted + rejected, ms.len() as u64);
        for t in tr.tracks() {
            prop_assert!(t.position.iter().all(|v| v.is_finite()));
            prop_assert!(t.covariance.iter().all(|v| v.is_finite()));
        }
    }
}

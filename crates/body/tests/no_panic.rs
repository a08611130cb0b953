//! Arbitrary and non-finite input never panics, and outputs stay well-formed.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use sarmap_body::{
    BodySizes, Completer, FitOptions, GaussianCompleter, Joint, NUM_JOINTS, PointStatus,
    RuleCompleter, RuleTable, ShapeModel, Skeleton, SplitMix64, classify, distance,
};
use sarmap_body::{Posture, synthetic_view};
use std::sync::OnceLock;

fn completers() -> &'static Vec<Box<dyn Completer>> {
    static C: OnceLock<Vec<Box<dyn Completer>>> = OnceLock::new();
    C.get_or_init(|| {
        let mut rng = SplitMix64::new(9);
        let train: Vec<Skeleton> = (0..80)
            .filter_map(|i| {
                synthetic_view(&mut rng, Posture::ALL[i % 3], (0.0, 40.0)).map(|v| v.skeleton)
            })
            .collect();
        vec![
            Box::new(RuleCompleter::new(RuleTable::published(), "p")),
            Box::new(RuleCompleter::new(RuleTable::affine(), "a")),
            Box::new(
                GaussianCompleter::new(
                    ShapeModel::fit(&train, &FitOptions::gaussian()).unwrap(),
                    "g",
                )
                .unwrap(),
            ),
            Box::new(
                GaussianCompleter::new(
                    ShapeModel::fit(
                        &train,
                        &FitOptions {
                            components: 2,
                            ..FitOptions::mixture()
                        },
                    )
                    .unwrap(),
                    "m",
                )
                .unwrap(),
            ),
        ]
    })
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -2000.0f64..4000.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(-1e300f64),
        1 => Just(0.0f64),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn complete_classify_distance_never_panic(
        kps in proptest::collection::vec((value(), value(), 0.0f64..1.0), NUM_JOINTS),
        bbox in proptest::array::uniform4(value()),
        focal in value(),
    ) {
        let mut arr = [[0.0; 3]; NUM_JOINTS];
        for (a, k) in arr.iter_mut().zip(&kps) {
            *a = [k.0, k.1, k.2];
        }
        let s = Skeleton::from_detections(&arr, 0.3);
        for c in completers() {
            let out = c.complete(&s);
            for j in Joint::ALL {
                if s.is_observed(j) {
                    prop_assert_eq!(out.get(j), s.get(j));
                }
                if let Some(p) = out.get(j) {
                    prop_assert!(p.x.is_finite() && p.y.is_finite());
                } else {
                    prop_assert_eq!(out.status(j), PointStatus::Missing);
                }
            }
            let est = classify(&out, Some(bbox));
            prop_assert!((0.0..=1.0).contains(&est.confidence));
            if let Ok(d) = distance(&out, &est, focal, &BodySizes::default()) {
                prop_assert!(d.distance_m.is_finite() && d.distance_m > 0.0 && d.sigma_m > 0.0);
            }
        }
    }

    #[test]
    fn skeleton_json_round_trip(kps in proptest::collection::vec((-1e4f64..1e4, -1e4f64..1e4, 0.0f64..1.0), NUM_JOINTS)) {
        let mut arr = [[0.0; 3]; NUM_JOINTS];
        for (a, k) in arr.iter_mut().zip(&kps) {
            *a = [k.0, k.1, k.2];
        }
        let s = Skeleton::from_detections(&arr, 0.5);
        let back: Skeleton = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        // serde_json parses floats to within one ulp by default.
        for j in Joint::ALL {
            prop_assert_eq!(back.status(j), s.status(j));
            match (back.get(j), s.get(j)) {
                (Some(a), Some(b)) => prop_assert!((a.x - b.x).abs() <= 1e-9 * b.x.abs().max(1.0) && (a.y - b.y).abs() <= 1e-9 * b.y.abs().max(1.0) && (a.conf - b.conf).abs() <= 1e-12),
                (None, None) => {}
                _ => prop_assert!(false, "located mismatch at {:?}", j),
            }
        }
    }
}

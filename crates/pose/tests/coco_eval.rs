//! COCO keypoint completion evaluation on the shared val2017 slice.
#![allow(clippy::unwrap_used)]

use sarmap_pose::{EvalOptions, Regime, evaluate};

fn data() -> Option<String> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/coco-keypoints/person_keypoints_val2017_slice.json"
    );
    if !std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data")).exists()
    {
        println!("SKIPPED: shared data folder absent ({path})");
        return None;
    }
    Some(std::fs::read_to_string(path).unwrap())
}

#[test]
fn subset_evaluation_meets_error_bounds() {
    let Some(json) = data() else { return };
    let opts = EvalOptions {
        max_fit_persons: Some(200),
        max_eval_persons: Some(120),
        ..EvalOptions::default()
    };
    let r = evaluate(&json, &opts).unwrap();
    println!("{r}");
    assert_eq!(r.eval_persons, 120);
    for regime in Regime::ALL {
        let convex = r.get(regime, "rules (published").unwrap();
        let affine = r.get(regime, "rules (affine").unwrap();
        let gauss = r.get(regime, "gaussian").unwrap();
        let learned = r.get(regime, "mixture+gaussian").unwrap();
        for s in [convex, affine, gauss, learned] {
            assert!(s.filled_share >= 0.95, "{regime:?} {s:?}");
            assert!(s.median <= s.p90 && s.mean.is_finite());
        }
        // Extrapolating weights beat convex ones; the learned priors beat both.
        assert!(
            affine.mean < 0.85 * convex.mean,
            "{regime:?}: {affine:?} vs {convex:?}"
        );
        assert!(
            gauss.mean < affine.mean && learned.mean < affine.mean,
            "{regime:?}"
        );
        assert!(learned.mean < 0.6, "{regime:?}: {learned:?}");
    }
    assert!(r.get(Regime::Head, "mixture+gaussian").unwrap().mean < 0.25);
    assert!(r.get(Regime::Random30, "mixture+gaussian").unwrap().mean < 0.3);
}

#[test]
fn full_evaluation_learned_prior_beats_plain_gaussian_in_every_regime() {
    let Some(json) = data() else { return };
    let r = evaluate(&json, &EvalOptions::default()).unwrap();
    println!("{r}");
    assert!(r.fit_persons > 300 && r.eval_persons > 300);
    for regime in Regime::ALL {
        let gauss = r.get(regime, "gaussian").unwrap();
        let learned = r.get(regime, "mixture+gaussian").unwrap();
        assert!(
            learned.mean < gauss.mean,
            "{regime:?}: {learned:?} vs {gauss:?}"
        );
    }
    // The JSON form carries the same numbers.
    let js = serde_json::to_value(&r).unwrap();
    assert_eq!(js["regimes"].as_array().unwrap().len(), 5);
}

//! COCO keypoint completion evaluation on the shared val2017 slice.
#![allow(clippy::unwrap_used)]

use sarmap_body::{EvalOptions, Regime, evaluate};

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

/// The real slice cut down to its first `even` usable persons with even ids and `odd` with odd
/// ids (usable: >= 10 labelled points and the four torso points), as a COCO JSON string.
fn cut(json: &str, even: usize, odd: usize) -> String {
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    let usable = |a: &serde_json::Value| {
        let kp: Vec<f64> = a["keypoints"]
            .as_array()
            .map(|k| k.iter().map(|x| x.as_f64().unwrap()).collect())
            .unwrap_or_default();
        kp.len() == 51
            && kp.chunks(3).filter(|p| p[2] > 0.0).count() >= 10
            && [5, 6, 11, 12].iter().all(|&j| kp[3 * j + 2] > 0.0)
    };
    let mut anns: Vec<&serde_json::Value> = v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| usable(a))
        .collect();
    anns.sort_by_key(|a| a["id"].as_u64().unwrap());
    anns.dedup_by_key(|a| a["id"].as_u64().unwrap());
    let pick = |parity: u64, n: usize| {
        anns.iter()
            .filter(move |a| a["id"].as_u64().unwrap() % 2 == parity)
            .take(n)
            .cloned()
            .cloned()
    };
    let kept: Vec<serde_json::Value> = pick(0, even).chain(pick(1, odd)).collect();
    serde_json::json!({ "images": v["images"], "annotations": kept }).to_string()
}

#[test]
fn small_files_work_down_to_the_stated_minimum_and_fail_clearly_below_it() {
    let Some(json) = data() else { return };
    let min = sarmap_body::MIN_PERSONS_PER_HALF;
    // At the minimum the mixture shrinks to what 10 persons support (one component).
    let r = evaluate(&cut(&json, min, min), &EvalOptions::default()).unwrap();
    assert_eq!((r.fit_persons, r.eval_persons), (min, min));
    assert!(
        r.get(Regime::Head, "mixture+gaussian (K=1)").is_some(),
        "{r}"
    );
    for regime in Regime::ALL {
        let s = r.get(regime, "gaussian").unwrap();
        assert!(
            s.hidden > 0 && s.mean.is_finite() && s.mean < 2.0,
            "{regime:?}: {s:?}"
        );
    }
    // 40 fitting persons support four components.
    let r = evaluate(&cut(&json, 40, min), &EvalOptions::default()).unwrap();
    assert!(
        r.get(Regime::Head, "mixture+gaussian (K=4)").is_some(),
        "{r}"
    );
    for (even, odd, half) in [(min - 1, min, "even"), (min, min - 1, "odd")] {
        let err = evaluate(&cut(&json, even, odd), &EvalOptions::default()).unwrap_err();
        assert!(
            matches!(err, sarmap_body::BodyError::TooFewPersons { half: h, have, need, .. }
                if h == half && have == min - 1 && need == min),
            "{err}"
        );
        assert!(
            err.to_string().contains("at least 10 usable persons"),
            "{err}"
        );
    }
}

/// The prior the server deploys is exactly the plain Gaussian the evaluation fits on the even-id
/// half, so the evaluation's "gaussian prior" row is its held-out accuracy (no leak of the odd
/// half into what is served, and no silent drift between the committed file and the fit).
#[test]
fn deployed_prior_is_the_fit_of_the_fitting_half() {
    let Some(json) = data() else { return };
    let anns = sarmap_body::parse_annotations(&json).unwrap();
    let opts = EvalOptions::default();
    let fit = sarmap_body::fit_split(&anns, opts.min_labelled);
    let refit = sarmap_body::ShapeModel::fit(&fit, &opts.gaussian).unwrap();
    let deployed = sarmap_body::GaussianCompleter::coco();
    assert_eq!(deployed.models.len(), 1);
    let d = &deployed.models[0];
    assert_eq!(d.components.len(), refit.components.len());
    for (a, b) in d.components.iter().zip(&refit.components) {
        for (x, y) in a.mean.iter().zip(&b.mean).chain(a.cov.iter().zip(&b.cov)) {
            assert!((x - y).abs() <= 1e-9 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }
    assert_eq!(
        (d.obs_noise, d.temperature, d.upright),
        (refit.obs_noise, refit.temperature, refit.upright)
    );
}

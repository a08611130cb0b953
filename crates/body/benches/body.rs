//! Per-person cost of completion, classification and distance.
#![allow(missing_docs, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use sarmap_body::{
    BodySizes, GaussianCompleter, Joint, ShapeModel, Skeleton, SplitMix64, classify, distance,
    parse_annotations,
};
use sarmap_body::{EvalOptions, build_completers, fit_split};
use sarmap_body::{Posture, synthetic_view};
use std::hint::black_box;

fn training() -> Vec<Skeleton> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/coco-keypoints/person_keypoints_val2017_slice.json"
    );
    match std::fs::read_to_string(path) {
        Ok(js) => fit_split(&parse_annotations(&js).unwrap(), 10),
        Err(_) => {
            eprintln!("shared data absent: fitting the bench models on synthetic views");
            let mut rng = SplitMix64::new(1);
            (0..400)
                .filter_map(|i| {
                    synthetic_view(&mut rng, Posture::ALL[i % 3], (0.0, 40.0)).map(|v| v.skeleton)
                })
                .collect()
        }
    }
}

fn bench(c: &mut Criterion) {
    let train = training();
    let completers = build_completers(&train, &train, &EvalOptions::default()).unwrap();
    let mut rng = SplitMix64::new(5);
    let view = synthetic_view(&mut rng, Posture::Standing, (0.0, 20.0)).unwrap();
    // A person with the head and the left arm hidden (7 of 17 points missing).
    let mut partial = view.skeleton.clone();
    for j in [
        Joint::Nose,
        Joint::LeftEye,
        Joint::RightEye,
        Joint::LeftEar,
        Joint::RightEar,
        Joint::LeftElbow,
        Joint::LeftWrist,
    ] {
        partial.set_missing(j);
    }
    for comp in &completers {
        c.bench_function(&format!("complete/{}", comp.name()), |b| {
            b.iter(|| comp.complete(black_box(&partial)))
        });
    }
    // The learned completers above hit their pattern cache after the first call (a robot's
    // detections repeat a few visibility patterns); this is the cost of a pattern seen first.
    let opts = EvalOptions::default();
    for (name, models) in [
        (
            "gaussian prior",
            vec![ShapeModel::fit(&train, &opts.gaussian).unwrap()],
        ),
        (
            "mixture+gaussian",
            vec![
                ShapeModel::fit(&train, &opts.mixture).unwrap(),
                ShapeModel::fit(&train, &opts.gaussian).unwrap(),
            ],
        ),
    ] {
        let g = GaussianCompleter::ensemble(models, name).unwrap();
        c.bench_function(&format!("complete_first_pattern/{name}"), |b| {
            b.iter(|| g.complete_uncached(black_box(&partial)))
        });
    }
    let full = completers[1].complete(&partial);
    c.bench_function("classify", |b| {
        b.iter(|| classify(black_box(&full), Some(view.bbox)))
    });
    let est = classify(&full, Some(view.bbox));
    let sizes = BodySizes::default();
    c.bench_function("distance", |b| {
        b.iter(|| distance(black_box(&full), &est, 900.0, &sizes))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);

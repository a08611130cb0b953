//! Phase timings of the evaluation (fit vs completion), for keeping the debug-build test fast.
#![allow(clippy::unwrap_used)]
use sarmap_body::{EvalOptions, ShapeModel, fit_split, parse_annotations};
fn main() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/coco-keypoints/person_keypoints_val2017_slice.json"
    );
    let t = std::time::Instant::now();
    let anns = parse_annotations(&std::fs::read_to_string(path).unwrap()).unwrap();
    println!("parse {:.2}s", t.elapsed().as_secs_f64());
    let o = EvalOptions::default();
    let fit = fit_split(&anns, 10);
    let t = std::time::Instant::now();
    let _ = sarmap_body::RuleTable::parse(sarmap_body::AFFINE_RULE_SETS)
        .unwrap()
        .fit_affine(&fit, 1.0);
    println!("affine {:.2}s", t.elapsed().as_secs_f64());
    let t = std::time::Instant::now();
    let _g = ShapeModel::fit(&fit, &o.gaussian).unwrap();
    println!("gauss {:.2}s", t.elapsed().as_secs_f64());
    let t = std::time::Instant::now();
    let _m = ShapeModel::fit(&fit, &o.mixture).unwrap();
    println!("mixture {:.2}s", t.elapsed().as_secs_f64());
}

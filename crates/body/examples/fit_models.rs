//! Fits the affine rule weights and the shape priors on the fitting half (even ids) of a COCO file.
//! `cargo run --release --example fit_models -- [FILE] [rules|model|gaussian]`: `rules` prints the
//! rule table (the source of `src/rules_affine_fitted.txt`), `model` prints the mixture+gaussian
//! completer as JSON, `gaussian` the plain Gaussian shape model the server deploys (the source of
//! `src/shape_prior_coco.json`).
#![allow(clippy::unwrap_used)]
use sarmap_body::{AFFINE_RULE_SETS, RuleTable};
use sarmap_body::{EvalOptions, GaussianCompleter, ShapeModel, fit_split, parse_annotations};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let default = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/coco-keypoints/person_keypoints_val2017_slice.json"
    );
    let path = args.get(1).map_or(default, |s| s.as_str());
    let anns = parse_annotations(&std::fs::read_to_string(path).unwrap()).unwrap();
    let opts = EvalOptions::default();
    let fit = fit_split(&anns, opts.min_labelled);
    match args.get(2).map(|s| s.as_str()).unwrap_or("rules") {
        "gaussian" => {
            let m = ShapeModel::fit(&fit, &opts.gaussian).unwrap();
            println!("{}", serde_json::to_string_pretty(&m).unwrap());
        }
        "model" => {
            let c = GaussianCompleter::ensemble(
                vec![
                    ShapeModel::fit(&fit, &opts.mixture).unwrap(),
                    ShapeModel::fit(&fit, &opts.gaussian).unwrap(),
                ],
                "mixture+gaussian",
            )
            .unwrap();
            println!("{}", serde_json::to_string(&c).unwrap());
        }
        _ => {
            let t = RuleTable::parse(AFFINE_RULE_SETS)
                .unwrap()
                .fit_affine(&fit, opts.affine_ridge);
            println!(
                "# Affine rules fitted by `cargo run --example fit_models` on the even-id half of"
            );
            println!(
                "# person_keypoints_val2017_slice.json ({} persons): target <- weighted set  [confidence factor]",
                fit.len()
            );
            print!("{}", t.to_text());
        }
    }
}

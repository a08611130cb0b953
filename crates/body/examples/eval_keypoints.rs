//! Runs the COCO keypoint completion evaluation: `cargo run --example eval_keypoints -- FILE [--json]`.
#![allow(clippy::unwrap_used)]
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .iter()
        .skip(1)
        .find(|a| !a.starts_with("--"))
        .cloned()
        .unwrap_or_else(|| {
            concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../../shared/data/coco-keypoints/person_keypoints_val2017_slice.json"
            )
            .to_string()
        });
    let json = std::fs::read_to_string(&path).unwrap();
    let t = std::time::Instant::now();
    let report = sarmap_body::evaluate(&json, &sarmap_body::EvalOptions::default()).unwrap();
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&report).unwrap());
    } else {
        println!("{report}");
    }
    eprintln!("took {:.2} s", t.elapsed().as_secs_f64());
}

//! Confusion matrices of the pose classifier on synthetic views: `cargo run --example synthetic_pose -- [N] [SEED]`.
#![allow(clippy::unwrap_used)]
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n = args.get(1).map_or(1000, |s| s.parse().unwrap());
    let seed = args.get(2).map_or(7, |s| s.parse().unwrap());
    for range in [(0.0, 35.0), (35.0, 60.0)] {
        println!("{}", sarmap_body::evaluate_synthetic(n, seed, range));
    }
}

//! The rendered-scene altitude evaluation (`sarmap eval altitude`'s first table) with a frame
//! count and optional estimator overrides, for tuning: `cargo run --release -p
//! sarmap-navigation --example eval_scenes -- [FRAMES] [key=value ...]` with keys
//! `max_sigma_rel`, `max_scatter_ratio`, `shape_sigma_rel`, `box_sigma_rel`.

use sarmap_navigation::{SceneEvalOptions, evaluate_scenes};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut opts = SceneEvalOptions::default();
    for a in std::env::args().skip(1) {
        if let Some((k, v)) = a.split_once('=') {
            let v: f64 = v.parse()?;
            if k == "seed" {
                opts.seed = v as u64;
                continue;
            }
            let e = &mut opts.estimator;
            match k {
                "max_sigma_rel" => e.max_sigma_rel = v,
                "max_scatter_ratio" => e.max_scatter_ratio = v,
                "shape_sigma_rel" => e.shape_sigma_rel = v,
                "box_sigma_rel" => e.box_sigma_rel = v,
                _ => return Err(format!("unknown key {k}").into()),
            }
        } else {
            opts.frames_per_condition = a.parse()?;
        }
    }
    let t = std::time::Instant::now();
    let r = evaluate_scenes(&opts)?;
    println!("{r}");
    println!("({:.1} s)", t.elapsed().as_secs_f64());
    Ok(())
}

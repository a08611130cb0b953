//! Every detection sarmap localized on each clip of a `cyberzoo-foreign` folder, per robot, with
//! its covariance, as JSON: the input of `examples/python/stonesoup_reference.py`, which runs
//! a Stone Soup filter on exactly these localizations (a per-robot reference the folder lacks).
//! `cargo run --release -p sarmap-eval --example foreign_localized -- DATA OUT.json`
#![allow(clippy::unwrap_used)]

use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: DATA OUT.json";
    let data = args.next().ok_or(usage)?;
    let out = args.next().ok_or(usage)?;
    let data = Path::new(&data);
    // The detector noise the evaluation uses (measured on the calibration clip), so these are
    // the covariances the tracker saw.
    let noise = sarmap_eval::find_calibration(data)
        .map(|p| sarmap_eval::load_clip(&p))
        .transpose()?
        .map(|c| sarmap_eval::estimate_noise(&c))
        .unwrap_or_default();
    let opts = sarmap_eval::ImportOptions::default();
    let mut clips = Vec::new();
    for (scenario, seed, dir) in sarmap_eval::list_clips(data, None)? {
        let clip = sarmap_eval::load_clip(&dir)?;
        for robot in clip.robots.iter().map(|r| r.calib.robot.clone()) {
            let msgs = sarmap_eval::messages(&clip, std::slice::from_ref(&robot), &opts)?;
            let mut cfg = sarmap_eval::fusion_config(&clip, "reference");
            for r in &mut cfg.robots {
                r.noise = noise.get(&r.id).copied();
            }
            let mut f = sarmap_fusion::Fusion::new(cfg)?;
            let mut rows = Vec::new();
            for (t, m) in &msgs {
                let _ = f.ingest(m, *t);
                for l in f.drain_localizations() {
                    let c = l.covariance_xy;
                    rows.push([
                        (l.stamp_ns - opts.epoch_ns) as f64 * 1e-9,
                        l.position[0],
                        l.position[1],
                        c[0],
                        c[1],
                        c[3],
                    ]);
                }
                f.advance(*t);
            }
            clips.push(serde_json::json!({
                "scenario": scenario,
                "seed": seed,
                "robot": robot,
                "radius_m": clip.radius_m,
                "gt": dir.join("gt.csv"),
                // t (s, clip clock), x, y (m), covariance xx, xy, yy (m²).
                "localized": rows,
            }));
        }
    }
    std::fs::write(&out, serde_json::to_string(&clips)?)?;
    println!("{} clip-robot streams written to {out}", clips.len());
    Ok(())
}

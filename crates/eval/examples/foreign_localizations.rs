//! Per-detection localization error of one robot of a `cyberzoo-foreign` clip against the
//! truth, by method: bias along the camera's bearing (range) and across it. A diagnostic for
//! localization defects, separate from the tracker.
//! `cargo run -p sarmap-eval --example foreign_localizations -- CLIP_DIR ROBOT [CALIBRATION_DIR]`
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().ok_or("usage: CLIP_DIR ROBOT")?;
    let robot = args.next().ok_or("usage: CLIP_DIR ROBOT")?;
    let clip = sarmap_eval::load_clip(std::path::Path::new(&dir))?;
    let opts = sarmap_eval::ImportOptions::default();
    let msgs = sarmap_eval::messages(&clip, std::slice::from_ref(&robot), &opts)?;
    let mut cfg = sarmap_eval::fusion_config(&clip, "diag");
    if let Some(cal) = args.next() {
        let cal = sarmap_eval::load_clip(std::path::Path::new(&cal))?;
        let noise = sarmap_eval::estimate_noise(&cal);
        println!("noise from the calibration clip: {noise:?}");
        for r in &mut cfg.robots {
            r.noise = noise.get(&r.id).copied();
        }
    }
    let cam = clip.robot(&robot).unwrap().calib.position;
    let mut f = sarmap_fusion::Fusion::new(cfg)?;
    let truth_at = |t: f64| {
        let i = clip
            .truth
            .partition_point(|p| p[0] < t)
            .min(clip.truth.len() - 1);
        [clip.truth[i][1], clip.truth[i][2]]
    };
    // method -> (n, sum along, sum along², sum across²)
    let mut by: BTreeMap<String, (usize, f64, f64, f64, f64)> = BTreeMap::new();
    for (t, m) in &msgs {
        let _ = f.ingest(m, *t);
        for l in f.drain_localizations() {
            let ts = (l.stamp_ns - opts.epoch_ns) as f64 * 1e-9;
            let g = truth_at(ts);
            let (bx, by_) = (g[0] - cam[0], g[1] - cam[1]);
            let n = bx.hypot(by_);
            let (ux, uy) = (bx / n, by_ / n);
            let (ex, ey) = (l.position[0] - g[0], l.position[1] - g[1]);
            let along = ex * ux + ey * uy;
            let across = -ex * uy + ey * ux;
            let e = by.entry(l.method.as_str().to_string()).or_default();
            e.0 += 1;
            e.1 += along;
            e.2 += along * along;
            e.3 += across * across;
            let c = nalgebra::Matrix2::from_row_slice(&l.covariance_xy);
            let v = nalgebra::Vector2::new(ex, ey);
            e.4 += c
                .try_inverse()
                .map_or(f64::NAN, |ci| (v.transpose() * ci * v)[0]);
        }
        f.advance(*t);
    }
    for (m, (n, s, s2, c2, nees)) in by {
        let nf = n as f64;
        println!(
            "{m:20} n {n:5}  along mean {:+.3} m  along rms {:.3} m  across rms {:.3} m  NEES {:.1} (2 if the covariance is honest)",
            s / nf,
            (s2 / nf).sqrt(),
            (c2 / nf).sqrt(),
            nees / nf
        );
    }
    Ok(())
}

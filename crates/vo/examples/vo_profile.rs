//! Per-stage cost of the stereo and monocular odometry on a rendered EuRoC-sized sequence
//! (752 × 480, 20 Hz): ORB extraction, stereo matching, and the whole `track_*` call, as median
//! milliseconds per frame and the share of the 50 ms frame period. Frames are rendered before
//! the clock starts. `cargo run --release -p sarmap-vo --example vo_profile -- [frames]`.
//! For the figure against the aim use `sarmap eval vo` (CPU time from the scheduler); this
//! one is for finding where the time goes (wall clock, one thread).

use sarmap_vo::{SequenceKind, Vo, VoConfig, extract, match_stereo};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(80);
    for (kind, stereo) in [
        (SequenceKind::DroneTakeoff, true),
        (SequenceKind::DroneTakeoff, false),
        (SequenceKind::GroundRobot, true),
    ] {
        let seq = sarmap_vo::sequence(kind, stereo, 752, frames, 20.0)?;
        let imgs: Vec<_> = (0..frames)
            .map(|i| seq.render(i))
            .collect::<Result<_, _>>()?;
        let cfg = VoConfig::default();
        // Medians per frame: this shared machine's wall clock has outliers.
        let mut ext = Vec::new();
        for (l, r) in &imgs {
            let t0 = Instant::now();
            std::hint::black_box(extract(l, &cfg.orb)?);
            if let Some(r) = r {
                std::hint::black_box(extract(r, &cfg.orb)?);
            }
            ext.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let ext = median(ext);
        let mut stereo_ms = 0.0;
        if stereo {
            let mut pairs = Vec::new();
            for (l, r) in &imgs {
                if let Some(r) = r {
                    pairs.push((extract(l, &cfg.orb)?, extract(r, &cfg.orb)?));
                }
            }
            let mut t = Vec::new();
            for (fl, fr) in &pairs {
                let t0 = Instant::now();
                std::hint::black_box(match_stereo(fl, fr, &seq.rig, &cfg.stereo));
                t.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            stereo_ms = median(t);
        }
        let init = seq.poses[0].1;
        let mut vo = if stereo {
            Vo::stereo(seq.rig, cfg, init)?
        } else {
            Vo::mono_planar(seq.rig, cfg, init, 0.0)?
        };
        let mut track = Vec::new();
        for (i, ((l, r), (t, _))) in imgs.iter().zip(&seq.poses).enumerate() {
            let t0 = Instant::now();
            match r {
                Some(r) => vo.track_stereo(l, r, *t)?,
                None => vo.track_mono(l, seq.height_reading(i), *t)?,
            };
            track.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let total = median(track);
        println!(
            "{:<22} per frame: ORB {ext:6.2} ms, stereo matching {stereo_ms:5.2} ms, whole track {total:6.2} ms ({:.0} % of 50 ms)",
            seq.name,
            total / 50.0 * 100.0
        );
    }
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

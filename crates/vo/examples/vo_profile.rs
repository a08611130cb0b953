//! Per-stage cost of the stereo and monocular odometry on a rendered EuRoC-sized sequence
//! (752 × 480, 20 Hz): ORB extraction, stereo matching, and the whole `track_*` call, as median
//! milliseconds per frame and the share of the 50 ms frame period, with the trajectory's
//! accuracy at that budget. Frames are rendered before the clock starts.
//! `cargo run --release -p sarmap-vo --example vo_profile -- [frames] [features] [levels]`
//! (defaults 80, and ORB-SLAM2's EuRoC budget: 1000 features over 8 levels). For the figure
//! against the aim use `sarmap eval vo` (CPU time from the scheduler); this one is for finding
//! where the time goes and what a smaller budget costs in accuracy (wall clock, one thread).

use sarmap_vo::{
    SequenceKind, TrackingState, Vo, VoConfig, evaluate_trajectory, extract, match_stereo,
};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(80);
    let arg = |i: usize| {
        std::env::args()
            .nth(i)
            .map(|a| a.parse::<usize>())
            .transpose()
    };
    let mut cfg = VoConfig::default();
    if let Some(n) = arg(2)? {
        cfg.orb.n_features = n;
    }
    if let Some(l) = arg(3)? {
        cfg.orb.n_levels = l;
    }
    println!(
        "budget: {} features over {} levels, {frames} frames",
        cfg.orb.n_features, cfg.orb.n_levels
    );
    for (kind, stereo) in [
        (SequenceKind::DroneTakeoff, true),
        (SequenceKind::DroneTakeoff, false),
        (SequenceKind::GroundRobot, true),
    ] {
        let seq = sarmap_vo::sequence(kind, stereo, 752, frames, 20.0)?;
        let imgs: Vec<_> = (0..frames)
            .map(|i| seq.render(i))
            .collect::<Result<_, _>>()?;
        // As `sarmap eval vo`: the monocular run searches ORB-SLAM2's wider window.
        let cfg = if stereo { cfg } else { cfg.monocular() };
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
        let (mut est, mut lost) = (Vec::new(), Vec::new());
        let cpu0 = thread_cpu_s();
        for (i, ((l, r), (t, _))) in imgs.iter().zip(&seq.poses).enumerate() {
            let t0 = Instant::now();
            let e = match r {
                Some(r) => vo.track_stereo(l, r, *t)?,
                None => vo.track_mono(l, seq.height_reading(i), *t)?,
            };
            track.push(t0.elapsed().as_secs_f64() * 1e3);
            lost.push(e.state == TrackingState::Lost);
            est.push(e.pose);
        }
        let total = median(track);
        // On-CPU time of this thread: what a busy machine's wall clock does not show.
        let cpu_ms = (thread_cpu_s() - cpu0) * 1e3 / imgs.len() as f64;
        let gt: Vec<_> = seq.poses.iter().map(|p| p.1).collect();
        let rep = evaluate_trajectory(&gt, &est, &lost)?;
        let worst = |a: [f64; 3]| a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        println!(
            "{:<22} per frame: ORB {ext:6.2} ms, stereo matching {stereo_ms:5.2} ms, whole track {total:6.2} ms, CPU {cpu_ms:6.2} ms ({:.0} % of 50 ms); lost {}, ATE raw {:.3} m, worst axis |mean| {:.3} m, sd {:.3} m",
            seq.name,
            cpu_ms / 50.0 * 100.0,
            rep.lost,
            rep.ate_raw_m,
            worst(rep.raw.mean),
            worst(rep.raw.sd)
        );
    }
    Ok(())
}

/// This thread's on-CPU seconds (/proc/thread-self/schedstat; 0 where unavailable).
fn thread_cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(0.0, |ns| ns * 1e-9)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

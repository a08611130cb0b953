//! `sarmap eval vo`: the visual odometry on sequences it renders with exact ground truth
//! (sarmap-vo's scenes), per sequence ATE, per-axis mean and σ, RPE per metre, frames lost,
//! CPU of one core and peak RSS. Measuring the process (CPU, memory) is I/O, so it lives here,
//! not in the pure crate.

use std::path::Path;

use anyhow::Context;
use sarmap_vo::{SequenceKind, TrackingState, Vo, VoConfig, evaluate_trajectory, sequence, to_tum};
use serde::Serialize;

use super::Args;

/// Camera rate of the sequences (EuRoC's).
const RATE_HZ: f64 = 20.0;
/// Frames per sequence by default: 20 s.
const DEFAULT_FRAMES: usize = 400;
/// The thesis's bar on every axis: |mean| and σ of the raw position error (m).
const MEAN_BAR_M: f64 = 0.125;
const SD_BAR_M: f64 = 0.25;

#[derive(Serialize)]
struct Row {
    sequence: String,
    #[serde(flatten)]
    report: sarmap_vo::TrajectoryReport,
    cpu_percent_of_core: Option<f64>,
    peak_rss_mib: Option<f64>,
    meets_bar: bool,
}

/// CPU time of this thread (s): /proc/thread-self/schedstat (ns resolution), else the tick
/// counters of /proc/thread-self/stat.
fn thread_cpu_s() -> Option<f64> {
    if let Ok(s) = std::fs::read_to_string("/proc/thread-self/schedstat")
        && let Some(ns) = s
            .split_whitespace()
            .next()
            .and_then(|v| v.parse::<f64>().ok())
    {
        return Some(ns * 1e-9);
    }
    let s = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Peak resident set (MiB) since the last reset: VmHWM of /proc/self/status.
fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resets VmHWM to the current RSS, so each sequence reports its own peak (Linux ≥ 4.0).
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Runs `sarmap eval vo`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let frames = args.trials.unwrap_or(DEFAULT_FRAMES);
    anyhow::ensure!(
        frames >= 3,
        "--trials (frames per sequence) must be at least 3 for `vo`"
    );
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating --out folder {}", dir.display()))?;
    }
    let specs = [
        (SequenceKind::DroneTakeoff, true),
        (SequenceKind::DroneTakeoff, false),
        (SequenceKind::GroundRobot, true),
    ];
    let mut cfg = VoConfig::default();
    cfg.orb.n_features = args.features.unwrap_or(cfg.orb.n_features);
    cfg.orb.n_levels = args.levels.unwrap_or(cfg.orb.n_levels);
    cfg.validate().context("--features / --levels")?;
    let mut rows = Vec::new();
    for (kind, stereo) in specs {
        let seq = sequence(kind, stereo, 752, frames, RATE_HZ).context("building the sequence")?;
        rows.push(
            run_one(&seq, cfg, args.out.as_deref())
                .with_context(|| format!("sequence {}", seq.name))?,
        );
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!(
        "visual odometry on rendered sequences ({frames} frames at {RATE_HZ} Hz, 752x480; {} ORB features over {} levels; errors in m, raw = no alignment, the VO starts at the true pose)",
        cfg.orb.n_features, cfg.orb.n_levels
    );
    println!(
        "  {:<22} {:>6} {:>5} {:>7} {:>8} {:>8} {:>26} {:>23} {:>8} {:>7} {:>8} {:>4}",
        "sequence",
        "frames",
        "lost",
        "path",
        "ATE raw",
        "ATE al.",
        "mean x/y/z",
        "sd x/y/z",
        "RPE %/m",
        "CPU %",
        "RSS MiB",
        "bar"
    );
    for r in &rows {
        let t = &r.report;
        let v3 = |a: [f64; 3]| format!("{:+.3} {:+.3} {:+.3}", a[0], a[1], a[2]);
        let s3 = |a: [f64; 3]| format!("{:.3} {:.3} {:.3}", a[0], a[1], a[2]);
        let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |v| format!("{v:.p$}"));
        println!(
            "  {:<22} {:>6} {:>5} {:>7.2} {:>8.3} {:>8.3} {:>26} {:>23} {:>8} {:>7} {:>8} {:>4}",
            r.sequence,
            t.frames,
            t.lost,
            t.path_m,
            t.ate_raw_m,
            t.ate_aligned_m,
            v3(t.raw.mean),
            s3(t.raw.sd),
            // No metre of path, no drift per metre (a short --trials run).
            opt(t.rpe_per_m.is_finite().then_some(100.0 * t.rpe_per_m), 2),
            opt(r.cpu_percent_of_core, 0),
            opt(r.peak_rss_mib, 1),
            if r.meets_bar { "yes" } else { "no" }
        );
    }
    println!(
        "  bar: every axis |mean| < {MEAN_BAR_M} m and sd < {SD_BAR_M} m (raw); CPU % of one core at {RATE_HZ} Hz, tracking only (rendering excluded); RPE - where the path is under 1 m"
    );
    if let Some(dir) = &args.out {
        println!(
            "  TUM trajectories in {} (evo_ape tum <name>.gt.tum <name>.est.tum -a)",
            dir.display()
        );
    }
    Ok(())
}

fn run_one(seq: &sarmap_vo::Sequence, cfg: VoConfig, out: Option<&Path>) -> anyhow::Result<Row> {
    let stereo = seq.rig.baseline > 0.0;
    let init = seq.poses[0].1;
    let mut vo = if stereo {
        Vo::stereo(seq.rig, cfg, init)?
    } else {
        Vo::mono_planar(seq.rig, cfg.monocular(), init, 0.0)?
    };
    let rss_reset = reset_peak_rss();
    let (mut est, mut lost) = (Vec::new(), Vec::new());
    let mut cpu = Some(0.0);
    for (i, (t, _)) in seq.poses.iter().enumerate() {
        let (left, right) = seq.render(i)?;
        let c0 = thread_cpu_s();
        let e = match &right {
            Some(r) => vo.track_stereo(&left, r, *t)?,
            None => vo.track_mono(&left, seq.height_reading(i), *t)?,
        };
        cpu = match (cpu, c0, thread_cpu_s()) {
            (Some(acc), Some(a), Some(b)) => Some(acc + (b - a)),
            _ => None,
        };
        lost.push(e.state == TrackingState::Lost);
        est.push((*t, e.pose));
    }
    let gt: Vec<_> = seq.poses.iter().map(|p| p.1).collect();
    let poses: Vec<_> = est.iter().map(|p| p.1).collect();
    let report = evaluate_trajectory(&gt, &poses, &lost)?;
    if let Some(dir) = out {
        for (suffix, traj) in [("est", &est), ("gt", &seq.poses)] {
            let path = dir.join(format!("{}.{suffix}.tum", seq.name));
            std::fs::write(&path, to_tum(traj))
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    let duration = seq.poses.len() as f64 / RATE_HZ;
    let meets_bar =
        (0..3).all(|k| report.raw.mean[k].abs() < MEAN_BAR_M && report.raw.sd[k] < SD_BAR_M);
    Ok(Row {
        sequence: seq.name.clone(),
        report,
        cpu_percent_of_core: cpu.map(|c| 100.0 * c / duration),
        peak_rss_mib: if rss_reset { peak_rss_mib() } else { None },
        meets_bar,
    })
}

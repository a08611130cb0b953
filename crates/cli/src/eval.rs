//! `sarmap eval`: accuracy of the real pipeline on simulated scenarios (or a recording), ground
//! robot alone, drone alone and both fused, mean ± sd over seeds.

use std::path::PathBuf;

use anyhow::Context;
use sarmap_eval::{MeanSd, ScenarioReport, evaluate_scenario};

#[path = "eval_other.rs"]
mod eval_other;

#[path = "eval_vo.rs"]
mod eval_vo;

#[path = "eval_foreign.rs"]
pub mod eval_foreign;

/// Arguments of `sarmap eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Built-in scenario, TOML file, `cyberzoo` (all five CyberZoo scenarios), a `.mcap`
    /// recording, `cyberzoo-foreign` (with `--data`), or `keypoints`, `terrain`, `altitude`, `vo`.
    pub scenario: String,
    /// Seeds 0..N (default 5); for `cyberzoo-foreign` the seed folders to use, `100,101` or
    /// `100-102` (default: all).
    #[arg(long)]
    pub seeds: Option<String>,
    /// `cyberzoo-foreign`: the data folder (or one scenario or clip folder in it).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// `cyberzoo-foreign`: robot sets, `ground`, `air`, `both` (comma-separated) or `all`.
    #[arg(long, default_value = "all")]
    pub robots: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the localized measurement streams (for tests/eval/stonesoup_compare.py).
    #[arg(long)]
    pub dump_measurements: Option<PathBuf>,
    /// COCO keypoints file (`keypoints`; default: the shared slice,
    /// ../shared/data/coco-keypoints/person_keypoints_val2017_slice.json).
    #[arg(long)]
    pub annotations: Option<PathBuf>,
    /// Trials per cell and condition (`terrain`, default 1000), frames per height
    /// (`altitude`, default 200) or frames per sequence (`vo`, default 400): smaller is faster
    /// and noisier.
    #[arg(long)]
    pub trials: Option<usize>,
    /// `vo`: folder for the TUM trajectories (estimate and ground truth per sequence).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// `vo`: ORB features per frame (default 1000, ORB-SLAM2's EuRoC budget).
    #[arg(long)]
    pub features: Option<usize>,
    /// `vo`: ORB pyramid levels (default 8).
    #[arg(long)]
    pub levels: Option<usize>,
    /// Override the scenario duration, seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// A `.mcap` that is a ROS 2 bag: the `sarmap ros2-bridge` config mapping its topics.
    #[arg(long)]
    pub ros2_config: Option<PathBuf>,
}

fn fmt(m: Option<&MeanSd>, pct: bool) -> String {
    match m {
        None => "-".into(),
        Some(m) if pct => format!("{:.1} ± {:.1} %", 100.0 * m.mean, 100.0 * m.sd),
        Some(m) => format!("{:.3} ± {:.3}", m.mean, m.sd),
    }
}

fn print_report(r: &ScenarioReport) {
    println!("{} ({} seeds)", r.scenario, r.seeds.len());
    let several = r
        .summary
        .iter()
        .any(|v| v.metrics.contains_key("false_victims"));
    println!(
        "  {:<7} {:>18} {:>18} {:>18} {:>18} {:>18} {:>16} {:>10}{}",
        "robots",
        "RMSE/r",
        "extreme dev (m)",
        "area ratio",
        "mean error (m)",
        "raw RMSE (m)",
        "GOSPA (m)",
        "id sw",
        if several {
            format!(" {:>18} {:>8} {:>8}", "matched err (m)", "false", "missed")
        } else {
            String::new()
        }
    );
    let count = |m: Option<&MeanSd>| m.map_or("-".into(), |m| format!("{:.1}", m.mean));
    for v in &r.summary {
        let g = |k: &str| v.metrics.get(k);
        println!(
            "  {:<7} {:>18} {:>18} {:>18} {:>18} {:>18} {:>16} {:>10}{}",
            v.variant,
            fmt(g("rmse_over_r"), true),
            fmt(g("extreme_m"), false),
            fmt(g("area_covered"), true),
            fmt(g("mean_m"), false),
            fmt(g("raw_rmse_m"), false),
            fmt(g("gospa_m"), false),
            count(g("id_switches")),
            if several {
                format!(
                    " {:>18} {:>8} {:>8}",
                    fmt(g("matched_mean_m"), false),
                    count(g("false_victims")),
                    count(g("missed_people"))
                )
            } else {
                String::new()
            }
        );
    }
}

/// Runs `sarmap eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let name = args.scenario.as_str();
    if matches!(name, "keypoints" | "terrain" | "altitude" | "vo") {
        return eval_other::run(&args);
    }
    anyhow::ensure!(
        args.annotations.is_none()
            && args.trials.is_none()
            && args.out.is_none()
            && args.features.is_none()
            && args.levels.is_none(),
        "--annotations, --trials, --out, --features and --levels apply to `sarmap eval keypoints|terrain|altitude|vo` only"
    );
    anyhow::ensure!(
        args.ros2_config.is_none() || name.ends_with(".mcap"),
        "--ros2-config applies to a `.mcap` ROS 2 bag"
    );
    if name.ends_with(".mcap") {
        return eval_recording(&args);
    }
    if name == "cyberzoo-foreign" {
        let data = args
            .data
            .as_deref()
            .context("cyberzoo-foreign needs --data DIR (e.g. ../shared/data/cyberzoo-foreign)")?;
        return eval_foreign::run(
            data,
            args.seeds.as_deref(),
            &args.robots,
            args.json,
            args.duration,
        );
    }
    let seeds: u64 = match &args.seeds {
        None => 5,
        Some(s) => s
            .parse()
            .with_context(|| format!("--seeds {s:?}: a number of seeds (0..N) expected"))?,
    };
    anyhow::ensure!(seeds > 0, "--seeds must be at least 1");
    let names: Vec<String> = if name == "cyberzoo" {
        sarmap_sim::CYBERZOO.iter().map(|s| s.to_string()).collect()
    } else {
        vec![name.to_string()]
    };
    let mut dumps = Vec::new();
    let mut reports = Vec::new();
    for n in &names {
        let mut s = crate::sim::load_scenario(n)?;
        if let Some(d) = args.duration {
            s.duration_s = d;
            s.markers.retain(|m| m.drop_s < d);
        }
        let want_dump = args.dump_measurements.is_some();
        let r = evaluate_scenario(&s, seeds, want_dump.then_some(&mut dumps))
            .with_context(|| format!("evaluating {n}"))?;
        if !args.json {
            print_report(&r);
        }
        reports.push(r);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    }
    if let Some(p) = &args.dump_measurements {
        std::fs::write(p, serde_json::to_vec(&dumps)?)
            .with_context(|| format!("writing {}", p.display()))?;
        eprintln!(
            "wrote {} measurement streams to {}",
            dumps.len(),
            p.display()
        );
    }
    Ok(())
}

fn eval_recording(args: &Args) -> anyhow::Result<()> {
    let path = std::path::Path::new(&args.scenario);
    let recs = match &args.ros2_config {
        Some(c) => {
            let cfg = crate::ros2_bridge::load_config(c)?;
            let (recs, tally) = crate::ros2_bridge::bag_records(path, &cfg)?;
            eprintln!("ros2 bag {}: {}", args.scenario, tally.join("; "));
            recs
        }
        None => sarmap_record::read(path).map_err(|e| match e {
            sarmap_record::RecordError::UnknownEncoding { ref encoding, .. } if encoding == "cdr" => {
                anyhow::anyhow!("{e}: a ROS 2 bag? give --ros2-config (a sarmap ros2-bridge config mapping its topics)")
            }
            e => e.into(),
        })?,
    };
    let mission = recs
        .iter()
        .find_map(|r| {
            sarmap_protocol::KeyExpr::parse(&r.key)
                .ok()
                .map(|k| k.mission)
        })
        .unwrap_or_else(|| "default".into());
    let cfg = sarmap_fusion_config(&mission);
    let out = sarmap_eval::ingest_recording(&recs, cfg)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out.victims)?);
    } else {
        println!(
            "{}: {} records, {} accepted, {} rejected, {} localized detections, {} victims (no ground truth in a recording)",
            args.scenario,
            recs.len(),
            out.accepted,
            out.rejected,
            out.localizations.len(),
            out.victims.len()
        );
        for v in &out.victims {
            println!(
                "  victim {:>3} {:<12} at ({:7.2}, {:7.2}) seen by {:?}, {} observations",
                v.id, v.class, v.position_enu[0], v.position_enu[1], v.seen_by, v.observations
            );
        }
    }
    Ok(())
}

fn sarmap_fusion_config(mission: &str) -> sarmap_eval::FusionConfigAlias {
    let mut c = sarmap_eval::FusionConfigAlias {
        mission: mission.to_string(),
        ..Default::default()
    };
    c.accept_unknown_robots = true;
    c
}

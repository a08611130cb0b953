//! `sarmap eval cyberzoo-foreign --data DIR`: the foreign-streams clips through the fusion
//! library in-process, scored with the folder's metrics.py definitions, beside the README's
//! reference figures.

use std::path::Path;

use anyhow::Context;
use sarmap_eval::*;

/// Robot sets from `--robots` (`ground`, `air`, `both`, comma-separated, or `all`).
pub fn robot_sets(arg: &str) -> anyhow::Result<Vec<String>> {
    let names: Vec<String> = ROBOT_SETS.iter().map(|(n, _)| n.to_string()).collect();
    if arg == "all" {
        return Ok(names);
    }
    arg.split(',')
        .map(|s| {
            let s = s.trim();
            anyhow::ensure!(
                names.iter().any(|n| n == s),
                "--robots {s:?}: expected ground, air, both or all"
            );
            Ok(s.to_string())
        })
        .collect()
}

/// Seed list from `--seeds` for folders named `seed<k>`: `100,101` or `100-102`.
pub fn seed_list(arg: &str) -> anyhow::Result<Vec<u64>> {
    let mut out = Vec::new();
    for part in arg.split(',') {
        let part = part.trim();
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u64, u64) = (a.trim().parse()?, b.trim().parse()?);
                anyhow::ensure!(a <= b, "--seeds {part}: empty range");
                out.extend(a..=b);
            }
            None => out.push(
                part.parse()
                    .with_context(|| format!("--seeds {part:?} is not a seed number"))?,
            ),
        }
    }
    Ok(out)
}

/// The README with the reference table: in the data folder or up to two folders above it (a
/// scenario or clip folder may be given).
fn reference(data: &Path) -> Vec<ReferenceRow> {
    data.ancestors()
        .take(3)
        .map(|p| p.join("README.md"))
        .find_map(|p| std::fs::read_to_string(p).ok())
        .map(|t| parse_reference_table(&t))
        .unwrap_or_default()
}

fn ms(m: Option<&MeanSd>, digits: usize) -> String {
    m.map_or("-".into(), |m| {
        format!("{:.*} ± {:.*}", digits, m.mean, digits, m.sd)
    })
}

fn pm(v: (f64, f64), digits: usize) -> String {
    format!("{:.*} ± {:.*}", digits, v.0, digits, v.1)
}

fn reasons(m: &std::collections::BTreeMap<String, u64>) -> String {
    m.iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn tally_line(robot: &str, t: &RobotTally) -> String {
    format!(
        "{robot}: {} detections in {} frames, {} localized, {} dropped ({} skipped, {} in {} rejected frames)",
        t.detections,
        t.frames,
        t.localized,
        t.skipped + t.rejected_detections,
        t.skipped,
        t.rejected_detections,
        t.rejected_frames
    )
}

/// Prints the summary table, the reference rows and the detection accounting.
pub fn print_table(summary: &[ForeignSummary], refs: &[ReferenceRow], seeds_note: &str) {
    println!(
        "cyberzoo-foreign ({seeds_note}; metrics.py: t >= {} s, held display estimate at the truth's 100 Hz, every victim an estimate of the ball)",
        T0_S
    );
    println!(
        "  {:<16} {:<13} {:>14} {:>14} {:>16} {:>14} {:>11} {:>14}",
        "scenario",
        "robots",
        "RMSE/r %",
        "max err m",
        "mean err m",
        "area %",
        "victims",
        "coverage %"
    );
    let mut last = String::new();
    let flush_refs = |scen: &str| {
        for r in refs.iter().filter(|r| r.scenario == scen) {
            println!(
                "  {:<16} {:<13} {:>14} {:>14} {:>16} {:>14}",
                "",
                format!("ref {}", r.tracker),
                pm(r.rmse_r_pct, 1),
                pm(r.max_err_m, 2),
                pm(r.mean_err_m, 3),
                pm(r.area_pct, 1)
            );
        }
    };
    for s in summary {
        if s.scenario != last {
            if !last.is_empty() {
                flush_refs(&last);
            }
            last = s.scenario.clone();
        }
        println!(
            "  {:<16} {:<13} {:>14} {:>14} {:>16} {:>14} {:>11} {:>14}",
            s.scenario,
            s.robots,
            ms(s.rmse_r_pct.as_ref(), 1),
            ms(s.max_err_m.as_ref(), 2),
            ms(s.mean_err_m.as_ref(), 3),
            ms(s.area_pct.as_ref(), 1),
            ms(s.victims.as_ref(), 1),
            ms(s.coverage_pct.as_ref(), 1),
        );
    }
    if !last.is_empty() {
        flush_refs(&last);
    }
    println!("detections (summed over seeds) and the pipeline's reasons for dropping them:");
    for s in summary {
        for (r, t) in &s.tally {
            println!("  {} {}: {}", s.scenario, s.robots, tally_line(r, t));
        }
        if !s.skipped.is_empty() {
            println!("      skipped: {}", reasons(&s.skipped));
        }
        if !s.failures.is_empty() {
            println!("      localization failures: {}", reasons(&s.failures));
        }
        for (r, m) in &s.rejected {
            println!("      rejected from {r}: {}", reasons(m));
        }
    }
}

/// Runs `sarmap eval cyberzoo-foreign`.
pub fn run(
    data: &Path,
    seeds: Option<&str>,
    robots: &str,
    json: bool,
    duration: Option<f64>,
) -> anyhow::Result<()> {
    let seeds = seeds.map(seed_list).transpose()?;
    let sets = robot_sets(robots)?;
    if let Some(d) = duration {
        anyhow::ensure!(
            d.is_finite() && d > T0_S,
            "--duration {d} must exceed the {} s that are not scored",
            T0_S
        );
    }
    let clips = list_clips(data, seeds.as_deref())?;
    // Each robot's detector noise, measured on the folder's calibration clip as a live server's
    // `[[robots]] noise` would be set; the fleet default without one.
    let noise = match find_calibration(data) {
        Some(dir) => {
            let n = estimate_noise(&load_clip(&dir)?);
            eprintln!(
                "detector noise from {} (server config form):",
                dir.display()
            );
            for (id, v) in &n {
                eprintln!(
                    "  [[robots]] id = {id:?} ... noise = {{ pixel_sigma = {:.2}, box_sigma_rel = {:.4} }}",
                    v.pixel_sigma, v.box_sigma_rel
                );
            }
            n
        }
        None => {
            eprintln!(
                "no calibration clip beside {}: fleet default noise",
                data.display()
            );
            Default::default()
        }
    };
    let mut scores: Vec<ClipScore> = Vec::new();
    for (_, _, dir) in &clips {
        let clip = load_clip(dir)?;
        for set in &sets {
            let (s, _) = evaluate_clip(&clip, set, duration, &noise)
                .with_context(|| format!("evaluating {} ({set})", clip.label()))?;
            scores.push(s);
        }
    }
    let summary = summarize_foreign(&scores);
    let refs = reference(data);
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "t0_s": T0_S,
                "clips": scores,
                "summary": summary,
                "reference": refs,
            }))?
        );
    } else {
        let mut seen: Vec<u64> = clips.iter().map(|c| c.1).collect();
        seen.sort_unstable();
        seen.dedup();
        let note = format!(
            "seeds {}",
            seen.iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        );
        print_table(&summary, &refs, &note);
    }
    Ok(())
}

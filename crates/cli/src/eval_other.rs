//! `sarmap eval keypoints|terrain|altitude|vo`: the library crates' own evaluations (pose
//! completion on COCO annotations, terrain elevation from markers, altitude from vehicles, visual
//! odometry on rendered sequences), printed as the tables quoted in docs/body.md,
//! docs/terrain.md and docs/localization.md, or as JSON.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::Args;

/// Where `sarmap eval keypoints` looks without `--annotations`: the shared COCO slice, seen from
/// the repository root (docs/assumptions.md: commands run from there).
const DEFAULT_ANNOTATIONS: &str =
    "../shared/data/coco-keypoints/person_keypoints_val2017_slice.json";

/// Runs one of the library evaluations named by `args.scenario`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let name = args.scenario.as_str();
    // Flags of the scenario evaluation mean nothing here; say so instead of ignoring them.
    anyhow::ensure!(
        args.duration.is_none() && args.dump_measurements.is_none(),
        "--duration and --dump-measurements apply to scenario evaluations, not `sarmap eval {name}`"
    );
    anyhow::ensure!(
        name == "keypoints" || args.annotations.is_none(),
        "--annotations applies to `sarmap eval keypoints` only"
    );
    anyhow::ensure!(
        name != "keypoints" || args.trials.is_none(),
        "--trials applies to `sarmap eval terrain`, `altitude` and `vo` only"
    );
    anyhow::ensure!(
        name == "vo" || (args.out.is_none() && args.features.is_none() && args.levels.is_none()),
        "--out, --features and --levels apply to `sarmap eval vo` only"
    );
    if let Some(t) = args.trials {
        anyhow::ensure!(t > 0, "--trials must be at least 1");
    }
    match name {
        "keypoints" => keypoints(args),
        "terrain" => terrain(args),
        "altitude" => altitude(args),
        "vo" => super::eval_vo::run(args),
        other => anyhow::bail!("no library evaluation called {other:?}"),
    }
}

fn keypoints(args: &Args) -> anyhow::Result<()> {
    let path = args
        .annotations
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_ANNOTATIONS));
    let text = read_annotations(&path)?;
    let report = sarmap_body::evaluate(&text, &sarmap_body::EvalOptions::default())
        .with_context(|| format!("evaluating keypoint completion on {}", path.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("annotations: {}", path.display());
        print!("{report}");
    }
    Ok(())
}

fn read_annotations(path: &Path) -> anyhow::Result<String> {
    std::fs::read_to_string(path).with_context(|| {
        format!(
            "reading the COCO keypoints file {} (give one with --annotations FILE)",
            path.display()
        )
    })
}

fn terrain(args: &Args) -> anyhow::Result<()> {
    let mut grid_opts = sarmap_terrain::EvalOptions::default();
    if let Some(t) = args.trials {
        grid_opts.trials = t;
    }
    let grid = sarmap_terrain::evaluate_grid(&grid_opts).context("terrain grid evaluation")?;
    let rough = sarmap_terrain::evaluate_rough_terrain(&sarmap_terrain::RoughOptions::default())
        .context("rough-terrain evaluation, drone distance on")?;
    let rough_ground = sarmap_terrain::evaluate_rough_terrain(&sarmap_terrain::RoughOptions {
        with_drone: false,
        ..Default::default()
    })
    .context("rough-terrain evaluation, ground robot alone")?;
    if args.json {
        let js = serde_json::json!({
            "grid": grid,
            "rough": rough,
            "rough_ground_only": rough_ground,
        });
        println!("{}", serde_json::to_string_pretty(&js)?);
    } else {
        println!("{grid}\n\n{rough}\n{rough_ground}");
    }
    Ok(())
}

fn altitude(args: &Args) -> anyhow::Result<()> {
    // First the rendered scenes real footage looks like (axis-aligned boxes, truncation,
    // unknown tilt), then the oriented-box height sweep; --trials sets the frames of both.
    let mut scene_opts = sarmap_navigation::SceneEvalOptions::default();
    let mut opts = sarmap_navigation::AltitudeEvalOptions::default();
    if let Some(t) = args.trials {
        opts.frames_per_height = t;
        scene_opts.frames_per_condition = t;
    }
    let scenes =
        sarmap_navigation::evaluate_scenes(&scene_opts).context("altitude scene evaluation")?;
    let report = sarmap_navigation::evaluate_altitude(&opts).context("altitude evaluation")?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "scenes": scenes,
                "heights": report,
            }))?
        );
    } else {
        println!("{scenes}\n\n{report}");
    }
    Ok(())
}

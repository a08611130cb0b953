//! Sensitivity of the research-grid evaluation to camera, detector and pose assumptions.
//! Usage: `cargo run --release -p sarmap-terrain --example terrain_sensitivity`.
use sarmap_terrain::*;
fn main() -> Result<()> {
    let base = EvalOptions {
        trials: 500,
        ..Default::default()
    };
    let variants: Vec<(&str, EvalOptions)> = vec![
        (
            "pitch known to 0.5 deg",
            EvalOptions {
                sensor: SensorModel {
                    camera_pitch_error_deg: 0.5,
                    ..Default::default()
                },
                ..base.clone()
            },
        ),
        (
            "pitch 0.5 deg + height 1 cm",
            EvalOptions {
                sensor: SensorModel {
                    camera_pitch_error_deg: 0.5,
                    camera_height_error_m: 0.01,
                    ..Default::default()
                },
                ..base.clone()
            },
        ),
        (
            "edge sigma 1.0 px, jitter 1.0 px",
            EvalOptions {
                sensor: SensorModel {
                    edge_sigma_px: 1.0,
                    box_shift_sigma_px: 1.0,
                    ..Default::default()
                },
                ..base.clone()
            },
        ),
        (
            "hfov 60 deg (1 m / 75 cm out of view)",
            EvalOptions {
                sensor: SensorModel {
                    hfov_deg: 60.0,
                    ..Default::default()
                },
                ..base.clone()
            },
        ),
        (
            "camera pitched 10 deg down",
            EvalOptions {
                elevations_m: vec![0.25, 0.5],
                sensor: SensorModel {
                    camera_pitch_down_deg: 10.0,
                    ..Default::default()
                },
                ..base.clone()
            },
        ),
        (
            "straight ahead only",
            EvalOptions {
                bearing_spread_deg: 0.0,
                ..base.clone()
            },
        ),
        (
            "drone sigma 5 cm",
            EvalOptions {
                sensor: SensorModel {
                    drone_sigma_m: 0.05,
                    ..Default::default()
                },
                ..base.clone()
            },
        ),
    ];
    for (name, o) in variants {
        let r = evaluate_grid(&o)?;
        let w = |f: fn(&CellResult) -> f64| r.cells.iter().map(f).fold(0.0, f64::max);
        let cal = r
            .cells
            .iter()
            .map(|c| c.ground_only.within_2sigma.min(c.with_drone.within_2sigma))
            .fold(1.0, f64::min);
        println!(
            "{name:<34} ground {:5.1} %  drone {:5.1} %  ground-occl {:5.1} %  drone-occl {:5.1} %  min 2s {:4.1} %",
            100.0 * w(|c| c.ground_only.mean_rel_error),
            100.0 * w(|c| c.with_drone.mean_rel_error),
            100.0 * w(|c| c.ground_only_occluded.mean_rel_error),
            100.0 * w(|c| c.with_drone_occluded.mean_rel_error),
            100.0 * cal
        );
    }
    Ok(())
}

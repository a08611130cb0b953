//! Prints the altitude evaluation table (default settings, then sensitivity variants).
//! `cargo run --release -p sarmap-navigation --example eval_altitude [-- --json]`

use sarmap_navigation::AltitudeConfig;
use sarmap_navigation::{AltitudeEvalOptions, evaluate_altitude};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let json = std::env::args().any(|a| a == "--json");
    let base = AltitudeEvalOptions::default();
    let variants: Vec<(&str, AltitudeEvalOptions)> = vec![
        ("default", base.clone()),
        (
            "no vans, no false boxes",
            AltitudeEvalOptions {
                van_fraction: 0.0,
                max_false_boxes: 0,
                ..base.clone()
            },
        ),
        (
            "identical cars (width spread 0), no vans/false boxes",
            AltitudeEvalOptions {
                van_fraction: 0.0,
                max_false_boxes: 0,
                car_width_sigma_m: 0.0,
                ..base.clone()
            },
        ),
        (
            "busy car park: 15-25 vehicles",
            AltitudeEvalOptions {
                vehicles_per_frame: (15, 25),
                ..base.clone()
            },
        ),
        (
            "estimator requires 2 agreeing boxes (min_used = 2)",
            AltitudeEvalOptions {
                estimator: AltitudeConfig {
                    min_used: 2,
                    ..AltitudeConfig::default()
                },
                ..base.clone()
            },
        ),
        (
            "fleet 3 % narrower than nominal (1.80 m)",
            AltitudeEvalOptions {
                car_width_mean_m: 1.80,
                ..base.clone()
            },
        ),
    ];
    for (name, opts) in variants {
        let r = evaluate_altitude(&opts)?;
        if json {
            println!("{}", serde_json::to_string(&r)?);
        } else {
            println!("## {name}\n{r}\n");
        }
    }
    Ok(())
}

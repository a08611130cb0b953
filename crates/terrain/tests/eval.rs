//! The evaluation aims of issue 6, asserted with margin on a reduced (but seeded) trial count.

use sarmap_terrain::{
    EvalOptions, RoughOptions, SensorModel, evaluate_grid, evaluate_rough_terrain,
};

fn reduced() -> EvalOptions {
    EvalOptions {
        trials: 200,
        ..Default::default()
    }
}

#[test]
fn research_grid_meets_aims_with_margin() {
    let r = evaluate_grid(&reduced()).unwrap();
    assert_eq!(r.cells.len(), 12);
    println!("{r}");
    // Aims: < 5 % with drone help, < 10 % without, everywhere (visible marker).
    assert!(
        r.worst_with_drone < 0.04,
        "with drone {}",
        r.worst_with_drone
    );
    assert!(
        r.worst_ground_only < 0.085,
        "ground only {}",
        r.worst_ground_only
    );
    for c in &r.cells {
        for cond in [&c.ground_only, &c.with_drone] {
            // The reported sigma is calibrated: ~95 % of errors within 2 sigma.
            assert!(
                (0.88..=0.995).contains(&cond.within_2sigma),
                "cell {} m / {} m: {} within 2 sigma",
                c.distance_m,
                c.elevation_m,
                cond.within_2sigma
            );
            assert!(
                cond.failures * 50 <= cond.trials,
                "too many failures {cond:?}"
            );
        }
        // Under bottom occlusion the drone still keeps every cell under 5 %.
        assert!(c.with_drone_occluded.mean_rel_error < 0.05, "{c:?}");
    }
    let mean = |f: fn(&sarmap_terrain::CellResult) -> f64| {
        r.cells.iter().map(f).sum::<f64>() / r.cells.len() as f64
    };
    assert!(mean(|c| c.with_drone.mean_rel_error) < mean(|c| c.ground_only.mean_rel_error));
}

#[test]
fn evaluation_is_deterministic_and_seed_sensitive() {
    let small = EvalOptions {
        trials: 20,
        distances_m: vec![2.0],
        elevations_m: vec![0.5],
        ..Default::default()
    };
    let a = evaluate_grid(&small).unwrap();
    let b = evaluate_grid(&small).unwrap();
    assert_eq!(a, b);
    let c = evaluate_grid(&EvalOptions { seed: 99, ..small }).unwrap();
    assert_ne!(a.cells, c.cells);
    let json = serde_json::to_string(&a).unwrap();
    assert!(json.contains("\"with_drone\""));
}

#[test]
fn pose_errors_are_covered_by_reported_sigma() {
    // Camera pitch known only to 0.5 deg and height to 1 cm: errors grow, sigma must follow.
    let opts = EvalOptions {
        trials: 200,
        distances_m: vec![3.0],
        elevations_m: vec![0.5],
        sensor: SensorModel {
            camera_pitch_error_deg: 0.5,
            camera_height_error_m: 0.01,
            camera_pitch_down_deg: 5.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let r = evaluate_grid(&opts).unwrap();
    let c = &r.cells[0];
    let base = evaluate_grid(&EvalOptions {
        sensor: SensorModel::default(),
        ..opts.clone()
    })
    .unwrap();
    assert!(c.with_drone.rmse_m > 1.5 * base.cells[0].with_drone.rmse_m);
    for cond in [&c.ground_only, &c.with_drone] {
        assert!((0.88..=0.995).contains(&cond.within_2sigma), "{cond:?}");
    }
}

#[test]
fn bad_options_are_errors() {
    assert!(
        evaluate_grid(&EvalOptions {
            trials: 0,
            ..Default::default()
        })
        .is_err()
    );
    assert!(
        evaluate_grid(&EvalOptions {
            elevations_m: vec![0.0],
            ..Default::default()
        })
        .is_err()
    );
    let s = SensorModel {
        hfov_deg: f64::NAN,
        ..Default::default()
    };
    assert!(
        evaluate_grid(&EvalOptions {
            sensor: s,
            ..Default::default()
        })
        .is_err()
    );
    assert!(
        evaluate_rough_terrain(&RoughOptions {
            markers_per_side: 0,
            ..Default::default()
        })
        .is_err()
    );
}

#[test]
fn rough_terrain_map_error_against_truth() {
    let r = evaluate_rough_terrain(&RoughOptions::default()).unwrap();
    println!("{r}");
    assert!(r.markers_sighted >= 45, "{}", r.markers_sighted);
    // At the markers the map is as good as the fused estimates.
    assert!(r.at_markers.rmse_m < 0.015, "{:?}", r.at_markers);
    assert!(r.at_markers.max_abs_m < 0.04, "{:?}", r.at_markers);
    // Between markers on smooth ground (slope + mound) the GP interpolates to a few cm.
    assert_eq!(
        r.between_markers_smooth.points,
        r.between_markers_smooth.checked
    );
    assert!(
        r.between_markers_smooth.rmse_m < 0.06,
        "{:?}",
        r.between_markers_smooth
    );
    // A 25 cm step is smoothed by the stationary kernel: bounded, but much worse.
    assert!(r.near_step.rmse_m < 0.2, "{:?}", r.near_step);
    let ground = evaluate_rough_terrain(&RoughOptions {
        with_drone: false,
        ..Default::default()
    })
    .unwrap();
    println!("{ground}");
    assert!(ground.at_markers.rmse_m < 0.03, "{:?}", ground.at_markers);
    assert!(ground.estimate_rmse_m > r.estimate_rmse_m);
}

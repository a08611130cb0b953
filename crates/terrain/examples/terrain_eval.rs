//! Print the terrain evaluation tables (the same as `sarmap eval terrain`).
//! Usage: `cargo run --release -p sarmap-terrain --example terrain_eval [-- --json]`.

fn main() -> Result<(), sarmap_terrain::TerrainError> {
    let json = std::env::args().any(|a| a == "--json");
    let grid = sarmap_terrain::evaluate_grid(&sarmap_terrain::EvalOptions::default())?;
    let rough = sarmap_terrain::evaluate_rough_terrain(&sarmap_terrain::RoughOptions::default())?;
    let rough_ground = sarmap_terrain::evaluate_rough_terrain(&sarmap_terrain::RoughOptions {
        with_drone: false,
        ..Default::default()
    })?;
    if json {
        println!(
            "{}",
            serde_json::json!({ "grid": grid, "rough": rough, "rough_ground_only": rough_ground })
        );
    } else {
        println!("{grid}\n\n{rough}\n{rough_ground}");
    }
    Ok(())
}

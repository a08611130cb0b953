//! GeoJSON of the terrain cells (the victims' map is `sarmap_export::geojson`, the same document
//! `sarmap export --format geojson` writes).
//!
//! RFC 7946 GeoJSON is WGS84 longitude/latitude: with a mission origin the coordinates are
//! exactly that. Without one there is no honest geodetic position, so coordinates are the local
//! ENU metres and the collection says so in its `sarmap:frame` member (`enu`), which viewers that
//! only know WGS84 must not plot on a world map.

use sarmap_geometry::{EnuFrame, Geodetic};
use sarmap_protocol::GeoPoint;
use serde_json::{Value, json};

/// The mission's ENU frame anchored at its WGS84 origin.
pub(crate) fn enu_frame(o: GeoPoint) -> EnuFrame {
    EnuFrame::new(Geodetic {
        lat_deg: o.lat_deg,
        lon_deg: o.lon_deg,
        alt_m: o.alt_m,
    })
}

fn coords(enu: &EnuFrame, p: [f64; 3]) -> Value {
    let g = enu.to_geodetic(&nalgebra::Vector3::new(p[0], p[1], p[2]));
    json!([g.lon_deg, g.lat_deg, g.alt_m])
}

/// Terrain cells with data as GeoJSON polygons (one per cell, closed ring of its four corners at
/// the cell's elevation), with elevation and one-sigma uncertainty as properties.
pub fn terrain_cells(origin: Option<GeoPoint>, t: &sarmap_protocol::TerrainSnapshot) -> Value {
    let enu = origin.map(enu_frame);
    let point = |p: [f64; 3]| match &enu {
        Some(f) => coords(f, p),
        None => json!([p[0], p[1], p[2]]),
    };
    let mut features = Vec::new();
    for row in 0..t.rows as usize {
        for col in 0..t.cols as usize {
            let i = row * t.cols as usize + col;
            let Some(z) = t.elevation_m.get(i).copied().flatten() else {
                continue;
            };
            let (x0, y0) = (
                t.origin_enu[0] + col as f64 * t.cell_m,
                t.origin_enu[1] + row as f64 * t.cell_m,
            );
            let (x1, y1) = (x0 + t.cell_m, y0 + t.cell_m);
            // RFC 7946: exterior rings counter-clockwise, first point repeated last.
            let ring: Vec<Value> = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
                .iter()
                .map(|&(x, y)| point([x, y, z]))
                .collect();
            features.push(json!({
                "type": "Feature",
                "id": format!("cell-{row}-{col}"),
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {
                    "kind": "terrain_cell",
                    "row": row,
                    "col": col,
                    "elevation_m": z,
                    "sigma_m": t.sigma_m.get(i).copied().flatten(),
                }
            }));
        }
    }
    json!({
        "type": "FeatureCollection",
        "sarmap:mission": t.mission,
        "sarmap:frame": if enu.is_some() { "wgs84" } else { "enu" },
        "sarmap:stamp_ns": t.stamp_ns,
        "features": features,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terrain_cells_are_closed_counter_clockwise_rings_of_cells_with_data() {
        let t = sarmap_protocol::TerrainSnapshot {
            v: 1,
            mission: "m".into(),
            stamp_ns: 5,
            origin_enu: [-1.0, -2.0],
            cell_m: 0.5,
            cols: 2,
            rows: 2,
            elevation_m: vec![Some(0.25), None, None, Some(-0.1)],
            sigma_m: vec![Some(0.02), None, None, Some(0.05)],
        };
        let g = terrain_cells(None, &t);
        let f = g["features"].as_array().unwrap();
        assert_eq!(f.len(), 2, "only cells with data");
        let ring = f[0]["geometry"]["coordinates"][0].as_array().unwrap();
        assert_eq!(ring.len(), 5);
        assert_eq!(ring[0], ring[4]);
        assert_eq!(ring[0], json!([-1.0, -2.0, 0.25]));
        assert_eq!(ring[2], json!([-0.5, -1.5, 0.25]));
        // Shoelace area > 0: counter-clockwise.
        let xy: Vec<(f64, f64)> = ring
            .iter()
            .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
            .collect();
        let area: f64 = xy
            .windows(2)
            .map(|w| w[0].0 * w[1].1 - w[1].0 * w[0].1)
            .sum();
        assert!((area / 2.0 - 0.25).abs() < 1e-12);
        let last = &f[1];
        assert_eq!(last["properties"]["row"], 1);
        assert_eq!(last["properties"]["col"], 1);
        assert_eq!(last["properties"]["sigma_m"], 0.05);
        // With an origin the corners become longitude/latitude near it.
        let o = GeoPoint {
            lat_deg: 52.0,
            lon_deg: 4.0,
            alt_m: 0.0,
        };
        let g = terrain_cells(Some(o), &t);
        assert_eq!(g["sarmap:frame"], "wgs84");
        let p = &g["features"][0]["geometry"]["coordinates"][0][0];
        assert!((p[1].as_f64().unwrap() - 52.0).abs() < 1e-4);
        assert!((p[0].as_f64().unwrap() - 4.0).abs() < 1e-4);
    }
}

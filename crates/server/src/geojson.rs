//! GeoJSON of the whole map (victims and robots as points).
//!
//! Written here until the export crate offers it. RFC 7946 GeoJSON is WGS84 longitude/latitude:
//! with a mission origin the coordinates are exactly that. Without one there is no honest
//! geodetic position, so coordinates are the local ENU metres `[x, y]` and the collection says
//! so in its `sarmap:frame` member (`enu`), which viewers that only know WGS84 must not plot on
//! a world map.

use sarmap_geometry::geodesy::{EnuFrame, Geodetic};
use sarmap_protocol::{GeoPoint, RobotsSnapshot, VictimsSnapshot};
use serde_json::{Value, json};

fn coords(enu: &EnuFrame, p: [f64; 3]) -> Value {
    let g = enu.to_geodetic(&nalgebra::Vector3::new(p[0], p[1], p[2]));
    json!([g.lon_deg, g.lat_deg, g.alt_m])
}

/// Builds the FeatureCollection.
pub fn map(origin: Option<GeoPoint>, victims: &VictimsSnapshot, robots: &RobotsSnapshot) -> Value {
    let enu = origin.map(|o| {
        EnuFrame::new(Geodetic {
            lat_deg: o.lat_deg,
            lon_deg: o.lon_deg,
            alt_m: o.alt_m,
        })
    });
    let point = |p: [f64; 3]| match &enu {
        Some(f) => coords(f, p),
        None => json!([p[0], p[1], p[2]]),
    };
    let mut features = Vec::new();
    for v in &victims.victims {
        let cov = v.covariance_xy;
        // One-sigma radius of the circle with the same area as the 1-sigma ellipse.
        let det = (cov[0] * cov[3] - cov[1] * cov[2]).max(0.0);
        features.push(json!({
            "type": "Feature",
            "id": format!("victim-{}", v.id),
            "geometry": {"type": "Point", "coordinates": point(v.position_enu)},
            "properties": {
                "kind": "victim",
                "victim_id": v.id,
                "status": v.status,
                "priority": v.priority,
                "class": v.class,
                "pose": v.pose.as_ref().map(|p| p.class),
                "score": v.score,
                "position_enu": v.position_enu,
                "sigma_m": det.sqrt().sqrt(),
                "covariance_xy": v.covariance_xy,
                "first_seen_ns": v.first_seen_ns,
                "last_seen_ns": v.last_seen_ns,
                "seen_by": v.seen_by,
                "observations": v.observations,
                "note": v.note,
            }
        }));
    }
    for r in &robots.robots {
        let Some(p) = r.position_enu else { continue };
        features.push(json!({
            "type": "Feature",
            "id": format!("robot-{}", r.robot),
            "geometry": {"type": "Point", "coordinates": point(p)},
            "properties": {
                "kind": "robot",
                "robot": r.robot,
                "robot_kind": r.kind,
                "heading_deg": r.heading_deg,
                "last_seen_ns": r.last_seen_ns,
                "position_enu": p,
            }
        }));
    }
    json!({
        "type": "FeatureCollection",
        "sarmap:mission": victims.mission,
        "sarmap:frame": if enu.is_some() { "wgs84" } else { "enu" },
        "sarmap:stamp_ns": victims.stamp_ns,
        "features": features,
    })
}

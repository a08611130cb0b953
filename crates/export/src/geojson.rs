//! GeoJSON (RFC 7946) FeatureCollection of victims and robots, and the Foxglove variant.
//!
//! With a mission origin, coordinates are WGS84 `[lon, lat, height]` as RFC 7946 requires. Without
//! one the collection is in the local ENU frame, `[x_east_m, y_north_m, z_up_m]`, and says so in a
//! top-level `"sarmap:frame": "enu_local_m"` member (RFC 7946 §4 leaves other CRSs to prior
//! arrangement; most GIS tools will misplace such a file, which is why the member is there).

use crate::{ExportError, MapView, check_finite, ellipse, status_color, status_label};
use serde_json::{Value, json};

fn coords(m: &MapView, enu: [f64; 3], geo: Option<sarmap_geometry::Geodetic>) -> Value {
    match (m.origin.is_some() || geo.is_some(), geo) {
        (true, Some(g)) => json!([g.lon_deg, g.lat_deg, g.alt_m]),
        _ => json!([enu[0], enu[1], enu[2]]),
    }
}

/// GeoJSON FeatureCollection: one Point per victim (properties: id, status, priority, class, posture,
/// ENU position, one-sigma ellipse, times, robots, score, note) and one Point per robot with a pose.
pub fn geojson(m: &MapView) -> Result<Value, ExportError> {
    let geodetic = m.origin.is_some()
        || (!m.victims.victims.is_empty()
            && m.victims.victims.iter().all(|v| v.geodetic.is_some()));
    let mut features = Vec::new();
    for v in &m.victims.victims {
        check_finite(|| format!("victim {} position", v.id), &v.position_enu)?;
        let (major, minor, angle) = ellipse(v.covariance_xy)?;
        let geo = if geodetic { m.victim_geodetic(v) } else { None };
        features.push(json!({
            "type": "Feature",
            "id": format!("victim-{}", v.id),
            "geometry": {"type": "Point", "coordinates": coords(m, v.position_enu, geo)},
            "properties": {
                "kind": "victim",
                "id": v.id,
                "name": format!("{} {}", v.label(), v.class),
                "status": status_label(v.status),
                "priority": v.priority,
                "class": v.class,
                "posture": v.posture.as_ref().map(|p| p.class),
                "posture_confidence": v.posture.as_ref().map(|p| p.confidence),
                "position_enu": v.position_enu,
                "sigma_major_m": major,
                "sigma_minor_m": minor,
                "ellipse_angle_deg_ccw_from_east": angle.to_degrees(),
                "first_seen_ns": v.first_seen_ns,
                "last_seen_ns": v.last_seen_ns,
                "last_seen": crate::rfc3339(v.last_seen_ns),
                "seen_by": v.seen_by,
                "observations": v.observations,
                "score": v.score,
                "note": v.note,
                "marker-color": status_color(v.status),
            }
        }));
    }
    if let Some(r) = m.robots {
        for rb in &r.robots {
            let Some(p) = rb.position_enu else { continue };
            check_finite(|| format!("robot {} position", rb.robot), &p)?;
            let geo = if geodetic { m.geodetic(p) } else { None };
            features.push(json!({
                "type": "Feature",
                "id": format!("robot-{}", rb.robot),
                "geometry": {"type": "Point", "coordinates": coords(m, p, geo)},
                "properties": {
                    "kind": "robot",
                    "name": rb.robot,
                    "robot_kind": rb.kind,
                    "heading_deg": rb.heading_deg,
                    "position_enu": p,
                    "last_seen_ns": rb.last_seen_ns,
                }
            }));
        }
    }
    let mut fc = json!({
        "type": "FeatureCollection",
        "features": features,
        "sarmap:mission": m.victims.mission,
        "sarmap:stamp_ns": m.victims.stamp_ns,
    });
    fc["sarmap:frame"] = json!(if geodetic { "wgs84" } else { "enu_local_m" });
    Ok(fc)
}

/// A `foxglove.GeoJSON` message (`{"geojson": "<FeatureCollection as a string>"}`) for Foxglove's
/// Map panel, with each feature's `name` and `style` (`color`, `weight`, `opacity`) in its
/// properties. The Map panel draws on the globe only, so this needs the mission origin.
pub fn foxglove_geojson(m: &MapView) -> Result<Value, ExportError> {
    if m.origin.is_none() && m.victims.victims.iter().any(|v| v.geodetic.is_none()) {
        return Err(ExportError::NoOrigin {
            format: "foxglove geojson",
        });
    }
    let mut fc = geojson(m)?;
    if let Some(features) = fc["features"].as_array_mut() {
        for f in features {
            let props = &mut f["properties"];
            let color = props
                .get("marker-color")
                .and_then(Value::as_str)
                .unwrap_or("#1c7ed6")
                .to_owned();
            props["style"] =
                json!({"color": color, "weight": 3, "opacity": 1.0, "fillColor": color});
        }
    }
    Ok(json!({"geojson": serde_json::to_string(&fc)?}))
}

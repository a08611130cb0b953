//! MCAP schemas: the protocol's JSON Schema for every sarmap channel, and the optional
//! Foxglove-friendly channels (`foxglove.FrameTransform`, `foxglove.LocationFix`,
//! `foxglove.SceneUpdate`) derived from poses and victim snapshots.
//!
//! The schemas of sarmap's own channels are [`sarmap_protocol::all_schemas`], the documents
//! `docs/schemas/` holds; CBOR channels carry the same JSON Schema (CBOR's data model is JSON's
//! for these messages: maps, arrays, text, numbers; the MCAP appendix keeps schema encoding and
//! message encoding separate concepts). The Foxglove schemas are written here from the field
//! lists of Foxglove's published message reference, in the JSON form its app reads (times as
//! `{sec, nsec}`); the derived channels are JSON.

use serde_json::{Value, json};

use sarmap_protocol::{KeyExpr, RobotPose, Topic, VictimStatus, VictimsSnapshot};

/// Prefix of the derived channels: views for Foxglove, skipped when a recording is read back.
pub const FOXGLOVE_PREFIX: &str = "/foxglove/";

/// Schema (name, file stem of `all_schemas`) of a sarmap key; `None` for keys sarmap does not
/// define (recorded schemaless).
pub fn schema_of_key(key: &str) -> Option<(&'static str, &'static str)> {
    if let Ok(k) = KeyExpr::parse(key) {
        return Some(match k.topic {
            Topic::Camera(_) => ("sarmap.CameraInfo", "camera_info"),
            Topic::Pose => ("sarmap.RobotPose", "robot_pose"),
            Topic::Detections(_) => ("sarmap.DetectionFrame", "detection_frame"),
            Topic::MarkerDrop => ("sarmap.MarkerDrop", "marker_drop"),
            Topic::MarkerSighting(_) => ("sarmap.MarkerSighting", "marker_sighting"),
            Topic::MarkerRange => ("sarmap.MarkerRange", "marker_range"),
        });
    }
    let server = key.strip_prefix("sarmap/@v1/")?.split_once("/@server/")?.1;
    Some(match server {
        "victims" => ("sarmap.VictimsSnapshot", "victims_snapshot"),
        "robots" => ("sarmap.RobotsSnapshot", "robots_snapshot"),
        "terrain" => ("sarmap.TerrainSnapshot", "terrain_snapshot"),
        _ => return None,
    })
}

/// A derived message: topic, schema name, JSON body.
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    /// Channel topic (under [`FOXGLOVE_PREFIX`]).
    pub topic: String,
    /// Foxglove schema name.
    pub schema: &'static str,
    /// Message, JSON.
    pub body: Value,
}

fn time(ns: i64) -> Value {
    let ns = ns.max(0);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// FrameTransform (ENU → robot body) and, with a WGS84 position, LocationFix of a pose.
pub fn from_pose(p: &RobotPose) -> Vec<Derived> {
    let mut out = Vec::new();
    let [qx, qy, qz, qw] = p.orientation;
    if let Some([x, y, z]) = p.position_enu {
        out.push(Derived {
            topic: format!("{FOXGLOVE_PREFIX}tf"),
            schema: "foxglove.FrameTransform",
            body: json!({
                "timestamp": time(p.stamp_ns),
                "parent_frame_id": "enu",
                "child_frame_id": p.robot,
                "translation": {"x": x, "y": y, "z": z},
                "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
            }),
        });
    }
    if let Some(g) = &p.geodetic {
        // The pose's 6×6 covariance starts with x, y, z (ENU): its top-left 3×3 block is what
        // LocationFix asks for (ENU, row-major); type 3 = known.
        let (cov, kind) = match &p.covariance {
            Some(c) if c.len() == 36 => (
                (0..3)
                    .flat_map(|r| (0..3).map(move |k| c[r * 6 + k]))
                    .collect::<Vec<f64>>(),
                3,
            ),
            _ => (vec![0.0; 9], 0),
        };
        out.push(Derived {
            topic: format!("{FOXGLOVE_PREFIX}{}/fix", p.robot),
            schema: "foxglove.LocationFix",
            body: json!({
                "timestamp": time(p.stamp_ns),
                "frame_id": p.robot,
                "latitude": g.lat_deg,
                "longitude": g.lon_deg,
                "altitude": g.alt_m,
                "position_covariance": cov,
                "position_covariance_type": kind,
            }),
        });
    }
    out
}

fn status_rgba(s: VictimStatus) -> Value {
    // Opaque enough to see the ground through.
    let [r, g, b] = s.rgb();
    json!({"r": r as f64 / 255.0, "g": g as f64 / 255.0, "b": b as f64 / 255.0, "a": 0.8})
}

/// A SceneUpdate that replaces the whole scene with one sphere (1σ across, at least 0.3 m) and
/// one label per victim, in the ENU frame.
pub fn from_victims(v: &VictimsSnapshot) -> Derived {
    let t = time(v.stamp_ns);
    let entities: Vec<Value> = v
        .victims
        .iter()
        .map(|x| {
            let [px, py, pz] = x.position_enu;
            let sx = 2.0 * x.covariance_xy[0].max(0.0).sqrt();
            let sy = 2.0 * x.covariance_xy[3].max(0.0).sqrt();
            let identity = json!({"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0});
            let status = serde_json::to_value(x.status).unwrap_or(Value::Null);
            json!({
                "timestamp": t,
                "frame_id": "enu",
                "id": format!("victim-{}", x.id),
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": false,
                "metadata": [
                    {"key": "status", "value": status.as_str().unwrap_or_default()},
                    {"key": "class", "value": x.class},
                    {"key": "observations", "value": x.observations.to_string()},
                ],
                "arrows": [], "cubes": [], "cylinders": [], "lines": [], "triangles": [],
                "models": [],
                "spheres": [{
                    "pose": {"position": {"x": px, "y": py, "z": pz}, "orientation": identity},
                    "size": {"x": sx.max(0.3), "y": sy.max(0.3), "z": 0.3},
                    "color": status_rgba(x.status),
                }],
                "texts": [{
                    "pose": {"position": {"x": px, "y": py, "z": pz + 1.0}, "orientation": identity},
                    "billboard": true,
                    "font_size": 14.0,
                    "scale_invariant": true,
                    "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                    "text": format!("{} {}", x.label(), status.as_str().unwrap_or_default()),
                }],
            })
        })
        .collect();
    Derived {
        topic: format!("{FOXGLOVE_PREFIX}victims"),
        schema: "foxglove.SceneUpdate",
        body: json!({
            // Everything first: a victim gone from the map (merged, cleared) leaves the scene.
            "deletions": [{"timestamp": t, "type": 1, "id": ""}],
            "entities": entities,
        }),
    }
}

fn num() -> Value {
    json!({"type": "number"})
}

fn object(props: Value) -> Value {
    let required: Vec<String> = props
        .as_object()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    json!({"type": "object", "properties": props, "required": required})
}

fn time_schema() -> Value {
    object(
        json!({"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}),
    )
}

fn vec3() -> Value {
    object(json!({"x": num(), "y": num(), "z": num()}))
}

fn quat() -> Value {
    object(json!({"x": num(), "y": num(), "z": num(), "w": num()}))
}

fn pose() -> Value {
    object(json!({"position": vec3(), "orientation": quat()}))
}

fn color() -> Value {
    object(json!({"r": num(), "g": num(), "b": num(), "a": num()}))
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

/// JSON Schema of a Foxglove message written by [`from_pose`] / [`from_victims`].
pub fn foxglove_schema(name: &str) -> Option<Value> {
    let mut s = match name {
        "foxglove.FrameTransform" => object(json!({
            "timestamp": time_schema(),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": vec3(),
            "rotation": quat(),
        })),
        "foxglove.LocationFix" => object(json!({
            "timestamp": time_schema(),
            "frame_id": {"type": "string"},
            "latitude": num(),
            "longitude": num(),
            "altitude": num(),
            "position_covariance": {"type": "array", "items": num(), "minItems": 9, "maxItems": 9},
            "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
        })),
        "foxglove.SceneUpdate" => {
            let sphere = object(json!({"pose": pose(), "size": vec3(), "color": color()}));
            let text = object(json!({
                "pose": pose(),
                "billboard": {"type": "boolean"},
                "font_size": num(),
                "scale_invariant": {"type": "boolean"},
                "color": color(),
                "text": {"type": "string"},
            }));
            let any = json!({});
            let entity = object(json!({
                "timestamp": time_schema(),
                "frame_id": {"type": "string"},
                "id": {"type": "string"},
                "lifetime": time_schema(),
                "frame_locked": {"type": "boolean"},
                "metadata": array(object(json!({"key": {"type": "string"}, "value": {"type": "string"}}))),
                "arrows": array(any.clone()),
                "cubes": array(any.clone()),
                "spheres": array(sphere),
                "cylinders": array(any.clone()),
                "lines": array(any.clone()),
                "triangles": array(any.clone()),
                "texts": array(text),
                "models": array(any),
            }));
            let deletion = object(json!({
                "timestamp": time_schema(),
                "type": {"type": "integer", "enum": [0, 1]},
                "id": {"type": "string"},
            }));
            object(json!({"deletions": array(deletion), "entities": array(entity)}))
        }
        _ => return None,
    };
    if let Some(m) = s.as_object_mut() {
        m.insert("title".into(), Value::String(name.into()));
        m.insert(
            "$schema".into(),
            Value::String("https://json-schema.org/draft/2020-12/schema".into()),
        );
    }
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_sarmap_key_has_a_schema_and_others_have_none() {
        for (key, name) in [
            ("sarmap/@v1/m/ugv/camera/front", "sarmap.CameraInfo"),
            ("sarmap/@v1/m/ugv/pose", "sarmap.RobotPose"),
            ("sarmap/@v1/m/ugv/detections/front", "sarmap.DetectionFrame"),
            ("sarmap/@v1/m/drone/marker/drop", "sarmap.MarkerDrop"),
            (
                "sarmap/@v1/m/ugv/marker/sighting/front",
                "sarmap.MarkerSighting",
            ),
            ("sarmap/@v1/m/drone/marker/range", "sarmap.MarkerRange"),
            ("sarmap/@v1/m/@server/victims", "sarmap.VictimsSnapshot"),
            ("sarmap/@v1/m/@server/robots", "sarmap.RobotsSnapshot"),
            ("sarmap/@v1/m/@server/terrain", "sarmap.TerrainSnapshot"),
        ] {
            let (n, stem) = schema_of_key(key).unwrap();
            assert_eq!(n, name, "{key}");
            assert!(
                sarmap_protocol::all_schemas()
                    .iter()
                    .any(|(s, _)| *s == stem),
                "{stem}"
            );
        }
        for key in [
            "other/topic",
            "sarmap/@v1/m/ugv/unknown",
            "sarmap/@v1/m/@server/x",
        ] {
            assert_eq!(schema_of_key(key), None, "{key}");
        }
    }

    #[test]
    fn location_fix_takes_the_position_block_of_the_pose_covariance() {
        let mut c = vec![0.0; 36];
        c[0] = 4.0;
        c[1] = 0.5;
        c[7] = 9.0;
        c[14] = 16.0;
        c[35] = 0.1;
        let p = RobotPose {
            v: 1,
            robot: "drone".into(),
            stamp_ns: 1_700_000_000_250_000_000,
            position_enu: Some([1.0, 2.0, 30.0]),
            geodetic: Some(sarmap_protocol::GeoPoint {
                lat_deg: 52.0,
                lon_deg: 4.37,
                alt_m: 75.0,
            }),
            height_agl_m: None,
            orientation: [0.0, 0.0, 0.0, 1.0],
            covariance: Some(c),
            source: sarmap_protocol::PoseSource::Gps,
            fix: None,
            quality: None,
        };
        let d = from_pose(&p);
        assert_eq!(d.len(), 2);
        assert_eq!(
            d[0].body["timestamp"],
            json!({"sec": 1_700_000_000, "nsec": 250_000_000})
        );
        assert_eq!(d[0].body["translation"]["z"], 30.0);
        assert_eq!(d[1].topic, "/foxglove/drone/fix");
        assert_eq!(
            d[1].body["position_covariance"],
            json!([4.0, 0.5, 0.0, 0.0, 9.0, 0.0, 0.0, 0.0, 16.0])
        );
        assert_eq!(d[1].body["position_covariance_type"], 3);
        for x in &d {
            assert!(foxglove_schema(x.schema).is_some());
        }
    }
}

//! JSON Schemas of every message, generated from the Rust types (the committed copies under
//! `docs/schemas/` are checked against these by a test, so they cannot drift).

use crate::messages::*;
use crate::output::*;
use schemars::schema_for;

/// `(file stem, schema)` for every message on the wire.
pub fn all_schemas() -> Vec<(&'static str, serde_json::Value)> {
    let v = |s: schemars::Schema| s.to_value();
    vec![
        ("camera_info", v(schema_for!(CameraInfo))),
        ("robot_pose", v(schema_for!(RobotPose))),
        ("detection_frame", v(schema_for!(DetectionFrame))),
        ("marker_drop", v(schema_for!(MarkerDrop))),
        ("marker_sighting", v(schema_for!(MarkerSighting))),
        ("marker_range", v(schema_for!(MarkerRange))),
        ("victims_snapshot", v(schema_for!(VictimsSnapshot))),
        ("robots_snapshot", v(schema_for!(RobotsSnapshot))),
        ("terrain_snapshot", v(schema_for!(TerrainSnapshot))),
    ]
}

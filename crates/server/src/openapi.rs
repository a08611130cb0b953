//! The OpenAPI 3.1 document, generated from the handlers' `#[utoipa::path]` annotations.
//!
//! The protocol's output types (`VictimsSnapshot`, …) derive `schemars::JsonSchema`, not
//! utoipa's `ToSchema` (adding a second schema derive to the wire crate would be invasive), so
//! the handlers name them through marker types and the document's components are then filled
//! with the protocol's own JSON Schemas (the same ones as `docs/schemas/`), their `$defs`
//! hoisted into `components/schemas`.

#![allow(missing_docs)] // utoipa's generated items.

use serde_json::{Map, Value};
use std::borrow::Cow;
use utoipa::OpenApi;
use utoipa::openapi::RefOr;
use utoipa::openapi::schema::{ObjectBuilder, Schema};

macro_rules! protocol_schema {
    ($marker:ident, $name:literal) => {
        /// Names a protocol type in the document; its schema is filled in from the protocol.
        pub struct $marker;
        impl utoipa::PartialSchema for $marker {
            fn schema() -> RefOr<Schema> {
                ObjectBuilder::new()
                    .description(Some(concat!("sarmap protocol type ", $name)))
                    .into()
            }
        }
        impl utoipa::ToSchema for $marker {
            fn name() -> Cow<'static, str> {
                Cow::Borrowed($name)
            }
        }
    };
}

protocol_schema!(VictimsSnapshotDoc, "VictimsSnapshot");
protocol_schema!(RobotsSnapshotDoc, "RobotsSnapshot");
protocol_schema!(TerrainSnapshotDoc, "TerrainSnapshot");
protocol_schema!(VictimDoc, "Victim");
protocol_schema!(GeoJsonDoc, "FeatureCollection");

#[derive(OpenApi)]
#[openapi(
    info(
        title = "sarmap base station",
        description = "Fused search-and-rescue map: victims, robots, terrain. Positions in the mission's ENU frame (metres, x east, y north, z up); times in ns since the Unix epoch."
    ),
    paths(
        crate::http::mission,
        crate::http::robots,
        crate::http::victims,
        crate::http::victim,
        crate::http::action,
        crate::http::terrain,
        crate::http::terrain_geojson,
        crate::http::map_geojson,
        crate::http::map_kml,
        crate::http::timeline,
        crate::http::live_ws,
        crate::http::live_sse,
        crate::http::healthz,
        crate::http::metrics,
    ),
    components(schemas(
        crate::http::ActionRequest,
        crate::http::ApiError,
        crate::http::MissionInfo,
        crate::http::VictimDetail,
        crate::http::TrackPoint
    ))
)]
struct Doc;

/// Moves `$defs` of `schema` into `out` and points its references there.
fn hoist(mut schema: Value, out: &mut Map<String, Value>) -> Value {
    if let Some(Value::Object(defs)) = schema.as_object_mut().and_then(|o| o.remove("$defs")) {
        for (k, v) in defs {
            out.entry(k).or_insert(v);
        }
    }
    if let Some(o) = schema.as_object_mut() {
        o.remove("$schema");
    }
    schema
}

fn rewrite_refs(v: &mut Value) {
    match v {
        Value::Object(o) => {
            if let Some(Value::String(r)) = o.get_mut("$ref")
                && let Some(rest) = r.strip_prefix("#/$defs/")
            {
                *r = format!("#/components/schemas/{rest}");
            }
            for x in o.values_mut() {
                rewrite_refs(x);
            }
        }
        Value::Array(a) => a.iter_mut().for_each(rewrite_refs),
        _ => {}
    }
}

/// The document as JSON.
pub fn document() -> Value {
    let mut doc = serde_json::to_value(Doc::openapi()).unwrap_or(Value::Null);
    let mut schemas = Map::new();
    let names = [
        ("victims_snapshot", "VictimsSnapshot"),
        ("robots_snapshot", "RobotsSnapshot"),
        ("terrain_snapshot", "TerrainSnapshot"),
    ];
    // `Victim` is defined inside the victims snapshot's `$defs`; hoisting puts it in place.
    for (file, name) in names {
        if let Some((_, s)) = sarmap_protocol::schema::all()
            .into_iter()
            .find(|(f, _)| *f == file)
        {
            let s = hoist(s, &mut schemas);
            schemas.insert(name.to_string(), s);
        }
    }
    if let Some(Value::Object(comp)) = doc.pointer_mut("/components/schemas") {
        for (k, v) in schemas {
            comp.insert(k, v);
        }
    }
    rewrite_refs(&mut doc);
    doc
}

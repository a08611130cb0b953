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
        crate::http::stations,
        crate::http::live_ws,
        crate::http::live_sse,
        crate::http::healthz,
        crate::http::metrics,
        crate::http::session_get,
        crate::http::session_login,
        crate::http::session_logout,
        crate::tiles::tiles_json,
        crate::tiles::tile,
    ),
    components(schemas(
        crate::http::ActionRequest,
        crate::http::ApiError,
        crate::http::MissionInfo,
        crate::http::VictimDetail,
        crate::http::TrackPoint,
        crate::http::LoginRequest,
        crate::http::SessionInfo,
        crate::http::Health,
        crate::auth::Role,
        crate::tiles::TileInfo,
        crate::tiles::TileFormat,
        crate::mesh::StationsSnapshot,
        crate::mesh::StationInfo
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
        if let Some((_, s)) = sarmap_protocol::all_schemas()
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
    add_security(&mut doc);
    doc
}

/// Paths that need no credentials (docs/server.md, "Crew access").
const OPEN: [&str; 3] = ["/healthz", "/api/v1/openapi.json", "/api/v1/session"];

/// The security schemes (bearer token, session cookie), and on every guarded operation its
/// requirement and the refusals every one of them can answer (401, 403, 429).
fn add_security(doc: &mut Value) {
    let refusal = |d: &str| {
        serde_json::json!({
            "description": d,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ApiError"}}}
        })
    };
    if let Some(Value::Object(comp)) = doc.pointer_mut("/components") {
        comp.insert(
            "securitySchemes".into(),
            serde_json::json!({
                "bearer": {"type": "http", "scheme": "bearer", "description": "A viewer or operator token (the operator token file, or `[[auth.tokens]]`)"},
                "session": {"type": "apiKey", "in": "cookie", "name": crate::auth::COOKIE, "description": "Browser session opened by POST /api/v1/session (the login link)"}
            }),
        );
    }
    let Some(Value::Object(paths)) = doc.pointer_mut("/paths") else {
        return;
    };
    for (path, item) in paths.iter_mut() {
        let Value::Object(ops) = item else { continue };
        for (method, op) in ops.iter_mut() {
            let Value::Object(op) = op else { continue };
            let write = method != "get" && method != "head";
            if OPEN.contains(&path.as_str()) && !(path == "/api/v1/session" && method == "delete") {
                if path == "/api/v1/session" {
                    op.insert("security".into(), serde_json::json!([]));
                }
                continue;
            }
            op.insert(
                "security".into(),
                serde_json::json!([{"bearer": []}, {"session": []}]),
            );
            let Some(Value::Object(responses)) = op.get_mut("responses") else {
                continue;
            };
            responses.entry("401").or_insert_with(|| {
                refusal("No credentials (unless `auth.anonymous_viewer`), an unknown token, or an expired session")
            });
            if write || path.ends_with("/live") || path.ends_with("/events") {
                responses.entry("403").or_insert_with(|| {
                    refusal(if write {
                        "Needs an operator, or the Origin is neither this server's nor in `http.allowed_origins`"
                    } else {
                        "Origin neither this server's nor in `http.allowed_origins`"
                    })
                });
            }
            responses.entry("429").or_insert_with(|| {
                refusal(if write {
                    "Too many writes for this token (`auth.writes_per_minute`) or failed authentications from this address"
                } else {
                    "Too many failed authentications from this address (`auth.failed_auth_per_minute`)"
                })
            });
        }
    }
}

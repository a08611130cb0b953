//! The HTTP API (axum): REST under `/api/v1`, live push over WebSocket and SSE, `/healthz`,
//! Prometheus `/metrics`, and the browser UI's static files at `/`.

use crate::auth::{AUTHOR_MAX_BYTES, COOKIE, NOTE_MAX_BYTES, Principal, Refusal, Role};
use crate::{ActionError, LiveMessage, Shared};
use axum::extract::ws::{Message as WsMessage, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, DefaultBodyLimit, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use sarmap_fusion::{CrewAction, CrewActionKind};
use sarmap_protocol::{GeoPoint, Priority, Victim};
use sarmap_store::RecordStats;
use serde::{Deserialize, Serialize};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use tokio::sync::broadcast;

type AppState = Arc<Shared>;

/// Builds the router.
pub fn router(shared: AppState) -> Router {
    let web_root = shared.cfg.http.web_root.clone();
    let cors = shared.cfg.http.cors_any_origin;
    let api = Router::new()
        .route("/mission", get(mission))
        .route("/robots", get(robots))
        .route("/victims", get(victims))
        .route("/victims/{id}", get(victim))
        .route("/victims/{id}/actions", post(action))
        .route("/terrain", get(terrain))
        .route("/terrain.geojson", get(terrain_geojson))
        .route("/map.geojson", get(map_geojson))
        .route("/map.kml", get(map_kml))
        .route("/timeline", get(timeline))
        .route("/stations", get(stations))
        .route("/live", get(live_ws))
        .route("/events", get(live_sse))
        .route("/openapi.json", get(openapi))
        .route(
            "/session",
            get(session_get).post(session_login).delete(session_logout),
        )
        .merge(crate::tiles::routes());
    let body_limit = shared.cfg.http.max_body_bytes;
    let mut app = Router::new()
        .nest("/api/v1", api)
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route_service(
            "/login",
            tower_http::services::ServeFile::new(web_root.join("login.html")),
        )
        .fallback_service(tower_http::services::ServeDir::new(web_root))
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(axum::middleware::from_fn_with_state(shared.clone(), guard))
        .with_state(shared);
    // Outside the guard: a CORS preflight carries no credentials and must be answered as such.
    if cors {
        app = app.layer(tower_http::cors::CorsLayer::permissive());
    }
    app
}

/// An error body: `{"error": "..."}` with a matching status code.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ApiError {
    #[serde(skip)]
    status: StatusCode,
    /// Label of the refusal in `sarmap_http_refused_total`.
    #[serde(skip)]
    reason: Option<&'static str>,
    /// What went wrong.
    pub error: String,
}

impl ApiError {
    /// An error with `status` (not counted as a refusal).
    pub(crate) fn new(status: StatusCode, error: impl Into<String>) -> Self {
        ApiError {
            status,
            reason: None,
            error: error.into(),
        }
    }

    /// A refusal counted in `sarmap_http_refused_total` under `reason`.
    pub(crate) fn refused(
        status: StatusCode,
        reason: &'static str,
        error: impl Into<String>,
    ) -> Self {
        ApiError {
            status,
            reason: Some(reason),
            error: error.into(),
        }
    }
}

/// The reason a handler gave for a refusal, read by [`guard`] to count it.
#[derive(Debug, Clone, Copy)]
struct RefusalReason(&'static str);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let reason = self.reason;
        let mut r = (self.status, Json(self)).into_response();
        if let Some(reason) = reason {
            r.extensions_mut().insert(RefusalReason(reason));
        }
        r
    }
}

impl From<ActionError> for ApiError {
    fn from(e: ActionError) -> Self {
        let status = match e {
            ActionError::UnknownVictim(_) => StatusCode::NOT_FOUND,
            ActionError::Bad(_) => {
                return ApiError::refused(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    "bad_action",
                    e.to_string(),
                );
            }
            ActionError::Store(_) => StatusCode::SERVICE_UNAVAILABLE,
            ActionError::Closed => StatusCode::SERVICE_UNAVAILABLE,
        };
        ApiError::new(status, e.to_string())
    }
}

/// `GET /api/v1/mission`.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MissionInfo {
    /// Mission id.
    pub mission: String,
    /// WGS84 origin of the ENU frame, if any.
    #[schema(value_type = Option<Object>)]
    pub origin: Option<GeoPoint>,
    /// Frame of every position in this API.
    pub frame: String,
    /// Server start, ns since the Unix epoch.
    pub started_ns: i64,
    /// Entries replayed from the record at start.
    pub replayed_entries: u64,
    /// What the mission record holds now.
    #[schema(value_type = Object)]
    pub record: RecordStats,
    /// Database file.
    pub database: String,
    /// Whether the built-in simulated mission runs.
    pub demo: bool,
    /// Server version.
    pub version: String,
    /// Protocol version.
    pub protocol: u32,
}

#[utoipa::path(get, path = "/api/v1/mission", tag = "mission", responses((status = 200, description = "Mission, frame and record counts", body = MissionInfo)))]
pub(crate) async fn mission(State(s): State<AppState>) -> Json<MissionInfo> {
    Json(MissionInfo {
        mission: s.cfg.mission.clone(),
        origin: s.cfg.origin,
        frame: "ENU metres: x east, y north, z up".into(),
        started_ns: s.started_ns,
        replayed_entries: s.replayed,
        record: s.record_stats(),
        database: s.cfg.store.path.display().to_string(),
        demo: s.cfg.demo.enabled,
        version: env!("CARGO_PKG_VERSION").into(),
        protocol: sarmap_protocol::PROTOCOL_VERSION,
    })
}

#[utoipa::path(get, path = "/api/v1/robots", tag = "map", responses((status = 200, description = "Every robot: last pose, health, counters", body = crate::openapi::RobotsSnapshotDoc)))]
pub(crate) async fn robots(State(s): State<AppState>) -> impl IntoResponse {
    Json(s.robots_snapshot())
}

#[utoipa::path(get, path = "/api/v1/victims", tag = "map", responses((status = 200, description = "Victims on the map", body = crate::openapi::VictimsSnapshotDoc)))]
pub(crate) async fn victims(State(s): State<AppState>) -> impl IntoResponse {
    Json(s.victims_snapshot())
}

#[utoipa::path(get, path = "/api/v1/stations", tag = "map", responses((status = 200, description = "The base stations of a mission shared by several: each one's number, when its map was last heard, whether it is reachable, its victims; and the crew decisions held. A single station answers with `station: null` and no stations", body = crate::mesh::StationsSnapshot)))]
pub(crate) async fn stations(State(s): State<AppState>) -> impl IntoResponse {
    Json(s.stations_snapshot())
}

/// One point of a victim's filtered track.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TrackPoint {
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// Position, ENU metres.
    pub position_enu: [f64; 3],
}

/// `GET /api/v1/victims/{id}`: the victim and its track history.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct VictimDetail {
    /// The victim.
    #[schema(value_type = Object)]
    pub victim: Victim,
    /// Whether the track is live (false: lost, kept frozen on the map).
    pub live: bool,
    /// Filtered positions, oldest first.
    pub history: Vec<TrackPoint>,
}

#[utoipa::path(get, path = "/api/v1/victims/{id}", tag = "map", params(("id" = u64, Path, description = "Victim id")), responses((status = 200, description = "The victim with its track history", body = VictimDetail), (status = 400, description = "The id is not a number", body = ApiError), (status = 404, description = "No such victim", body = ApiError)))]
pub(crate) async fn victim(
    State(s): State<AppState>,
    id: Result<Path<u64>, axum::extract::rejection::PathRejection>,
) -> Result<Json<VictimDetail>, ApiError> {
    let id = victim_id(id)?;
    if let Some(m) = &s.mesh {
        return mesh_victim(&s, m, id);
    }
    let f = s.fusion();
    let v = f
        .victim(id)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no victim with id {id}")))?;
    let history = track_points(f.victim_history(id));
    Ok(Json(VictimDetail {
        victim: v,
        live: f.is_live(id).unwrap_or(false),
        history,
    }))
}

/// A victim's filtered history as the API gives it (none: empty).
fn track_points(h: Option<Vec<(i64, [f64; 3])>>) -> Vec<TrackPoint> {
    h.unwrap_or_default()
        .into_iter()
        .map(|(stamp_ns, position_enu)| TrackPoint {
            stamp_ns,
            position_enu,
        })
        .collect()
}

/// A victim of the mission map: this station's track history where it has a track of it.
fn mesh_victim(
    s: &crate::Shared,
    m: &crate::mesh::Mesh,
    id: u64,
) -> Result<Json<VictimDetail>, ApiError> {
    let v = s
        .victims_snapshot()
        .victims
        .into_iter()
        .find(|v| v.id == id)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no victim with id {id}")))?;
    let own = v
        .stations
        .iter()
        .find(|t| t.station == m.cfg.id)
        .map(|t| t.track);
    let f = s.fusion();
    let history = track_points(own.and_then(|t| f.victim_history(t)));
    // Another station's track is live as far as this station knows: it is on that station's map.
    let live = own.is_none_or(|t| f.is_live(t).unwrap_or(false));
    Ok(Json(VictimDetail {
        victim: v,
        live,
        history,
    }))
}

/// `POST /api/v1/victims/{id}/actions` body.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ActionRequest {
    /// `confirm`, `rescued`, `false_alarm`, `reopen`, `priority` or `note`.
    pub action: String,
    /// For `priority`: `urgent`, `priority` or `routine`.
    #[serde(default)]
    #[schema(value_type = Option<String>)]
    pub priority: Option<Priority>,
    /// For `note`: the text (replaces the previous note; empty clears it).
    #[serde(default)]
    pub text: Option<String>,
    /// Call sign of the crew member (default `crew`; at most 64 bytes, no control characters).
    #[serde(default)]
    pub author: Option<String>,
}

/// Refuses a string a crew sent that is longer than `max` bytes or, for one-line fields,
/// holds control characters (422): the record keeps every action for good.
fn bounded(field: &str, v: &str, max: usize, one_line: bool) -> Result<(), ApiError> {
    if v.len() > max {
        return Err(ApiError::refused(
            StatusCode::UNPROCESSABLE_ENTITY,
            "field_too_long",
            format!("`{field}` is {} bytes; at most {max}", v.len()),
        ));
    }
    if one_line && v.chars().any(char::is_control) {
        return Err(ApiError::refused(
            StatusCode::UNPROCESSABLE_ENTITY,
            "bad_field",
            format!("`{field}` holds control characters"),
        ));
    }
    Ok(())
}

impl ActionRequest {
    fn into_action(self, victim: u64) -> Result<CrewAction, ApiError> {
        if let Some(a) = &self.author {
            bounded("author", a, AUTHOR_MAX_BYTES, true)?;
        }
        if let Some(t) = &self.text {
            bounded("text", t, NOTE_MAX_BYTES, false)?;
        }
        let bad = |m: &str| ApiError::refused(StatusCode::UNPROCESSABLE_ENTITY, "bad_action", m);
        let kind = match self.action.as_str() {
            "confirm" => CrewActionKind::Confirm,
            "rescued" => CrewActionKind::Rescued,
            "false_alarm" => CrewActionKind::FalseAlarm,
            "reopen" => CrewActionKind::Reopen,
            "priority" => CrewActionKind::SetPriority(self.priority.ok_or_else(|| {
                bad("`priority` needs \"priority\": urgent | priority | routine")
            })?),
            "note" => CrewActionKind::Note(self.text.ok_or_else(|| bad("`note` needs \"text\""))?),
            other => {
                // Bounded echo: the answer must not hand a huge string back.
                let shown: String = other.chars().take(32).collect();
                return Err(bad(&format!(
                    "unknown action {shown:?}: confirm | rescued | false_alarm | reopen | priority | note"
                )));
            }
        };
        Ok(CrewAction {
            victim,
            stamp_ns: sarmap_bus::now_ns(),
            author: self.author.unwrap_or_else(|| "crew".into()),
            kind,
        })
    }
}

#[utoipa::path(post, path = "/api/v1/victims/{id}/actions", tag = "crew", params(("id" = u64, Path, description = "Victim id")), request_body = ActionRequest, responses((status = 200, description = "Recorded in the mission record and applied; the updated victim", body = crate::openapi::VictimDoc), (status = 400, description = "Body is not JSON of this shape, or the id is not a number", body = ApiError), (status = 404, description = "No such victim", body = ApiError), (status = 413, description = "Body larger than `http.max_body_bytes`", body = ApiError), (status = 422, description = "Invalid action, or a field beyond its bound (author 64 bytes, text 2000 bytes)", body = ApiError)))]
pub(crate) async fn action(
    State(s): State<AppState>,
    id: Result<Path<u64>, axum::extract::rejection::PathRejection>,
    body: Result<Json<ActionRequest>, axum::extract::rejection::JsonRejection>,
) -> Result<Json<Victim>, ApiError> {
    let id = victim_id(id)?;
    let Json(req) = body.map_err(json_rejection)?;
    let a = req.into_action(id)?;
    Ok(Json(s.crew_action(a).await?))
}

/// A JSON body refused by the extractor: 413 beyond the body limit, else 400.
/// A victim id from the path, or the documented JSON error (axum's own rejection is plain text).
fn victim_id(
    p: Result<Path<u64>, axum::extract::rejection::PathRejection>,
) -> Result<u64, ApiError> {
    p.map(|Path(id)| id).map_err(|e| {
        ApiError::refused(
            StatusCode::BAD_REQUEST,
            "bad_id",
            format!(
                "victim id must be a non-negative integer: {}",
                e.body_text()
            ),
        )
    })
}

fn json_rejection(e: axum::extract::rejection::JsonRejection) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::refused(
            StatusCode::PAYLOAD_TOO_LARGE,
            "body_too_large",
            "request body larger than http.max_body_bytes",
        )
    } else {
        ApiError::refused(StatusCode::BAD_REQUEST, "bad_json", e.body_text())
    }
}

#[utoipa::path(get, path = "/api/v1/terrain", tag = "map", responses((status = 200, description = "Terrain elevation grid", body = crate::openapi::TerrainSnapshotDoc), (status = 404, description = "No terrain mapped yet", body = ApiError)))]
pub(crate) async fn terrain(State(s): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    s.terrain_snapshot().map(Json).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "no terrain mapped yet (no marker sightings)",
        )
    })
}

#[utoipa::path(get, path = "/api/v1/map.geojson", tag = "export", responses((status = 200, description = "GeoJSON FeatureCollection of victims and robots (WGS84 with a mission origin, else ENU metres: see `sarmap:frame`)", content_type = "application/geo+json", body = crate::openapi::GeoJsonDoc)))]
pub(crate) async fn map_geojson(State(s): State<AppState>) -> Response {
    let v = s.victims_snapshot();
    let r = s.robots_snapshot();
    // The export crate's document, so the live map and `sarmap export --format geojson` name
    // every property the same way.
    let frame = s.cfg.origin.map(crate::geojson::enu_frame);
    let mut view = sarmap_export::MapView::new(&v).with_robots(&r);
    if let Some(f) = &frame {
        view = view.with_origin(f);
    }
    match sarmap_export::geojson(&view) {
        Ok(body) => ([(header::CONTENT_TYPE, "application/geo+json")], Json(body)).into_response(),
        Err(e) => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

#[utoipa::path(get, path = "/api/v1/terrain.geojson", tag = "map", responses((status = 200, description = "Terrain cells with data as GeoJSON polygons with elevation and sigma (WGS84 with a mission origin, else ENU metres: see `sarmap:frame`)", content_type = "application/geo+json", body = crate::openapi::GeoJsonDoc), (status = 404, description = "No terrain mapped yet", body = ApiError)))]
pub(crate) async fn terrain_geojson(
    State(s): State<AppState>,
) -> Result<impl IntoResponse, ApiError> {
    let t = s.terrain_snapshot().ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "no terrain mapped yet (no marker sightings)",
        )
    })?;
    let body = crate::geojson::terrain_cells(s.cfg.origin, &t);
    Ok(([(header::CONTENT_TYPE, "application/geo+json")], Json(body)))
}

/// Query of `GET /api/v1/timeline`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub(crate) struct TimelineQuery {
    /// Instant to rebuild the map at, ns since the Unix epoch; absent: the record's time span.
    at: Option<i64>,
}

#[utoipa::path(get, path = "/api/v1/timeline", tag = "map", params(TimelineQuery), responses((status = 200, description = "Without `at`: `{start_ns, end_ns}` of the mission record. With `at`: `{at_ns, victims: VictimsSnapshot, robots: RobotsSnapshot}`, the map rebuilt from the record as it stood then (from the nearest snapshot at or before `at`: cost is the replay of the entries after it)", body = Object), (status = 400, description = "`at` is not an integer (ns since the Unix epoch)", body = ApiError), (status = 500, description = "The record could not be read or replayed", body = ApiError)))]
pub(crate) async fn timeline(
    State(s): State<AppState>,
    Query(q): Query<TimelineQuery>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let cfg = s.cfg.clone();
    let shared = s.clone();
    // Replaying the record is CPU and disk work: keep it off the async workers.
    let result = tokio::task::spawn_blocking(move || -> Result<serde_json::Value, String> {
        match q.at {
            None => {
                let store =
                    sarmap_store::Store::open_for_reading(&cfg.store.path, cfg.store.durability)
                        .map_err(|e| e.to_string())?;
                let first = store.read_after(0, 1).map_err(|e| e.to_string())?;
                let start_ns = first.first().and_then(|r| match &r.entry {
                    sarmap_store::Entry::Observation(o) => Some(o.recv_ns),
                    sarmap_store::Entry::Tick { now_ns } => Some(*now_ns),
                    sarmap_store::Entry::CrewAction { .. } => None,
                });
                let end_ns = sarmap_bus::now_ns();
                Ok(serde_json::json!({ "start_ns": start_ns.unwrap_or(end_ns), "end_ns": end_ns }))
            }
            Some(at) => {
                // From the nearest snapshot at or before `at`: the cost is the replay after it.
                let (f, _) = crate::rebuild_with(&cfg, Some(at), &shared.metrics)
                    .map_err(|e| e.to_string())?;
                let metrics = crate::metrics::Metrics::default();
                Ok(serde_json::json!({
                    "at_ns": at,
                    "victims": crate::snapshot_victims(&cfg.mission, &f),
                    "robots": crate::snapshot_robots(&cfg, &metrics, &f),
                }))
            }
        }
    })
    .await
    .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    result.map(Json).map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("rebuilding from the record: {e}"),
        )
    })
}

#[utoipa::path(get, path = "/api/v1/map.kml", tag = "export", responses((status = 200, description = "KML document of victims and robots in WGS84 (Google Earth, ATAK; the target of `sarmap export --format kml-link`)", content_type = "application/vnd.google-earth.kml+xml", body = String), (status = 409, description = "the mission has no WGS84 origin, and KML is WGS84 only", body = ApiError)))]
pub(crate) async fn map_kml(State(s): State<AppState>) -> Response {
    // Refuse by configuration, not by content: a network link polling an empty map would
    // otherwise get 200 until the first victim appears and 409 after.
    let Some(o) = s.cfg.origin else {
        return ApiError::new(
            StatusCode::CONFLICT,
            "KML is WGS84 only and this mission has no origin: set `origin` in the server config",
        )
        .into_response();
    };
    let v = s.victims_snapshot();
    let r = s.robots_snapshot();
    let frame = crate::geojson::enu_frame(o);
    let view = sarmap_export::MapView::new(&v)
        .with_robots(&r)
        .with_origin(&frame);
    match sarmap_export::kml(&view) {
        Ok(body) => (
            [(header::CONTENT_TYPE, "application/vnd.google-earth.kml+xml")],
            body,
        )
            .into_response(),
        Err(e) => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

/// The current map as live messages (sent first on every live connection).
fn initial(s: &Shared) -> Vec<Arc<str>> {
    let mut msgs = vec![
        LiveMessage::Victims(s.victims_snapshot()),
        LiveMessage::Robots(s.robots_snapshot()),
    ];
    if let Some(t) = s.terrain_snapshot() {
        msgs.push(LiveMessage::Terrain(t));
    }
    msgs.iter()
        .filter_map(|m| serde_json::to_string(m).ok().map(Arc::from))
        .collect()
}

#[utoipa::path(get, path = "/api/v1/live", tag = "live", responses((status = 101, description = "WebSocket: JSON text messages {\"type\": \"victims\"|\"robots\"|\"terrain\", \"data\": snapshot}; the current map first, then every change (bounded rate)")))]
pub(crate) async fn live_ws(State(s): State<AppState>, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |socket| ws_session(s, socket))
}

async fn ws_session(s: AppState, mut socket: WebSocket) {
    // Subscribe before the initial snapshot so no change falls between the two.
    let mut rx = s.live.subscribe();
    s.metrics.live_clients.fetch_add(1, Ordering::Relaxed);
    let result: Result<(), axum::Error> = async {
        for m in initial(&s) {
            socket.send(WsMessage::Text(m.as_ref().into())).await?;
        }
        loop {
            tokio::select! {
                msg = rx.recv() => match msg {
                    Ok(m) => socket.send(WsMessage::Text(m.as_ref().into())).await?,
                    // A slow client skips intermediate snapshots: the next one is complete.
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return Ok(()),
                },
                incoming = socket.recv() => match incoming {
                    Some(Ok(WsMessage::Close(_))) | None | Some(Err(_)) => return Ok(()),
                    Some(Ok(_)) => {}
                },
            }
        }
    }
    .await;
    if let Err(e) = result {
        tracing::debug!("websocket closed: {e}");
    }
    s.metrics.live_clients.fetch_sub(1, Ordering::Relaxed);
}

#[utoipa::path(get, path = "/api/v1/events", tag = "live", responses((status = 200, description = "Server-sent events: the same JSON messages as /api/v1/live", content_type = "text/event-stream")))]
pub(crate) async fn live_sse(State(s): State<AppState>) -> impl IntoResponse {
    let rx = s.live.subscribe();
    let first = initial(&s);
    s.metrics.live_clients.fetch_add(1, Ordering::Relaxed);
    let guard = ClientGuard(s.clone());
    let head = futures::stream::iter(
        first
            .into_iter()
            .map(|m| Ok::<_, std::convert::Infallible>(Event::default().data(m.as_ref()))),
    );
    let tail = futures::stream::unfold((rx, guard), |(mut rx, guard)| async move {
        loop {
            match rx.recv().await {
                Ok(m) => return Some((Ok(Event::default().data(m.as_ref())), (rx, guard))),
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    });
    Sse::new(futures::StreamExt::chain(head, tail)).keep_alive(KeepAlive::default())
}

/// Decrements the live-client gauge when an SSE stream is dropped.
struct ClientGuard(AppState);
impl Drop for ClientGuard {
    fn drop(&mut self) {
        self.0.metrics.live_clients.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Body of `GET /healthz`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub(crate) struct Health {
    /// `ok`, or `read_only` when the mission record cannot be written (reads only, 503).
    status: &'static str,
    /// The mission name.
    mission: String,
    /// Sequence number of the newest entry in the mission record (0 when empty).
    record_last_seq: i64,
    /// Why the record cannot be written, when it cannot.
    #[serde(skip_serializing_if = "Option::is_none")]
    record_error: Option<String>,
}

#[utoipa::path(get, path = "/healthz", tag = "operations", responses((status = 200, description = "Alive", body = Health), (status = 503, description = "Alive but the mission record cannot be written (read-only until it can; `record_error` says why)", body = Health)))]
pub(crate) async fn healthz(State(s): State<AppState>) -> impl IntoResponse {
    let st = s.record_stats();
    // A record that cannot be written is a degraded service (reads only): 503, with the cause.
    let record_error = s.record_error();
    let status = if record_error.is_some() {
        StatusCode::SERVICE_UNAVAILABLE
    } else {
        StatusCode::OK
    };
    (
        status,
        Json(Health {
            status: if record_error.is_some() {
                "read_only"
            } else {
                "ok"
            },
            mission: s.cfg.mission.clone(),
            record_last_seq: st.last_seq,
            record_error,
        }),
    )
}

#[utoipa::path(get, path = "/metrics", tag = "operations", responses((status = 200, description = "Prometheus text exposition", content_type = "text/plain")))]
pub(crate) async fn metrics(State(s): State<AppState>) -> impl IntoResponse {
    s.sync_queue_metrics();
    let mut body = s.metrics.render();
    // Formatted under the lock: a clone would copy every robot's counters per scrape.
    crate::metrics::render_fusion(&mut body, s.fusion().counters());
    s.auth.render_metrics(&mut body);
    if let Some(t) = &s.tiles {
        t.render_metrics(&mut body);
    }
    s.tak.render(&mut body);
    if let Some(m) = &s.mesh {
        m.render(&mut body);
    }
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        body,
    )
}

pub(crate) async fn openapi() -> impl IntoResponse {
    Json(crate::openapi::document())
}

/// What a request needs to pass [`guard`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Need {
    /// Nothing: `/healthz`, the UI's files, the login page, the OpenAPI document, preflights.
    Open,
    /// `POST /api/v1/session`: a token in the body, the Origin rule, the failure budget.
    Login,
    /// `GET /api/v1/session`: says who the caller is.
    Whoami,
    /// `DELETE /api/v1/session`: any principal.
    Logout,
    /// A viewer (or `auth.anonymous_viewer`).
    Read,
    /// A viewer and the Origin rule (WebSocket upgrade, SSE).
    Live,
    /// An operator, the Origin rule, the write budget.
    Write,
}

fn need(method: &Method, path: &str) -> Need {
    if method == Method::OPTIONS {
        return Need::Open;
    }
    if path == "/api/v1/session" {
        return match *method {
            Method::POST => Need::Login,
            Method::DELETE => Need::Logout,
            _ => Need::Whoami,
        };
    }
    if method != Method::GET && method != Method::HEAD {
        return Need::Write;
    }
    if path == "/api/v1/live" || path == "/api/v1/events" {
        return Need::Live;
    }
    if (path.starts_with("/api/") && path != "/api/v1/openapi.json") || path == "/metrics" {
        return Need::Read;
    }
    Need::Open
}

/// The client's address, put on every request by [`guard`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct ClientAddr(IpAddr);

/// Who the request acts as (`None`: no credentials), put on every request by [`guard`].
#[derive(Debug, Clone)]
pub(crate) struct Caller(Option<Principal>);

fn cookie_value<'a>(h: &'a HeaderMap, name: &str) -> Option<&'a str> {
    h.get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == name)
        .map(|(_, v)| v)
}

fn unauthorized(reason: &'static str, msg: impl Into<String>) -> ApiError {
    ApiError::refused(StatusCode::UNAUTHORIZED, reason, msg)
}

/// The principal of the request's credentials: a bearer token, else the session cookie.
fn credentials(s: &Shared, h: &HeaderMap, client: IpAddr) -> Result<Option<Principal>, ApiError> {
    if let Some(v) = h.get(header::AUTHORIZATION) {
        let v = v.to_str().unwrap_or("");
        let Some(token) = v
            .strip_prefix("Bearer ")
            .or_else(|| v.strip_prefix("bearer "))
        else {
            s.auth.failed(client);
            return Err(unauthorized(
                "bad_credentials",
                "Authorization must be `Bearer <token>`",
            ));
        };
        return match s.auth.authenticate_bearer(client, token.trim()) {
            Ok(p) => Ok(Some(p)),
            Err(Refusal::RateLimited) => Err(ApiError::refused(
                StatusCode::TOO_MANY_REQUESTS,
                "rate_limited_auth",
                "too many failed authentications from this address; wait a minute",
            )),
            Err(Refusal::BadToken) => Err(unauthorized("bad_token", "unknown token")),
        };
    }
    if let Some(id) = cookie_value(h, COOKIE) {
        return match s.auth.session(id) {
            Some(p) => Ok(Some(p)),
            None => Err(unauthorized(
                "session_expired",
                "session expired or unknown (the server may have restarted): open the login link again",
            )),
        };
    }
    Ok(None)
}

/// The Origin rule: a browser's request that changes something, logs in or opens the live
/// push must come from this server's own origin or one in `http.allowed_origins`. Requests
/// without `Origin` are not from a browser page (browsers send it on all of these), except a
/// cookie write, which must name its origin. With `http.cors_any_origin` a bearer-token request
/// may come from any origin: a foreign page cannot hold the token, and never gets the cookie.
fn check_origin(s: &Shared, req: &Request, need: Need) -> Result<(), ApiError> {
    let h = req.headers();
    let bearer = h.contains_key(header::AUTHORIZATION);
    let Some(origin) = h.get(header::ORIGIN) else {
        let cookie_write = matches!(need, Need::Write | Need::Logout)
            && !bearer
            && cookie_value(h, COOKIE).is_some();
        if cookie_write {
            return Err(ApiError::refused(
                StatusCode::FORBIDDEN,
                "missing_origin",
                "a write with the session cookie must carry an Origin header",
            ));
        }
        return Ok(());
    };
    if bearer && s.cfg.http.cors_any_origin {
        return Ok(());
    }
    let origin = origin.to_str().unwrap_or("");
    let host = h
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .or_else(|| req.uri().authority().map(|a| a.as_str()))
        .unwrap_or("");
    let own = !host.is_empty()
        && (origin.strip_prefix("http://") == Some(host)
            || origin.strip_prefix("https://") == Some(host));
    if own || s.cfg.http.allowed_origins.iter().any(|a| a == origin) {
        return Ok(());
    }
    let shown: String = origin.chars().take(100).collect();
    Err(ApiError::refused(
        StatusCode::FORBIDDEN,
        "bad_origin",
        format!("origin {shown:?} is neither this server's nor in http.allowed_origins"),
    ))
}

/// Admits a request or says why not; on admission the caller is put on the request.
fn admit(s: &Shared, req: &mut Request, client: IpAddr, need: Need) -> Result<(), ApiError> {
    req.extensions_mut().insert(ClientAddr(client));
    if need == Need::Open {
        req.extensions_mut().insert(Caller(None));
        return Ok(());
    }
    if matches!(need, Need::Login | Need::Live | Need::Write | Need::Logout) {
        check_origin(s, req, need)?;
    }
    if need == Need::Login {
        // The token is in the body: the handler checks it and the failure budget.
        req.extensions_mut().insert(Caller(None));
        return Ok(());
    }
    let who = credentials(s, req.headers(), client)?;
    let anonymous = s.auth.cfg.anonymous_viewer;
    let missing = || {
        unauthorized(
            "no_credentials",
            "sign in: open the login link, or send `Authorization: Bearer <token>`",
        )
    };
    match need {
        Need::Read | Need::Live if who.is_none() && !anonymous => return Err(missing()),
        Need::Logout if who.is_none() => return Err(missing()),
        Need::Write => {
            let Some(p) = &who else {
                return Err(missing());
            };
            if p.role < Role::Operator {
                return Err(ApiError::refused(
                    StatusCode::FORBIDDEN,
                    "forbidden_role",
                    format!(
                        "`{}` is a {}: writing needs an operator",
                        p.name,
                        p.role.as_str()
                    ),
                ));
            }
            if !s.auth.take_write(&p.name) {
                return Err(ApiError::refused(
                    StatusCode::TOO_MANY_REQUESTS,
                    "rate_limited_writes",
                    format!(
                        "`{}` used its {} writes per minute (auth.writes_per_minute); wait",
                        p.name, s.auth.cfg.writes_per_minute
                    ),
                ));
            }
        }
        _ => {}
    }
    req.extensions_mut().insert(Caller(who));
    Ok(())
}

/// The Content-Security-Policy of every response. Scripts only from the server's own files
/// (the UI has no inline script); inline *styles* are allowed because the UI colours markers
/// and rows per status in `style` attributes; `data:` images for the terrain layer.
const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'";

/// Crew access for every request: admits it or refuses it, then counts any refusal (also the
/// handlers' 413 and 422), gives every 4xx a JSON `{"error"}` body, and sets the security
/// headers on every response.
async fn guard(State(s): State<AppState>, mut req: Request, next: Next) -> Response {
    let client = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0.ip())
        .unwrap_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED));
    let path = req.uri().path().to_string();
    let need = need(req.method(), &path);
    let mut resp = match admit(&s, &mut req, client, need) {
        Ok(()) => next.run(req).await,
        Err(e) => e.into_response(),
    };
    let status = resp.status();
    let json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if status.is_client_error() && !json {
        // Refusals from outside the handlers (axum's own 405, 415, the static files' 404)
        // get the API's error shape too.
        let reason = resp.extensions().get::<RefusalReason>().copied();
        let (_, body) = resp.into_parts();
        let text = axum::body::to_bytes(body, 4096)
            .await
            .map(|b| String::from_utf8_lossy(&b).trim().to_string())
            .unwrap_or_default();
        let text = if text.is_empty() {
            status.canonical_reason().unwrap_or("refused").to_string()
        } else {
            text
        };
        let mut e = ApiError::new(status, text);
        e.reason = reason.map(|r| r.0);
        resp = e.into_response();
    }
    if matches!(status.as_u16(), 401 | 403 | 413 | 422 | 429) {
        let reason = resp
            .extensions()
            .get::<RefusalReason>()
            .map(|r| r.0)
            .unwrap_or(match status.as_u16() {
                401 => "unauthorized",
                403 => "forbidden",
                413 => "body_too_large",
                422 => "unprocessable",
                _ => "rate_limited",
            });
        s.auth.refused(status.as_u16(), reason, client, &path);
    }
    let h = resp.headers_mut();
    if status == StatusCode::UNAUTHORIZED {
        h.insert(
            header::WWW_AUTHENTICATE,
            HeaderValue::from_static("Bearer realm=\"sarmap\""),
        );
    }
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    if path.starts_with("/api/") && !h.contains_key(header::CACHE_CONTROL) {
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    }
    resp
}

/// `POST /api/v1/session` body.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LoginRequest {
    /// The token (the login link carries it after `#token=`).
    pub token: String,
}

/// Who the caller is.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SessionInfo {
    /// Token name (`operator` for the operator token file's token; `anonymous` without one).
    pub name: String,
    /// `viewer` or `operator`.
    pub role: Role,
    /// `cookie`, `bearer` or `anonymous`.
    pub via: String,
}

impl SessionInfo {
    fn of(p: &Principal) -> Self {
        SessionInfo {
            name: p.name.clone(),
            role: p.role,
            via: if p.via_cookie { "cookie" } else { "bearer" }.into(),
        }
    }
}

#[utoipa::path(get, path = "/api/v1/session", tag = "access", responses((status = 200, description = "Who the caller is", body = SessionInfo), (status = 401, description = "Not signed in, or the session expired", body = ApiError)))]
pub(crate) async fn session_get(
    State(s): State<AppState>,
    axum::Extension(Caller(who)): axum::Extension<Caller>,
) -> Result<Json<SessionInfo>, ApiError> {
    match who {
        Some(p) => Ok(Json(SessionInfo::of(&p))),
        None if s.auth.cfg.anonymous_viewer => Ok(Json(SessionInfo {
            name: "anonymous".into(),
            role: Role::Viewer,
            via: "anonymous".into(),
        })),
        None => Err(unauthorized("no_credentials", "not signed in")),
    }
}

#[utoipa::path(post, path = "/api/v1/session", tag = "access", request_body = LoginRequest, responses((status = 200, description = "Signed in: sets the session cookie (HttpOnly, SameSite=Strict, Path=/)", body = SessionInfo), (status = 401, description = "Unknown token", body = ApiError), (status = 403, description = "Origin not this server's", body = ApiError), (status = 429, description = "Too many failed authentications from this address", body = ApiError)))]
pub(crate) async fn session_login(
    State(s): State<AppState>,
    axum::Extension(ClientAddr(client)): axum::Extension<ClientAddr>,
    body: Result<Json<LoginRequest>, axum::extract::rejection::JsonRejection>,
) -> Result<Response, ApiError> {
    if !s.auth.may_try(client) {
        return Err(ApiError::refused(
            StatusCode::TOO_MANY_REQUESTS,
            "rate_limited_auth",
            "too many failed authentications from this address; wait a minute",
        ));
    }
    let Json(req) = body.map_err(json_rejection)?;
    let Some((role, name)) = s.auth.verify_token(req.token.trim()) else {
        s.auth.failed(client);
        return Err(unauthorized("bad_token", "unknown token"));
    };
    let id = s
        .auth
        .open_session(&name)
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    let cookie = HeaderValue::from_str(&s.auth.cookie(&id))
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    let info = SessionInfo {
        name,
        role,
        via: "cookie".into(),
    };
    Ok(([(header::SET_COOKIE, cookie)], Json(info)).into_response())
}

#[utoipa::path(delete, path = "/api/v1/session", tag = "access", responses((status = 200, description = "Signed out: the session ends and its cookie is cleared"), (status = 401, description = "Not signed in", body = ApiError)))]
pub(crate) async fn session_logout(State(s): State<AppState>, headers: HeaderMap) -> Response {
    if let Some(id) = cookie_value(&headers, COOKIE) {
        s.auth.close_session(id);
    }
    let clear = HeaderValue::from_str(&s.auth.clear_cookie())
        .unwrap_or_else(|_| HeaderValue::from_static("sarmap_session=; Max-Age=0; Path=/"));
    (
        [(header::SET_COOKIE, clear)],
        Json(serde_json::json!({"signed_out": true})),
    )
        .into_response()
}

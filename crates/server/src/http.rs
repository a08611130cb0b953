//! The HTTP API (axum): REST under `/api/v1`, live push over WebSocket and SSE, `/healthz`,
//! Prometheus `/metrics`, and the browser UI's static files at `/`.

use crate::{ActionError, LiveMessage, Shared};
use axum::extract::ws::{Message as WsMessage, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use sarmap_fusion::{CrewAction, CrewActionKind};
use sarmap_protocol::{GeoPoint, Priority, Victim};
use sarmap_store::RecordStats;
use serde::{Deserialize, Serialize};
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
        .route("/live", get(live_ws))
        .route("/events", get(live_sse))
        .route("/openapi.json", get(openapi));
    let mut app = Router::new()
        .nest("/api/v1", api)
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .fallback_service(tower_http::services::ServeDir::new(web_root))
        .with_state(shared);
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
    /// What went wrong.
    pub error: String,
}

impl ApiError {
    fn new(status: StatusCode, error: impl Into<String>) -> Self {
        ApiError {
            status,
            error: error.into(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(self)).into_response()
    }
}

impl From<ActionError> for ApiError {
    fn from(e: ActionError) -> Self {
        let status = match e {
            ActionError::UnknownVictim(_) => StatusCode::NOT_FOUND,
            ActionError::Bad(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ActionError::Store(_) => StatusCode::INTERNAL_SERVER_ERROR,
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

#[utoipa::path(get, path = "/api/v1/victims/{id}", tag = "map", params(("id" = u64, Path, description = "Victim id")), responses((status = 200, description = "The victim with its track history", body = VictimDetail), (status = 404, description = "No such victim", body = ApiError)))]
pub(crate) async fn victim(
    State(s): State<AppState>,
    Path(id): Path<u64>,
) -> Result<Json<VictimDetail>, ApiError> {
    let f = s.fusion();
    let v = f
        .victim(id)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no victim with id {id}")))?;
    let history = f
        .victim_history(id)
        .unwrap_or_default()
        .into_iter()
        .map(|(stamp_ns, position_enu)| TrackPoint {
            stamp_ns,
            position_enu,
        })
        .collect();
    Ok(Json(VictimDetail {
        victim: v,
        live: f.is_live(id).unwrap_or(false),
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
    /// Call sign of the crew member (default `crew`).
    #[serde(default)]
    pub author: Option<String>,
}

impl ActionRequest {
    fn into_action(self, victim: u64) -> Result<CrewAction, ApiError> {
        let bad = |m: &str| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, m);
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
                return Err(bad(&format!(
                    "unknown action {other:?}: confirm | rescued | false_alarm | reopen | priority | note"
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

#[utoipa::path(post, path = "/api/v1/victims/{id}/actions", tag = "crew", params(("id" = u64, Path, description = "Victim id")), request_body = ActionRequest, responses((status = 200, description = "Recorded in the mission record and applied; the updated victim", body = crate::openapi::VictimDoc), (status = 400, description = "Body is not JSON of this shape", body = ApiError), (status = 404, description = "No such victim", body = ApiError), (status = 422, description = "Invalid action", body = ApiError)))]
pub(crate) async fn action(
    State(s): State<AppState>,
    Path(id): Path<u64>,
    body: Result<Json<ActionRequest>, axum::extract::rejection::JsonRejection>,
) -> Result<Json<Victim>, ApiError> {
    let Json(req) = body.map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, e.body_text()))?;
    let a = req.into_action(id)?;
    Ok(Json(s.crew_action(a).await?))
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
pub(crate) async fn map_geojson(State(s): State<AppState>) -> impl IntoResponse {
    let v = s.victims_snapshot();
    let r = s.robots_snapshot();
    let body = crate::geojson::map(s.cfg.origin, &v, &r);
    ([(header::CONTENT_TYPE, "application/geo+json")], Json(body))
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

#[utoipa::path(get, path = "/api/v1/timeline", tag = "map", params(TimelineQuery), responses((status = 200, description = "Without `at`: `{start_ns, end_ns}` of the mission record. With `at`: `{at_ns, victims: VictimsSnapshot, robots: RobotsSnapshot}`, the map rebuilt from the record as it stood then (cost grows with the record)", body = Object)))]
pub(crate) async fn timeline(
    State(s): State<AppState>,
    Query(q): Query<TimelineQuery>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let cfg = s.cfg.clone();
    // Replaying the record is CPU and disk work: keep it off the async workers.
    let result = tokio::task::spawn_blocking(move || -> Result<serde_json::Value, String> {
        match q.at {
            None => {
                let store = sarmap_store::Store::open(&cfg.store.path, cfg.store.durability)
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
                let f = crate::rebuild_from_record(&cfg, Some(at)).map_err(|e| e.to_string())?;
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

#[utoipa::path(get, path = "/healthz", tag = "operations", responses((status = 200, description = "Alive")))]
pub(crate) async fn healthz(State(s): State<AppState>) -> impl IntoResponse {
    let st = s.record_stats();
    Json(
        serde_json::json!({"status": "ok", "mission": s.cfg.mission, "record_last_seq": st.last_seq}),
    )
}

#[utoipa::path(get, path = "/metrics", tag = "operations", responses((status = 200, description = "Prometheus text exposition", content_type = "text/plain")))]
pub(crate) async fn metrics(State(s): State<AppState>) -> impl IntoResponse {
    s.sync_queue_metrics();
    let mut body = s.metrics.render();
    // Formatted under the lock: a clone would copy every robot's counters per scrape.
    crate::metrics::render_fusion(&mut body, s.fusion().counters());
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

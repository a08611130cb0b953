//! The crew UI's base map: raster tiles from an MBTiles file the user supplies (`[map] tiles`),
//! served at `GET /api/v1/tiles/{z}/{x}/{y}` with their metadata at `GET /api/v1/tiles.json`.
//!
//! MBTiles (<https://github.com/mapbox/mbtiles-spec>, 1.3) is one SQLite file: a `metadata`
//! table of `name`/`value` rows and a `tiles` table (or view) of `zoom_level`, `tile_column`,
//! `tile_row`, `tile_data`, in the Web-Mercator tile grid (EPSG:3857) with TMS rows (row 0 is
//! the south edge). The API speaks XYZ rows (row 0 north, as web maps do), so the row is
//! flipped here. Only raster tiles (`png`, `jpg`, `webp`) are served: vector tiles (`pbf`)
//! would need a renderer in the UI, and the file is refused at start with that reason.
//!
//! The file is opened read-only once at start and checked there (a SQLite file, both tables,
//! a raster format, at least one tile), so a bad file stops `sarmap serve` with its reason
//! instead of answering errors later.

use crate::Shared;
use crate::http::ApiError;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::{Json, Router, routing::get};
use rusqlite::{Connection, OpenFlags, OptionalExtension};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path as FsPath, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use thiserror::Error;

/// The `[map]` table: the crew UI's base map.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// Raster MBTiles file drawn under the victims in the crew UI (none: the metre grid only).
    pub tiles: Option<PathBuf>,
}

/// Why a tile file was refused at start.
#[derive(Debug, Error)]
pub enum TilesError {
    /// The file is missing, unreadable, or not an SQLite database.
    #[error("map.tiles {path}: cannot be read as an MBTiles (SQLite) file: {detail}")]
    Open {
        /// File.
        path: PathBuf,
        /// What SQLite or the OS said.
        detail: String,
    },
    /// The file is SQLite but not an MBTiles file of a kind the UI can draw.
    #[error("map.tiles {path}: {reason}")]
    Unusable {
        /// File.
        path: PathBuf,
        /// What is wrong (missing table, vector tiles, bad metadata, no tiles).
        reason: String,
    },
}

/// A raster tile format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TileFormat {
    /// PNG.
    Png,
    /// JPEG (MBTiles `jpg`).
    Jpg,
    /// WebP.
    Webp,
}

impl TileFormat {
    /// The HTTP content type of a tile of this format.
    pub fn content_type(self) -> &'static str {
        match self {
            TileFormat::Png => "image/png",
            TileFormat::Jpg => "image/jpeg",
            TileFormat::Webp => "image/webp",
        }
    }

    /// The format of an encoded image by its first bytes, if it is a raster one served here.
    fn sniff(b: &[u8]) -> Option<TileFormat> {
        if b.starts_with(b"\x89PNG\r\n\x1a\n") {
            Some(TileFormat::Png)
        } else if b.starts_with(&[0xff, 0xd8, 0xff]) {
            Some(TileFormat::Jpg)
        } else if b.len() >= 12 && &b[..4] == b"RIFF" && &b[8..12] == b"WEBP" {
            Some(TileFormat::Webp)
        } else {
            None
        }
    }
}

/// `GET /api/v1/tiles.json`: what the tile file covers (TileJSON 3.0.0 names where they exist).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TileInfo {
    /// TileJSON version these fields follow.
    pub tilejson: String,
    /// URL template of the tiles (XYZ rows: row 0 is the north edge).
    pub tiles: Vec<String>,
    /// Always `xyz` in this API (the file's TMS rows are flipped by the server).
    pub scheme: String,
    /// Tile encoding.
    pub format: TileFormat,
    /// Least zoom level with tiles.
    pub minzoom: u8,
    /// Greatest zoom level with tiles.
    pub maxzoom: u8,
    /// WGS84 bounds `[west, south, east, north]`, degrees: the metadata's, else those of the
    /// tiles at `minzoom`.
    pub bounds: [f64; 4],
    /// The file's `name`, if any.
    pub name: Option<String>,
    /// The file's `attribution` (show it with the map), if any.
    pub attribution: Option<String>,
    /// The file's `description`, if any.
    pub description: Option<String>,
}

/// An opened tile file.
pub struct Tiles {
    path: PathBuf,
    conn: Mutex<Connection>,
    info: TileInfo,
    /// Tiles answered.
    pub served: AtomicU64,
    /// Tile requests with no tile in the file (404).
    pub missing: AtomicU64,
    /// Tile reads that failed (500): the file changed or broke under the server.
    pub errors: AtomicU64,
}

impl std::fmt::Debug for Tiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tiles")
            .field("path", &self.path)
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

/// Highest zoom level accepted in a request (a 2^30 grid already has sub-millimetre tiles).
const MAX_ZOOM: u8 = 30;

impl Tiles {
    /// Opens `path` read-only and checks it is a raster MBTiles file with at least one tile.
    pub fn open(path: &FsPath) -> Result<Tiles, TilesError> {
        let open_err = |detail: String| TilesError::Open {
            path: path.to_path_buf(),
            detail,
        };
        let unusable = |reason: String| TilesError::Unusable {
            path: path.to_path_buf(),
            reason,
        };
        // SQLite would make an empty database at a missing path if it were opened read-write;
        // read-only it fails, but with a vaguer message than the OS gives.
        let meta = std::fs::metadata(path).map_err(|e| open_err(e.to_string()))?;
        if !meta.is_file() {
            return Err(open_err("not a regular file".into()));
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| open_err(e.to_string()))?;
        // SQLite reads the header lazily: the first query is what tells a non-database.
        let mut tables = BTreeMap::new();
        {
            let mut st = conn
                .prepare("SELECT name, type FROM sqlite_master WHERE name IN ('metadata', 'tiles')")
                .map_err(|e| open_err(e.to_string()))?;
            let rows = st
                .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)))
                .map_err(|e| open_err(e.to_string()))?;
            for row in rows {
                let (name, kind) = row.map_err(|e| open_err(e.to_string()))?;
                tables.insert(name, kind);
            }
        }
        for t in ["metadata", "tiles"] {
            if !tables.contains_key(t) {
                return Err(unusable(format!(
                    "no `{t}` table: not an MBTiles file (https://github.com/mapbox/mbtiles-spec)"
                )));
            }
        }
        let mut md = BTreeMap::new();
        {
            let mut st = conn
                .prepare("SELECT name, value FROM metadata")
                .map_err(|e| unusable(format!("reading `metadata`: {e}")))?;
            let rows = st
                .query_map([], |r| {
                    // Values of other types (a number written as a number) are read as text.
                    let v: rusqlite::types::Value = r.get(1)?;
                    let text = match v {
                        rusqlite::types::Value::Text(s) => Some(s),
                        rusqlite::types::Value::Integer(i) => Some(i.to_string()),
                        rusqlite::types::Value::Real(f) => Some(f.to_string()),
                        _ => None,
                    };
                    Ok((r.get::<_, String>(0)?, text))
                })
                .map_err(|e| unusable(format!("reading `metadata`: {e}")))?;
            for row in rows {
                let (k, v) = row.map_err(|e| unusable(format!("reading `metadata`: {e}")))?;
                if let Some(v) = v {
                    md.insert(k, v);
                }
            }
        }
        // One MIN and one MAX per subquery: SQLite answers each from the end of the spec's
        // (zoom_level, tile_column, tile_row) index instead of scanning a large file at start
        // (a COUNT, or both in one SELECT, reads every row). Both are NULL without tiles.
        let (minz, maxz): (Option<i64>, Option<i64>) = conn
            .query_row(
                "SELECT (SELECT MIN(zoom_level) FROM tiles), (SELECT MAX(zoom_level) FROM tiles)",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(|e| unusable(format!("reading `tiles`: {e}")))?;
        let (Some(minz), Some(maxz)) = (minz, maxz) else {
            return Err(unusable("the `tiles` table holds no tiles".into()));
        };
        let zoom = |key: &str, v: i64| -> Result<u8, TilesError> {
            u8::try_from(v)
                .ok()
                .filter(|z| *z <= MAX_ZOOM)
                .ok_or_else(|| unusable(format!("{key} {v}: must be a zoom level in 0..=30")))
        };
        let md_zoom = |key: &str| -> Result<Option<u8>, TilesError> {
            match md.get(key) {
                None => Ok(None),
                Some(v) => {
                    let n: i64 = v.trim().parse().map_err(|_| {
                        unusable(format!("metadata {key} {v:?}: not an integer zoom level"))
                    })?;
                    Ok(Some(zoom(&format!("metadata {key}"), n)?))
                }
            }
        };
        let minzoom = md_zoom("minzoom")?.unwrap_or(zoom("tiles zoom_level", minz)?);
        let maxzoom = md_zoom("maxzoom")?.unwrap_or(zoom("tiles zoom_level", maxz)?);
        if minzoom > maxzoom {
            return Err(unusable(format!(
                "minzoom {minzoom} is above maxzoom {maxzoom}"
            )));
        }
        let first: Vec<u8> = conn
            .query_row("SELECT tile_data FROM tiles LIMIT 1", [], |r| r.get(0))
            .map_err(|e| unusable(format!("reading a tile: {e}")))?;
        let format = match md.get("format").map(|f| f.trim().to_ascii_lowercase()) {
            Some(f) if f == "png" => TileFormat::Png,
            Some(f) if f == "jpg" || f == "jpeg" => TileFormat::Jpg,
            Some(f) if f == "webp" => TileFormat::Webp,
            Some(f) if f == "pbf" || f == "mvt" => {
                return Err(unusable(
                    "holds vector tiles (format pbf): only raster tiles (png, jpg, webp) are \
                     served; render the vector tiles to a raster MBTiles first"
                        .into(),
                ));
            }
            Some(f) => {
                return Err(unusable(format!(
                    "metadata format {f:?}: only raster tiles (png, jpg, webp) are served"
                )));
            }
            // The spec requires `format`; older files lack it: the tiles' own bytes tell.
            None => TileFormat::sniff(&first).ok_or_else(|| {
                unusable(
                    "no `format` in the metadata and the tiles are not PNG, JPEG or WebP \
                     (vector tiles are not served)"
                        .into(),
                )
            })?,
        };
        let bounds = match md.get("bounds") {
            Some(b) => parse_bounds(b).ok_or_else(|| {
                unusable(format!(
                    "metadata bounds {b:?}: must be `west,south,east,north` in degrees"
                ))
            })?,
            None => {
                let (x0, x1, r0, r1): (i64, i64, i64, i64) = conn
                    .query_row(
                        "SELECT MIN(tile_column), MAX(tile_column), MIN(tile_row), MAX(tile_row) \
                         FROM tiles WHERE zoom_level = ?1",
                        [minz],
                        |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                    )
                    .map_err(|e| unusable(format!("reading `tiles`: {e}")))?;
                let n = f64::from(1u32 << zoom("tiles zoom_level", minz)?);
                // TMS rows: row r spans from the south edge r to r + 1.
                let (w, _) = tile_lon_lat(x0 as f64, 0.0, n);
                let (e, _) = tile_lon_lat(x1 as f64 + 1.0, 0.0, n);
                let (_, s) = tile_lon_lat(0.0, n - r0 as f64, n);
                let (_, no) = tile_lon_lat(0.0, n - (r1 as f64 + 1.0), n);
                [w, s, e, no]
            }
        };
        let text = |k: &str| md.get(k).cloned().filter(|v| !v.is_empty());
        let info = TileInfo {
            tilejson: "3.0.0".into(),
            tiles: vec!["/api/v1/tiles/{z}/{x}/{y}".into()],
            scheme: "xyz".into(),
            format,
            minzoom,
            maxzoom,
            bounds,
            name: text("name"),
            attribution: text("attribution"),
            description: text("description"),
        };
        Ok(Tiles {
            path: path.to_path_buf(),
            conn: Mutex::new(conn),
            info,
            served: AtomicU64::new(0),
            missing: AtomicU64::new(0),
            errors: AtomicU64::new(0),
        })
    }

    /// Appends the tile counters to a Prometheus exposition.
    pub fn render_metrics(&self, out: &mut String) {
        use std::fmt::Write as _;
        let _ = writeln!(
            out,
            "# HELP sarmap_tiles_total Base-map tile requests, by outcome (served, missing: 404, error: 500).\n# TYPE sarmap_tiles_total counter"
        );
        for (outcome, n) in [
            ("served", &self.served),
            ("missing", &self.missing),
            ("error", &self.errors),
        ] {
            let _ = writeln!(
                out,
                "sarmap_tiles_total{{outcome=\"{outcome}\"}} {}",
                n.load(Ordering::Relaxed)
            );
        }
    }

    /// What the file covers.
    pub fn info(&self) -> &TileInfo {
        &self.info
    }

    /// The file.
    pub fn path(&self) -> &FsPath {
        &self.path
    }

    /// The tile at XYZ `z/x/y` (row 0 north), `None` when the file has none there.
    pub fn tile(&self, z: u8, x: u32, y: u32) -> rusqlite::Result<Option<Vec<u8>>> {
        if z > MAX_ZOOM {
            return Ok(None);
        }
        let n = 1u64 << z;
        let (x, y) = (u64::from(x), u64::from(y));
        if x >= n || y >= n {
            return Ok(None);
        }
        // MBTiles rows count from the south edge (TMS).
        let tms_row = n - 1 - y;
        let conn = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        let mut st = conn.prepare_cached(
            "SELECT tile_data FROM tiles WHERE zoom_level = ?1 AND tile_column = ?2 AND tile_row = ?3",
        )?;
        st.query_row(
            rusqlite::params![i64::from(z), x as i64, tms_row as i64],
            |r| r.get(0),
        )
        .optional()
    }
}

/// `west,south,east,north` in degrees, each finite and in range, west below east.
fn parse_bounds(s: &str) -> Option<[f64; 4]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .ok()?;
    let [w, so, e, n] = <[f64; 4]>::try_from(v).ok()?;
    let ok = [w, so, e, n].iter().all(|v| v.is_finite())
        && (-180.0..=180.0).contains(&w)
        && (-180.0..=180.0).contains(&e)
        && (-90.0..=90.0).contains(&so)
        && (-90.0..=90.0).contains(&n)
        && w < e
        && so < n;
    ok.then_some([w, so, e, n])
}

/// Longitude and latitude (degrees) of XYZ tile-grid point `(x, y)` in a grid of `n` tiles a
/// side (spherical Web Mercator, EPSG:3857).
fn tile_lon_lat(x: f64, y: f64, n: f64) -> (f64, f64) {
    let lon = x / n * 360.0 - 180.0;
    let lat = (std::f64::consts::PI * (1.0 - 2.0 * y / n))
        .sinh()
        .atan()
        .to_degrees();
    (lon, lat)
}

type AppState = Arc<Shared>;

/// The tile routes, nested under `/api/v1` by the router.
pub(crate) fn routes() -> Router<AppState> {
    Router::new()
        .route("/tiles.json", get(tiles_json))
        .route("/tiles/{z}/{x}/{y}", get(tile))
}

fn not_configured() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no base map: the server was started without a tile file (`[map] tiles` or `sarmap serve --tiles`)",
    )
}

#[utoipa::path(get, path = "/api/v1/tiles.json", tag = "map", responses((status = 200, description = "The base map's tile file: zoom range, bounds, format, attribution (TileJSON names)", body = TileInfo), (status = 404, description = "No tile file configured", body = ApiError)))]
pub(crate) async fn tiles_json(State(s): State<AppState>) -> Result<Json<TileInfo>, ApiError> {
    let t = s.tiles.as_ref().ok_or_else(not_configured)?;
    Ok(Json(t.info().clone()))
}

/// How long a browser may keep a tile: the file does not change while the server runs (it is
/// read-only to the server); an hour bounds how stale a cache is after the file is replaced
/// and the server restarted. `private`: tiles need crew credentials, so no shared cache.
const TILE_CACHE: &str = "private, max-age=3600";

#[utoipa::path(get, path = "/api/v1/tiles/{z}/{x}/{y}", tag = "map", params(("z" = u8, Path, description = "Zoom level (0-30)"), ("x" = u32, Path, description = "Column, from the west edge"), ("y" = u32, Path, description = "Row, from the north edge (XYZ; the server flips it to the file's TMS row)")), responses((status = 200, description = "The tile image, `Content-Type` from the file's format (image/png, image/jpeg or image/webp)", content_type = "image/*"), (status = 400, description = "z, x or y is not a number", body = ApiError), (status = 404, description = "No tile file configured, or no tile there", body = ApiError), (status = 500, description = "The tile could not be read from the file", body = ApiError)))]
pub(crate) async fn tile(
    State(s): State<AppState>,
    p: Result<Path<(String, String, String)>, axum::extract::rejection::PathRejection>,
) -> Result<Response, ApiError> {
    let bad = |what: &str, v: &str| {
        let shown: String = v.chars().take(32).collect();
        ApiError::refused(
            StatusCode::BAD_REQUEST,
            "bad_tile",
            format!("tile {what} {shown:?}: must be a non-negative integer"),
        )
    };
    let Path((z, x, y)) =
        p.map_err(|e| ApiError::refused(StatusCode::BAD_REQUEST, "bad_tile", e.body_text()))?;
    let zn: u8 = z.parse().map_err(|_| bad("z", &z))?;
    let xn: u32 = x.parse().map_err(|_| bad("x", &x))?;
    let yn: u32 = y.parse().map_err(|_| bad("y", &y))?;
    // After the address: a malformed one is a 400 whether or not a file is configured.
    let Some(t) = s.tiles.clone() else {
        return Err(not_configured());
    };
    let t2 = t.clone();
    let read = tokio::task::spawn_blocking(move || t2.tile(zn, xn, yn))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    match read {
        Ok(Some(bytes)) => {
            t.served.fetch_add(1, Ordering::Relaxed);
            let mut r = bytes.into_response();
            let h = r.headers_mut();
            h.insert(
                header::CONTENT_TYPE,
                HeaderValue::from_static(t.info().format.content_type()),
            );
            h.insert(header::CACHE_CONTROL, HeaderValue::from_static(TILE_CACHE));
            Ok(r)
        }
        Ok(None) => {
            t.missing.fetch_add(1, Ordering::Relaxed);
            Err(ApiError::new(
                StatusCode::NOT_FOUND,
                format!("no tile {zn}/{xn}/{yn} in the tile file"),
            ))
        }
        Err(e) => {
            t.errors.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(file = %t.path().display(), "reading tile {zn}/{xn}/{yn}: {e}");
            Err(ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("reading tile {zn}/{xn}/{yn} from the tile file: {e}"),
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_parse_and_refuse() {
        assert_eq!(
            parse_bounds("4.3, 51.9,4.4,52.0"),
            Some([4.3, 51.9, 4.4, 52.0])
        );
        assert_eq!(parse_bounds("4.4,51.9,4.3,52.0"), None, "west above east");
        assert_eq!(parse_bounds("4.3,51.9,4.4"), None);
        assert_eq!(parse_bounds("a,b,c,d"), None);
        assert_eq!(parse_bounds("4.3,51.9,4.4,95"), None);
    }

    #[test]
    fn tile_grid_corners_are_web_mercator() {
        let (lon, lat) = tile_lon_lat(0.0, 0.0, 1.0);
        assert_eq!(lon, -180.0);
        assert!((lat - 85.051_128_779_806_6).abs() < 1e-9, "{lat}");
        let (lon, lat) = tile_lon_lat(0.5, 0.5, 1.0);
        assert_eq!((lon, lat), (0.0, 0.0));
    }

    #[test]
    fn formats_are_sniffed_from_their_magic_bytes() {
        assert_eq!(
            TileFormat::sniff(b"\x89PNG\r\n\x1a\n...."),
            Some(TileFormat::Png)
        );
        assert_eq!(
            TileFormat::sniff(&[0xff, 0xd8, 0xff, 0xe0]),
            Some(TileFormat::Jpg)
        );
        assert_eq!(
            TileFormat::sniff(b"RIFF\0\0\0\0WEBPVP8 "),
            Some(TileFormat::Webp)
        );
        assert_eq!(TileFormat::sniff(&[0x1f, 0x8b, 8, 0]), None, "gzip pbf");
    }
}

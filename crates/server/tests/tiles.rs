#![allow(clippy::unwrap_used)]
//! The base map's tile routes against a real server on loopback and real MBTiles files made
//! here with SQLite: XYZ rows flipped to the file's TMS rows, content types from the file's
//! format, caching, the JSON errors, crew access, and the files refused at start.

mod common;

use common::*;
use rusqlite::Connection;
use sarmap_server::{Role, Server, TileFormat, Tiles, TilesError, TokenConfig, new_token};
use sarmap_server::{ServerError, token_sha256_hex};
use std::net::SocketAddr;
use std::path::Path;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Valid 1x1 PNGs (made with zlib and CRC-32 by hand once; the `image` crate is not a
/// dependency of the server, and adding it would rebuild half the tree for two constants).
const RED_PNG: &[u8] = &[
    0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52,
    0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x01, 0x08, 0x02, 0x00, 0x00, 0x00, 0x90, 0x77, 0x53,
    0xde, 0x00, 0x00, 0x00, 0x0c, 0x49, 0x44, 0x41, 0x54, 0x78, 0x9c, 0x63, 0xf8, 0xcf, 0xc0, 0x00,
    0x00, 0x03, 0x01, 0x01, 0x00, 0xc9, 0xfe, 0x92, 0xef, 0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e,
    0x44, 0xae, 0x42, 0x60, 0x82,
];
const BLUE_PNG: &[u8] = &[
    0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52,
    0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x01, 0x08, 0x02, 0x00, 0x00, 0x00, 0x90, 0x77, 0x53,
    0xde, 0x00, 0x00, 0x00, 0x0c, 0x49, 0x44, 0x41, 0x54, 0x78, 0x9c, 0x63, 0x60, 0x60, 0xf8, 0x0f,
    0x00, 0x01, 0x03, 0x01, 0x00, 0x08, 0x89, 0xc2, 0xec, 0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e,
    0x44, 0xae, 0x42, 0x60, 0x82,
];

/// An MBTiles file at `path` with `metadata` rows and `tiles` at `(z, x, tms_row)`.
fn mbtiles(path: &Path, metadata: &[(&str, &str)], tiles: &[(u8, u32, u32, Vec<u8>)]) {
    let c = Connection::open(path).unwrap();
    c.execute_batch(
        "CREATE TABLE metadata (name TEXT, value TEXT);
         CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB);
         CREATE UNIQUE INDEX tile_index ON tiles (zoom_level, tile_column, tile_row);",
    )
    .unwrap();
    for (k, v) in metadata {
        c.execute("INSERT INTO metadata VALUES (?1, ?2)", [k, v])
            .unwrap();
    }
    for (z, x, y, data) in tiles {
        c.execute(
            "INSERT INTO tiles VALUES (?1, ?2, ?3, ?4)",
            rusqlite::params![z, x, y, data],
        )
        .unwrap();
    }
}

/// An answer with its body as bytes (tiles are binary).
struct Bytes {
    status: u16,
    head: String,
    body: Vec<u8>,
}

impl Bytes {
    fn header(&self, name: &str) -> Option<String> {
        self.head
            .lines()
            .filter_map(|l| l.split_once(':'))
            .find(|(k, _)| k.trim().eq_ignore_ascii_case(name))
            .map(|(_, v)| v.trim().to_string())
    }

    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "{} without a JSON body ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }
}

/// `GET path` with an optional bearer token; the body is read whole (the server sends a
/// `Content-Length` and closes, as asked).
async fn get(addr: SocketAddr, path: &str, token: Option<&str>) -> Bytes {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{auth}\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let split = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&buf[..split]).to_string();
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    Bytes {
        status,
        head,
        body: buf[split + 4..].to_vec(),
    }
}

/// A server with the tile file `tiles` (or none) and a viewer token; returns both.
async fn server(dir: &Path, tiles: Option<&Path>) -> (Server, String) {
    let viewer = new_token().unwrap();
    let mut cfg = config("tiles", free_port(), &dir.join("m.db"));
    cfg.map.tiles = tiles.map(Path::to_path_buf);
    cfg.auth.tokens.push(TokenConfig {
        name: "medic-1".into(),
        role: Role::Viewer,
        sha256: token_sha256_hex(&viewer),
    });
    (start(cfg).await, viewer)
}

// Zoom 18, a column and a TMS row near Delft (51.99 N, 4.375 E).
const Z: u8 = 18;
const X: u32 = 134_258;
const TMS: u32 = 175_451;
const N: u32 = 1 << Z;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tiles_are_served_by_xyz_row_with_their_type_and_cache_to_viewers() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("delft.mbtiles");
    let (red, blue) = (RED_PNG.to_vec(), BLUE_PNG.to_vec());
    mbtiles(
        &file,
        &[
            ("name", "Delft test"),
            ("format", "png"),
            ("minzoom", "17"),
            ("maxzoom", "18"),
            ("bounds", "4.37,51.98,4.38,52.0"),
            ("attribution", "test tiles"),
        ],
        &[
            (Z, X, TMS, red.clone()),
            // The TMS row above is the XYZ row above too: one row less in XYZ.
            (Z, X, TMS + 1, blue.clone()),
        ],
    );
    let (s, viewer) = server(dir.path(), Some(&file)).await;
    let addr = s.http_addr;
    let v = Some(viewer.as_str());

    let info = get(addr, "/api/v1/tiles.json", v).await;
    assert_eq!(info.status, 200);
    let j = info.json();
    assert_eq!(j["format"], "png");
    assert_eq!(j["minzoom"], 17);
    assert_eq!(j["maxzoom"], 18);
    assert_eq!(j["scheme"], "xyz");
    assert_eq!(j["bounds"], serde_json::json!([4.37, 51.98, 4.38, 52.0]));
    assert_eq!(j["attribution"], "test tiles");
    assert_eq!(j["name"], "Delft test");
    assert_eq!(j["tiles"][0], "/api/v1/tiles/{z}/{x}/{y}");

    // XYZ row y is TMS row 2^z - 1 - y.
    let y = N - 1 - TMS;
    let t = get(addr, &format!("/api/v1/tiles/{Z}/{X}/{y}"), v).await;
    assert_eq!(t.status, 200);
    assert_eq!(t.header("content-type").as_deref(), Some("image/png"));
    assert_eq!(
        t.header("cache-control").as_deref(),
        Some("private, max-age=3600")
    );
    assert_eq!(t.body, red, "the tile's bytes as stored");
    let north = get(addr, &format!("/api/v1/tiles/{Z}/{X}/{}", y - 1), v).await;
    assert_eq!(north.status, 200);
    assert_eq!(north.body, blue, "XYZ row y-1 is the TMS row above");

    // No tile there: the API's JSON error. The unflipped row is such a place.
    for path in [
        format!("/api/v1/tiles/{Z}/{X}/{TMS}"),
        format!("/api/v1/tiles/{Z}/{}/{y}", X + 1),
        format!("/api/v1/tiles/{Z}/{N}/{y}"),
        format!("/api/v1/tiles/31/{X}/{y}"),
    ] {
        let a = get(addr, &path, v).await;
        assert_eq!(a.status, 404, "{path}");
        assert!(
            a.header("content-type")
                .unwrap()
                .starts_with("application/json")
        );
        assert!(
            a.json()["error"].as_str().unwrap().contains("no tile"),
            "{path}"
        );
    }
    // Not numbers: 400 with the JSON error.
    for path in [
        "/api/v1/tiles/z/1/1",
        "/api/v1/tiles/18/-1/1",
        "/api/v1/tiles/18/1/1.png",
        "/api/v1/tiles/300/1/1",
    ] {
        let a = get(addr, path, v).await;
        assert_eq!(a.status, 400, "{path}");
        assert!(
            a.json()["error"]
                .as_str()
                .unwrap()
                .contains("non-negative integer"),
            "{path}"
        );
    }

    // Crew access: a viewer reads tiles (above), nobody without credentials does.
    let a = get(addr, &format!("/api/v1/tiles/{Z}/{X}/{y}"), None).await;
    assert_eq!(a.status, 401);
    assert!(a.json()["error"].as_str().unwrap().contains("sign in"));
    let a = get(addr, "/api/v1/tiles.json", None).await;
    assert_eq!(a.status, 401);
    let a = get(addr, "/api/v1/tiles.json", Some("not-a-token")).await;
    assert_eq!(a.status, 401);

    // The OpenAPI document lists both routes.
    let doc = get(addr, "/api/v1/openapi.json", None).await.json();
    assert!(doc["paths"]["/api/v1/tiles/{z}/{x}/{y}"]["get"].is_object());
    assert!(doc["paths"]["/api/v1/tiles.json"]["get"].is_object());
    assert!(doc["components"]["schemas"]["TileInfo"].is_object());
    let op = &doc["paths"]["/api/v1/tiles/{z}/{x}/{y}"]["get"];
    assert!(
        op["security"].is_array() && op["responses"]["401"].is_object(),
        "{op}"
    );

    // Counted: two tiles served, four missing (the 400s never reached the file).
    let m = get(addr, "/metrics", v).await;
    let m = String::from_utf8(m.body).unwrap();
    assert!(
        m.contains("sarmap_tiles_total{outcome=\"served\"} 2"),
        "{m}"
    );
    assert!(
        m.contains("sarmap_tiles_total{outcome=\"missing\"} 4"),
        "{m}"
    );
    assert!(m.contains("sarmap_tiles_total{outcome=\"error\"} 0"), "{m}");
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_tile_file_both_routes_answer_404_json() {
    let dir = tempfile::tempdir().unwrap();
    let (s, viewer) = server(dir.path(), None).await;
    for path in ["/api/v1/tiles.json", "/api/v1/tiles/0/0/0"] {
        let a = get(s.http_addr, path, Some(&viewer)).await;
        assert_eq!(a.status, 404, "{path}");
        assert!(
            a.json()["error"].as_str().unwrap().contains("no base map"),
            "{path}"
        );
    }
    let a = get(s.http_addr, "/api/v1/tiles/z/0/0", Some(&viewer)).await;
    assert_eq!(
        a.status, 400,
        "a malformed address is a 400 with or without a file"
    );
    s.shutdown().await;
}

#[test]
fn jpeg_and_webp_files_and_files_without_metadata_bounds_or_format() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("jpg.mbtiles");
    mbtiles(
        &f,
        &[("format", "jpg")],
        &[(Z, X, TMS, vec![0xff, 0xd8, 0xff, 0xe0])],
    );
    let t = Tiles::open(&f).unwrap();
    assert_eq!(t.info().format, TileFormat::Jpg);
    assert_eq!(t.info().format.content_type(), "image/jpeg");
    // Zoom range and bounds from the tiles themselves: exactly the one tile's corners.
    assert_eq!((t.info().minzoom, t.info().maxzoom), (Z, Z));
    let [w, s, e, n] = t.info().bounds;
    let lon = |x: f64| x / f64::from(N) * 360.0 - 180.0;
    let lat = |y: f64| {
        (std::f64::consts::PI * (1.0 - 2.0 * y / f64::from(N)))
            .sinh()
            .atan()
            .to_degrees()
    };
    let y = f64::from(N - 1 - TMS);
    assert!((w - lon(f64::from(X))).abs() < 1e-9);
    assert!((e - lon(f64::from(X + 1))).abs() < 1e-9);
    assert!((n - lat(y)).abs() < 1e-9, "{n} vs {}", lat(y));
    assert!((s - lat(y + 1.0)).abs() < 1e-9);
    assert!(t.tile(Z, X, N - 1 - TMS).unwrap().is_some());

    // No `format`: the tiles' bytes tell.
    let f = dir.path().join("webp.mbtiles");
    mbtiles(&f, &[], &[(3, 1, 1, b"RIFF\x10\0\0\0WEBPVP8 ".to_vec())]);
    assert_eq!(Tiles::open(&f).unwrap().info().format, TileFormat::Webp);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unusable_tile_files_are_refused_at_start_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let reason = |p: &Path| match Tiles::open(p) {
        Ok(_) => panic!("{} was accepted", p.display()),
        Err(e) => (matches!(e, TilesError::Open { .. }), e.to_string()),
    };

    let missing = d.join("missing.mbtiles");
    let (open, e) = reason(&missing);
    assert!(
        open && e.contains("missing.mbtiles") && e.contains("No such file"),
        "{e}"
    );

    let text = d.join("text.mbtiles");
    std::fs::write(
        &text,
        "this is not a database, it is a text file of some length",
    )
    .unwrap();
    let (open, e) = reason(&text);
    assert!(open && e.contains("not a database"), "{e}");

    let plain = d.join("plain.sqlite");
    Connection::open(&plain)
        .unwrap()
        .execute_batch("CREATE TABLE other (a);")
        .unwrap();
    let (_, e) = reason(&plain);
    assert!(e.contains("no `metadata` table"), "{e}");

    let vector = d.join("vector.mbtiles");
    mbtiles(
        &vector,
        &[("format", "pbf")],
        &[(0, 0, 0, vec![0x1f, 0x8b, 8, 0])],
    );
    let (_, e) = reason(&vector);
    assert!(e.contains("vector tiles (format pbf)"), "{e}");

    let unknown = d.join("unknown.mbtiles");
    mbtiles(&unknown, &[], &[(0, 0, 0, vec![0x1f, 0x8b, 8, 0])]);
    let (_, e) = reason(&unknown);
    assert!(e.contains("not PNG, JPEG or WebP"), "{e}");

    let empty = d.join("empty.mbtiles");
    mbtiles(&empty, &[("format", "png")], &[]);
    let (_, e) = reason(&empty);
    assert!(e.contains("holds no tiles"), "{e}");

    let bounds = d.join("bounds.mbtiles");
    mbtiles(
        &bounds,
        &[("format", "png"), ("bounds", "4.4,51,4.3")],
        &[(0, 0, 0, RED_PNG.to_vec())],
    );
    let (_, e) = reason(&bounds);
    assert!(e.contains("metadata bounds"), "{e}");

    // The server does not start on one: it says why, and makes no record.
    let mut cfg = config("tiles", free_port(), &d.join("m.db"));
    cfg.map.tiles = Some(vector);
    match Server::start(cfg).await {
        Ok(_) => panic!("a server started on a vector tile file"),
        Err(e) => {
            assert!(matches!(e, ServerError::Tiles(_)), "{e}");
            assert!(e.to_string().starts_with("map.tiles "), "{e}");
        }
    }
    assert!(!d.join("m.db").exists(), "refused before the record opened");
}

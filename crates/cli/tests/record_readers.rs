#![allow(clippy::unwrap_used)]
//! Everything that reads the mission record back (`sarmap export`, the timeline, a restart)
//! shows the map live ingest made of it, and every export works on the default demo's record.
//! Real processes: `sarmap serve`, `sarmap sim`, `sarmap export`.

mod common;

use common::*;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

/// A fresh folder (no tempfile dependency: the CLI manifest is shared).
fn fresh_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "sarmap-{tag}-{}-{}",
        std::process::id(),
        sarmap_bus::free_loopback_port().unwrap()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn free_addr() -> SocketAddr {
    format!("127.0.0.1:{}", sarmap_bus::free_loopback_port().unwrap())
        .parse()
        .unwrap()
}

fn sarmap(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sarmap"));
    c.args(args)
        .env("SARMAP_LOG", "warn")
        // `serve` reads its config from here when set: these tests choose their own.
        .env_remove("SARMAP_CONFIG");
    c
}

/// A child process killed when dropped, so a failing assertion leaves no server behind.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(mut c: Command) -> Proc {
    Proc(
        c.stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    )
}

fn stop(p: Proc) {
    drop(p);
}

/// Sum of the samples of a Prometheus family whose labels contain every one of `labels`.
fn metric(text: &str, family: &str, labels: &[&str]) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(&format!("{family}{{")))
        .filter(|l| labels.iter().all(|x| l.contains(x)))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

fn victims_of(snapshot: &serde_json::Value) -> Vec<serde_json::Value> {
    snapshot["victims"].as_array().unwrap().clone()
}

fn robot_names(snapshot: &serde_json::Value) -> Vec<String> {
    snapshot["robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["robot"].as_str().unwrap().to_owned())
        .collect()
}

fn seen_by(victims: &[serde_json::Value]) -> Vec<String> {
    let mut all: Vec<String> = victims
        .iter()
        .flat_map(|v| v["seen_by"].as_array().unwrap().clone())
        .map(|r| r.as_str().unwrap().to_owned())
        .collect();
    all.sort();
    all.dedup();
    all
}

fn export(db: &Path, config: Option<&Path>, format: &str, out: &Path) -> String {
    let mut c = sarmap(&["export", "--format", format, "--db"]);
    c.arg(db).arg("--out").arg(out);
    if let Some(p) = config {
        c.arg("--config").arg(p);
    }
    let Output { status, stderr, .. } = c.output().unwrap();
    assert!(
        status.success(),
        "sarmap export --format {format} failed: {}",
        String::from_utf8_lossy(&stderr)
    );
    std::fs::read_to_string(out).unwrap()
}

#[test]
fn a_robot_refused_live_is_refused_by_every_reader_of_the_record() {
    // The server expects only the drone; `sarmap sim` publishes the CyberZoo run with both its
    // robots, so the ground robot `ugv` is an intruder: refused live (`unknown_robot`), since
    // 2026-12-21 before the record (it costs no row). Before 2026-12-16 the record's readers
    // accepted unknown robots, and the intruder appeared in the timeline and the export but not
    // on the map; the readers still apply the live rule to records made before.
    let dir = fresh_dir("intruder");
    let db = dir.join("mission.db");
    let cfg = dir.join("sarmap.toml");
    let addr = free_addr();
    let zport = sarmap_bus::free_loopback_port().unwrap();
    std::fs::write(
        &cfg,
        format!(
            r#"mission = "intrusion"
[[robots]]
id = "drone"
kind = "drone"
[zenoh]
listen = ["tcp/127.0.0.1:{zport}"]
[http]
bind = "{addr}"
[store]
path = "{db}"
"#,
            db = db.display().to_string().replace('\\', "\\\\"),
        ),
    )
    .unwrap();
    let mut serve = sarmap(&["serve", "--config"]);
    serve.arg(&cfg);
    let server = spawn(serve);
    serves(addr, &db);
    wait_until("the server", 60, || http(addr, "/healthz").is_some());
    let endpoint = format!("tcp/127.0.0.1:{zport}");
    let sim = spawn(sarmap(&[
        "sim",
        "cyberzoo-1.0",
        "--mission",
        "intrusion",
        "--connect",
        &endpoint,
    ]));
    wait_until(
        "a victim seen by the drone and the intruder refused",
        120,
        || {
            let Some((_, m)) = http(addr, "/metrics") else {
                return false;
            };
            let refused = metric(
                &m,
                "sarmap_messages_rejected_total",
                &["robot=\"ugv\"", "reason=\"unknown_robot\""],
            );
            refused > 0.0
                && http(addr, "/api/v1/victims")
                    .and_then(|(_, b)| serde_json::from_str::<serde_json::Value>(&b).ok())
                    .is_some_and(|v| v["victims"].as_array().is_some_and(|a| !a.is_empty()))
        },
    );
    // Some more of the intruder's detections, then quiet.
    std::thread::sleep(Duration::from_secs(2));
    stop(sim);
    std::thread::sleep(Duration::from_millis(500));
    let m = http(addr, "/metrics").unwrap().1;
    let intruded = metric(
        &m,
        "sarmap_messages_rejected_total",
        &["robot=\"ugv\"", "reason=\"unknown_robot\""],
    );
    assert!(
        intruded >= 10.0,
        "the intruder's messages reached the pipeline: {intruded}"
    );
    let recorded = get(addr, "/api/v1/mission")["record"]["observations"]
        .as_u64()
        .unwrap();
    let accepted = metric(&m, "sarmap_messages_accepted_total", &[]);
    // The intruder is refused before the record: the record holds what was admitted (every
    // accepted message), none of the intruder's.
    assert!(
        recorded as f64 >= accepted && (recorded as f64) < accepted + intruded,
        "{recorded} recorded, {accepted} accepted, {intruded} refused intruder messages"
    );

    // Live map.
    let live_robots = get(addr, "/api/v1/robots");
    let live_victims = victims_of(&get(addr, "/api/v1/victims"));
    assert_eq!(robot_names(&live_robots), ["drone"], "{live_robots}");
    assert_eq!(seen_by(&live_victims), ["drone"]);

    // Timeline, at the end of the record.
    let end = get(addr, "/api/v1/timeline")["end_ns"].as_i64().unwrap();
    let then = get(addr, &format!("/api/v1/timeline?at={end}"));
    assert_eq!(
        robot_names(&then["robots"]),
        ["drone"],
        "{}",
        then["robots"]
    );
    let then_victims = victims_of(&then["victims"]);
    assert!(!then_victims.is_empty());
    assert_eq!(seen_by(&then_victims), ["drone"]);
    stop(server);

    // Export, from the record the stopped server left.
    let text = export(&db, Some(&cfg), "geojson", &dir.join("map.geojson"));
    let fc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let features = fc["features"].as_array().unwrap();
    let robots: Vec<&str> = features
        .iter()
        .filter(|f| f["properties"]["kind"] == "robot")
        .map(|f| f["properties"]["name"].as_str().unwrap())
        .collect();
    assert_eq!(robots, ["drone"], "{text}");
    let exported: Vec<serde_json::Value> = features
        .iter()
        .filter(|f| f["properties"]["kind"] == "victim")
        .map(|f| f["properties"].clone())
        .collect();
    assert!(!exported.is_empty());
    assert_eq!(seen_by(&exported), ["drone"]);

    // Restart on the record: the replay at start keeps the same rule.
    let mut serve = sarmap(&["serve", "--config"]);
    serve.arg(&cfg);
    let server = spawn(serve);
    serves(addr, &db);
    wait_until("the restarted server", 60, || {
        http(addr, "/healthz").is_some()
    });
    assert_eq!(robot_names(&get(addr, "/api/v1/robots")), ["drone"]);
    let restarted = victims_of(&get(addr, "/api/v1/victims"));
    assert!(!restarted.is_empty());
    assert_eq!(seen_by(&restarted), ["drone"]);
    stop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

/// An XML element's name and attributes.
type Element = (String, Vec<(String, String)>);

/// Names and attributes of every element of an XML document, and the text of every
/// `<coordinates>`; panics unless the document is well formed.
fn parse_xml(text: &str, what: &str) -> (Vec<Element>, Vec<String>) {
    use quick_xml::events::Event;
    let mut r = quick_xml::Reader::from_str(text);
    let mut stack: Vec<String> = Vec::new();
    let mut elements = Vec::new();
    let mut coordinates = Vec::new();
    let element = |e: &quick_xml::events::BytesStart| {
        let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
        let attrs = e
            .attributes()
            .map(|a| {
                let a = a.unwrap_or_else(|err| panic!("{what}: attribute: {err}"));
                (
                    String::from_utf8_lossy(a.key.as_ref()).into_owned(),
                    a.unescape_value().unwrap().into_owned(),
                )
            })
            .collect();
        (name, attrs)
    };
    loop {
        match r.read_event() {
            Ok(Event::Start(e)) => {
                let el = element(&e);
                stack.push(el.0.clone());
                elements.push(el);
            }
            Ok(Event::Empty(e)) => elements.push(element(&e)),
            Ok(Event::End(_)) => {
                stack.pop();
            }
            Ok(Event::Text(t)) if stack.last().is_some_and(|n| n == "coordinates") => {
                coordinates.push(t.decode().unwrap().into_owned());
            }
            Ok(Event::Eof) => break,
            Ok(_) => {}
            Err(e) => panic!("{what} is not well-formed XML: {e}\n{text}"),
        }
    }
    assert!(stack.is_empty(), "{what}: unclosed {stack:?}");
    (elements, coordinates)
}

fn near_origin(lat: f64, lon: f64) -> bool {
    let o = sarmap_server::DEMO_ORIGIN;
    // The CyberZoo arena is 10 m across: within 1e-3 degrees (~100 m) of the origin.
    (lat - o.lat_deg).abs() < 1e-3 && (lon - o.lon_deg).abs() < 1e-3
}

#[test]
fn every_export_format_works_on_the_default_demo_record() {
    // `sarmap serve` with no config at all (only ports and the database moved), then
    // `sarmap export` with no config: a newcomer's first export. Before 2026-12-16 the default
    // mission had no WGS84 origin and KML, Foxglove and CoT exports failed.
    let dir = fresh_dir("default-export");
    let db = dir.join("var/sarmap.db");
    let addr = free_addr();
    let zenoh = format!(
        "tcp/127.0.0.1:{}",
        sarmap_bus::free_loopback_port().unwrap()
    );
    let mut serve = sarmap(&[
        "serve",
        "--http",
        &addr.to_string(),
        "--listen",
        &zenoh,
        "--db",
    ]);
    serve.arg(&db);
    let server = spawn(serve);
    serves(addr, &db);
    wait_until("victims from the default demo", 120, || {
        http(addr, "/api/v1/victims")
            .and_then(|(_, b)| serde_json::from_str::<serde_json::Value>(&b).ok())
            .is_some_and(|v| v["victims"].as_array().is_some_and(|a| !a.is_empty()))
    });
    let m = http(addr, "/metrics").unwrap().1;
    assert!(
        metric(
            &m,
            "sarmap_messages_accepted_total",
            &["kind=\"detections\""]
        ) > 0.0
    );
    // Detection frames of one image are never refused as re-deliveries of each other.
    assert_eq!(
        metric(
            &m,
            "sarmap_messages_rejected_total",
            &["reason=\"duplicate_frame\""]
        ),
        0.0,
        "{m}"
    );
    let (status, _) = http(addr, "/api/v1/map.kml").unwrap();
    assert_eq!(status, 200, "the live KML needs the origin too");
    stop(server);

    let out = |ext: &str| dir.join(format!("map.{ext}"));
    // GeoJSON: WGS84 coordinates at the demo's origin.
    let fc: serde_json::Value =
        serde_json::from_str(&export(&db, None, "geojson", &out("geojson"))).unwrap();
    assert_eq!(fc["type"], "FeatureCollection");
    assert_eq!(fc["sarmap:frame"], "wgs84");
    let victims: Vec<&serde_json::Value> = fc["features"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["properties"]["kind"] == "victim")
        .collect();
    assert!(!victims.is_empty(), "{fc}");
    for f in fc["features"].as_array().unwrap() {
        let c = &f["geometry"]["coordinates"];
        let (lon, lat) = (c[0].as_f64().unwrap(), c[1].as_f64().unwrap());
        assert!(near_origin(lat, lon), "{f}");
    }
    let n = victims.len();

    // Foxglove: a `foxglove.GeoJSON` message, its FeatureCollection as a string.
    let fox: serde_json::Value =
        serde_json::from_str(&export(&db, None, "foxglove", &out("foxglove.json"))).unwrap();
    let inner: serde_json::Value = serde_json::from_str(fox["geojson"].as_str().unwrap()).unwrap();
    assert_eq!(inner["features"], {
        // The same features, with Foxglove's style added to each.
        let mut f = fc["features"].clone();
        for (a, b) in f
            .as_array_mut()
            .unwrap()
            .iter_mut()
            .zip(inner["features"].as_array().unwrap())
        {
            a["properties"]["style"] = b["properties"]["style"].clone();
        }
        f
    });

    // KML: a placemark per victim and robot, at the origin.
    let text = export(&db, None, "kml", &out("kml"));
    let (elements, coords) = parse_xml(&text, "KML");
    assert_eq!(elements[0].0, "kml");
    let placemarks = elements.iter().filter(|(e, _)| e == "Placemark").count();
    assert!(placemarks >= n, "{placemarks} placemarks for {n} victims");
    assert!(coords.len() >= n);
    for c in &coords {
        let v: Vec<f64> = c.trim().split(',').map(|x| x.parse().unwrap()).collect();
        assert!(near_origin(v[1], v[0]), "{c}");
    }

    // KML network link.
    let text = export(&db, None, "kml-link", &out("link.kml"));
    let (elements, _) = parse_xml(&text, "KML network link");
    assert!(elements.iter().any(|(e, _)| e == "NetworkLink"), "{text}");

    // CSV: the header and a row per victim with its latitude and longitude.
    let text = export(&db, None, "csv", &out("csv"));
    let mut r = csv::Reader::from_reader(text.as_bytes());
    let header = r.headers().unwrap().clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (lat, lon) = (col("lat_deg"), col("lon_deg"));
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), n);
    for row in &rows {
        assert_eq!(row.len(), header.len());
        assert!(
            near_origin(row[lat].parse().unwrap(), row[lon].parse().unwrap()),
            "{row:?}"
        );
    }

    // Cursor-on-Target: one event a line, each at the origin.
    let text = export(&db, None, "cot", &out("cot"));
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(lines.len() >= n, "{text}");
    for l in lines {
        let (elements, _) = parse_xml(l, "CoT event");
        let root = elements.iter().find(|(e, _)| e == "event").unwrap();
        assert!(root.1.iter().any(|(k, _)| k == "uid"));
        let point = &elements.iter().find(|(e, _)| e == "point").unwrap().1;
        let attr = |k: &str| -> f64 {
            point
                .iter()
                .find(|(a, _)| a == k)
                .unwrap()
                .1
                .parse()
                .unwrap()
        };
        assert!(near_origin(attr("lat"), attr("lon")), "{l}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_disaster_site_demo_loses_no_marker_sighting_as_a_duplicate() {
    // Its robots report a detection frame and the sightings of every marker in view for each
    // image, all with the image's frame number. Before 2026-12-16 the server refused the second
    // of them as `duplicate_frame` (54 of the drone's 108 sightings in 45 s of this demo).
    let dir = fresh_dir("disaster-demo");
    let cfg = dir.join("sarmap.toml");
    let addr = free_addr();
    std::fs::write(
        &cfg,
        format!(
            "[zenoh]\nlisten = [\"tcp/127.0.0.1:{}\"]\n[http]\nbind = \"{addr}\"\n[store]\npath = \"{}\"\n[demo]\nenabled = true\nscenario = \"disaster-site\"\n",
            sarmap_bus::free_loopback_port().unwrap(),
            dir.join("m.db").display().to_string().replace('\\', "\\\\"),
        ),
    )
    .unwrap();
    let mut serve = sarmap(&["serve", "--config"]);
    serve.arg(&cfg);
    let server = spawn(serve);
    serves(addr, &dir.join("m.db"));
    let sightings = |m: &str, robot: &str| {
        metric(
            m,
            "sarmap_messages_accepted_total",
            &[&format!("robot=\"{robot}\""), "kind=\"marker_sighting\""],
        )
    };
    // The drone drops its first marker 10 s into the run.
    wait_until("marker sightings of both robots", 180, || {
        http(addr, "/metrics")
            .is_some_and(|(_, m)| sightings(&m, "drone") >= 20.0 && sightings(&m, "ugv") >= 20.0)
    });
    let m = http(addr, "/metrics").unwrap().1;
    assert_eq!(
        metric(
            &m,
            "sarmap_messages_rejected_total",
            &["reason=\"duplicate_frame\""]
        ),
        0.0,
        "{m}"
    );
    assert!(
        metric(
            &m,
            "sarmap_messages_accepted_total",
            &["kind=\"detections\""]
        ) > 0.0
    );
    stop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

//! Every command and flag of `sarmap` (as its `--help` lists them, and as the docs name them) run
//! through the real binary on small real input, checking what each prints or writes.
//!
//! The first test pins the inventory: a command or flag added to the CLI without a run here, or
//! named in the docs without existing, fails it. Durations and trial counts are kept small so the
//! file stays fast in a debug build on two cores; every wait is on a condition with a generous
//! deadline, never on a fixed sleep.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_sarmap");

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn coco_slice() -> Option<PathBuf> {
    let p = repo().join("../shared/data/coco-keypoints/person_keypoints_val2017_slice.json");
    if p.exists() {
        Some(p)
    } else {
        println!(
            "SKIPPED keypoint runs: shared data absent ({})",
            p.display()
        );
        None
    }
}

fn tmp(name: &str) -> PathBuf {
    // No tempfile dependency: the CLI manifest is shared with other work.
    let d = std::env::temp_dir().join(format!(
        "sarmap-cli-{name}-{}-{}",
        std::process::id(),
        sarmap_bus::free_loopback_port().unwrap()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sarmap(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("SARMAP_LOG", "warn")
        .env_remove("SARMAP_CONFIG")
        .output()
        .unwrap()
}

/// Runs `sarmap args` and returns (stdout, stderr); fails the test unless it exits 0.
fn ok(args: &[&str]) -> (String, String) {
    let out = sarmap(args);
    let (o, e) = (
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "sarmap {args:?} failed:\n{e}");
    (o, e)
}

/// Runs `sarmap args`, expects exit status 1 with a clear message (no panic), returns stderr.
fn fails(args: &[&str]) -> String {
    let out = sarmap(args);
    let e = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "sarmap {args:?} should fail:\n{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(!e.contains("panicked"), "sarmap {args:?} panicked:\n{e}");
    assert!(!e.trim().is_empty(), "sarmap {args:?} failed silently");
    e
}

fn port() -> u16 {
    sarmap_bus::free_loopback_port().unwrap()
}

fn endpoint(p: u16) -> String {
    format!("tcp/127.0.0.1:{p}")
}

/// A background `sarmap` process: stderr collected as it comes, killed if the test panics.
struct Proc {
    child: Child,
    stderr: Arc<Mutex<String>>,
    what: String,
}

impl Proc {
    fn spawn(args: &[&str], envs: &[(&str, &str)]) -> Proc {
        let mut cmd = Command::new(BIN);
        cmd.args(args)
            .env("SARMAP_LOG", "warn")
            .env_remove("SARMAP_CONFIG")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (k, v) in envs {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().unwrap();
        let stderr = Arc::new(Mutex::new(String::new()));
        let pipe = child.stderr.take().unwrap();
        let sink = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines() {
                let Ok(line) = line else { break };
                let mut s = sink.lock().unwrap();
                s.push_str(&line);
                s.push('\n');
            }
        });
        Proc {
            child,
            stderr,
            what: format!("sarmap {args:?}"),
        }
    }

    fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    fn wait_for_stderr(&self, needle: &str, secs: u64) {
        wait_until(&format!("{needle:?} from {}", self.what), secs, || {
            self.stderr().contains(needle)
        });
    }

    fn signal(&self, sig: &str) {
        let st = Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success(), "kill {sig} {}", self.child.id());
    }

    /// Waits (generously) for the process to exit on its own; returns its stderr.
    fn finish(mut self, secs: u64) -> (std::process::ExitStatus, String) {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                // The reader thread drains the pipe after exit; wait for it to see EOF.
                std::thread::sleep(Duration::from_millis(200));
                return (st, self.stderr());
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "{} did not exit within {secs} s:\n{}",
                self.what,
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn get_json(addr: SocketAddr, path: &str) -> Option<serde_json::Value> {
    http(addr, path)
        .filter(|(st, _)| *st == 200)
        .and_then(|(_, b)| serde_json::from_str(&b).ok())
}

fn victims(addr: SocketAddr) -> Vec<serde_json::Value> {
    get_json(addr, "/api/v1/victims")
        .and_then(|v| v["victims"].as_array().cloned())
        .unwrap_or_default()
}

/// Messages the server accepted, rejected or shed, summed over robots, kinds and reasons (from
/// /metrics): every message it received (`sim --fast` floods it, so some may be shed).
fn judged(addr: SocketAddr) -> u64 {
    http(addr, "/metrics")
        .map(|(_, body)| {
            body.lines()
                .filter(|l| {
                    l.starts_with("sarmap_messages_accepted_total{")
                        || l.starts_with("sarmap_messages_rejected_total{")
                        || l.starts_with("sarmap_messages_shed_total{")
                })
                .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
                .sum()
        })
        .unwrap_or(0)
}

/// The CyberZoo 1 m scenario cut to `secs` seconds, as a scenario TOML file.
fn short_scenario(dir: &Path, secs: f64) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("config/scenarios/cyberzoo-1.0.toml")).unwrap();
    assert!(text.contains("duration_s = 30.0"), "scenario file changed");
    let p = dir.join("short.toml");
    std::fs::write(
        &p,
        text.replace("duration_s = 30.0", &format!("duration_s = {secs:.1}"))
            .replace("name = \"cyberzoo-1.0\"", "name = \"short\""),
    )
    .unwrap();
    p
}

fn server_config(path: &Path, mission: &str, origin: bool) {
    let origin = if origin {
        "origin = { lat_deg = 52.0, lon_deg = 4.37, alt_m = 0.0 }\n"
    } else {
        ""
    };
    let text = format!(
        r#"mission = "{mission}"
{origin}[[robots]]
id = "ugv"
kind = "ground"
[[robots]]
id = "drone"
kind = "drone"
[zenoh]
listen = ["{}"]
[http]
bind = "127.0.0.1:{}"
[demo]
enabled = true
scenario = "cyberzoo-1.0"
"#,
        endpoint(port()),
        port()
    );
    std::fs::write(path, text).unwrap();
}

// ------------------------------------------------------------------------------------------
// Inventory: what --help lists, and what the docs name.
// ------------------------------------------------------------------------------------------

/// Commands, with their positional arguments and long flags, that this file runs.
fn covered() -> BTreeMap<&'static str, (Vec<&'static str>, Vec<&'static str>)> {
    let bus = ["mode", "listen", "connect", "multicast"];
    let with_bus =
        |v: &[&'static str]| -> Vec<&'static str> { v.iter().copied().chain(bus).collect() };
    BTreeMap::from([
        (
            "serve",
            (
                vec![],
                vec![
                    "config", "http", "db", "demo", "no-demo", "listen", "connect", "web-root",
                    "tiles",
                ],
            ),
        ),
        (
            "sim",
            (
                vec!["SCENARIO"],
                with_bus(&[
                    "seed", "speed", "fast", "loop", "record", "encoding", "mission",
                ]),
            ),
        ),
        (
            "record",
            (
                vec![],
                with_bus(&["out", "mission", "duration", "foxglove"]),
            ),
        ),
        // The cyberzoo-foreign flags run in tests/foreign_live.rs, --ros2-config (replay and
        // eval of a ROS 2 bag) in tests/ros2_bridge.rs.
        (
            "replay",
            (
                vec!["FILE"],
                with_bus(&[
                    "speed",
                    "keep-stamps",
                    "format",
                    "robots",
                    "http",
                    "mission",
                    "poll-ms",
                    "duration",
                    "json",
                    "out",
                    "token",
                    "ros2-config",
                ]),
            ),
        ),
        (
            "eval",
            (
                vec!["SCENARIO"],
                vec![
                    "seeds",
                    "json",
                    "data",
                    "robots",
                    "dump-measurements",
                    "annotations",
                    "trials",
                    "duration",
                    "out",
                    "features",
                    "levels",
                    "ros2-config",
                ],
            ),
        ),
        (
            "export",
            (
                vec![],
                vec![
                    "db",
                    "config",
                    "format",
                    "out",
                    "at-ns",
                    "origin",
                    "url",
                    "refresh-s",
                    "tak",
                    "bom",
                ],
            ),
        ),
        ("token", (vec![], vec!["name", "role", "url"])),
        // Run end to end with a ROS 2 robot in tests/ros2_bridge.rs.
        ("ros2-bridge", (vec![], with_bus(&["config", "duration"]))),
        (
            "altitude",
            (
                vec!["FRAMES"],
                vec![
                    "camera",
                    "pitch-from-nadir-deg",
                    "max-tilt-deg",
                    "width",
                    "fit-focal",
                    "json",
                ],
            ),
        ),
    ])
}

/// (positional arguments, long flags) of a `--help` text; `help`, `version` and the global
/// `log` are left out (run by the inventory test itself).
fn parse_help(text: &str) -> (Vec<String>, BTreeSet<String>) {
    let mut section = "";
    let (mut args, mut flags) = (Vec::new(), BTreeSet::new());
    for line in text.lines() {
        if !line.starts_with(' ') && line.ends_with(':') {
            section = line.trim_end_matches(':');
            continue;
        }
        let t = line.trim_start();
        match section {
            "Arguments" if t.starts_with('<') => {
                args.push(t[1..t.find('>').unwrap()].to_string());
            }
            // Flag lines (`--long` or `-s, --long`), not the `- value:` lists under them.
            "Options"
                if t.starts_with("--") || (t.starts_with('-') && t.get(2..4) == Some(", ")) =>
            {
                let long = t
                    .split([' ', ','])
                    .find(|w| w.starts_with("--"))
                    .unwrap_or_else(|| panic!("no long flag in {line:?}"));
                let name = long.trim_start_matches("--");
                if !matches!(name, "help" | "version" | "log") {
                    flags.insert(name.to_string());
                }
            }
            _ => {}
        }
    }
    (args, flags)
}

fn subcommands(top_help: &str) -> Vec<String> {
    top_help
        .split("Commands:")
        .nth(1)
        .unwrap()
        .split("\n\n")
        .next()
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_string)
        .collect()
}

#[test]
fn help_lists_exactly_the_commands_and_flags_this_file_runs() {
    let (top, _) = ok(&["--help"]);
    assert!(top.contains("--log <LOG>"), "{top}");
    let cov = covered();
    let cmds = subcommands(&top);
    assert_eq!(
        cmds.iter().map(String::as_str).collect::<BTreeSet<_>>(),
        cov.keys().copied().collect::<BTreeSet<_>>(),
        "`sarmap --help` commands vs the ones this file runs"
    );
    for c in &cmds {
        let (h, _) = ok(&[c, "--help"]);
        let (args, flags) = parse_help(&h);
        let (want_args, want_flags) = &cov[c.as_str()];
        assert_eq!(&args, want_args, "`sarmap {c} --help` arguments");
        assert_eq!(
            flags,
            want_flags.iter().map(|s| s.to_string()).collect(),
            "`sarmap {c} --help` flags vs the ones this file runs"
        );
        // `help` as a command gives the same text.
        let (h2, _) = ok(&["help", c]);
        assert_eq!(h, h2);
    }
    let (v, _) = ok(&["--version"]);
    assert_eq!(v.trim(), format!("sarmap {}", env!("CARGO_PKG_VERSION")));
    let e = fails(&["no-such-command"]);
    assert!(e.contains("unrecognized subcommand"), "{e}");
    let e = fails(&["eval", "altitude", "--no-such-flag"]);
    assert!(e.contains("--no-such-flag"), "{e}");
}

/// `sarmap <cmd> ... --flag` as the docs and README write it, per command: inline code spans
/// and code lines, with their `[--flag ...]` continuation lines.
fn documented_flags() -> Vec<(String, String, String)> {
    let cmds: Vec<&str> = covered().keys().copied().collect();
    let mut files: Vec<PathBuf> = std::fs::read_dir(repo().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    files.push(repo().join("README.md"));
    files.sort();
    let mut out = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let mut current: Option<String> = None;
        for (n, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("```") {
                current = None;
                continue;
            }
            let mut segments: Vec<(String, &str)> = Vec::new();
            let mut rest = line;
            while let Some(i) = rest.find("sarmap ") {
                let after = &rest[i + 7..];
                let word: String = after
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
                    .collect();
                if cmds.contains(&word.as_str()) {
                    let tail = &after[word.len()..];
                    let seg = tail.split('`').next().unwrap();
                    segments.push((word.clone(), seg));
                    current = Some(word);
                }
                rest = after;
            }
            if segments.is_empty() {
                let t = line.trim_start();
                match &current {
                    // A continuation line (code blocks, fenced or indented, wrap long usages).
                    Some(c) if t.starts_with('[') || t.starts_with("--") => {
                        segments.push((c.clone(), line));
                    }
                    _ => current = None,
                }
            }
            for (cmd, seg) in segments {
                let mut s = seg;
                while let Some(i) = s.find("--") {
                    let prev = s[..i].chars().last();
                    let name: String = s[i + 2..]
                        .chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
                        .collect();
                    if !prev.is_some_and(|c| c.is_ascii_alphanumeric() || c == '-')
                        && !name.is_empty()
                    {
                        let at = format!("{}:{}", f.display(), n + 1);
                        out.push((cmd.clone(), name.clone(), at));
                    }
                    s = &s[i + 2 + name.len()..];
                }
            }
        }
    }
    out
}

#[test]
fn docs_name_only_commands_and_flags_that_exist() {
    let documented = documented_flags();
    // The docs name the main flags of every command that takes any: a parse that finds none
    // would pass vacuously.
    for (cmd, flag) in [
        ("serve", "web-root"),
        ("export", "tak"),
        ("eval", "annotations"),
        ("eval", "trials"),
        ("sim", "record"),
    ] {
        assert!(
            documented.iter().any(|(c, f, _)| c == cmd && f == flag),
            "expected the docs to show `sarmap {cmd} --{flag}`"
        );
    }
    let cov = covered();
    for (cmd, flag, at) in &documented {
        let known = flag == "help" || flag == "log" || cov[cmd.as_str()].1.contains(&flag.as_str());
        assert!(
            known,
            "{at}: `sarmap {cmd} --{flag}` is not a flag of `sarmap {cmd}`"
        );
    }
}

// ------------------------------------------------------------------------------------------
// sim, record, replay, serve, export: a mission from the simulator through Zenoh into the
// server's record and out again.
// ------------------------------------------------------------------------------------------

fn wrote_messages(stderr: &str) -> u64 {
    let line = stderr
        .lines()
        .find(|l| l.starts_with("wrote "))
        .unwrap_or_else(|| panic!("no `wrote N messages` line in:\n{stderr}"));
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[test]
fn sim_and_serve_build_a_map_that_export_writes_in_every_format() {
    let dir = tmp("serve");
    let scenario = short_scenario(&dir, 5.0);
    let sc = scenario.to_str().unwrap();

    // sim --record: straight into an MCAP file, no bus; same seed, same file.
    let rec = dir.join("sim.mcap");
    let (_, e) = ok(&[
        "sim",
        sc,
        "--seed",
        "3",
        "--mission",
        "clitest",
        "--encoding",
        "cbor",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let n_sim = wrote_messages(&e);
    assert!(n_sim > 100, "{e}");
    let rec2 = dir.join("sim2.mcap");
    ok(&[
        "sim",
        sc,
        "--seed",
        "3",
        "--mission",
        "clitest",
        "--encoding",
        "cbor",
        "--record",
        rec2.to_str().unwrap(),
    ]);
    let recs = sarmap_record::read(&rec).unwrap();
    assert_eq!(recs.len() as u64, n_sim);
    assert_eq!(recs, sarmap_record::read(&rec2).unwrap(), "sim is seeded");
    assert!(
        recs.iter()
            .all(|r| r.key.starts_with("sarmap/@v1/clitest/"))
    );
    assert!(
        recs.iter()
            .all(|r| r.encoding == sarmap_protocol::Encoding::Cbor),
        "--encoding cbor"
    );
    let e = fails(&["sim", sc, "--encoding", "xml", "--record", "x.mcap"]);
    assert!(e.contains("unknown encoding"), "{e}");
    let e = fails(&["sim", "no-such-scenario", "--fast"]);
    assert!(e.contains("neither a built-in scenario"), "{e}");

    // serve with every flag over a config that says otherwise, and a web root of our own.
    let cfg = dir.join("sarmap.toml");
    server_config(&cfg, "clitest", true);
    let web = dir.join("web");
    std::fs::create_dir_all(&web).unwrap();
    std::fs::write(web.join("index.html"), "<title>cli test root</title>").unwrap();
    let db = dir.join("s1.db");
    // A base map: a real MBTiles (SQLite) file with one tile; the bytes need not be an image
    // for the server, which serves what the file holds.
    let tiles = dir.join("base.mbtiles");
    {
        let c = rusqlite::Connection::open(&tiles).unwrap();
        c.execute_batch(
            "CREATE TABLE metadata (name TEXT, value TEXT);
             CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB);
             INSERT INTO metadata VALUES ('name', 'cli test tiles'), ('format', 'png');
             INSERT INTO tiles VALUES (0, 0, 0, x'89504e470d0a1a0a');",
        )
        .unwrap();
    }
    let (zport, hport) = (port(), port());
    let addr: SocketAddr = format!("127.0.0.1:{hport}").parse().unwrap();
    serves(addr, &db);
    let s1 = Proc::spawn(
        &[
            "--log",
            "info",
            "serve",
            "-c",
            cfg.to_str().unwrap(),
            "--http",
            &addr.to_string(),
            "--db",
            db.to_str().unwrap(),
            "--demo",
            "--no-demo",
            "--listen",
            &endpoint(zport),
            "--web-root",
            web.to_str().unwrap(),
            "--tiles",
            tiles.to_str().unwrap(),
        ],
        &[],
    );
    wait_until("the server's HTTP API", 90, || {
        http(addr, "/healthz").is_some()
    });
    let (st, body) = http(addr, "/").unwrap();
    assert_eq!(st, 200);
    assert!(body.contains("cli test root"), "--web-root: {body}");
    let t = get_json(addr, "/api/v1/tiles.json").unwrap();
    assert_eq!(t["name"], "cli test tiles", "--tiles: {t}");
    // A tile file that is not one stops `serve` with its reason, before anything starts.
    let not_tiles = dir.join("not.mbtiles");
    std::fs::write(&not_tiles, "not a database, only text of some length").unwrap();
    let e = fails(&[
        "serve",
        "--no-demo",
        "--db",
        dir.join("refused.db").to_str().unwrap(),
        "--http",
        "127.0.0.1:0",
        "--tiles",
        not_tiles.to_str().unwrap(),
    ]);
    assert!(
        e.contains("map.tiles") && e.contains("not.mbtiles") && e.contains("not a database"),
        "{e}"
    );
    assert!(!dir.join("refused.db").exists());
    let m = get_json(addr, "/api/v1/mission").unwrap();
    assert_eq!(m["mission"], "clitest");
    assert_eq!(m["demo"], false, "--no-demo given last wins over --demo");
    assert_eq!(m["database"], db.display().to_string());
    assert!(victims(addr).is_empty(), "nothing published yet");
    assert!(s1.stderr().contains("INFO"), "--log info: {}", s1.stderr());

    // sim --fast over the bus: scenario-time stamps, every message received and judged.
    let (_, e) = ok(&[
        "sim",
        sc,
        "--seed",
        "9",
        "--fast",
        "--mission",
        "clitest",
        "--connect",
        &endpoint(zport),
    ]);
    assert!(e.contains(&format!("published {n_sim} messages")), "{e}");
    wait_until("the fast sim's messages accepted", 90, || {
        judged(addr) == n_sim
    });
    // sim in real time (the default --speed 1, stamped with the wall clock: a live server ages
    // its tracks on that clock) onto the server's --listen endpoint.
    let (_, e) = ok(&[
        "sim",
        sc,
        "--seed",
        "4",
        "--speed",
        "1",
        "--mission",
        "clitest",
        "--connect",
        &endpoint(zport),
    ]);
    assert!(e.contains("published "), "{e}");
    wait_until("victims from the live sim", 90, || {
        !victims(addr).is_empty()
    });
    let v = &victims(addr)[0];
    assert_eq!(v["class"], "sports ball", "{v}");
    s1.signal("-TERM");
    let (st, e) = s1.finish(60);
    assert!(st.success(), "SIGTERM is a clean shutdown: {e}");

    // export: every format from the record the server left.
    let dbs = db.to_str().unwrap();
    let cfgs = cfg.to_str().unwrap();
    let (gj, e) = ok(&[
        "export", "--db", dbs, "--config", cfgs, "--format", "geojson",
    ]);
    assert!(e.contains("exported from"), "{e}");
    let gj: serde_json::Value = serde_json::from_str(&gj).unwrap();
    assert_eq!(gj["type"], "FeatureCollection");
    assert_eq!(gj["sarmap:frame"], "wgs84", "origin from the config");
    let lon = gj["features"][0]["geometry"]["coordinates"][0]
        .as_f64()
        .unwrap();
    assert!((lon - 4.37).abs() < 0.01, "{gj}");
    // --origin overrides the config's.
    let (gj2, _) = ok(&[
        "export",
        "--db",
        dbs,
        "--config",
        cfgs,
        "--format",
        "geojson",
        "--origin",
        "10.0,20.0,5",
    ]);
    let gj2: serde_json::Value = serde_json::from_str(&gj2).unwrap();
    let lon2 = gj2["features"][0]["geometry"]["coordinates"][0]
        .as_f64()
        .unwrap();
    assert!((lon2 - 20.0).abs() < 0.01, "{gj2}");
    let e = fails(&[
        "export", "--db", dbs, "--config", cfgs, "--format", "geojson", "--origin", "1,2",
    ]);
    assert!(e.contains("expected lat,lon,alt"), "{e}");
    // Without an origin: local ENU GeoJSON, and the formats that need the globe say so.
    let bare = dir.join("bare.toml");
    server_config(&bare, "clitest", false);
    let bares = bare.to_str().unwrap();
    let (local, _) = ok(&[
        "export", "--db", dbs, "--config", bares, "--format", "geojson",
    ]);
    let local: serde_json::Value = serde_json::from_str(&local).unwrap();
    assert_eq!(local["sarmap:frame"], "enu_local_m");
    for f in ["kml", "foxglove", "cot"] {
        let e = fails(&["export", "--db", dbs, "--config", bares, "--format", f]);
        assert!(e.contains("no geodetic origin"), "{f}: {e}");
    }
    // The embedded demo config is another mission: the record is refused, not misread.
    let e = fails(&["export", "--db", dbs, "--format", "csv"]);
    assert!(e.contains("clitest"), "{e}");
    let (fx, _) = ok(&[
        "export", "--db", dbs, "--config", cfgs, "--format", "foxglove",
    ]);
    let fx: serde_json::Value = serde_json::from_str(&fx).unwrap();
    assert!(
        fx["geojson"]
            .as_str()
            .unwrap()
            .contains("FeatureCollection")
    );
    let kml_path = dir.join("map.kml");
    ok(&[
        "export",
        "--db",
        dbs,
        "--config",
        cfgs,
        "--format",
        "kml",
        "--out",
        kml_path.to_str().unwrap(),
    ]);
    let kml = std::fs::read_to_string(&kml_path).unwrap();
    assert!(kml.contains("<kml") && kml.contains("<Placemark"), "{kml}");
    let (link, _) = ok(&[
        "export",
        "--db",
        dbs,
        "--config",
        cfgs,
        "--format",
        "kml-link",
        "--url",
        "http://example.invalid:9/api/v1/map.kml",
        "--refresh-s",
        "7",
    ]);
    assert!(
        link.contains("http://example.invalid:9/api/v1/map.kml"),
        "{link}"
    );
    assert!(link.contains("<refreshInterval>7"), "{link}");
    // Both documents are valid OGC KML 2.2 (the XSD, through lxml) with no icon off the machine.
    let link_path = dir.join("link.kml");
    std::fs::write(&link_path, &link).unwrap();
    if let Some(py) = python_with("lxml, fastkml") {
        let script = repo().join("tests/kml/validate.py");
        let o = Command::new(py)
            .arg(script)
            .arg(&kml_path)
            .arg(&link_path)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "KML against the OGC 2.2 schema: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let (csv, _) = ok(&["export", "--db", dbs, "--config", cfgs, "--format", "csv"]);
    let rows: Vec<&str> = csv.lines().collect();
    assert!(rows.len() >= 2 && rows[0].contains("id"), "{csv}");
    // --at-ns before the first capture: the map as it was then, empty.
    let (early, _) = ok(&[
        "export", "--db", dbs, "--config", cfgs, "--format", "csv", "--at-ns", "1",
    ]);
    assert_eq!(early.trim().lines().count(), 1, "header only: {early}");
    // --bom: the same table behind a UTF-8 byte order mark; refused for other formats.
    let (bom, _) = ok(&[
        "export", "--db", dbs, "--config", cfgs, "--format", "csv", "--bom",
    ]);
    assert_eq!(bom.strip_prefix('\u{feff}'), Some(csv.as_str()), "{bom}");
    assert!(!csv.starts_with('\u{feff}'), "no mark unless asked");
    let e = fails(&[
        "export", "--db", dbs, "--config", cfgs, "--format", "geojson", "--bom",
    ]);
    assert!(e.contains("--bom applies to --format csv only"), "{e}");
    // cot, also pushed to a TAK input that is a real TCP listener here.
    let tak = TcpListener::bind("127.0.0.1:0").unwrap();
    let tak_addr = tak.local_addr().unwrap().to_string();
    let reader = std::thread::spawn(move || {
        let (mut s, _) = tak.accept().unwrap();
        let mut got = String::new();
        s.read_to_string(&mut got).unwrap();
        got
    });
    let (cot, e) = ok(&[
        "export", "--db", dbs, "--config", cfgs, "--format", "cot", "--tak", &tak_addr,
    ]);
    let pushed = reader.join().unwrap();
    let n_events = cot.matches("<event ").count();
    assert!(n_events >= 3, "a victim and two robots: {cot}");
    assert!(e.contains(&format!("pushed {n_events} CoT events")), "{e}");
    assert_eq!(pushed.matches("<event ").count(), n_events);
    let e = fails(&[
        "export",
        "--db",
        &dir.join("none.db").display().to_string(),
        "--format",
        "csv",
    ]);
    assert!(e.contains("does not exist"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The `mcap` Python package resolves a JSON Schema for every channel of a `--foxglove`
/// recording, every message (JSON and CBOR) validates against it, and the Foxglove views hold
/// the robots' transforms and the victims.
fn mcap_has_schemas(file: &Path, recorder_stderr: &str) {
    let Some(py) = python_with("mcap, jsonschema, cbor2") else {
        return;
    };
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/mcap/check_schemas.py"
    );
    let o = Command::new(py).arg(script).arg(file).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    let report: serde_json::Value = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{e}: {text} {}", String::from_utf8_lossy(&o.stderr)));
    assert!(o.status.success(), "{report:#}");
    let ch = report["channels"].as_object().unwrap();
    let schema = |t: &str| ch[t]["schema"].as_str().unwrap().to_string();
    let pose = ch
        .keys()
        .find(|t| t.ends_with("/drone/pose"))
        .unwrap_or_else(|| panic!("no drone pose channel: {report:#}"));
    assert_eq!(schema(pose), "sarmap.RobotPose");
    let det = ch.keys().find(|t| t.contains("/detections/")).unwrap();
    assert_eq!(schema(det), "sarmap.DetectionFrame");
    assert_eq!(ch[det]["encoding"], "cbor", "the demo's robots speak CBOR");
    assert_eq!(
        schema("sarmap/@v1/demo2/@server/victims"),
        "sarmap.VictimsSnapshot"
    );
    assert_eq!(schema("/foxglove/tf"), "foxglove.FrameTransform");
    assert_eq!(schema("/foxglove/victims"), "foxglove.SceneUpdate");
    assert!(
        ch["/foxglove/victims"]["entities"].as_u64().unwrap_or(0) >= 1,
        "a victim in the scene: {report:#}"
    );
    let lists = ch["sarmap/@v1/demo2/@server/victims"]["messages"]
        .as_u64()
        .unwrap();
    assert!(
        recorder_stderr.contains(&format!("and {lists} server victim lists")),
        "{recorder_stderr}"
    );
}

#[test]
fn record_captures_the_demo_mission_and_a_looping_sim() {
    let dir = tmp("record");
    let scenario = short_scenario(&dir, 3.0);
    let sc = scenario.to_str().unwrap();

    // A recorder listening, the server's built-in demo (config from SARMAP_CONFIG) connecting.
    let rport = port();
    let out = dir.join("demo.mcap");
    let recorder = Proc::spawn(
        &[
            "record",
            "--out",
            out.to_str().unwrap(),
            "--mission",
            "demo2",
            "--foxglove",
            "--mode",
            "peer",
            "--listen",
            &endpoint(rport),
        ],
        &[],
    );
    recorder.wait_for_stderr("recording sarmap/@v1/demo2/**", 60);
    let cfg = dir.join("sarmap.toml");
    server_config(&cfg, "demo2", false);
    let hport = port();
    let addr: SocketAddr = format!("127.0.0.1:{hport}").parse().unwrap();
    serves(addr, &dir.join("s2.db"));
    let server = Proc::spawn(
        &[
            "serve",
            "--http",
            &addr.to_string(),
            "--db",
            dir.join("s2.db").to_str().unwrap(),
            "--no-demo",
            "--demo",
            "--listen",
            &endpoint(port()),
            "--connect",
            &endpoint(rport),
        ],
        &[("SARMAP_CONFIG", cfg.to_str().unwrap())],
    );
    // A victim seen 30 times: seconds of demo traffic have gone out over the bus by then.
    wait_until("a victim of the demo mission seen 30 times", 120, || {
        victims(addr)
            .iter()
            .any(|v| v["observations"].as_u64().unwrap_or(0) >= 30)
    });
    let m = get_json(addr, "/api/v1/mission").unwrap();
    assert_eq!(m["mission"], "demo2", "config from SARMAP_CONFIG");
    assert_eq!(m["demo"], true, "--demo given last wins over --no-demo");
    assert!(!server.stderr().contains("INFO"), "SARMAP_LOG=warn");
    recorder.signal("-INT");
    let (st, e) = recorder.finish(60);
    assert!(st.success(), "{e}");
    let n = wrote_messages(&e);
    assert!(
        n > 0,
        "the demo's messages reached the recorder over --connect: {e}"
    );
    drop(server);
    // Robot messages only: the server's lists and the Foxglove views are skipped on reading.
    let (o, _) = ok(&["eval", out.to_str().unwrap()]);
    assert!(o.contains(&format!("{n} records")), "{o}");
    mcap_has_schemas(&out, &e);

    // --duration ends the recording by itself; a sim on --loop at --speed 20 keeps publishing,
    // so a 2 s window holds more than one pass of the 3 s scenario (retried while the sessions
    // find each other).
    let (_, e) = ok(&[
        "sim",
        sc,
        "--mission",
        "loop",
        "--record",
        dir.join("pass.mcap").to_str().unwrap(),
    ]);
    let one_pass = wrote_messages(&e);
    let lport = port();
    let sim = Proc::spawn(
        &[
            "sim",
            sc,
            "--mission",
            "loop",
            "--loop",
            "--speed",
            "20",
            "--listen",
            &endpoint(lport),
            "--multicast",
        ],
        &[],
    );
    sim.wait_for_stderr("publishing short", 60);
    let looped = dir.join("loop.mcap");
    let t0 = Instant::now();
    loop {
        let (_, e) = ok(&[
            "record",
            "--out",
            looped.to_str().unwrap(),
            "--mission",
            "loop",
            "--duration",
            "2",
            "--connect",
            &endpoint(lport),
        ]);
        let n = wrote_messages(&e);
        if n > one_pass {
            let recs = sarmap_record::read(&looped).unwrap();
            assert_eq!(recs.len() as u64, n);
            assert!(recs.iter().all(|r| r.key.starts_with("sarmap/@v1/loop/")));
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "a looping sim never filled 2 s with more than one pass ({n} <= {one_pass})"
        );
    }
    drop(sim);

    // replay (client mode, 4x) into a recorder: the same records, no faster than 4x.
    let (_, e) = ok(&[
        "sim",
        sc,
        "--seed",
        "2",
        "--mission",
        "rp",
        "--record",
        dir.join("orig.mcap").to_str().unwrap(),
    ]);
    let n_orig = wrote_messages(&e);
    let orig = sarmap_record::read(&dir.join("orig.mcap")).unwrap();
    let span = |r: &[sarmap_record::Record]| {
        (r.last().unwrap().recv_ns - r.first().unwrap().recv_ns) as f64 * 1e-9
    };
    let again = dir.join("again.mcap");
    let t0 = Instant::now();
    loop {
        let rp = port();
        let recorder = Proc::spawn(
            &[
                "record",
                "--out",
                again.to_str().unwrap(),
                "--mission",
                "rp",
                "--duration",
                "8",
                "--listen",
                &endpoint(rp),
            ],
            &[],
        );
        recorder.wait_for_stderr("recording", 60);
        let (_, e) = ok(&[
            "replay",
            dir.join("orig.mcap").to_str().unwrap(),
            "--speed",
            "4",
            "--keep-stamps",
            "--mode",
            "client",
            "--connect",
            &endpoint(rp),
        ]);
        assert!(e.contains(&format!("replayed {n_orig} messages")), "{e}");
        let (st, e) = recorder.finish(60);
        assert!(st.success(), "{e}");
        if wrote_messages(&e) == n_orig {
            break;
        }
        // Everything published reaches a subscriber that is up, unless the recording window
        // closed first on a loaded machine: try again.
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "replay never delivered all {n_orig} messages: {e}"
        );
    }
    let got = sarmap_record::read(&again).unwrap();
    let key_payload = |r: &[sarmap_record::Record]| -> Vec<(String, Vec<u8>)> {
        r.iter()
            .map(|x| (x.key.clone(), x.payload.clone()))
            .collect()
    };
    assert_eq!(
        key_payload(&got),
        key_payload(&orig),
        "replay publishes the exact payloads in order"
    );
    assert!(
        span(&got) >= 0.95 * span(&orig) / 4.0,
        "--speed 4 keeps the relative timing: {} s recorded for {} s",
        span(&got),
        span(&orig)
    );
    let e = fails(&[
        "replay",
        dir.join("none.mcap").to_str().unwrap(),
        "--speed",
        "0",
    ]);
    assert!(!e.is_empty());
    let e = fails(&["replay", looped.to_str().unwrap(), "--speed=-1"]);
    assert!(e.contains("must be >= 0"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

// ------------------------------------------------------------------------------------------
// eval: scenarios, TOML files, the CyberZoo set, recordings.
// ------------------------------------------------------------------------------------------

#[test]
fn eval_scores_scenarios_files_the_cyberzoo_set_and_recordings() {
    let dir = tmp("eval");
    let scenario = short_scenario(&dir, 4.0);
    let sc = scenario.to_str().unwrap();

    let (o, _) = ok(&["eval", "cyberzoo-1.0", "--seeds", "1", "--duration", "4"]);
    assert!(o.starts_with("cyberzoo-1.0 (1 seeds)"), "{o}");
    for v in ["ground", "drone", "fused"] {
        let row = o
            .lines()
            .find(|l| l.trim_start().starts_with(v))
            .unwrap_or_else(|| panic!("no {v} row:\n{o}"));
        assert!(row.contains('%') && row.contains('±'), "{row}");
    }

    let dump = dir.join("dump.json");
    let (o, e) = ok(&[
        "eval",
        sc,
        "--seeds",
        "2",
        "--json",
        "--dump-measurements",
        dump.to_str().unwrap(),
    ]);
    let reports: serde_json::Value = serde_json::from_str(&o).unwrap();
    assert_eq!(reports.as_array().unwrap().len(), 1);
    assert_eq!(reports[0]["scenario"], "short");
    assert_eq!(reports[0]["seeds"], serde_json::json!([0, 1]));
    assert_eq!(reports[0]["summary"].as_array().unwrap().len(), 3);
    let dumps: serde_json::Value = serde_json::from_slice(&std::fs::read(&dump).unwrap()).unwrap();
    assert_eq!(dumps.as_array().unwrap().len(), 6, "2 seeds x 3 variants");
    assert!(e.contains("wrote 6 measurement streams"), "{e}");

    let (o, _) = ok(&[
        "eval",
        "cyberzoo",
        "--seeds",
        "1",
        "--duration",
        "2",
        "--json",
    ]);
    let reports: serde_json::Value = serde_json::from_str(&o).unwrap();
    let names: Vec<&str> = reports
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["scenario"].as_str().unwrap())
        .collect();
    assert_eq!(names, sarmap_sim::CYBERZOO);

    // A recording: no ground truth, the victims it yields.
    let rec = dir.join("run.mcap");
    ok(&["sim", sc, "--seed", "1", "--record", rec.to_str().unwrap()]);
    let (o, _) = ok(&["eval", rec.to_str().unwrap()]);
    let head = o.lines().next().unwrap();
    assert!(head.contains("no ground truth in a recording"), "{o}");
    assert!(
        o.lines().any(|l| l.trim_start().starts_with("victim")),
        "{o}"
    );
    let (o, _) = ok(&["eval", rec.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&o).unwrap();
    assert!(!v.as_array().unwrap().is_empty(), "{o}");

    let e = fails(&["eval", "cyberzoo-1.0", "--seeds", "0"]);
    assert!(e.contains("--seeds must be at least 1"), "{e}");
    for flag in [["--annotations", "x.json"], ["--trials", "3"]] {
        let e = fails(&["eval", "cyberzoo-1.0", flag[0], flag[1]]);
        assert!(
            e.contains("apply to `sarmap eval keypoints|terrain|altitude|vo`"),
            "{e}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

// ------------------------------------------------------------------------------------------
// eval keypoints | terrain | altitude: the library evaluations the docs quote.
// ------------------------------------------------------------------------------------------

fn num(s: &str) -> f64 {
    s.trim_end_matches('%').parse().unwrap()
}

/// The slice cut to `even` + `odd` usable persons (by id parity), with its repeated image
/// entries kept and one annotation given twice.
fn coco_cut(slice: &Path, even: usize, odd: usize) -> String {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(slice).unwrap()).unwrap();
    let usable = |a: &&serde_json::Value| {
        let kp: Vec<f64> = a["keypoints"]
            .as_array()
            .map(|k| k.iter().map(|x| x.as_f64().unwrap()).collect())
            .unwrap_or_default();
        kp.len() == 51
            && kp.chunks(3).filter(|p| p[2] > 0.0).count() >= 10
            && [5, 6, 11, 12].iter().all(|&j| kp[3 * j + 2] > 0.0)
    };
    let mut anns: Vec<&serde_json::Value> = v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(usable)
        .collect();
    anns.sort_by_key(|a| a["id"].as_u64().unwrap());
    anns.dedup_by_key(|a| a["id"].as_u64().unwrap());
    let pick = |parity: u64, n: usize| -> Vec<serde_json::Value> {
        anns.iter()
            .filter(|a| a["id"].as_u64().unwrap() % 2 == parity)
            .take(n)
            .map(|a| (*a).clone())
            .collect()
    };
    let mut kept = pick(0, even);
    kept.extend(pick(1, odd));
    if let Some(first) = kept.first().cloned() {
        kept.push(first);
    }
    serde_json::json!({ "images": v["images"], "annotations": kept }).to_string()
}

#[test]
fn eval_keypoints_prints_the_documented_table_and_handles_any_coco_file() {
    let Some(slice) = coco_slice() else { return };
    let dir = tmp("keypoints");
    // From the repository root without --annotations: the shared slice, the table body.md quotes.
    let out = Command::new(BIN)
        .args(["eval", "keypoints"])
        .current_dir(repo())
        .output()
        .unwrap();
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let docs = std::fs::read_to_string(repo().join("docs/body.md")).unwrap();
    let quoted: Vec<&str> = docs
        .split("```text\nkeypoint completion:")
        .nth(1)
        .expect("body.md quotes the table")
        .split("```")
        .next()
        .unwrap()
        .lines()
        .skip(1)
        .collect();
    let printed: Vec<&str> = table
        .lines()
        .skip_while(|l| !l.starts_with("keypoint completion:"))
        .skip(1)
        .collect();
    assert_eq!(quoted.len(), 21, "header and 20 rows in body.md");
    assert_eq!(
        printed, quoted,
        "docs/body.md quotes what `sarmap eval keypoints` prints"
    );

    let (o, _) = ok(&[
        "eval",
        "keypoints",
        "--annotations",
        slice.to_str().unwrap(),
        "--json",
    ]);
    let r: serde_json::Value = serde_json::from_str(&o).unwrap();
    let (fit, eval) = (
        r["fit_persons"].as_u64().unwrap(),
        r["eval_persons"].as_u64().unwrap(),
    );
    assert!(
        table.contains(&format!(
            "{fit} persons fitted (even ids), {eval} evaluated (odd ids)"
        )),
        "{table}"
    );
    // The JSON carries the table's figures.
    let regimes = r["regimes"].as_array().unwrap();
    assert_eq!(regimes.len(), 5);
    let head = regimes.iter().find(|g| g["regime"] == "head").unwrap();
    let learned = head["stats"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| {
            s["completer"]
                .as_str()
                .unwrap()
                .starts_with("mixture+gaussian")
        })
        .unwrap();
    let row = table
        .lines()
        .find(|l| l.starts_with("head") && l.contains("mixture+gaussian"))
        .unwrap();
    let cols: Vec<&str> = row.split_whitespace().collect();
    let mean = num(cols[cols.len() - 5]);
    assert!(
        (mean - learned["mean"].as_f64().unwrap()).abs() < 5e-4,
        "{row} vs {learned}"
    );

    // A small file (repeated image entries, one annotation twice): works, with the mixture cut
    // to what its persons support.
    let small = dir.join("small.json");
    std::fs::write(&small, coco_cut(&slice, 12, 11)).unwrap();
    let (o, _) = ok(&[
        "eval",
        "keypoints",
        "--annotations",
        small.to_str().unwrap(),
    ]);
    assert!(
        o.contains("12 persons fitted (even ids), 11 evaluated (odd ids)"),
        "{o}"
    );
    assert!(o.contains("mixture+gaussian (K=1)"), "{o}");
    assert_eq!(
        o.lines().filter(|l| l.contains("gaussian prior")).count(),
        5,
        "{o}"
    );
    // Below the stated minimum, either half.
    for (even, odd, half) in [(9, 12, "even"), (12, 9, "odd")] {
        std::fs::write(&small, coco_cut(&slice, even, odd)).unwrap();
        let e = fails(&[
            "eval",
            "keypoints",
            "--annotations",
            small.to_str().unwrap(),
        ]);
        assert!(
            e.contains(&format!(
                "needs at least 10 usable persons with {half} annotation ids"
            )) && e.contains("found 9"),
            "{e}"
        );
    }
    let e = fails(&[
        "eval",
        "keypoints",
        "--annotations",
        "/nonexistent/coco.json",
    ]);
    assert!(
        e.contains("reading the COCO keypoints file /nonexistent/coco.json"),
        "{e}"
    );
    for (bad, says) in [
        ("{not json", "COCO annotations JSON"),
        ("{\"annotations\": 3}", "COCO annotations JSON"),
        (
            "{\"annotations\": [{\"id\": 5, \"keypoints\": [1, 2, 2]}]}",
            "expected 51 keypoint values",
        ),
        ("{\"annotations\": []}", "found 0"),
    ] {
        std::fs::write(&small, bad).unwrap();
        let e = fails(&[
            "eval",
            "keypoints",
            "--annotations",
            small.to_str().unwrap(),
        ]);
        assert!(e.contains(says), "{bad}: {e}");
    }
    let e = fails(&["eval", "keypoints", "--trials", "3"]);
    assert!(e.contains("--trials applies to"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_terrain_and_altitude_print_their_tables_and_the_same_figures_as_json() {
    // Terrain, 20 trials per cell (the docs' run uses the default 1000).
    let (t, _) = ok(&["eval", "terrain", "--trials", "20"]);
    assert!(t.contains("20 trials/cell, seed 6"), "{t}");
    let (j, _) = ok(&["eval", "terrain", "--trials", "20", "--json"]);
    let j: serde_json::Value = serde_json::from_str(&j).unwrap();
    let cells = j["grid"]["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 12, "4 distances x 3 elevations");
    let row = |d: f64, z: f64| {
        t.lines()
            .find(|l| {
                let c: Vec<&str> = l.split_whitespace().collect();
                c.len() > 2 && c[0].parse() == Ok(d) && c[1].parse() == Ok(z)
            })
            .unwrap_or_else(|| panic!("no {d} m / {z} m row:\n{t}"))
    };
    for c in cells {
        let (d, z) = (
            c["distance_m"].as_f64().unwrap(),
            c["elevation_m"].as_f64().unwrap(),
        );
        let cols: Vec<&str> = row(d, z).split_whitespace().collect();
        // "d z | ground % +drone % | ..."
        let ground = num(cols[3]);
        let drone = num(cols[5]);
        let jg = 100.0 * c["ground_only"]["mean_rel_error"].as_f64().unwrap();
        let jd = 100.0 * c["with_drone"]["mean_rel_error"].as_f64().unwrap();
        assert!(
            (ground - jg).abs() < 0.051 && (drone - jd).abs() < 0.051,
            "{cols:?} vs {c}"
        );
        assert_eq!(
            c["ground_only"]["trials"].as_u64().unwrap()
                + c["ground_only"]["failures"].as_u64().unwrap(),
            20
        );
    }
    // The rough-terrain runs do not depend on --trials: the figures terrain.md quotes.
    for (key, label) in [
        ("rough", "drone distance on"),
        ("rough_ground_only", "drone distance off"),
    ] {
        let at = &j[key]["at_markers"];
        let mm = 1000.0 * at["rmse_m"].as_f64().unwrap();
        assert!(t.contains(label), "{t}");
        assert!(
            t.lines()
                .any(|l| l.starts_with("at markers") && l.contains(&format!("{mm:.1}"))),
            "{key} at markers {mm:.1} mm not in:\n{t}"
        );
    }
    for bad in [
        ["--trials", "0"],
        ["--annotations", "x.json"],
        ["--duration", "3"],
    ] {
        let e = fails(&["eval", "terrain", bad[0], bad[1]]);
        assert!(e.contains("--"), "{e}");
    }

    // Altitude, 5 frames per height and per scene condition (the docs' run uses the defaults).
    let (t, _) = ok(&["eval", "altitude", "--trials", "5"]);
    assert!(
        t.starts_with("Altitude on rendered scenes: 5 frames/condition, seed 11"),
        "{t}"
    );
    assert!(
        t.contains("Altitude from vehicles: 5 frames/height, seed 7"),
        "{t}"
    );
    assert!(t.contains("aim max(0.5 m, 2 %) up to 50 m: MAE "), "{t}");
    assert!(
        t.contains("2σ coverage >= 90 % in every condition: "),
        "{t}"
    );
    let (j, _) = ok(&["eval", "altitude", "--trials", "5", "--json"]);
    let j: serde_json::Value = serde_json::from_str(&j).unwrap();
    let scenes = j["scenes"]["rows"].as_array().unwrap();
    for r in scenes {
        let name = r["condition"]["name"].as_str().unwrap();
        let line = t
            .lines()
            .find(|l| l.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| panic!("no {name} row:\n{t}"));
        assert_eq!(r["all"]["frames"], 5);
        let est: f64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        let want = 100.0 * r["all"]["estimates"].as_f64().unwrap() / 5.0;
        assert!((est - want).abs() < 0.06, "{line} vs {r}");
    }
    let j = &j["heights"];
    let rows = j["rows"].as_array().unwrap();
    let heights: Vec<f64> = rows
        .iter()
        .map(|r| r["height_m"].as_f64().unwrap())
        .collect();
    assert_eq!(
        heights,
        [5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 75.0, 100.0, 150.0, 200.0]
    );
    for r in rows {
        assert_eq!(r["frames"], 5);
        let h = r["height_m"].as_f64().unwrap();
        let line = t
            .lines()
            .find(|l| l.split_whitespace().next().and_then(|w| w.parse().ok()) == Some(h))
            .unwrap_or_else(|| panic!("no {h} m row:\n{t}"));
        let mae: f64 = line.split_whitespace().nth(3).unwrap().parse().unwrap();
        assert!(
            (mae - r["mae_m"].as_f64().unwrap()).abs() < 5e-4,
            "{line} vs {r}"
        );
    }
    assert!(j["aim_met_up_to_50m"].is_boolean());
    let e = fails(&["eval", "altitude", "--dump-measurements", "x.json"]);
    assert!(e.contains("apply to scenario evaluations"), "{e}");
}

#[test]
fn eval_vo_prints_every_sequence_writes_tum_files_and_refuses_misplaced_flags() {
    // 6 frames per sequence (the docs' run uses the default 400): the table, the JSON and the
    // TUM files agree, and the rendered start is tracked without loss.
    let dir = tmp("eval-vo");
    let out = dir.join("tum");
    let (t, _) = ok(&[
        "eval",
        "vo",
        "--trials",
        "6",
        "--out",
        out.to_str().unwrap(),
    ]);
    // Six frames are well under a metre of path: no drift per metre, said as "-", not NaN.
    assert!(!t.contains("NaN"), "{t}");
    for name in [
        "drone-takeoff-stereo",
        "drone-takeoff-mono",
        "ground-robot-stereo",
    ] {
        let row = t
            .lines()
            .find(|l| l.trim_start().starts_with(name))
            .unwrap_or_else(|| panic!("{name}: {t}"));
        let cols: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(cols[cols.len() - 4], "-", "RPE column of {row}");
        for suffix in ["est", "gt"] {
            let text = std::fs::read_to_string(out.join(format!("{name}.{suffix}.tum"))).unwrap();
            let lines: Vec<&str> = text.lines().collect();
            assert_eq!(lines.len(), 6, "{name}.{suffix}: {text}");
            let fields: Vec<f64> = lines[1]
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            assert_eq!(fields.len(), 8);
            assert!(
                (fields[0] - 0.05).abs() < 1e-9,
                "20 Hz stamps: {}",
                lines[1]
            );
            let q = (fields[4].powi(2) + fields[5].powi(2) + fields[6].powi(2) + fields[7].powi(2))
                .sqrt();
            assert!((q - 1.0).abs() < 1e-6, "unit quaternion: {}", lines[1]);
        }
    }
    let (j, _) = ok(&["eval", "vo", "--trials", "6", "--json"]);
    let j: serde_json::Value = serde_json::from_str(&j).unwrap();
    let rows = j.as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for r in rows {
        assert_eq!(r["frames"], 6);
        assert_eq!(r["lost"], 0, "{r}");
        assert!(r["ate_raw_m"].as_f64().unwrap() < 0.05, "{r}");
        assert!(r["meets_bar"].as_bool().unwrap(), "{r}");
    }
    let e = fails(&["eval", "vo", "--trials", "2"]);
    assert!(e.contains("at least 3"), "{e}");
    // A smaller CPU budget is taken, said in the header and still tracks the short sequences.
    let (t, _) = ok(&[
        "eval",
        "vo",
        "--trials",
        "6",
        "--features",
        "300",
        "--levels",
        "4",
    ]);
    assert!(t.contains("300 ORB features over 4 levels"), "{t}");
    assert_eq!(
        t.lines().filter(|l| l.trim_end().ends_with("yes")).count(),
        3,
        "{t}"
    );
    let e = fails(&["eval", "vo", "--trials", "6", "--levels", "0"]);
    assert!(
        e.contains("--levels") && e.contains("pyramid levels"),
        "{e}"
    );
    let e = fails(&["eval", "altitude", "--out", "x"]);
    assert!(
        e.contains("--out, --features and --levels apply to `sarmap eval vo` only"),
        "{e}"
    );
    let e = fails(&["eval", "terrain", "--features", "300"]);
    assert!(e.contains("apply to `sarmap eval vo` only"), "{e}");
    let e = fails(&["eval", "cyberzoo-1.0", "--out", "x"]);
    assert!(
        e.contains("apply to `sarmap eval keypoints|terrain|altitude|vo`"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

// ------------------------------------------------------------------------------------------
// altitude: the flags tests/altitude_cli.rs does not run (stdin, YAML camera, pitch, widths,
// the tables).
// ------------------------------------------------------------------------------------------

const F: f64 = 1416.0;

/// A frame of cars seen from `height` m by a camera pitched `pitch_deg` forward of nadir, as a
/// protocol JSON line plus `extra` fields.
fn altitude_line(frame: u64, height: f64, pitch_deg: f64, extra: serde_json::Value) -> String {
    use sarmap_geometry::PinholeCamera;
    use sarmap_navigation::{CameraAttitude, GroundVehicle, obb_of_quad, project_vehicle};
    use sarmap_protocol::{BBox, Detection, DetectionFrame, OrientedBox};
    let cam = PinholeCamera::ideal(1920, 1080, F, F, 960.0, 540.0).unwrap();
    let att = CameraAttitude {
        pitch_from_nadir_rad: pitch_deg.to_radians(),
        roll_rad: 0.0,
    };
    let mut detections = Vec::new();
    for (fw, left, yaw) in [
        (-4.0, -6.0, 0.1),
        (0.0, 0.0, 0.0),
        (3.0, 5.0, 1.2),
        (6.0, -3.0, 2.0),
        (8.0, 7.0, 0.6),
    ] {
        let v = GroundVehicle {
            forward_m: fw + height * pitch_deg.to_radians().tan(),
            left_m: left,
            length_m: 4.5,
            width_m: 1.85,
            plane_height_m: 0.8,
            yaw_rad: yaw,
        };
        let Some(quad) = project_vehicle(&cam, &att, height, &v) else {
            continue;
        };
        let obb = obb_of_quad(&quad, "car", 0.9);
        let (xs, ys) = (quad.iter().map(|p| p.x), quad.iter().map(|p| p.y));
        let bbox = BBox {
            x_min: xs.clone().fold(f64::INFINITY, f64::min),
            x_max: xs.fold(f64::NEG_INFINITY, f64::max),
            y_min: ys.clone().fold(f64::INFINITY, f64::min),
            y_max: ys.fold(f64::NEG_INFINITY, f64::max),
        };
        if bbox.x_min < 0.0 || bbox.y_min < 0.0 || bbox.x_max > 1920.0 || bbox.y_max > 1080.0 {
            continue;
        }
        detections.push(Detection {
            class: "car".into(),
            class_id: None,
            score: 0.9,
            bbox,
            obb: Some(OrientedBox {
                cx: obb.cx,
                cy: obb.cy,
                width: obb.w,
                height: obb.h,
                angle_rad: obb.angle_rad,
            }),
            keypoints: None,
        });
    }
    assert!(detections.len() >= 3, "cars out of view at {height} m");
    let f = DetectionFrame {
        v: 1,
        robot: "uav1".into(),
        camera: "down".into(),
        stamp_ns: 1_000_000_000 * frame as i64,
        frame,
        image_width: 1920,
        image_height: 1080,
        detections,
    };
    let mut v = serde_json::to_value(f).unwrap();
    for (k, x) in extra.as_object().unwrap() {
        v[k] = x.clone();
    }
    v.to_string()
}

fn ros_yaml(f: f64) -> String {
    format!(
        "image_width: 1920\nimage_height: 1080\ncamera_name: down\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{f}, 0, 960, 0, {f}, 540, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n"
    )
}

/// Heights of the table `sarmap altitude` prints (frame, stamp, height, ...).
fn table_heights(table: &str) -> Vec<f64> {
    table
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().nth(2).unwrap().parse().unwrap())
        .collect()
}

#[test]
fn altitude_reads_stdin_and_yaml_and_applies_pitch_and_widths() {
    let dir = tmp("altitude");
    let cam = dir.join("cam.yaml");
    std::fs::write(&cam, ros_yaml(F)).unwrap();
    let heights = [30.0, 40.0];
    let lines: String = heights
        .iter()
        .enumerate()
        .map(|(i, h)| altitude_line(i as u64, *h, 12.0, serde_json::json!({})) + "\n")
        .collect();
    let run_stdin = |extra: &[&str]| -> String {
        let mut args = vec!["altitude", "-", "--camera", cam.to_str().unwrap()];
        args.extend_from_slice(extra);
        let mut child = Command::new(BIN)
            .args(&args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(lines.as_bytes())
            .unwrap();
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    let tilted = table_heights(&run_stdin(&["--pitch-from-nadir-deg", "12"]));
    for (est, h) in tilted.iter().zip(heights) {
        assert!((est - h).abs() < 0.02 * h, "pitch told: {est} m for {h} m");
    }
    let nadir = table_heights(&run_stdin(&["--pitch-from-nadir-deg", "0"]));
    for ((n, t), h) in nadir.iter().zip(&tilted).zip(heights) {
        assert!(
            (n - h).abs() > 2.0 * (t - h).abs(),
            "a wrong pitch is worse: {n} vs {t} at {h}"
        );
    }
    // No pitch at all: the tilt is searched from the boxes; each frame is either refused with
    // its reason or estimated with a sigma that covers the truth.
    let untold = run_stdin(&[]);
    for (line, h) in untold.lines().skip(1).zip(heights) {
        let cols: Vec<&str> = line.split_whitespace().collect();
        if cols[2] == "-" {
            assert!(line.contains("camera tilt unknown"), "{line}");
        } else {
            let (est, sigma): (f64, f64) = (cols[2].parse().unwrap(), cols[3].parse().unwrap());
            assert!((est - h).abs() <= 2.0 * sigma, "{line} for {h} m");
            assert!(line.contains("tilt "), "the inferred tilt is shown: {line}");
        }
    }
    // A search capped below the true 12° cannot reach it: those frames come out worse or not
    // at all; an impossible cap is refused.
    let capped = run_stdin(&["--max-tilt-deg", "4"]);
    assert_eq!(capped.lines().count(), 1 + heights.len(), "{capped}");
    assert!(!capped.contains("tilt 12"), "{capped}");
    let e = fails(&[
        "altitude",
        "-",
        "--camera",
        cam.to_str().unwrap(),
        "--max-tilt-deg",
        "95",
    ]);
    assert!(e.contains("--max-tilt-deg 95"), "{e}");
    // Vehicles 2.0 m wide instead of 1.85: heights scale with the width above the roof plane.
    let wide = table_heights(&run_stdin(&[
        "--pitch-from-nadir-deg",
        "12",
        "--width",
        "car=2.0",
    ]));
    for (w, t) in wide.iter().zip(&tilted) {
        let ratio = (w - 0.8) / (t - 0.8);
        assert!((ratio - 2.0 / 1.85).abs() < 0.01, "{w} vs {t}");
    }
    // A class of its own width: trucks are not cars, so nothing changes for these frames.
    let trucks = table_heights(&run_stdin(&[
        "--pitch-from-nadir-deg",
        "12",
        "--width",
        "truck=2.5",
    ]));
    assert_eq!(trucks, tilted);
    for (bad, says) in [
        ("car=abc", "width \"abc\""),
        ("car=50", "not a vehicle width"),
        ("car", "class=metres"),
    ] {
        let e = fails(&[
            "altitude",
            "-",
            "--camera",
            cam.to_str().unwrap(),
            "--width",
            bad,
        ]);
        assert!(e.contains(says), "{bad}: {e}");
    }

    // The pitch a frame carries wins over the flag; known heights feed --fit-focal's table.
    let file = dir.join("frames.jsonl");
    let lines: String = heights
        .iter()
        .enumerate()
        .map(|(i, h)| {
            altitude_line(
                i as u64,
                *h,
                12.0,
                serde_json::json!({"pitch_from_nadir_deg": 12.0, "known_height_m": h}),
            ) + "\n"
        })
        .collect();
    std::fs::write(&file, lines).unwrap();
    let (t, _) = ok(&[
        "altitude",
        file.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
    ]);
    assert_eq!(table_heights(&t).len(), 2);
    for (est, h) in table_heights(&t).iter().zip(heights) {
        assert!(
            (est - h).abs() < 0.02 * h,
            "per-frame pitch: {est} m for {h} m"
        );
    }
    assert!(
        t.contains("error "),
        "known heights give the error column: {t}"
    );
    std::fs::write(&cam, ros_yaml(1250.0)).unwrap();
    let (t, _) = ok(&[
        "altitude",
        file.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
        "--fit-focal",
    ]);
    let focal: f64 = t.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!((focal - F).abs() < 0.01 * F, "fitted {focal} px:\n{t}");
    assert!(t.contains("from 2 frames (initial 1250.0 px)"), "{t}");
    std::fs::write(&cam, "image_width: 1920\n").unwrap();
    let e = fails(&[
        "altitude",
        file.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
    ]);
    assert!(e.contains("camera model in"), "{e}");
    std::fs::write(&file, "").unwrap();
    std::fs::write(&cam, ros_yaml(F)).unwrap();
    let e = fails(&[
        "altitude",
        file.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
    ]);
    assert!(e.contains("holds no detection frames"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

// ------------------------------------------------------------------------------------------
// token: a crew access token and its config entry.
// ------------------------------------------------------------------------------------------

#[test]
fn token_prints_a_login_link_and_the_digest_the_server_is_configured_with() {
    let out = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(["token", "--name", "medic-1", "--role", "operator"])
        .args(["--url", "http://10.0.0.2:8080/"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let token = text
        .split("http://10.0.0.2:8080/login#token=")
        .nth(1)
        .unwrap_or_else(|| panic!("no login link in:\n{text}"))
        .trim();
    assert_eq!(token.len(), 43, "32 random bytes, base64url");
    // The printed entry is valid config, and admits exactly this token.
    let entry: String = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .collect::<Vec<_>>()
        .join("\n");
    let cfg = sarmap_server::ServerConfig::from_toml(&entry, Path::new("printed")).unwrap();
    let t = &cfg.auth.tokens[0];
    assert_eq!((t.name.as_str(), t.role.as_str()), ("medic-1", "operator"));
    assert_eq!(t.sha256, sarmap_server::token_sha256_hex(token));
    // Default role: viewer; a second token differs.
    let again = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(["token", "--name", "medic-2"])
        .output()
        .unwrap();
    let again = String::from_utf8(again.stdout).unwrap();
    assert!(again.contains("role = \"viewer\""), "{again}");
    assert!(
        again.contains("http://127.0.0.1:8080/login#token="),
        "{again}"
    );
    assert!(!again.contains(token));
    let e = fails(&["token", "--name", "x", "--role", "admin"]);
    assert!(e.contains("expected viewer or operator"), "{e}");
    let e = fails(&["token", "--name", "operator"]);
    assert!(e.contains("choose another name"), "{e}");
    let e = fails(&["token", "--name", "two words"]);
    assert!(e.contains("[A-Za-z0-9_-]"), "{e}");
}

#![allow(clippy::unwrap_used)]
//! Several base stations on one mission, as processes on loopback: two Zenoh routers (`zenohd`
//! of the same release, deploy/install-zenohd.sh), the link between them through a proxy the
//! test can cut, three `sarmap serve` stations (north and east on router 1, south on router 2),
//! robots publishing to different stations. Checked: a victim seen by robots of two stations is
//! one victim everywhere; crew decisions reach every station; a station cut off for 30 s keeps
//! working alone, and after the heal the maps converge (same victims, ids, crew states,
//! positions within their uncertainty) with no duplicate decision; a router killed and
//! restarted mid-mission; a station that joins late catches up.

mod common;

use common::*;
use sarmap_bus::{BusConfig, Publisher};
use sarmap_protocol::{Encoding, Message};
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const MISSION: &str = "mesh";

/// `zenohd` from deploy/install-zenohd.sh (or `SARMAP_ZENOHD`); `None` skips the test unless
/// `SARMAP_REQUIRE_EXTERNAL=1` (deploy/test-all.sh), where its absence fails.
fn zenohd() -> Option<PathBuf> {
    let p = std::env::var_os("SARMAP_ZENOHD")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../.tools/zenohd-1.10.2-debug/bin/zenohd")
        });
    if p.exists() {
        return Some(p);
    }
    assert!(
        std::env::var("SARMAP_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
        "zenohd missing at {}: run deploy/install-zenohd.sh",
        p.display()
    );
    eprintln!(
        "skipped: no zenohd at {} (deploy/install-zenohd.sh)",
        p.display()
    );
    None
}

fn port() -> u16 {
    sarmap_bus::free_loopback_port().unwrap()
}

struct Router {
    bin: PathBuf,
    listen: u16,
    connect: Option<u16>,
    child: Option<Child>,
}

impl Router {
    fn start(bin: &Path, listen: u16, connect: Option<u16>) -> Router {
        let mut r = Router {
            bin: bin.to_path_buf(),
            listen,
            connect,
            child: None,
        };
        r.restart();
        r
    }

    fn restart(&mut self) {
        // The field configuration of deploy/mesh/, with loopback endpoints instead of the
        // sector addresses: what the test runs is what the deployment guide installs.
        let file =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/mesh/router-north.json5");
        let connect: Vec<String> = self
            .connect
            .iter()
            .map(|c| format!("tcp/127.0.0.1:{c}"))
            .collect();
        let mut cmd = Command::new(&self.bin);
        cmd.arg("-c")
            .arg(file)
            .arg(format!(
                "--cfg=listen/endpoints:[\"tcp/127.0.0.1:{}\"]",
                self.listen
            ))
            .arg(format!(
                "--cfg=connect/endpoints:{}",
                serde_json::to_string(&connect).unwrap()
            ))
            .env("RUST_LOG", "error")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit());
        self.child = Some(cmd.spawn().unwrap());
        let addr: SocketAddr = format!("127.0.0.1:{}", self.listen).parse().unwrap();
        wait_until("the router to listen", 60, || {
            TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok()
        });
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            c.kill().unwrap();
            c.wait().unwrap();
        }
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A TCP forwarder standing for the link between the two routers; `cut` closes every
/// connection through it and refuses new ones until `heal`.
struct Link {
    cut: Arc<AtomicBool>,
    live: Arc<Mutex<Vec<TcpStream>>>,
}

impl Link {
    fn start(listen: u16, to: u16) -> Link {
        let cut = Arc::new(AtomicBool::new(false));
        let live: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let l = TcpListener::bind(("127.0.0.1", listen)).unwrap();
        let (c, lv) = (cut.clone(), live.clone());
        std::thread::spawn(move || {
            for inc in l.incoming() {
                let Ok(inc) = inc else { continue };
                if c.load(Ordering::SeqCst) {
                    let _ = inc.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(out) = TcpStream::connect(("127.0.0.1", to)) else {
                    continue;
                };
                {
                    let mut v = lv.lock().unwrap();
                    v.push(inc.try_clone().unwrap());
                    v.push(out.try_clone().unwrap());
                }
                for (mut a, mut b) in [
                    (inc.try_clone().unwrap(), out.try_clone().unwrap()),
                    (out, inc),
                ] {
                    std::thread::spawn(move || {
                        let mut buf = [0u8; 16384];
                        loop {
                            match a.read(&mut buf) {
                                Ok(0) | Err(_) => break,
                                Ok(n) => {
                                    if b.write_all(&buf[..n]).is_err() {
                                        break;
                                    }
                                }
                            }
                        }
                        let _ = b.shutdown(Shutdown::Both);
                    });
                }
            }
        });
        Link { cut, live }
    }

    fn cut(&self) {
        self.cut.store(true, Ordering::SeqCst);
        for s in self.live.lock().unwrap().drain(..) {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    fn heal(&self) {
        self.cut.store(false, Ordering::SeqCst);
    }
}

struct Station {
    name: &'static str,
    http: SocketAddr,
    config: PathBuf,
    child: Option<Child>,
}

impl Station {
    fn start(dir: &Path, name: &'static str, number: u32, router: u16, robots: &[&str]) -> Station {
        let http: SocketAddr = format!("127.0.0.1:{}", port()).parse().unwrap();
        let db = dir.join(name).join("var/mission.db");
        std::fs::create_dir_all(db.parent().unwrap()).unwrap();
        let robots: String = robots
            .iter()
            .map(|r| format!("[[robots]]\nid = \"{r}\"\nkind = \"fixed\"\n"))
            .collect();
        let text = format!(
            r#"mission = "{MISSION}"
{robots}
[zenoh]
mode = "client"
listen = []
connect = ["tcp/127.0.0.1:{router}"]
[http]
bind = "{http}"
[store]
path = "{db}"
[demo]
enabled = false
[station]
id = "{name}"
number = {number}
heartbeat_ms = 300
sync_interval_ms = 1000
query_timeout_ms = 1000
unreachable_after_s = 3.0
"#,
            db = db.display()
        );
        let config = dir.join(format!("{name}.toml"));
        std::fs::write(&config, text).unwrap();
        serves(http, &db);
        let mut s = Station {
            name,
            http,
            config,
            child: None,
        };
        s.restart();
        s
    }

    fn restart(&mut self) {
        self.child = Some(
            Command::new(env!("CARGO_BIN_EXE_sarmap"))
                .args(["serve", "--config"])
                .arg(&self.config)
                .env("SARMAP_LOG", "warn")
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
                .unwrap(),
        );
        let a = self.http;
        wait_until("the station's HTTP", 90, || {
            request(a, "GET", "/healthz", "").is_some()
        });
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A robot with a fixed camera `dx` metres east, seeing three people, at 10 Hz while `on`.
fn robot(
    rt: &tokio::runtime::Runtime,
    router: u16,
    id: &'static str,
    dx: f64,
    on: Arc<AtomicBool>,
) {
    rt.spawn(async move {
        let cfg = BusConfig {
            mode: "client".into(),
            listen: vec![],
            connect: vec![format!("tcp/127.0.0.1:{router}")],
            ..BusConfig::default()
        };
        let session = sarmap_bus::open(&cfg).await.unwrap();
        let p = Publisher::new(session, MISSION, Encoding::Json);
        let mut cam = fixed_camera(id, dx);
        let mut n = 0u64;
        loop {
            if on.load(Ordering::SeqCst) {
                let now = sarmap_bus::now_ns();
                if n.is_multiple_of(10) {
                    cam.stamp_ns = now;
                    let _ = p.publish(&Message::Camera(cam.clone())).await;
                }
                let _ = p.publish(&people_frame(id, &cam, n, now)).await;
                n += 1;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
}

/// What must agree between stations: per victim id, (status, priority, note, stations).
type View = BTreeMap<u64, (String, String, String, Vec<String>)>;

fn victims(s: &Station) -> Vec<Value> {
    get(s.http, "/api/v1/victims")["victims"]
        .as_array()
        .unwrap()
        .clone()
}

fn view(s: &Station) -> View {
    victims(s)
        .iter()
        .map(|v| {
            let mut st: Vec<String> = v["stations"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .map(|t| t["station"].as_str().unwrap().to_string())
                        .collect()
                })
                .unwrap_or_default();
            st.sort();
            (
                v["id"].as_u64().unwrap(),
                (
                    v["status"].as_str().unwrap_or("").to_string(),
                    v["priority"].as_str().unwrap_or("").to_string(),
                    v["note"].as_str().unwrap_or("").to_string(),
                    st,
                ),
            )
        })
        .collect()
}

/// Positions of the same victim at two stations agree within 3σ of the larger uncertainty.
fn positions_agree(a: &Station, b: &Station) -> bool {
    let pos = |s: &Station| -> BTreeMap<u64, (f64, f64, f64)> {
        victims(s)
            .iter()
            .map(|v| {
                let p = &v["position_enu"];
                let c = &v["covariance_xy"];
                let tr = c[0].as_f64().unwrap() + c[3].as_f64().unwrap();
                (
                    v["id"].as_u64().unwrap(),
                    (p[0].as_f64().unwrap(), p[1].as_f64().unwrap(), tr),
                )
            })
            .collect()
    };
    let (pa, pb) = (pos(a), pos(b));
    pa.iter().all(|(id, (x, y, tr))| {
        pb.get(id).is_some_and(|(x2, y2, tr2)| {
            let sigma = tr.max(*tr2).sqrt();
            (x - x2).hypot(y - y2) <= 3.0 * sigma + 0.05
        })
    })
}

/// How long until every station shows the same view (with `n` victims) and positions agree.
fn converge(stations: &[&Station], n: usize, what: &str, secs: u64) -> Duration {
    let t0 = Instant::now();
    let mut last = String::new();
    while t0.elapsed() < Duration::from_secs(secs) {
        let views: Vec<View> = stations.iter().map(|s| view(s)).collect();
        // The same decisions too: a view can agree before them (another station's own map
        // already carries the decisions applied to its tracks).
        let decisions: Vec<Value> = stations
            .iter()
            .map(|s| stations_of(s)["decisions"].clone())
            .collect();
        if views[0].len() == n
            && views.iter().all(|v| *v == views[0])
            && decisions.iter().all(|d| *d == decisions[0])
            && stations.windows(2).all(|w| positions_agree(w[0], w[1]))
        {
            return t0.elapsed();
        }
        last = format!("{views:#?}");
        for s in stations {
            let m = http(s.http, "/metrics").map(|(_, b)| b).unwrap_or_default();
            let mesh: Vec<&str> = m.lines().filter(|l| l.starts_with("sarmap_mesh")).collect();
            last += &format!("\n{}: {}\n{}", s.name, stations_of(s), mesh.join("\n"));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!("{what}: no convergence in {secs} s; last views:\n{last}");
}

fn act(s: &Station, id: u64, body: &str) -> Value {
    let (st, b) = request(
        s.http,
        "POST",
        &format!("/api/v1/victims/{id}/actions"),
        body,
    )
    .unwrap();
    assert_eq!(st, 200, "{} action on {id}: {b}", s.name);
    serde_json::from_str(&b).unwrap()
}

/// The id of the victim nearest `x` east on `s`'s map.
fn victim_near(s: &Station, x: f64) -> u64 {
    victims(s)
        .iter()
        .min_by(|a, b| {
            let d = |v: &Value| (v["position_enu"][0].as_f64().unwrap() - x).abs();
            d(a).total_cmp(&d(b))
        })
        .unwrap()["id"]
        .as_u64()
        .unwrap()
}

fn stations_of(s: &Station) -> Value {
    get(s.http, "/api/v1/stations")
}

fn record_crew_actions(s: &Station) -> u64 {
    get(s.http, "/api/v1/mission")["record"]["crew_actions"]
        .as_u64()
        .unwrap()
}

#[test]
fn three_stations_share_one_map_through_cuts_router_restarts_and_late_joins() {
    let Some(zd) = zenohd() else { return };
    let dir = std::env::temp_dir().join(format!("sarmap-mesh-{}-{}", std::process::id(), port()));
    std::fs::create_dir_all(&dir).unwrap();
    let (r1p, r2p, linkp) = (port(), port(), port());
    let mut r1 = Router::start(&zd, r1p, None);
    let link = Link::start(linkp, r1p);
    let _r2 = Router::start(&zd, r2p, Some(linkp));

    let north = Station::start(&dir, "north", 1, r1p, &["ua"]);
    let east = Station::start(&dir, "east", 2, r1p, &["ub"]);
    let south = Station::start(&dir, "south", 3, r2p, &["uc", "uc2", "ur"]);

    let rt = tokio::runtime::Runtime::new().unwrap();
    let on = Arc::new(AtomicBool::new(true));
    let later = Arc::new(AtomicBool::new(false));
    // ua (north) and uc (south) watch the same three people; ub (east) three others 40 m east.
    robot(&rt, r1p, "ua", 0.0, on.clone());
    robot(&rt, r2p, "uc", 0.0, on.clone());
    robot(&rt, r1p, "ub", 40.0, on.clone());
    robot(&rt, r2p, "uc2", 80.0, later.clone());
    // South's robot ur has roamed into north's sector: it publishes through router 1, and its
    // frames still reach south (and only south) over the backbone.
    robot(&rt, r1p, "ur", 0.0, on.clone());
    let all = [&north, &east, &south];

    // One map: six victims, the three seen from north and south one victim each.
    let t = converge(&all, 6, "first picture", 90);
    eprintln!("mesh: first common map after {:.1} s", t.as_secs_f64());
    let v = view(&north);
    let shared: Vec<u64> = v
        .iter()
        .filter(|(_, e)| e.3 == ["north", "south"])
        .map(|(id, _)| *id)
        .collect();
    assert_eq!(shared.len(), 3, "{v:#?}");
    assert_eq!(
        v.values().filter(|e| e.3 == ["east"]).count(),
        3,
        "east's own three: {v:#?}"
    );
    for s in all {
        let info = stations_of(s);
        assert_eq!(info["stations"].as_array().unwrap().len(), 3, "{info}");
    }
    wait_until("the roaming robot's frames at its own station", 60, || {
        victims(&north).iter().any(|v| {
            v["stations"].as_array().is_some_and(|a| {
                a.iter().any(|t| {
                    t["station"] == "south"
                        && t["seen_by"].as_array().unwrap().iter().any(|r| r == "ur")
                })
            })
        })
    });
    let robots = get(north.http, "/api/v1/robots");
    assert!(
        robots["robots"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["robot"] != "ur"),
        "north fuses only its own robots: {robots}"
    );

    // A decision at north reaches east and south.
    let v1 = victim_near(&north, 0.0);
    act(&north, v1, r#"{"action":"confirm","author":"medic-n"}"#);
    converge(&all, 6, "north's confirm", 30);
    assert_eq!(view(&south)[&v1].0, "confirmed");

    // South cut off for 30 s: both sides keep working alone.
    link.cut();
    let cut_at = Instant::now();
    wait_until("north to see south unreachable", 30, || {
        stations_of(&north)["stations"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s["station"] == "south" && s["reachable"] == false)
    });
    later.store(true, Ordering::SeqCst);
    // uc2's three people appear at south only.
    wait_until("south to map uc2's people", 60, || view(&south).len() == 9);
    assert_eq!(view(&north).len(), 6);
    // Decisions on both sides of the cut, one pair in conflict on the same victim: north's first,
    // south's later, so south's wins everywhere after the heal.
    let v_east = victim_near(&north, 40.0);
    act(
        &north,
        v_east,
        r#"{"action":"false_alarm","author":"medic-n"}"#,
    );
    act(
        &north,
        v1,
        r#"{"action":"priority","priority":"routine","author":"medic-n"}"#,
    );
    std::thread::sleep(Duration::from_millis(50));
    act(
        &south,
        v1,
        r#"{"action":"priority","priority":"urgent","author":"medic-s"}"#,
    );
    act(&south, v1, r#"{"action":"rescued","author":"medic-s"}"#);
    let v_south_only = victim_near(&south, 80.0);
    act(
        &south,
        v_south_only,
        r#"{"action":"note","text":"under the slab","author":"medic-s"}"#,
    );
    // North's own robot still updates its map while cut off.
    let seen = |s: &Station| -> i64 {
        victims(s)
            .iter()
            .filter(|v| v["id"] == v1)
            .map(|v| v["last_seen_ns"].as_i64().unwrap())
            .next()
            .unwrap()
    };
    let before = seen(&north);
    wait_until("north's map to move on alone", 30, || seen(&north) > before);
    assert_eq!(
        view(&north)[&v1].0,
        "confirmed",
        "south's rescue is not there yet"
    );
    let left = Duration::from_secs(30).saturating_sub(cut_at.elapsed());
    std::thread::sleep(left);

    // Heal: one map again, nine victims, south's later decisions win.
    link.heal();
    let t = converge(&all, 9, "heal after a 30 s partition", 90);
    eprintln!(
        "mesh: converged {:.1} s after a 30 s partition healed",
        t.as_secs_f64()
    );
    let v = view(&east);
    assert_eq!(v[&v1].0, "rescued");
    assert_eq!(v[&v1].1, "urgent");
    assert_eq!(v[&v_east].0, "false_alarm");
    assert_eq!(v[&v_south_only].2, "under the slab");
    // Six decisions in all, each recorded once at every station, however often it arrived.
    for s in all {
        assert_eq!(stations_of(s)["decisions"], 6, "{}", s.name);
        assert_eq!(
            record_crew_actions(s),
            6,
            "{} recorded each decision once",
            s.name
        );
    }

    // Router 1 killed and restarted mid-mission: north and east reconnect, the map holds.
    r1.kill();
    std::thread::sleep(Duration::from_secs(3));
    r1.restart();
    let v_b = victim_near(&east, 40.0);
    wait_until("east's robot back after the router restart", 60, || {
        victims(&east).iter().any(|v| {
            v["id"] == v_b
                && v["last_seen_ns"].as_i64().unwrap() > sarmap_bus::now_ns() - 2_000_000_000
        })
    });
    act(&east, v_b, r#"{"action":"reopen","author":"medic-e"}"#);
    converge(&all, 9, "after the router restart", 90);
    assert_eq!(view(&south)[&v_b].0, "detected");

    // A station that joins late, with no robot of its own, catches up on everything.
    let t0 = Instant::now();
    let west = Station::start(&dir, "west", 4, r1p, &[]);
    converge(&[&north, &east, &south, &west], 9, "late joiner", 60);
    eprintln!(
        "mesh: a late joiner showed the whole map {:.1} s after its process started",
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(record_crew_actions(&west), 7);

    on.store(false, Ordering::SeqCst);
    later.store(false, Ordering::SeqCst);
    drop(rt);
    drop((north, east, south, west));
    let _ = std::fs::remove_dir_all(&dir);
}

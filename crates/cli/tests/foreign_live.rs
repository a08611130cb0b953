#![allow(clippy::unwrap_used)]
//! A foreign-streams clip scored two ways gives the same figures: live (`sarmap replay --format
//! cyberzoo-foreign` publishing in real time over Zenoh to a real `sarmap serve` process and
//! polling its HTTP API) and offline (`sarmap eval cyberzoo-foreign`, the fusion library
//! in-process).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/cyberzoo-foreign");
    if p.join("README.md").is_file() {
        return Some(p);
    }
    assert!(
        std::env::var_os("SARMAP_REQUIRE_EXTERNAL").is_none(),
        "shared/data/cyberzoo-foreign is missing"
    );
    eprintln!("SKIP: shared/data/cyberzoo-foreign not found beside the repository");
    None
}

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn healthy(addr: SocketAddr) -> bool {
    use std::io::{Read, Write};
    let Ok(mut s) = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(1)) else {
        return false;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
    let req = format!("GET /healthz HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    if s.write_all(req.as_bytes()).is_err() {
        return false;
    }
    let mut buf = String::new();
    s.read_to_string(&mut buf).is_ok() && buf.starts_with("HTTP/1.1 200")
}

fn sarmap(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(args)
        .env("SARMAP_LOG", "warn")
        .stderr(Stdio::inherit())
        .output()
        .unwrap();
    assert!(out.status.success(), "sarmap {args:?} failed");
    serde_json::from_slice(&out.stdout).unwrap()
}

fn f(v: &serde_json::Value, k: &str) -> f64 {
    v["held"]["errors"][k]
        .as_f64()
        .unwrap_or_else(|| panic!("no {k} in {v}"))
}

#[test]
fn live_replay_scores_like_the_offline_eval() {
    let Some(d) = data() else { return };
    let clip = d.join("r1.00/seed100");
    let clip_s = clip.to_str().unwrap();
    let dir = std::env::temp_dir().join(format!(
        "sarmap-foreign-live-{}-{}",
        std::process::id(),
        sarmap_bus::free_loopback_port().unwrap()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let zport = sarmap_bus::free_loopback_port().unwrap();
    let http: SocketAddr = format!("127.0.0.1:{}", sarmap_bus::free_loopback_port().unwrap())
        .parse()
        .unwrap();
    // The clip's robots with their kinds and the detector noise measured on the calibration
    // clip, as an integrator configures them (the offline eval uses the same); defaults otherwise.
    let noise = sarmap_eval::estimate_noise(
        &sarmap_eval::load_clip(
            &sarmap_eval::find_calibration(std::path::Path::new(clip_s)).unwrap(),
        )
        .unwrap(),
    );
    let n = |id: &str| {
        let v = noise[id];
        format!(
            "noise = {{ pixel_sigma = {:?}, box_sigma_rel = {:?} }}",
            v.pixel_sigma, v.box_sigma_rel
        )
    };
    // A viewer token suffices to poll the map: made with `sarmap token`, admitted by digest.
    let made = Command::new(env!("CARGO_BIN_EXE_sarmap"))
        .args(["token", "--name", "replay"])
        .output()
        .unwrap();
    let made = String::from_utf8(made.stdout).unwrap();
    let viewer = made.split("#token=").nth(1).unwrap().trim().to_string();
    let entry: Vec<&str> = made.lines().filter(|l| !l.starts_with('#')).collect();
    let entry = entry.join("\n");
    let cfg = dir.join("sarmap.toml");
    std::fs::write(
        &cfg,
        format!(
            r#"mission = "foreign"
[[robots]]
id = "ground"
kind = "ground"
{ground}
[[robots]]
id = "air"
kind = "drone"
{air}
[zenoh]
listen = ["tcp/127.0.0.1:{zport}"]
[http]
bind = "{http}"
[store]
path = "{db}"
{entry}
"#,
            db = dir.join("mission.db").display(),
            ground = n("ground"),
            air = n("air"),
        ),
    )
    .unwrap();
    let _server = Server(
        Command::new(env!("CARGO_BIN_EXE_sarmap"))
            .args(["serve", "--config"])
            .arg(&cfg)
            .env("SARMAP_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    let t0 = Instant::now();
    while !healthy(http) {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "server did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let samples = dir.join("samples.json");
    // 10 s of the clip (8 s scored) with both robots.
    let live = sarmap(&[
        "replay",
        "--format",
        "cyberzoo-foreign",
        clip_s,
        "--robots",
        "both",
        "--duration",
        "10",
        "--connect",
        &format!("tcp/127.0.0.1:{zport}"),
        "--http",
        &http.to_string(),
        "--token",
        &viewer,
        "--mission",
        "foreign",
        "--poll-ms",
        "20",
        "--out",
        samples.to_str().unwrap(),
        "--json",
    ]);
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&samples).unwrap()).unwrap();
    assert!(
        written.as_array().is_some_and(|a| !a.is_empty()) || written.is_object(),
        "display samples written: {written}"
    );
    let offline = sarmap(&[
        "eval",
        "cyberzoo-foreign",
        "--data",
        clip_s,
        "--robots",
        "both",
        "--duration",
        "10",
        "--json",
    ]);
    let off = &offline["clips"][0];
    let (cap, disp) = (&live["capture"], &live["display"]);
    eprintln!("offline {off}\nlive capture {cap}\nlive display {disp}");
    assert_eq!(live["polls_failed"], 0, "{live}");
    // Every message reached the server, and it took exactly what the library took offline.
    let acc: u64 = live["server_robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["accepted"].as_u64().unwrap() + r["rejected"].as_u64().unwrap())
        .sum();
    assert_eq!(acc, live["published"].as_u64().unwrap(), "{live}");
    let taken = |v: &serde_json::Value| -> u64 {
        v.as_array()
            .unwrap()
            .iter()
            .map(|r| r["accepted"].as_u64().unwrap())
            .sum()
    };
    let off_taken: u64 = off["counters"]["robots"]
        .as_object()
        .unwrap()
        .values()
        .flat_map(|r| r["accepted"].as_object().unwrap().values())
        .map(|n| n.as_u64().unwrap())
        .sum();
    assert_eq!(taken(&live["server_robots"]), off_taken, "{live}");
    // Stated tolerance, capture clock (the sample at the victim's last update stamp): a poll
    // every 20 ms misses some of the ~45 updates per second that offline sees, so the held
    // estimate is a little staler: mean error within 0.03 m, RMSE/r within 3 points, area within
    // 3 points, coverage within 2 points, the same number of victims.
    assert_eq!(cap["victims"], off["victims"], "victims on the map");
    let close = |k: &str, tol: f64| {
        let (a, b) = (f(cap, k), f(off, k));
        assert!(
            (a - b).abs() <= tol,
            "{k}: live {a} vs offline {b} (tolerance {tol})"
        );
    };
    close("mean_err_m", 0.03);
    close("rmse_r_pct", 3.0);
    close("area_pct", 3.0);
    let cov = |v: &serde_json::Value| v["held"]["coverage_pct"].as_f64().unwrap();
    assert!((cov(cap) - cov(off)).abs() <= 2.0);
    // Display clock (the sample when the poll saw it): the same figures plus latency. The ball
    // moves 0.63 m/s on this circle; a display up to 0.5 s late is off by at most 0.31 m more.
    let (md, mo) = (f(disp, "mean_err_m"), f(off, "mean_err_m"));
    assert!(
        md >= mo - 0.03 && md <= mo + 0.5 * 2.0 * std::f64::consts::PI * 0.1,
        "display mean error {md} vs offline {mo}"
    );
}

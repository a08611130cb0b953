//! Overload benchmark: N fixed robots publish person detections at a multiple of the rated load
//! (100 robots × 30 fps × 20 detections = 60 000 detections/s, docs/performance.md) from a
//! separate publisher process into a real server (record, fusion, HTTP) in this process.
//!
//! `cargo run --release -p sarmap-server --example overload -- [factor] [seconds] [robots]
//! [detections]` (defaults 3 20 100 20: each robot at 30 × factor fps). The publisher is this
//! binary again (`publish` mode), so its CPU is not the server's; pin the two apart with
//! `SARMAP_PUBLISHER_CPUS=1 taskset -c 0 cargo run ...` (the child runs under `taskset -c` with
//! that list when it is set). Prints per second: victims on the map, admitted and shed
//! detections/s, RSS; at the end: per-robot admitted/shed (min, median, max), robots with no
//! victim on the map, frames skipped as late, and `/healthz` latency p50/p99/max (one GET every
//! 20 ms over TCP from a thread of its own during the run).

#![allow(clippy::unwrap_used)]

use sarmap_bus::{BusConfig, Publisher};
use sarmap_protocol::{BBox, CameraInfo, Detection, DetectionFrame, Encoding, Message};
use sarmap_server::{RobotConfig, RobotKind, Server, ServerConfig};
use std::io::{BufRead, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const RATED_FPS: f64 = 30.0;

fn status_kb(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

/// User + system CPU seconds of this process (clock ticks of 1/100 s).
fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let t = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (t(11) + t(12)) / 100.0
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

/// The CyberZoo ground camera moved `dx` metres east (as the load example).
fn camera(robot: &str, template: &CameraInfo, dx: f64) -> CameraInfo {
    let mut c = template.clone();
    c.robot = robot.into();
    c.stamp_ns = sarmap_bus::now_ns();
    if let Some(h) = c.ground_homography.as_mut() {
        let last = h[2];
        for (x, w) in h[0].iter_mut().zip(last) {
            *x += dx * w;
        }
    }
    c
}

fn template() -> CameraInfo {
    let mut sc = sarmap_sim::Scenario::builtin("cyberzoo-1.0").unwrap();
    sc.duration_s = 1.0;
    let run = sc.generate(1).unwrap();
    run.messages
        .iter()
        .find_map(|(_, m)| match m {
            Message::Camera(c) if c.ground_homography.is_some() => Some(c.clone()),
            _ => None,
        })
        .unwrap()
}

/// Publisher mode: `publish PORT ROBOTS FPS K SECONDS`; prints `sent N` (frames) at the end.
async fn publish(a: &[String]) {
    let arg = |i: usize| a[i].parse::<f64>().unwrap();
    let (port, robots, fps, k, secs) = (
        arg(0) as u16,
        arg(1) as usize,
        arg(2),
        arg(3) as usize,
        arg(4),
    );
    let session = sarmap_bus::open(&BusConfig::loopback(
        sarmap_bus::free_loopback_port().unwrap(),
        &[port],
    ))
    .await
    .unwrap();
    let ok = sarmap_bus::wait_for_subscriber(
        &session,
        "sarmap/@v1/overload/probe/pose",
        Duration::from_secs(20),
    )
    .await
    .unwrap();
    assert!(ok, "server subscription not seen");
    let t = template();
    let p = Publisher::new(session, "overload", Encoding::Cbor);
    for i in 0..robots {
        let c = camera(&format!("r{i}"), &t, 50.0 * i as f64);
        p.publish(&Message::Camera(c)).await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    println!("start");
    let period = 1.0 / fps;
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut frames = vec![0u64; robots];
    let (w, h) = (t.width as f64, t.height as f64);
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        tick.tick().await;
        let elapsed = t0.elapsed().as_secs_f64();
        for (i, done) in frames.iter_mut().enumerate() {
            let phase = period * i as f64 / robots as f64;
            let due = ((elapsed - phase) / period).floor() as i64 + 1;
            // A publisher that falls behind does not catch up in a burst: it skips what it
            // missed (the offered rate printed at the end is what was sent).
            if (*done as i64) >= due {
                continue;
            }
            *done = due as u64;
            let frame = *done;
            let detections = (0..k)
                .map(|j| {
                    let cx = w * (0.05 + 0.9 * (j as f64 + 0.5) / k as f64)
                        + ((frame + j as u64) % 3) as f64;
                    let bh = h * 0.25;
                    Detection {
                        class: "person".into(),
                        class_id: Some(0),
                        score: 0.9,
                        bbox: BBox {
                            x_min: cx - bh * 0.15,
                            y_min: h * 0.6 - bh,
                            x_max: cx + bh * 0.15,
                            y_max: h * 0.6,
                        },
                        obb: None,
                        keypoints: None,
                    }
                })
                .collect();
            let f = DetectionFrame {
                v: 1,
                robot: format!("r{i}"),
                camera: t.camera.clone(),
                stamp_ns: sarmap_bus::now_ns(),
                frame,
                image_width: t.width,
                image_height: t.height,
                detections,
            };
            p.publish(&Message::Detections(f)).await.unwrap();
            sent_add(1);
        }
    }
    println!("sent {} {:.1}", sent_get(), t0.elapsed().as_secs_f64());
}

static SENT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
fn sent_add(n: u64) {
    SENT.fetch_add(n, Ordering::Relaxed);
}
fn sent_get() -> u64 {
    SENT.load(Ordering::Relaxed)
}

/// One `GET /healthz` over a fresh TCP connection; its latency.
fn healthz(addr: std::net::SocketAddr) -> Option<Duration> {
    let t = Instant::now();
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(5)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .ok()?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).ok()?;
    buf.starts_with(b"HTTP/1.1 200").then(|| t.elapsed())
}

fn pct(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.first().map(String::as_str) == Some("publish") {
        publish(&a[1..]).await;
        return;
    }
    let arg = |i: usize, d: f64| a.get(i).and_then(|x| x.parse().ok()).unwrap_or(d);
    let (factor, secs, robots, k) = (
        arg(0, 3.0),
        arg(1, 20.0),
        arg(2, 100.0) as usize,
        arg(3, 20.0) as usize,
    );
    let fps = RATED_FPS * factor;

    let dir = std::env::temp_dir().join(format!("sarmap-overload-{}", std::process::id()));
    let port = sarmap_bus::free_loopback_port().unwrap();
    let mut cfg = ServerConfig {
        mission: "overload".into(),
        ..ServerConfig::default()
    };
    cfg.zenoh = BusConfig::loopback(port, &[]);
    cfg.http.bind = "127.0.0.1:0".into();
    cfg.store.path = dir.join("overload.db");
    cfg.robots = (0..robots)
        .map(|i| RobotConfig {
            id: format!("r{i}"),
            kind: RobotKind::Fixed,
            cameras: vec![],
            noise: None,
        })
        .collect();
    let server_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("server")
        .enable_all()
        .build()
        .unwrap();
    let server = server_rt.spawn(Server::start(cfg)).await.unwrap().unwrap();
    let shared = server.shared.clone();
    let http = server.http_addr;

    let exe = std::env::current_exe().unwrap();
    let mut cmd = match std::env::var("SARMAP_PUBLISHER_CPUS") {
        Ok(cpus) => {
            let mut c = std::process::Command::new("taskset");
            c.arg("-c").arg(cpus).arg(&exe);
            c
        }
        Err(_) => std::process::Command::new(&exe),
    };
    let mut child = cmd
        .arg("publish")
        .args([
            port.to_string(),
            robots.to_string(),
            fps.to_string(),
            k.to_string(),
            secs.to_string(),
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "start");

    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let prober = std::thread::spawn(move || {
        let mut lat = Vec::new();
        let mut failed = 0u64;
        while !st.load(Ordering::Relaxed) {
            match healthz(http) {
                Some(d) => lat.push(d.as_secs_f64() * 1e3),
                None => failed += 1,
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        (lat, failed)
    });

    let m = &shared.metrics;
    let det0 = m.detections.load(Ordering::Relaxed);
    let cpu0 = cpu_s();
    let t0 = Instant::now();
    let mut last = (0u64, 0u64);
    let mut rss_max = 0u64;
    println!(
        "{robots} robots x {fps:.0} fps x {k} detections = {:.0} detections/s offered ({factor}x the rated 60 000), {secs} s; load average before {}",
        robots as f64 * fps * k as f64,
        loadavg()
    );
    println!("   t  victims  robots-on-map  admitted det/s  shed frames/s  RSS MiB");
    while t0.elapsed().as_secs_f64() < secs + 1.0 {
        tokio::time::sleep(Duration::from_secs(1)).await;
        let sh = shared.clone();
        let (victims, on_map) = tokio::task::spawn_blocking(move || {
            let v = sh.victims_snapshot().victims;
            let mut seen = std::collections::HashSet::new();
            for x in &v {
                seen.extend(x.seen_by.iter().cloned());
            }
            (v.len(), seen.len())
        })
        .await
        .unwrap();
        let det = m.detections.load(Ordering::Relaxed) - det0;
        let shed = m.shed_total();
        let rss = status_kb("VmRSS:") / 1024;
        rss_max = rss_max.max(rss);
        println!(
            "{:4.0}  {victims:7}  {on_map:13}  {:14}  {:13}  {rss:7}",
            t0.elapsed().as_secs_f64(),
            det - last.0,
            shed - last.1
        );
        last = (det, shed);
    }
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu_s() - cpu0;
    let sent_line = lines.next().and_then(Result::ok).unwrap_or_default();
    let _ = child.wait();
    stop.store(true, Ordering::Relaxed);
    let (mut lat, failed) = prober.join().unwrap();
    lat.sort_by(f64::total_cmp);

    let sent: u64 = sent_line
        .split_whitespace()
        .nth(1)
        .and_then(|x| x.parse().ok())
        .unwrap_or(0);
    let pub_s: f64 = sent_line
        .split_whitespace()
        .nth(2)
        .and_then(|x| x.parse().ok())
        .unwrap_or(secs);
    let snap = shared.robots_snapshot();
    let mut admitted: Vec<u64> = Vec::new();
    let mut shed: Vec<u64> = Vec::new();
    let mut late = 0u64;
    let mut reasons = std::collections::BTreeMap::<String, u64>::new();
    for r in &snap.robots {
        admitted.push(r.accepted.saturating_sub(1));
        shed.push(r.shed);
        late += r
            .dropped_by_reason
            .get("tracker_late")
            .copied()
            .unwrap_or(0);
        for (why, n) in &r.shed_by_reason {
            *reasons.entry(why.clone()).or_default() += n;
        }
    }
    let v = shared.victims_snapshot().victims;
    let mut seen = std::collections::HashSet::new();
    for x in &v {
        seen.extend(x.seen_by.iter().cloned());
    }
    admitted.sort_unstable();
    shed.sort_unstable();
    let mid = |x: &[u64]| x.get(x.len() / 2).copied().unwrap_or(0);
    println!(
        "offered {:.0} detections/s ({sent} frames in {pub_s:.1} s); admitted {:.0} detections/s",
        sent as f64 * k as f64 / pub_s,
        (m.detections.load(Ordering::Relaxed) - det0) as f64 / wall
    );
    println!(
        "per robot, frames admitted min/median/max {}/{}/{}, shed {}/{}/{}; shed by reason {reasons:?}",
        admitted.first().unwrap_or(&0),
        mid(&admitted),
        admitted.last().unwrap_or(&0),
        shed.first().unwrap_or(&0),
        mid(&shed),
        shed.last().unwrap_or(&0),
    );
    println!(
        "robots with a victim on the map {}/{robots}; victims {}; detections skipped as late {late}",
        seen.len(),
        v.len()
    );
    println!(
        "/healthz p50 {:.2} ms  p99 {:.2} ms  max {:.2} ms  ({} GETs, {failed} failed)",
        pct(&lat, 0.5),
        pct(&lat, 0.99),
        lat.last().copied().unwrap_or(f64::NAN),
        lat.len()
    );
    println!(
        "server process: cpu {:.0} % of one core, VmRSS max {rss_max} MiB, VmHWM {} MiB; load average after {}",
        100.0 * cpu / wall,
        status_kb("VmHWM:") / 1024,
        loadavg()
    );
    server_rt
        .spawn(async move { server.shutdown().await })
        .await
        .unwrap();
    server_rt.shutdown_background();
    let _ = std::fs::remove_dir_all(&dir);
}

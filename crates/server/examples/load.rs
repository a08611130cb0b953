//! Load benchmark: N simulated fixed robots at R fps with K person detections each, published
//! over loopback Zenoh from a second session into a real server (record, fusion, HTTP).
//!
//! `cargo run --release -p sarmap-server --example load -- [robots] [fps] [detections] [seconds]
//! [sync] [keypoints] [completer=gaussian|affine_rules]` (defaults 100 30 20 20; cameras
//! unsynchronised, robot i capturing at i/N of the frame period; `sync`: all robots capture at
//! once; `keypoints`: every person carries 17 COCO keypoints, half of them with the legs hidden
//! and the other half with one arm hidden, so every detection goes through keypoint completion;
//! `completer=`: the fusion's `keypoint_completer`; `mesh=<zenohd>`: the same load through a mesh
//! of three stations, north and east on one `zenohd` router and south on a second one connected
//! to it, each station fusing a third of the robots, which publish through their station's
//! router, as in docs/deployment.md; `snapshots=off`: no periodic snapshots of the map). Reports sustained detections/s, publish-to-applied latency
//! (p50/p99/max: the message's `stamp_ns` is its publish time, read back when the batch holding
//! it is durable and in the map), CPU time, peak memory and queue drops.

#![allow(clippy::unwrap_used)]

use sarmap_bus::{BusConfig, Publisher};
use sarmap_protocol::{BBox, CameraInfo, Detection, DetectionFrame, Encoding, Keypoint, Message};
use sarmap_server::{RobotConfig, RobotKind};
use sarmap_server::{Server, ServerConfig};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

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

/// User + system CPU seconds of this process (Linux `/proc/self/stat`, clock ticks of 1/100 s).
fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let t = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (t(11) + t(12)) / 100.0
}

/// The CyberZoo ground camera (calibrated homography), moved `dx` metres east.
fn camera(robot: &str, template: &CameraInfo, dx: f64) -> CameraInfo {
    let mut c = template.clone();
    c.robot = robot.into();
    // Stamped now, like the detection frames, so the latency histogram measures the server.
    c.stamp_ns = sarmap_bus::now_ns();
    if let Some(h) = c.ground_homography.as_mut() {
        // Pre-multiplying by a translation moves the whole ground plane: x' = x + dx.
        let last = h[2];
        for (x, w) in h[0].iter_mut().zip(last) {
            *x += dx * w;
        }
    }
    c
}

/// A standing person facing the camera, COCO-17 order, as fractions of the box (x right, y down).
const STANDING: [(f64, f64); 17] = [
    (0.50, 0.06),
    (0.53, 0.04),
    (0.47, 0.04),
    (0.57, 0.05),
    (0.43, 0.05),
    (0.72, 0.20),
    (0.28, 0.20),
    (0.80, 0.37),
    (0.20, 0.37),
    (0.82, 0.52),
    (0.18, 0.52),
    (0.64, 0.53),
    (0.36, 0.53),
    (0.63, 0.76),
    (0.37, 0.76),
    (0.62, 0.97),
    (0.38, 0.97),
];

/// One station's figures: what it applied, its latencies and stages, its map.
fn report(name: &str, server: &Server, wall: f64) {
    let m = &server.shared.metrics;
    let metrics_text = m.render();
    let drops = metrics_text
        .lines()
        .find_map(|l| l.strip_prefix("sarmap_queue_dropped_total "))
        .unwrap_or("0")
        .to_string();
    let ms = |q: f64| m.stamp_to_applied.quantile_s(q).unwrap_or(f64::NAN) * 1e3;
    let vis = |q: f64| m.stamp_to_visible.quantile_s(q).unwrap_or(f64::NAN) * 1e3;
    let stage = |h: &sarmap_server::Histogram| {
        format!(
            "p50 {:.2} ms p99 {:.2} ms max {:.2} ms",
            h.quantile_s(0.5).unwrap_or(0.0) * 1e3,
            h.quantile_s(0.99).unwrap_or(0.0) * 1e3,
            h.max_s() * 1e3
        )
    };
    let det = m.detections.load(Ordering::Relaxed);
    println!(
        "[{name}] applied {:.0} detections/s (queue drops {drops})",
        det as f64 / wall
    );
    println!(
        "[{name}] latency publish->applied p50 {:.2} ms  p99 {:.2} ms  max {:.2} ms  ({} messages)",
        ms(0.5),
        ms(0.99),
        m.stamp_to_applied.max_s() * 1e3,
        m.stamp_to_applied.count()
    );
    println!(
        "[{name}] latency publish->visible p50 {:.2} ms  p99 {:.2} ms  max {:.2} ms  ({} scans)",
        vis(0.5),
        vis(0.99),
        m.stamp_to_visible.max_s() * 1e3,
        m.stamp_to_visible.count()
    );
    println!(
        "[{name}] latency receive->applied {} (the rest of publish->applied is the transport)",
        stage(&m.recv_to_applied)
    );
    let batches = m.batches.load(Ordering::Relaxed).max(1);
    println!(
        "[{name}] batches {batches} (mean {:.1} messages)",
        m.stamp_to_applied.count() as f64 / batches as f64
    );
    println!("[{name}] per batch: decode {}", stage(&m.decode));
    println!("[{name}] per batch: commit {}", stage(&m.store_commit));
    println!("[{name}] per batch: fusion {}", stage(&m.fusion));
    println!(
        "[{name}] snapshots written {} (capture, which ingest waits for: {})",
        m.snapshots_written.load(Ordering::Relaxed),
        stage(&m.snapshot_capture)
    );
    let v = server.shared.victims_snapshot().victims;
    let shared = v.iter().filter(|v| v.stations.len() > 1).count();
    println!(
        "[{name}] victims {} on its map ({} own), {shared} joined across stations",
        v.len(),
        server.shared.fusion().victims().len()
    );
    let rejected: Vec<&str> = metrics_text
        .lines()
        .filter(|l| l.starts_with("sarmap_messages_rejected_total{"))
        .take(5)
        .collect();
    println!("[{name}] rejections (first 5 series): {rejected:?}");
}

#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: f64| a.get(i).and_then(|x| x.parse().ok()).unwrap_or(d);
    let (robots, fps, k, secs) = (
        arg(0, 100.0) as usize,
        arg(1, 30.0),
        arg(2, 20.0) as usize,
        arg(3, 20.0),
    );
    let words = || a.iter().skip(4);
    let sync = words().any(|x| x == "sync");
    let with_keypoints = words().any(|x| x == "keypoints");
    let mesh: Option<String> = words().find_map(|x| x.strip_prefix("mesh=").map(str::to_string));
    let no_snapshots = words().any(|x| x == "snapshots=off");
    let completer = match words().find_map(|x| x.strip_prefix("completer=")) {
        Some("affine_rules") => sarmap_fusion::KeypointCompleter::AffineRules,
        Some("gaussian") | None => sarmap_fusion::KeypointCompleter::Gaussian,
        Some(other) => panic!("completer={other}: expected gaussian or affine_rules"),
    };

    let mut sc = sarmap_sim::Scenario::builtin("cyberzoo-1.0").unwrap();
    sc.duration_s = 1.0;
    let run = sc.generate(1).unwrap();
    let template = run
        .messages
        .iter()
        .find_map(|(_, m)| match m {
            Message::Camera(c) if c.ground_homography.is_some() => Some(c.clone()),
            _ => None,
        })
        .unwrap();

    let dir = std::env::temp_dir().join(format!("sarmap-load-{}", std::process::id()));
    let free = || sarmap_bus::free_loopback_port().unwrap();
    let client = |port: u16| BusConfig {
        mode: "client".into(),
        listen: vec![],
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..BusConfig::default()
    };
    // (name, the Zenoh settings of the station, the settings its robots' publisher uses).
    let mut routers: Vec<std::process::Child> = Vec::new();
    let layout: Vec<(&str, BusConfig, BusConfig)> = match &mesh {
        None => {
            let port = free();
            vec![(
                "station",
                BusConfig::loopback(port, &[]),
                BusConfig::loopback(free(), &[port]),
            )]
        }
        Some(zenohd) => {
            let (r1, r2) = (free(), free());
            for (listen, connect) in [(r1, None), (r2, Some(r1))] {
                let mut c = std::process::Command::new(zenohd);
                c.args([
                    "--no-multicast-scouting",
                    "-l",
                    &format!("tcp/127.0.0.1:{listen}"),
                ])
                .env("RUST_LOG", "error");
                if let Some(to) = connect {
                    c.args(["-e", &format!("tcp/127.0.0.1:{to}")]);
                }
                routers.push(c.spawn().expect("starting zenohd"));
            }
            std::thread::sleep(Duration::from_millis(1500));
            vec![
                ("north", client(r1), client(r1)),
                ("east", client(r1), client(r1)),
                ("south", client(r2), client(r2)),
            ]
        }
    };
    let n_st = layout.len();
    // The server gets a runtime of its own, as in `sarmap serve`: the generator's publishing
    // loop must not occupy the server's workers (it would measure the generator, not the server).
    let server_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("server")
        .enable_all()
        .build()
        .unwrap();
    let mut servers = Vec::new();
    let mut pubs = Vec::new();
    for (k, (name, zenoh, robot_side)) in layout.iter().enumerate() {
        let mut cfg = ServerConfig {
            mission: "load".into(),
            ..ServerConfig::default()
        };
        cfg.zenoh = zenoh.clone();
        cfg.fusion.keypoint_completer = completer;
        cfg.http.bind = "127.0.0.1:0".into();
        cfg.store.path = dir.join(format!("{name}.db"));
        if no_snapshots {
            cfg.store.snapshot_every_entries = 0;
            cfg.store.snapshot_every_s = 0;
        }
        // Robot i belongs to station i mod n.
        cfg.robots = (0..robots)
            .filter(|i| i % n_st == k)
            .map(|i| RobotConfig {
                id: format!("r{i}"),
                kind: RobotKind::Fixed,
                cameras: vec![],
                noise: None,
            })
            .collect();
        if mesh.is_some() {
            cfg.station = Some(sarmap_server::StationConfig {
                id: (*name).into(),
                number: k as u32 + 1,
                ..sarmap_server::StationConfig::default()
            });
        }
        servers.push((
            *name,
            server_rt.spawn(Server::start(cfg)).await.unwrap().unwrap(),
        ));
        let session = sarmap_bus::open(robot_side).await.unwrap();
        pubs.push(Publisher::new(session, "load", Encoding::Cbor));
    }
    tokio::time::sleep(Duration::from_millis(800)).await;
    let publisher = |i: usize| &pubs[i % n_st];
    for i in 0..robots {
        let c = camera(&format!("r{i}"), &template, 50.0 * i as f64);
        publisher(i).publish(&Message::Camera(c)).await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(500)).await;

    let detections = || -> u64 {
        servers
            .iter()
            .map(|(_, s)| s.shared.metrics.detections.load(Ordering::Relaxed))
            .sum()
    };
    let det0 = detections();
    let cpu0 = cpu_s();
    let t0 = Instant::now();
    let period = 1.0 / fps;
    // Cameras are not synchronised: robot i captures at i/N of the frame period (`sync`: all at
    // once, every robot's frame in one burst per period).
    let phase = |i: usize| {
        if sync {
            0.0
        } else {
            period * i as f64 / robots as f64
        }
    };
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut frames = vec![0u64; robots];
    let mut sent = 0u64;
    // Resident memory every 10 s, to tell a steady state from a leak over a long run.
    let rss_every = Duration::from_secs(10);
    let mut next_rss = t0 + rss_every;
    let mut rss: Vec<(f64, u64)> = vec![(0.0, status_kb("VmRSS:"))];
    let (w, h) = (template.width as f64, template.height as f64);
    while t0.elapsed().as_secs_f64() < secs {
        tick.tick().await;
        let elapsed = t0.elapsed().as_secs_f64();
        if Instant::now() >= next_rss {
            next_rss += rss_every;
            rss.push((t0.elapsed().as_secs_f64(), status_kb("VmRSS:")));
        }
        for (i, done) in frames.iter_mut().enumerate() {
            let due = ((elapsed - phase(i)) / period).floor() as i64 + 1;
            if (*done as i64) >= due {
                continue;
            }
            *done += 1;
            let frame = *done;
            let detections = (0..k)
                .map(|j| {
                    // People standing in a row across the image, a little jitter per frame.
                    // Keep the row 5 % clear of the edges: the jitter must never push a box
                    // out of the image (the server rightly rejects the whole frame then).
                    let cx = w * (0.05 + 0.9 * (j as f64 + 0.5) / k as f64)
                        + ((frame + j as u64) % 3) as f64;
                    let bh = h * 0.25;
                    let (x0, y0, bw) = (cx - bh * 0.15, h * 0.6 - bh, bh * 0.3);
                    let keypoints = with_keypoints.then(|| {
                        STANDING
                            .iter()
                            .enumerate()
                            .map(|(n, (u, v))| {
                                let hidden = if j % 2 == 0 {
                                    (13..17).contains(&n) // knees and ankles
                                } else {
                                    n == 7 || n == 9 // left elbow and wrist
                                };
                                (!hidden).then_some(Keypoint(x0 + u * bw, y0 + v * bh, 0.9))
                            })
                            .collect()
                    });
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
                        keypoints,
                    }
                })
                .collect();
            let f = DetectionFrame {
                v: 1,
                robot: format!("r{i}"),
                camera: template.camera.clone(),
                stamp_ns: sarmap_bus::now_ns(),
                frame,
                image_width: template.width,
                image_height: template.height,
                detections,
            };
            publisher(i).publish(&Message::Detections(f)).await.unwrap();
            sent += k as u64;
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let cpu = cpu_s() - cpu0;
    let det = detections() - det0;
    println!(
        "robots {robots} x {fps} fps x {k} detections for {wall:.1} s ({}; {}; {})",
        if sync {
            "synchronised cameras"
        } else {
            "unsynchronised cameras"
        },
        if with_keypoints {
            format!("17 keypoints per person, 4 or 2 hidden, completer {completer:?}")
        } else {
            "boxes only".to_string()
        },
        match &mesh {
            None => "one station".to_string(),
            Some(_) =>
                format!("{n_st} stations over 2 zenohd routers, robot i at station i mod {n_st}"),
        }
    );
    println!(
        "offered   {:.0} detections/s ({sent} sent)",
        sent as f64 / wall
    );
    println!(
        "applied   {:.0} detections/s ({det} applied, all stations)",
        det as f64 / wall
    );
    for (name, server) in &servers {
        report(name, server, wall);
    }
    println!(
        "cpu {:.1} s over {wall:.1} s ({:.0} % of one core, publisher and every station included)",
        cpu,
        100.0 * cpu / wall
    );
    println!(
        "memory VmHWM {} MiB, VmRSS {} MiB",
        status_kb("VmHWM:") / 1024,
        status_kb("VmRSS:") / 1024
    );
    let series: Vec<String> = rss
        .iter()
        .map(|(t, kb)| format!("{t:.0}s:{}", kb / 1024))
        .collect();
    println!("VmRSS MiB every 10 s: {}", series.join(" "));
    if rss.len() >= 4 {
        // Second half against the end: a steady state has no trend there.
        let half = &rss[rss.len() / 2..];
        let (a, b) = (half[0], half[half.len() - 1]);
        println!(
            "VmRSS second half: {} -> {} MiB over {:.0} s ({:+.2} MiB/min)",
            a.1 / 1024,
            b.1 / 1024,
            b.0 - a.0,
            (b.1 as f64 - a.1 as f64) / 1024.0 / ((b.0 - a.0) / 60.0)
        );
    }
    for (_, server) in servers {
        server_rt
            .spawn(async move { server.shutdown().await })
            .await
            .unwrap();
    }
    server_rt.shutdown_background();
    for mut r in routers {
        let _ = r.kill();
        let _ = r.wait();
    }
    let _ = std::fs::remove_dir_all(&dir);
}

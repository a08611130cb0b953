//! `sarmap replay --format cyberzoo-foreign CLIP`: publishes a foreign-streams clip to a live
//! server over Zenoh in real time, as that team's robots would, and scores the victims the
//! server shows (polled from its HTTP API) with the folder's metrics.py definitions.
//!
//! Stamps are re-timed at publish: the clip's stamp 0 becomes the wall clock when publishing
//! starts, and each message goes out when the wall clock reaches its stamp (so a live server,
//! which refuses stamps far from its own clock, takes them as fresh captures).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use sarmap_eval::*;
use sarmap_protocol::{RobotState, VictimsSnapshot};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// What `sarmap replay --format cyberzoo-foreign` needs beyond the bus options.
pub struct ForeignReplay<'a> {
    /// The clip folder (`<scenario>/seed<k>`).
    pub clip: &'a Path,
    /// Robot set: `ground`, `air` or `both`.
    pub robots: &'a str,
    /// The server's HTTP address.
    pub http: SocketAddr,
    /// Viewer (or operator) token for the server's HTTP API.
    pub token: Option<&'a str>,
    /// Mission (default: the server's, from `/api/v1/mission`).
    pub mission: Option<&'a str>,
    /// Poll period of `/api/v1/victims`.
    pub poll: Duration,
    /// Only the clip's first seconds.
    pub duration_s: Option<f64>,
    /// Print JSON.
    pub json: bool,
    /// Write the display samples (JSON) here.
    pub out: Option<&'a PathBuf>,
}

/// Body of a `GET` over HTTP/1.1 (`Connection: close`; plain or chunked body).
pub async fn http_get(addr: SocketAddr, token: Option<&str>, path: &str) -> anyhow::Result<String> {
    let mut s = tokio::time::timeout(Duration::from_secs(5), tokio::net::TcpStream::connect(addr))
        .await
        .with_context(|| format!("connecting to http://{addr}: timed out"))?
        .with_context(|| format!("connecting to http://{addr}"))?;
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Connection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await?;
    let mut buf = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut buf))
        .await
        .with_context(|| format!("GET {path}: no answer in 10 s"))??;
    let text = String::from_utf8(buf).with_context(|| format!("GET {path}: not UTF-8"))?;
    let (head, body) = text
        .split_once("\r\n\r\n")
        .with_context(|| format!("GET {path}: no HTTP header"))?;
    let status = head.split_whitespace().nth(1).unwrap_or("?");
    anyhow::ensure!(status == "200", "GET {path}: HTTP {status}: {body}");
    if !head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        return Ok(body.to_string());
    }
    let mut out = String::new();
    let mut rest = body;
    loop {
        let (size, after) = rest
            .split_once("\r\n")
            .with_context(|| format!("GET {path}: broken chunk"))?;
        let n = usize::from_str_radix(size.trim(), 16)
            .with_context(|| format!("GET {path}: chunk size {size:?}"))?;
        if n == 0 {
            return Ok(out);
        }
        anyhow::ensure!(after.len() >= n, "GET {path}: truncated chunk");
        out.push_str(&after[..n]);
        rest = after[n..].trim_start_matches("\r\n");
    }
}

async fn get_json<T: serde::de::DeserializeOwned>(
    addr: SocketAddr,
    token: Option<&str>,
    path: &str,
) -> anyhow::Result<T> {
    let body = http_get(addr, token, path).await?;
    serde_json::from_str(&body).with_context(|| format!("GET {path}: unexpected body"))
}

/// Runs the live replay; returns after the server's map has settled after the last message.
pub fn run(args: ForeignReplay<'_>, bus: &sarmap_bus::BusConfig) -> anyhow::Result<()> {
    let clip = load_clip(args.clip)?;
    let robots = robot_set(&clip, args.robots)?;
    if let Some(d) = args.duration_s {
        anyhow::ensure!(
            d.is_finite() && d > T0_S,
            "--duration {d} must exceed the {} s that are not scored",
            T0_S
        );
    }
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let mission = match args.mission {
            Some(m) => m.to_string(),
            None => {
                let m: serde_json::Value = get_json(args.http, args.token, "/api/v1/mission").await?;
                m["mission"]
                    .as_str()
                    .context("/api/v1/mission has no mission")?
                    .to_string()
            }
        };
        // The server decides how a robot is localized by its configured kind: say so when it
        // does not know these robots as the clip's kinds.
        let known: serde_json::Value = get_json(args.http, args.token, "/api/v1/robots").await?;
        for id in &robots {
            let want = clip.robot(id).map(|r| r.kind.as_str()).unwrap_or("?");
            let have = known["robots"]
                .as_array()
                .and_then(|a| a.iter().find(|r| r["robot"] == id.as_str()))
                .and_then(|r| r["kind"].as_str().map(str::to_owned));
            if have.as_deref() != Some(want) {
                eprintln!(
                    "warning: the server lists robot {id:?} as {:?}; this clip's {id} is a {want} \
                     (add [[robots]] id = \"{id}\", kind = \"{want}\" to its config)",
                    have.unwrap_or_else(|| "unknown".into())
                );
            }
        }
        let session = sarmap_bus::open(bus).await?;
        for _ in 0..200 {
            if session.info().peers_zid().await.count() > 0 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        anyhow::ensure!(
            session.info().peers_zid().await.count() > 0,
            "no Zenoh peer reached in 10 s (is `sarmap serve` listening where --connect points?)"
        );
        // Subscriptions propagate after the link comes up.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let publisher =
            sarmap_bus::Publisher::new(session.clone(), &mission, sarmap_protocol::Encoding::Json);

        let epoch_ns = sarmap_bus::now_ns();
        let wall0 = tokio::time::Instant::now();
        let msgs = messages(
            &clip,
            &robots,
            &ImportOptions {
                epoch_ns,
                duration_s: args.duration_s,
                ..ImportOptions::default()
            },
        )?;
        let stop = Arc::new(AtomicBool::new(false));
        let poller = {
            let (stop, addr, period) = (stop.clone(), args.http, args.poll);
            let token = args.token.map(str::to_string);
            tokio::spawn(async move {
                let mut log = DisplayLog::default();
                let mut errors = 0u64;
                let mut tick = tokio::time::interval(period);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                while !stop.load(Ordering::Relaxed) {
                    tick.tick().await;
                    match get_json::<VictimsSnapshot>(addr, token.as_deref(), "/api/v1/victims").await {
                        Ok(s) => log.observe(sarmap_bus::now_ns(), &s.victims, epoch_ns),
                        Err(_) => errors += 1,
                    }
                }
                (log, errors)
            })
        };
        let mut published = 0u64;
        for (t, m) in &msgs {
            let due = wall0 + Duration::from_nanos((t - epoch_ns).max(0) as u64);
            tokio::time::sleep_until(due).await;
            publisher
                .publish(m)
                .await
                .with_context(|| format!("publishing {}", m.kind()))?;
            published += 1;
        }
        // Let the reordering window and a few idle ticks release the last frames.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        stop.store(true, Ordering::Relaxed);
        let (log, poll_errors) = poller.await.context("victim poller")?;
        let final_map: VictimsSnapshot = get_json(args.http, args.token, "/api/v1/victims").await?;
        let server_robots: serde_json::Value = get_json(args.http, args.token, "/api/v1/robots").await?;
        let _ = session.close().await;

        let victims = final_map
            .victims
            .iter()
            .filter(|v| v.last_seen_ns >= epoch_ns)
            .count();
        let mut capture =
            score_shown(
            &clip,
            args.robots,
            &log.shown,
            epoch_ns,
            Clock::Capture,
            args.duration_s,
        )?;
        let mut display =
            score_shown(
            &clip,
            args.robots,
            &log.shown,
            epoch_ns,
            Clock::Display,
            args.duration_s,
        )?;
        capture.victims = victims;
        display.victims = victims;
        let mine: Vec<RobotState> = serde_json::from_value::<Vec<RobotState>>(
            server_robots["robots"].clone(),
        )
        .unwrap_or_default()
        .into_iter()
        .filter(|r| robots.contains(&r.robot))
        .collect();
        if let Some(p) = args.out {
            std::fs::write(p, serde_json::to_vec(&log.shown)?)
                .with_context(|| format!("writing {}", p.display()))?;
        }
        if args.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "clip": clip.label(),
                    "robots": args.robots,
                    "mission": mission,
                    "epoch_ns": epoch_ns,
                    "published": published,
                    "polls_failed": poll_errors,
                    "capture": capture,
                    "display": display,
                    "server_robots": mine,
                }))?
            );
        } else {
            eprintln!(
                "published {published} messages of {} ({}) on mission {mission:?}; {} display samples, {poll_errors} failed polls",
                clip.label(),
                args.robots,
                log.shown.len()
            );
            for (name, s) in [("capture clock", &capture), ("display clock", &display)] {
                match &s.held.errors {
                    Some(e) => println!(
                        "{} {} [{name}]: RMSE/r {:.1} %, max err {:.2} m, mean err {:.3} m, area {:.1} %, victims {}, coverage {:.1} %",
                        clip.label(),
                        args.robots,
                        e.rmse_r_pct,
                        e.max_err_m,
                        e.mean_err_m,
                        e.area_pct,
                        s.victims,
                        s.held.coverage_pct
                    ),
                    None => println!(
                        "{} {} [{name}]: no victim shown (victims {})",
                        clip.label(),
                        args.robots,
                        s.victims
                    ),
                }
            }
            for r in &mine {
                println!(
                    "  server: {} ({}) accepted {} rejected {} messages",
                    r.robot, r.kind, r.accepted, r.rejected
                );
            }
        }
        anyhow::Ok(())
    })
}

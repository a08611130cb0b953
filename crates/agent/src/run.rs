//! The agent loop: capture thread -> inference thread -> async publisher.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use sarmap_bus::Publisher;
use sarmap_protocol::{CameraInfo, DetectionFrame, Message, RobotPose};
use tokio::sync::{mpsc, watch};

use crate::config::{self, AgentConfig};
use crate::decode::DecodeConfig;
use crate::model::Model;
use crate::pipeline::{Pipeline, PipelineConfig, Timings};
use crate::pose::{self, PoseConfig};
use crate::source;

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunStats {
    /// Frames captured.
    pub captured: u64,
    /// Frames dropped because inference was busy (newest wins).
    pub dropped: u64,
    /// Frames processed.
    pub processed: u64,
    /// Detection frames published.
    pub published: u64,
    /// Publish errors.
    pub publish_errors: u64,
    /// Frames that failed in the pipeline.
    pub frame_errors: u64,
    /// Sum of stage times over processed frames.
    pub total: Timings,
    /// Wall time of the run.
    pub wall: Duration,
}

impl RunStats {
    /// Mean of each stage over processed frames, ms: decode, preprocess, inference, postprocess, publish.
    pub fn mean_ms(&self) -> [f64; 5] {
        let n = self.processed.max(1) as f64 * 1e6;
        let t = &self.total;
        [
            t.decode_ns,
            t.preprocess_ns,
            t.inference_ns,
            t.postprocess_ns,
            t.publish_ns,
        ]
        .map(|v| v as f64 / n)
    }
}

fn class_ids(names: &[String], wanted: &[String]) -> anyhow::Result<Option<Vec<usize>>> {
    if wanted.is_empty() {
        return Ok(None);
    }
    wanted
        .iter()
        .map(|w| {
            names.iter().position(|n| n == w).with_context(|| {
                format!("detect.classes: the model has no class {w:?} (it has {names:?})")
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()
        .map(Some)
}

fn spawn_pose(
    cfg: &AgentConfig,
    session: &sarmap_bus::zenoh::Session,
    tx: watch::Sender<Option<RobotPose>>,
) -> anyhow::Result<()> {
    let robot = cfg.robot.clone();
    match &cfg.pose {
        PoseConfig::None => {}
        PoseConfig::Static { .. } => {
            let p = pose::static_pose(&cfg.pose, &robot, sarmap_bus::now_ns())?;
            let _ = tx.send(p);
        }
        PoseConfig::Nmea { path, orientation } => {
            let reader = pose::open_nmea(path)?;
            let q = *orientation;
            std::thread::Builder::new()
                .name("sarmap-nmea".into())
                .spawn(move || {
                    pose::read_nmea(reader, &robot, q, |p| tx.send(Some(p)).is_ok());
                })?;
        }
        PoseConfig::Zenoh { key } => {
            let session = session.clone();
            let key = key.clone();
            tokio::spawn(async move {
                let mut sub = match sarmap_bus::subscribe(&session, &key, 16).await {
                    Ok(s) => s,
                    Err(e) => {
                        tracing::error!(error = %e, key, "pose subscription failed");
                        return;
                    }
                };
                while let Some(s) = sub.rx.recv().await {
                    let enc = s
                        .encoding
                        .unwrap_or_else(|| sarmap_protocol::Encoding::sniff(&s.payload));
                    match sarmap_protocol::decode::<RobotPose>(&s.payload, Some(enc), "RobotPose") {
                        Ok(mut p) => {
                            p.robot = robot.clone();
                            if tx.send(Some(p)).is_err() {
                                break;
                            }
                        }
                        Err(e) => tracing::warn!(error = %e, key = s.key, "pose message rejected"),
                    }
                }
            });
        }
    }
    Ok(())
}

/// Runs the agent until the source ends or `shutdown` resolves.
pub async fn run(
    cfg: AgentConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<RunStats> {
    let started = Instant::now();
    let enc = cfg.wire_encoding()?;
    let session = sarmap_bus::open(&cfg.zenoh).await?;
    let publisher =
        Publisher::new(session.clone(), &cfg.mission, enc).drop_detections_when_congested(true);
    if !cfg.zenoh.connect.is_empty() {
        wait_for_link(&session, Duration::from_secs_f64(cfg.connect_wait_s)).await;
    }

    let model_cfg = cfg.model.clone();
    let model = tokio::task::spawn_blocking(move || Model::load(&model_cfg)).await??;
    tracing::info!(task = ?model.info.task, classes = model.info.names.len(), imgsz = ?model.info.imgsz, provider = ?model.provider, "model loaded");
    let classes = class_ids(&model.info.names, &cfg.detect.classes)?;
    let d = &cfg.detect;
    let pcfg = PipelineConfig {
        robot: cfg.robot.clone(),
        camera: cfg.camera.clone(),
        decode: DecodeConfig {
            conf: d.conf,
            iou: d.iou,
            max_det: d.max_det,
            classes,
            agnostic: d.agnostic,
        },
        keypoint_min_conf: d.keypoint_min_conf,
        undistort: None,
    };

    let (pose_tx, mut pose_rx) = watch::channel(None);
    spawn_pose(&cfg, &session, pose_tx)?;

    let capture = source::start(&cfg.source)?;
    let mailbox = capture.mailbox.clone();
    let (tx, mut rx) = mpsc::channel::<(DetectionFrame, Timings)>(8);
    let (cam_tx, mut cam_rx) = mpsc::channel::<(u32, u32)>(2);
    let cam_cfg = cfg.camera_model.clone();
    let frame_errors = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let fe = frame_errors.clone();
    let infer = std::thread::Builder::new()
        .name("sarmap-infer".into())
        .spawn(move || -> anyhow::Result<()> {
            let mut pipe = Pipeline::new(model, pcfg);
            let mut size = None;
            while let Some(frame) = mailbox.take() {
                if size != Some((frame.width, frame.height)) {
                    size = Some((frame.width, frame.height));
                    let cam = config::camera_model(&cam_cfg, frame.width, frame.height)?;
                    let mut pc = pipe_cfg(&pipe);
                    pc.undistort = if cam_cfg.undistort_points { cam } else { None };
                    pipe = Pipeline::new(pipe.model, pc);
                    let _ = cam_tx.blocking_send((frame.width, frame.height));
                }
                match pipe.process(&frame) {
                    Ok(r) => {
                        if tx.blocking_send(r).is_err() {
                            break;
                        }
                    }
                    Err(e) => {
                        fe.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        tracing::warn!(frame = frame.index, error = %e, "frame failed");
                    }
                }
            }
            Ok(())
        })?;

    let mut stats = RunStats::default();
    let mut camera: Option<CameraInfo> = None;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(cfg.republish_period_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    let mut pose_open = true;
    loop {
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            Some((w, h)) = cam_rx.recv() => {
                match config::camera_model(&cfg.camera_model, w, h)? {
                    Some(cam) => {
                        let ci = config::camera_info(&cfg.robot, &cfg.camera, &cam, &cfg.camera_model, sarmap_bus::now_ns());
                        publish(&publisher, &Message::Camera(ci.clone()), &mut stats).await;
                        camera = Some(ci);
                    }
                    None => tracing::warn!("no [camera_model] calibration or hfov_deg: CameraInfo not published; the server cannot localise these detections"),
                }
            }
            r = rx.recv() => {
                let Some((df, mut t)) = r else { break };
                let t0 = Instant::now();
                if publish(&publisher, &Message::Detections(df), &mut stats).await {
                    stats.published += 1;
                }
                t.publish_ns = t0.elapsed().as_nanos() as u64;
                stats.processed += 1;
                add(&mut stats.total, &t);
            }
            c = pose_rx.changed(), if pose_open => {
                if c.is_err() { pose_open = false; continue; }
                let p = pose_rx.borrow_and_update().clone();
                if let Some(p) = p { publish(&publisher, &Message::Pose(p), &mut stats).await; }
            }
            _ = tick.tick() => {
                // Nothing is queued while the link is down; the latest camera model and pose go
                // out again on this period so a reconnected server has them.
                if let Some(ci) = &camera { let m = Message::Camera(ci.clone()); publish(&publisher, &m, &mut stats).await; }
                let p = pose_rx.borrow().clone();
                if let Some(mut p) = p {
                    if matches!(cfg.pose, PoseConfig::Static { .. }) { p.stamp_ns = sarmap_bus::now_ns(); }
                    publish(&publisher, &Message::Pose(p), &mut stats).await;
                }
            }
        }
    }
    capture.stop();
    stats.captured = capture.mailbox.captured();
    stats.dropped = capture.mailbox.dropped();
    drop(rx);
    let cap = capture.join();
    let inf = infer
        .join()
        .map_err(|_| anyhow::anyhow!("inference thread panicked"))?;
    stats.frame_errors = frame_errors.load(std::sync::atomic::Ordering::Relaxed);
    stats.wall = started.elapsed();
    cap?;
    inf?;
    let _ = session.close().await;
    Ok(stats)
}

/// Waits (bounded) until a peer or router is connected, so the first camera model and frames
/// are not published into the void. A robot out of radio range starts anyway after `max`.
async fn wait_for_link(session: &sarmap_bus::zenoh::Session, max: Duration) {
    let t0 = Instant::now();
    while t0.elapsed() < max {
        let info = session.info();
        if info.peers_zid().await.next().is_some() || info.routers_zid().await.next().is_some() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tracing::warn!(
        waited_s = max.as_secs_f64(),
        "no Zenoh peer or router connected yet; publishing anyway (Zenoh keeps retrying)"
    );
}

fn pipe_cfg(p: &Pipeline) -> PipelineConfig {
    p.config().clone()
}

fn add(a: &mut Timings, b: &Timings) {
    a.decode_ns += b.decode_ns;
    a.preprocess_ns += b.preprocess_ns;
    a.inference_ns += b.inference_ns;
    a.postprocess_ns += b.postprocess_ns;
    a.publish_ns += b.publish_ns;
}

async fn publish(p: &Publisher, m: &Message, stats: &mut RunStats) -> bool {
    match p.publish(m).await {
        Ok(()) => true,
        Err(e) => {
            stats.publish_errors += 1;
            tracing::warn!(error = %e, "publish failed");
            false
        }
    }
}

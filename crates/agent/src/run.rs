//! The agent loop: capture thread -> inference thread -> async publisher.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use sarmap_bus::Publisher;
use sarmap_protocol::{CameraInfo, DetectionFrame, Message, RobotPose};
use tokio::sync::{mpsc, watch};

use crate::altitude::KnownSizeAltitude;
use crate::config::{self, AgentConfig};
use crate::decode::DecodeConfig;
use crate::model::Model;
use crate::pipeline::{Pipeline, PipelineConfig, Timings};
use crate::pose::{self, NmeaPoseState, PoseConfig, PoseUpdate};
use crate::source;
use crate::vo::{
    GpsSample, SharedHeight, VoMode, VoPoseConfig, VoPoseState, VoStats, VoThread, left_half,
};

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunStats {
    /// Frames captured.
    pub captured: u64,
    /// Frames dropped because inference was busy (newest wins).
    pub dropped: u64,
    /// Images the source could not decode (skipped).
    pub undecodable: u64,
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
    /// From the first detection frame out of inference to the last (steady state: no model
    /// load, no connect wait).
    pub streaming: Duration,
    /// Known-size altitude: frames tried, estimates, frames without usable vehicles, refusals.
    pub altitude: crate::altitude::AltitudeStats,
    /// NMEA pose: poses from fixes, held poses in dropouts, withheld (no estimate) and so on.
    pub pose: crate::pose::PoseStats,
    /// Visual odometry pose (`pose.kind = "vo"`): frames tracked, lost, re-initialised, GPS
    /// fixes applied and refused.
    pub vo: crate::vo::VoStats,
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

    /// Frames per second in the steady state (between the first and the last processed frame);
    /// 0 with fewer than two frames.
    pub fn steady_fps(&self) -> f64 {
        let s = self.streaming.as_secs_f64();
        if self.processed < 2 || s <= 0.0 {
            return 0.0;
        }
        (self.processed - 1) as f64 / s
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

/// The shared NMEA pose state and its clock (seconds since `t0`).
type NmeaShared = Arc<std::sync::Mutex<NmeaPoseState>>;

fn spawn_pose(
    cfg: &AgentConfig,
    session: &sarmap_bus::zenoh::Session,
    tx: watch::Sender<Option<RobotPose>>,
    t0: Instant,
    altitude: bool,
) -> anyhow::Result<Option<NmeaShared>> {
    let robot = cfg.robot.clone();
    match &cfg.pose {
        // Started with the frames (see `spawn_vo`).
        PoseConfig::None | PoseConfig::Vo(_) => {}
        PoseConfig::Static { .. } => {
            let p = pose::static_pose(&cfg.pose, &robot, sarmap_bus::now_ns())?;
            let _ = tx.send(p);
        }
        PoseConfig::Nmea(n) => {
            n.validate()?;
            let reader = pose::open_nmea(&n.path)?;
            let pace = n.pace.unwrap_or_else(|| n.path.is_file());
            let mut st = NmeaPoseState::new(n, &robot, pace);
            if altitude {
                let a = &cfg.altitude;
                st = st.with_altitude(a.filter_config(), a.max_age_s, a.ground_alt_m);
            }
            let state = Arc::new(std::sync::Mutex::new(st));
            let shared = state.clone();
            std::thread::Builder::new()
                .name("sarmap-nmea".into())
                .spawn(move || {
                    pose::run_nmea(
                        reader,
                        &state,
                        pace,
                        || t0.elapsed().as_secs_f64(),
                        |p| tx.send(Some(p)).is_ok(),
                    );
                })?;
            return Ok(Some(shared));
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
    Ok(None)
}

/// The odometry thread's handles: frames go into `frames`, poses come out of `poses`.
struct VoRun {
    frames: Arc<source::Mailbox>,
    poses: mpsc::Receiver<RobotPose>,
    height: Option<Arc<std::sync::Mutex<SharedHeight>>>,
    thread: std::thread::JoinHandle<VoStats>,
}

/// Starts the `vo` pose source: the odometry on its own thread (never on the executor), fed
/// by the inference thread through a single-slot mailbox, and for `gps` the NMEA thread whose
/// fresh fixes go to the odometry instead of out as poses.
fn spawn_vo(
    cfg: &AgentConfig,
    v: &VoPoseConfig,
    clock: Instant,
    altitude: bool,
) -> anyhow::Result<VoRun> {
    let state = VoPoseState::new(v, &cfg.robot, &cfg.camera_model.camera_to_body)?;
    let gps = match &v.gps {
        None => None,
        Some(n) => {
            let reader = pose::open_nmea(&n.path)?;
            let pace = n.pace.unwrap_or_else(|| n.path.is_file());
            let st = std::sync::Mutex::new(NmeaPoseState::new(n, &cfg.robot, pace));
            let (tx, rx) = std::sync::mpsc::channel();
            std::thread::Builder::new()
                .name("sarmap-nmea".into())
                .spawn(move || {
                    pose::run_nmea(
                        reader,
                        &st,
                        pace,
                        || clock.elapsed().as_secs_f64(),
                        |p| match GpsSample::from_pose(&p) {
                            Some(s) => tx.send(s).is_ok(),
                            None => true,
                        },
                    );
                })?;
            Some(rx)
        }
    };
    let height = (altitude && v.known_size_height).then(|| {
        let a = &cfg.altitude;
        Arc::new(std::sync::Mutex::new(SharedHeight::new(
            a.filter_config(),
            a.max_age_s,
        )))
    });
    let frames = source::Mailbox::new();
    let (tx, poses) = mpsc::channel(16);
    let job = VoThread {
        state,
        camera: cfg.camera_model.clone(),
        height: height.clone(),
        gps,
        clock,
    };
    let mb = frames.clone();
    let thread = std::thread::Builder::new()
        .name("sarmap-vo".into())
        .spawn(move || job.run(&mb, tx))?;
    Ok(VoRun {
        frames,
        poses,
        height,
        thread,
    })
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
        let key = sarmap_protocol::KeyExpr::new(
            &cfg.mission,
            &cfg.robot,
            sarmap_protocol::Topic::Camera(cfg.camera.clone()),
        )?
        .to_string();
        wait_for_link(&session, &key, Duration::from_secs_f64(cfg.connect_wait_s)).await;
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

    let is_obb = model.info.task == crate::decode::Task::Obb;
    let altitude_on = cfg.altitude.active_for(is_obb, &model.info.names)?;
    let mut known_size =
        altitude_on.then(|| KnownSizeAltitude::new(&cfg.altitude, cfg.camera_model.camera_to_body));
    if altitude_on {
        let wanted = &cfg.detect.classes;
        let vehicles: Vec<&String> = cfg.altitude.classes.iter().map(|c| &c.name).collect();
        if !wanted.is_empty() && !vehicles.iter().any(|v| wanted.contains(v)) {
            tracing::warn!(?vehicles, detect_classes = ?wanted, "known-size altitude is on but detect.classes drops every vehicle class: it will see no cars");
        }
        if !matches!(cfg.pose, PoseConfig::Nmea(_) | PoseConfig::Vo(_)) {
            tracing::warn!(
                "known-size altitude is on but pose.kind is neither nmea nor vo: estimates are counted, not published (only those pose sources use them)"
            );
        }
        tracing::info!(?vehicles, "known-size altitude on");
    }

    let clock = Instant::now();
    let (pose_tx, mut pose_rx) = watch::channel(None);
    let nmea = spawn_pose(&cfg, &session, pose_tx, clock, altitude_on)?;
    let mut vo = match &cfg.pose {
        PoseConfig::Vo(v) => Some(spawn_vo(&cfg, v, clock, altitude_on)?),
        _ => None,
    };
    let vo_frames = vo
        .as_ref()
        .map(|v| (v.frames.clone(), cfg.source.lossless()));
    let stereo = matches!(&cfg.pose, PoseConfig::Vo(v) if v.mode == VoMode::Stereo);
    let hold_period = match &cfg.pose {
        PoseConfig::Nmea(n) => n.hold_period_s,
        _ => 3600.0,
    };
    let mut hold_tick = tokio::time::interval(Duration::from_secs_f64(hold_period));
    hold_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut latest_pose: Option<RobotPose> = None;
    let mut pinhole: Option<sarmap_geometry::PinholeCamera> = None;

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
            let r = (|| -> anyhow::Result<()> {
                let mut pipe = Pipeline::new(model, pcfg);
                let mut size = None;
                while let Some(frame) = mailbox.take() {
                    // The odometry gets every frame inference gets (waiting for it on a lossless
                    // source), before inference so both run at once.
                    if let Some((v, lossless)) = &vo_frames {
                        v.put(frame.clone(), *lossless);
                    }
                    // Side-by-side stereo: detections and the camera model are the left camera's.
                    let frame = if stereo { left_half(&frame) } else { frame };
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
            })();
            // However inference ends, the odometry sees the end of the stream.
            if let Some((v, _)) = &vo_frames {
                v.close();
            }
            r
        })?;

    let mut stats = RunStats::default();
    let mut camera: Option<CameraInfo> = None;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(cfg.republish_period_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    let mut pose_open = true;
    let mut vo_open = vo.is_some();
    let mut first_out: Option<Instant> = None;
    loop {
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            Some((w, h)) = cam_rx.recv() => {
                let model = config::camera_model(&cfg.camera_model, w, h)?;
                pinhole.clone_from(&model);
                match model {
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
                let now = Instant::now();
                stats.streaming = now - *first_out.get_or_insert(now);
                if let (Some(k), Some(cam)) = (known_size.as_mut(), pinhole.as_ref()) {
                    let q = match (&nmea, &latest_pose) {
                        (Some(n), _) => n.lock().map(|s| s.orientation()).unwrap_or([0.0, 0.0, 0.0, 1.0]),
                        (None, Some(p)) => p.orientation,
                        (None, None) => [0.0, 0.0, 0.0, 1.0],
                    };
                    if let Some(e) = k.estimate(&df, cam, q) {
                        let now_s = clock.elapsed().as_secs_f64();
                        if let Some(n) = &nmea && let Ok(mut s) = n.lock() {
                            s.push_altitude(now_s, &e);
                        }
                        if let Some(h) = vo.as_ref().and_then(|v| v.height.as_ref()) && let Ok(mut h) = h.lock() {
                            h.push(now_s, &e);
                        }
                    }
                }
                let t0 = Instant::now();
                if publish(&publisher, &Message::Detections(df), &mut stats).await {
                    stats.published += 1;
                }
                t.publish_ns = t0.elapsed().as_nanos() as u64;
                stats.processed += 1;
                add(&mut stats.total, &t);
            }
            p = recv_vo(&mut vo), if vo_open => {
                match p {
                    Some(p) => {
                        publish(&publisher, &Message::Pose(p.clone()), &mut stats).await;
                        latest_pose = Some(p);
                    }
                    None => vo_open = false,
                }
            }
            c = pose_rx.changed(), if pose_open => {
                if c.is_err() { pose_open = false; continue; }
                let p = pose_rx.borrow_and_update().clone();
                if let Some(p) = p {
                    publish(&publisher, &Message::Pose(p.clone()), &mut stats).await;
                    latest_pose = Some(p);
                }
            }
            _ = hold_tick.tick(), if nmea.is_some() => {
                // Held poses in a GPS dropout (fresh fixes come from the NMEA thread).
                let u = match &nmea {
                    Some(n) => n.lock().map(|mut s| s.poll(clock.elapsed().as_secs_f64())).unwrap_or(PoseUpdate::Idle),
                    None => PoseUpdate::Idle,
                };
                if let PoseUpdate::Pose(p) = u {
                    publish(&publisher, &Message::Pose((*p).clone()), &mut stats).await;
                    latest_pose = Some(*p);
                }
            }
            _ = tick.tick() => {
                // Nothing is queued while the link is down; the latest camera model and pose go
                // out again on this period so a reconnected server has them.
                if let Some(ci) = &camera { let m = Message::Camera(ci.clone()); publish(&publisher, &m, &mut stats).await; }
                let p = latest_pose.clone().or_else(|| pose_rx.borrow().clone());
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
    stats.undecodable = capture.mailbox.undecodable();
    drop(rx);
    // The odometry's last poses (it finishes once inference has closed its mailbox).
    if let Some(mut v) = vo.take() {
        while let Some(p) = v.poses.recv().await {
            publish(&publisher, &Message::Pose(p), &mut stats).await;
        }
        stats.vo = tokio::task::spawn_blocking(move || v.thread.join())
            .await?
            .map_err(|_| anyhow::anyhow!("visual odometry thread panicked"))?;
    }
    let cap = capture.join();
    let inf = infer
        .join()
        .map_err(|_| anyhow::anyhow!("inference thread panicked"))?;
    stats.frame_errors = frame_errors.load(std::sync::atomic::Ordering::Relaxed);
    stats.wall = started.elapsed();
    if let Some(k) = &known_size {
        stats.altitude = k.stats();
    }
    if let Some(n) = &nmea
        && let Ok(s) = n.lock()
    {
        stats.pose = s.stats();
    }
    cap?;
    inf?;
    let _ = session.close().await;
    Ok(stats)
}

/// Waits (bounded) until a base station's subscription to this robot's camera key has reached
/// the session, so the first camera model and frames are not published into the void (a link
/// being up is not enough: declarations cross it after the handshake). A robot out of radio
/// range starts anyway after `max`.
async fn wait_for_link(session: &sarmap_bus::zenoh::Session, key: &str, max: Duration) {
    match sarmap_bus::wait_for_subscriber(session, key, max).await {
        Ok(true) => {}
        Ok(false) => tracing::warn!(
            waited_s = max.as_secs_f64(),
            key,
            "no base station subscribed yet; publishing anyway (Zenoh keeps retrying)"
        ),
        Err(e) => {
            tracing::warn!(error = %e, "cannot tell whether a base station is subscribed; publishing anyway")
        }
    }
}

async fn recv_vo(vo: &mut Option<VoRun>) -> Option<RobotPose> {
    match vo {
        Some(v) => v.poses.recv().await,
        None => std::future::pending().await,
    }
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

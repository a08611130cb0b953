//! The bridge proper: decodes the mission's streams and logs them through the Rerun SDK. Built
//! only with the `sdk` feature (the SDK is the largest dependency of the workspace; the quick
//! start's server does without it).

use crate::convert::{self, status_color, status_name};
use crate::limit::{RateLimiter, Throttle, Trail};
use crate::{
    BridgeStats, CAPTURE_TIMELINE, FLUSH_TIMEOUT, MAX_SNAPSHOT_BYTES, RECEIVE_TIMELINE,
    RerunBridge, RerunConfig, RerunError, RerunMode,
};
use re_sdk::{EntityPath, EntityPathPart, RecordingStream, RecordingStreamBuilder};
use re_sdk_types::archetypes as ar;
use re_sdk_types::components::{MediaType, ViewCoordinates};
use sarmap_bus::{RawSample, Subscription};
use sarmap_protocol::{
    CameraInfo, DetectionFrame, Encoding, MarkerDrop, MarkerSighting, Message, PROTOCOL_VERSION,
    RobotPose, RobotsSnapshot, TerrainSnapshot, Victim, VictimsSnapshot, decode_message,
};
use sarmap_protocol::{ServerTopic, mission_selector, server_key};
use serde::de::DeserializeOwned;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::watch;

fn make_stream(cfg: &RerunConfig, mission: &str) -> Result<RecordingStream, RerunError> {
    // The mission id as recording id: restarts of one mission stream into one recording of a
    // running viewer instead of piling up new ones.
    let b = RecordingStreamBuilder::new(re_sdk::ApplicationId::new_or_unknown(
        cfg.application_id.clone(),
    ))
    .recording_id(mission.to_string());
    let sink_err = |mode: &'static str, target: String| {
        move |e: re_sdk::RecordingStreamError| RerunError::Sink {
            mode,
            target,
            detail: e.to_string(),
        }
    };
    match cfg.mode {
        RerunMode::Off => Ok(RecordingStream::disabled()),
        RerunMode::Save => {
            if let Some(dir) = cfg.path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| RerunError::Sink {
                    mode: "save",
                    target: cfg.path.display().to_string(),
                    detail: format!("creating {}: {e}", dir.display()),
                })?;
            }
            // At these rates each entity gets about one row per default 200 ms batch, so
            // every chunk held one row and its Arrow schema: 1 s batches make the file several
            // times smaller, at the cost of up to 1 s lost on kill -9 (Ctrl-C flushes).
            let batching = re_sdk::log::ChunkBatcherConfig {
                flush_tick: Duration::from_secs(1),
                ..re_sdk::log::ChunkBatcherConfig::DEFAULT
            };
            b.batcher_config(batching)
                .save(&cfg.path)
                .map_err(sink_err("save", cfg.path.display().to_string()))
        }
        RerunMode::Connect => b
            .connect_grpc_opts(cfg.url.clone())
            .map_err(sink_err("connect", cfg.url.clone())),
        RerunMode::Spawn => b.spawn().map_err(sink_err("spawn", "rerun (PATH)".into())),
    }
}

pub(crate) async fn spawn(
    session: &sarmap_bus::zenoh::Session,
    mission: &str,
    cfg: &RerunConfig,
    cameras: &[CameraInfo],
    shutdown: watch::Receiver<bool>,
) -> Result<RerunBridge, RerunError> {
    let cap = cfg.queue_capacity;
    let subs = Subs {
        robots: sarmap_bus::subscribe(session, &mission_selector(mission), cap).await?,
        victims: sarmap_bus::subscribe(session, &server_key(mission, ServerTopic::Victims), cap)
            .await?,
        fleet: sarmap_bus::subscribe(session, &server_key(mission, ServerTopic::Robots), cap)
            .await?,
        terrain: sarmap_bus::subscribe(session, &server_key(mission, ServerTopic::Terrain), cap)
            .await?,
    };
    // Spawning a viewer waits for it to listen: blocking work.
    let (c, m) = (cfg.clone(), mission.to_string());
    let rec = tokio::task::spawn_blocking(move || make_stream(&c, &m))
        .await
        .map_err(|e| RerunError::Sink {
            mode: cfg.mode.as_str(),
            target: String::new(),
            detail: format!("sink task: {e}"),
        })??;
    let stats = Arc::new(BridgeStats::default());
    let mut bridge = Bridge::new(rec, mission, cfg.clone(), stats.clone());
    // Temporal, not static: in Rerun static data always wins, which would hide the model the
    // robot publishes later. Logged at start time so the timeline does not reach back to the
    // configuration's stamp.
    let now = sarmap_bus::now_ns();
    for c in cameras {
        bridge.at(now, now);
        bridge.robot_seen(&c.robot);
        bridge.camera(c);
    }
    tracing::info!(
        mode = cfg.mode.as_str(),
        path = %cfg.path.display(),
        url = %cfg.url,
        "rerun bridge started"
    );
    let task = tokio::spawn(run(bridge, subs, shutdown));
    Ok(RerunBridge { task, stats })
}

struct Subs {
    robots: Subscription,
    victims: Subscription,
    fleet: Subscription,
    terrain: Subscription,
}

impl Subs {
    fn dropped(&self) -> u64 {
        [&self.robots, &self.victims, &self.fleet, &self.terrain]
            .iter()
            .map(|s| s.stats.dropped.load(Ordering::Relaxed))
            .sum()
    }
}

async fn run(mut b: Bridge, mut subs: Subs, mut shutdown: watch::Receiver<bool>) {
    let t0 = Instant::now();
    let mono = move || t0.elapsed().as_nanos() as i64;
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            biased;
            _ = shutdown.wait_for(|s| *s) => break,
            Some(s) = subs.robots.rx.recv() => b.robot_sample(s),
            Some(s) = subs.victims.rx.recv() => b.victims_sample(s, mono()),
            Some(s) = subs.fleet.rx.recv() => b.fleet_sample(s, mono()),
            Some(s) = subs.terrain.rx.recv() => b.terrain_sample(s, mono()),
            _ = tick.tick() => {
                b.poll(mono());
                b.stats.queue_dropped.store(subs.dropped(), Ordering::Relaxed);
            }
        }
    }
    // What is queued was published before shutdown: it belongs in the recording.
    while let Ok(s) = subs.robots.rx.try_recv() {
        b.robot_sample(s);
    }
    for (rx, kind) in [
        (&mut subs.victims.rx, 0),
        (&mut subs.fleet.rx, 1),
        (&mut subs.terrain.rx, 2),
    ] {
        while let Ok(s) = rx.try_recv() {
            match kind {
                0 => b.victims_sample(s, mono()),
                1 => b.fleet_sample(s, mono()),
                _ => b.terrain_sample(s, mono()),
            }
        }
    }
    b.stats
        .queue_dropped
        .store(subs.dropped(), Ordering::Relaxed);
    drop(subs);
    b.finish();
    let stats = b.stats.clone();
    let rec = b.rec;
    // A plain thread, not the blocking pool: dropping a gRPC stream whose viewer is gone
    // blocks forever inside the SDK, and the runtime would wait for a pool thread at exit
    // (`sarmap serve` hung on Ctrl-C). Left behind on timeout, it dies with the process.
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let spawned = std::thread::Builder::new()
        .name("rerun-flush".into())
        .spawn(move || {
            let r = rec.flush_with_timeout(FLUSH_TIMEOUT);
            // Dropping the last handle finishes the sink (the .rrd footer is written here).
            drop(rec);
            let _ = done_tx.send(r);
        });
    match spawned {
        Err(e) => tracing::warn!("rerun flush thread: {e}"),
        Ok(_) => {
            match tokio::time::timeout(FLUSH_TIMEOUT + Duration::from_secs(1), done_rx).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(e))) => tracing::warn!("rerun flush: {e}"),
                _ => tracing::warn!(
                    "rerun stream did not finish in {FLUSH_TIMEOUT:?}; data not yet sent is lost"
                ),
            }
        }
    }
    let s = &stats;
    tracing::info!(
        received = BridgeStats::get(&s.received),
        logged = BridgeStats::get(&s.logged),
        invalid = BridgeStats::get(&s.invalid),
        queue_dropped = BridgeStats::get(&s.queue_dropped),
        skipped_detections = BridgeStats::get(&s.skipped_detections),
        skipped_poses = BridgeStats::get(&s.skipped_poses),
        skipped_snapshots = BridgeStats::get(&s.skipped_snapshots),
        "rerun bridge stopped"
    );
}

fn path(parts: &[&str]) -> EntityPath {
    EntityPath::new(parts.iter().map(|p| EntityPathPart::new(*p)).collect())
}

fn f32x3(p: [f64; 3]) -> [f32; 3] {
    [p[0] as f32, p[1] as f32, p[2] as f32]
}

/// Decodes a server snapshot: size, version, then serde (outputs carry no `Validate`; every
/// number drawn is checked by the conversions instead).
fn decode_snapshot<T: DeserializeOwned>(s: &RawSample) -> Result<T, String> {
    if s.payload.len() > MAX_SNAPSHOT_BYTES {
        return Err(format!(
            "snapshot of {} bytes exceeds {MAX_SNAPSHOT_BYTES}",
            s.payload.len()
        ));
    }
    #[derive(serde::Deserialize)]
    struct Probe {
        v: Option<u32>,
    }
    let enc = s.encoding.unwrap_or_else(|| Encoding::sniff(&s.payload));
    fn parse<U: DeserializeOwned>(b: &[u8], enc: Encoding) -> Result<U, String> {
        match enc {
            Encoding::Json => serde_json::from_slice(b).map_err(|e| e.to_string()),
            Encoding::Cbor => ciborium::from_reader(b).map_err(|e| e.to_string()),
        }
    }
    let probe: Probe = parse(&s.payload, enc)?;
    if probe.v != Some(PROTOCOL_VERSION) {
        return Err(format!(
            "protocol version {:?}, supported {PROTOCOL_VERSION}",
            probe.v
        ));
    }
    parse(&s.payload, enc)
}

/// What a victim looks like in the viewer; re-logged only when this changes.
#[derive(Debug, Clone, PartialEq)]
struct VictimLook {
    position: [f64; 3],
    cov: [f64; 4],
    label: String,
    status: sarmap_protocol::VictimStatus,
}

struct Bridge {
    rec: RecordingStream,
    mission: String,
    cfg: RerunConfig,
    stats: Arc<BridgeStats>,
    detections: RateLimiter,
    poses: RateLimiter,
    victims: Throttle<(VictimsSnapshot, i64)>,
    fleet: Throttle<(RobotsSnapshot, i64)>,
    terrain: Throttle<(TerrainSnapshot, i64)>,
    victim_trails: HashMap<u64, Trail>,
    victim_looks: HashMap<u64, VictimLook>,
    robot_trails: HashMap<String, Trail>,
    robots_seen: HashSet<String>,
    /// Robots whose poses carry no ENU position (geodetic only): placed from the server's
    /// robot snapshot, which converts with the mission origin.
    geodetic_only: HashSet<String>,
    warned: HashSet<&'static str>,
}

impl Bridge {
    fn new(rec: RecordingStream, mission: &str, cfg: RerunConfig, stats: Arc<BridgeStats>) -> Self {
        let b = Bridge {
            detections: RateLimiter::new(cfg.detections_hz),
            poses: RateLimiter::new(cfg.poses_hz),
            victims: Throttle::new(cfg.victims_hz),
            fleet: Throttle::new(cfg.robots_hz),
            terrain: Throttle::new(cfg.terrain_hz),
            rec,
            mission: mission.to_string(),
            cfg,
            stats,
            victim_trails: HashMap::new(),
            victim_looks: HashMap::new(),
            robot_trails: HashMap::new(),
            robots_seen: HashSet::new(),
            geodetic_only: HashSet::new(),
            warned: HashSet::new(),
        };
        b.log_static(
            &path(&["world"]),
            &ar::ViewCoordinates::new(ViewCoordinates::RIGHT_HAND_Z_UP),
        );
        b
    }

    /// Logs once per kind of problem at warn (a hostile or broken publisher must not flood the
    /// log); the counters carry the totals.
    fn problem(
        &mut self,
        kind: &'static str,
        counter: fn(&BridgeStats) -> &AtomicU64,
        detail: &str,
    ) {
        BridgeStats::add(counter(&self.stats), 1);
        if self.warned.insert(kind) {
            tracing::warn!(
                kind,
                "rerun bridge skipped a sample (further ones counted only): {detail}"
            );
        } else {
            tracing::debug!(kind, "rerun bridge skipped a sample: {detail}");
        }
    }

    fn at(&self, stamp_ns: i64, recv_ns: i64) {
        self.rec
            .set_timestamp_nanos_since_epoch(CAPTURE_TIMELINE, stamp_ns);
        self.rec
            .set_timestamp_nanos_since_epoch(RECEIVE_TIMELINE, recv_ns);
    }

    fn log<A: re_sdk::AsComponents + ?Sized>(&self, p: &EntityPath, a: &A) {
        self.count(self.rec.log(p.clone(), a));
    }

    fn log_static<A: re_sdk::AsComponents + ?Sized>(&self, p: &EntityPath, a: &A) {
        self.count(self.rec.log_static(p.clone(), a));
    }

    fn count(&self, r: re_sdk::RecordingStreamResult<()>) {
        match r {
            Ok(()) => BridgeStats::add(&self.stats.logged, 1),
            Err(e) => {
                BridgeStats::add(&self.stats.log_errors, 1);
                tracing::debug!("rerun log: {e}");
            }
        }
    }

    fn robot_sample(&mut self, s: RawSample) {
        BridgeStats::add(&self.stats.received, 1);
        match decode_message(&s.key, &s.payload, s.encoding) {
            Err(e) => self.problem("invalid", |st| &st.invalid, &format!("{}: {e}", s.key)),
            Ok((k, _)) if k.mission != self.mission => {
                self.problem("wrong_mission", |st| &st.wrong_mission, &s.key)
            }
            Ok((_, msg)) => self.message(&msg, s.recv_ns),
        }
    }

    fn message(&mut self, msg: &Message, recv_ns: i64) {
        self.at(msg.stamp_ns(), recv_ns);
        self.robot_seen(msg.robot());
        match msg {
            Message::Camera(c) => self.camera(c),
            Message::Pose(p) => self.pose(p),
            Message::Detections(d) => self.detection_frame(d),
            Message::MarkerDrop(m) => self.marker_drop(m),
            Message::MarkerSighting(m) => self.marker_sighting(m),
            // A distance between two robots' views of a marker has no good picture; the terrain
            // it produces is drawn from the server's grid.
            Message::MarkerRange(_) => {}
        }
    }

    fn robot_seen(&mut self, robot: &str) {
        if self.robots_seen.insert(robot.to_string()) {
            let base = ["world", "robots", robot];
            // In the body frame: moves with the robot's transform.
            self.log_static(&path(&base), &ar::TransformAxes3D::new(0.5));
            self.log_static(
                &path(&["world", "robots", robot, "body"]),
                &ar::Points3D::new([[0.0f32, 0.0, 0.0]])
                    .with_labels([robot])
                    .with_radii([0.15f32]),
            );
        }
    }

    fn camera(&mut self, c: &CameraInfo) {
        let m = match convert::pinhole_matrix(c) {
            Ok(m) => m,
            Err(e) => return self.problem("camera", |st| &st.not_drawable, &e.to_string()),
        };
        let p = path(&["world", "robots", &c.robot, "cameras", &c.camera]);
        let t = &c.camera_to_body;
        let q = t.rotation;
        self.log(
            &p,
            &ar::Transform3D::new()
                .with_translation(f32x3(t.translation))
                .with_quaternion(re_sdk_types::datatypes::Quaternion::from_xyzw([
                    q[0] as f32,
                    q[1] as f32,
                    q[2] as f32,
                    q[3] as f32,
                ])),
        );
        self.log(
            &p,
            &ar::Pinhole::new(m)
                .with_resolution([c.width as f32, c.height as f32])
                .with_camera_xyz(ViewCoordinates::RDF),
        );
    }

    fn robot_transform(&mut self, robot: &str, pos: [f64; 3], q: [f64; 4]) {
        self.log(
            &path(&["world", "robots", robot]),
            &ar::Transform3D::new()
                .with_translation(f32x3(pos))
                .with_quaternion(re_sdk_types::datatypes::Quaternion::from_xyzw([
                    q[0] as f32,
                    q[1] as f32,
                    q[2] as f32,
                    q[3] as f32,
                ])),
        );
        let (cap, step) = (self.cfg.trail_points, self.cfg.trail_min_step_m);
        let trail = self
            .robot_trails
            .entry(robot.to_string())
            .or_insert_with(|| Trail::new(cap, step));
        if trail.push(pos) && trail.len() >= 2 {
            let pts = trail.points_f32();
            self.log(
                &path(&["world", "robot_trails", robot]),
                &ar::LineStrips3D::new([pts]).with_radii([0.03f32]),
            );
        }
    }

    fn pose(&mut self, p: &RobotPose) {
        let Some(pos) = p.position_enu else {
            self.geodetic_only.insert(p.robot.clone());
            return;
        };
        self.geodetic_only.remove(&p.robot);
        if !self.poses.admit(&p.robot, p.stamp_ns) {
            BridgeStats::add(&self.stats.skipped_poses, 1);
            return;
        }
        self.robot_transform(&p.robot, pos, p.orientation);
    }

    fn detection_frame(&mut self, d: &DetectionFrame) {
        let key = format!("{}/{}", d.robot, d.camera);
        if !self.detections.admit(&key, d.stamp_ns) {
            BridgeStats::add(&self.stats.skipped_detections, 1);
            return;
        }
        let cam = ["world", "robots", &d.robot, "cameras", &d.camera];
        let sub = |leaf: &str| {
            let mut v = cam.to_vec();
            v.push(leaf);
            path(&v)
        };
        let mut centers = Vec::with_capacity(d.detections.len());
        let mut halves = Vec::with_capacity(d.detections.len());
        let mut labels = Vec::with_capacity(d.detections.len());
        let mut class_ids = Vec::with_capacity(d.detections.len());
        let mut kp_pos = Vec::new();
        let mut kp_ids = Vec::new();
        let mut kp_class = Vec::new();
        let mut bones = Vec::new();
        for det in &d.detections {
            let (cx, cy) = det.bbox.center();
            centers.push([cx as f32, cy as f32]);
            halves.push([
                (det.bbox.width() / 2.0) as f32,
                (det.bbox.height() / 2.0) as f32,
            ]);
            labels.push(format!("{} {:.2}", det.class, det.score));
            class_ids.push(det.class_id.unwrap_or(0) as u16);
            if let Some(kps) = &det.keypoints {
                for (i, kp) in kps.iter().enumerate() {
                    if let Some(k) = kp {
                        kp_pos.push([k.x() as f32, k.y() as f32]);
                        kp_ids.push(i as u16);
                        kp_class.push(det.class_id.unwrap_or(0) as u16);
                    }
                }
                bones.extend(convert::skeleton_segments(kps));
            }
        }
        // An empty frame is logged too: "looked and saw nothing" clears the previous boxes.
        self.log(
            &sub("detections"),
            &ar::Boxes2D::from_centers_and_half_sizes(centers, halves)
                .with_labels(labels)
                .with_class_ids(class_ids),
        );
        self.log(
            &sub("keypoints"),
            &ar::Points2D::new(kp_pos)
                .with_keypoint_ids(kp_ids)
                .with_class_ids(kp_class)
                .with_radii([3.0f32]),
        );
        self.log(
            &sub("skeletons"),
            &ar::LineStrips2D::new(bones).with_radii([1.5f32]),
        );
    }

    fn marker_drop(&mut self, m: &MarkerDrop) {
        let Some(p) = m.position_enu else {
            // Geodetic-only drops appear through the terrain grid the server maps from them.
            return;
        };
        self.log(
            &path(&["world", "markers", &m.marker]),
            &ar::Points3D::new([f32x3(p)])
                .with_radii([(m.diameter_m / 2.0).max(0.05) as f32])
                .with_labels([format!("marker {}", m.marker)])
                .with_colors([[255u8, 220, 0, 255]]),
        );
    }

    fn marker_sighting(&mut self, m: &MarkerSighting) {
        let (cx, cy) = m.bbox.center();
        let label = format!(
            "marker {} {:.2}",
            m.marker.as_deref().unwrap_or("?"),
            m.score
        );
        self.log(
            &path(&["world", "robots", &m.robot, "cameras", &m.camera, "markers"]),
            &ar::Boxes2D::from_centers_and_half_sizes(
                [[cx as f32, cy as f32]],
                [[
                    (m.bbox.width() / 2.0) as f32,
                    (m.bbox.height() / 2.0) as f32,
                ]],
            )
            .with_labels([label])
            .with_colors([[255u8, 220, 0, 255]]),
        );
    }

    fn snapshot<T: DeserializeOwned>(&mut self, s: &RawSample) -> Option<T> {
        BridgeStats::add(&self.stats.received, 1);
        match decode_snapshot::<T>(s) {
            Ok(v) => Some(v),
            Err(e) => {
                self.problem("invalid", |st| &st.invalid, &format!("{}: {e}", s.key));
                None
            }
        }
    }

    fn mission_ok(&mut self, mission: &str, key: &str) -> bool {
        if mission == self.mission {
            return true;
        }
        self.problem("wrong_mission", |st| &st.wrong_mission, key);
        false
    }

    fn victims_sample(&mut self, s: RawSample, now: i64) {
        let Some(v) = self.snapshot::<VictimsSnapshot>(&s) else {
            return;
        };
        if !self.mission_ok(&v.mission, &s.key) {
            return;
        }
        if let Some((v, recv)) = self.victims.offer(now, (v, s.recv_ns)) {
            self.log_victims(&v, recv);
        }
        self.sync_superseded();
    }

    fn fleet_sample(&mut self, s: RawSample, now: i64) {
        let Some(r) = self.snapshot::<RobotsSnapshot>(&s) else {
            return;
        };
        if !self.mission_ok(&r.mission, &s.key) {
            return;
        }
        if let Some((r, recv)) = self.fleet.offer(now, (r, s.recv_ns)) {
            self.log_fleet(&r, recv);
        }
        self.sync_superseded();
    }

    fn terrain_sample(&mut self, s: RawSample, now: i64) {
        let Some(t) = self.snapshot::<TerrainSnapshot>(&s) else {
            return;
        };
        if !self.mission_ok(&t.mission, &s.key) {
            return;
        }
        if let Some((t, recv)) = self.terrain.offer(now, (t, s.recv_ns)) {
            self.log_terrain(&t, recv);
        }
        self.sync_superseded();
    }

    fn sync_superseded(&self) {
        let n = self.victims.superseded() + self.fleet.superseded() + self.terrain.superseded();
        self.stats.skipped_snapshots.store(n, Ordering::Relaxed);
    }

    /// Logs snapshots the throttles held back whose turn has come.
    fn poll(&mut self, now: i64) {
        if let Some((v, recv)) = self.victims.poll(now) {
            self.log_victims(&v, recv);
        }
        if let Some((r, recv)) = self.fleet.poll(now) {
            self.log_fleet(&r, recv);
        }
        if let Some((t, recv)) = self.terrain.poll(now) {
            self.log_terrain(&t, recv);
        }
    }

    /// At shutdown: the recording ends with the latest state whatever the rate limits.
    fn finish(&mut self) {
        if let Some((v, recv)) = self.victims.take_pending() {
            self.log_victims(&v, recv);
        }
        if let Some((r, recv)) = self.fleet.take_pending() {
            self.log_fleet(&r, recv);
        }
        if let Some((t, recv)) = self.terrain.take_pending() {
            self.log_terrain(&t, recv);
        }
        self.sync_superseded();
    }

    fn victim_label(v: &Victim) -> String {
        let mut l = format!("#{} {} {}", v.id, v.class, status_name(v.status));
        if let Some(p) = v.priority {
            l.push_str(match p {
                sarmap_protocol::Priority::Urgent => " URGENT",
                sarmap_protocol::Priority::Priority => " priority",
                sarmap_protocol::Priority::Routine => " routine",
            });
        }
        if let Some(posture) = &v.posture {
            l.push_str(&format!(" {:?}", posture.class).to_lowercase());
        }
        l
    }

    fn log_victims(&mut self, snap: &VictimsSnapshot, recv_ns: i64) {
        self.at(snap.stamp_ns, recv_ns);
        let present: HashSet<u64> = snap.victims.iter().map(|v| v.id).collect();
        let gone: Vec<u64> = self
            .victim_looks
            .keys()
            .copied()
            .filter(|id| !present.contains(id))
            .collect();
        for id in gone {
            // A victim that left the list (false alarm) leaves the view; its past stays on the
            // timeline.
            self.victim_looks.remove(&id);
            self.victim_trails.remove(&id);
            self.log(
                &path(&["world", "victims", &id.to_string()]),
                &ar::Clear::recursive(),
            );
        }
        for v in &snap.victims {
            let look = VictimLook {
                position: v.position_enu,
                cov: v.covariance_xy,
                label: Self::victim_label(v),
                status: v.status,
            };
            if self.victim_looks.get(&v.id) == Some(&look) {
                continue;
            }
            let ellipse = match convert::ellipse_points(
                v.position_enu,
                v.covariance_xy,
                self.cfg.ellipse_sigma,
                self.cfg.ellipse_segments,
            ) {
                Ok(e) => e,
                Err(e) => {
                    self.problem(
                        "victim",
                        |st| &st.not_drawable,
                        &format!("victim {}: {e}", v.id),
                    );
                    continue;
                }
            };
            let id = v.id.to_string();
            let color = status_color(v.status);
            self.log(
                &path(&["world", "victims", &id]),
                &ar::Points3D::new([f32x3(v.position_enu)])
                    .with_colors([color])
                    .with_radii([0.25f32])
                    .with_labels([look.label.as_str()]),
            );
            let pts: Vec<[f32; 3]> = ellipse.into_iter().map(f32x3).collect();
            self.log(
                &path(&["world", "victims", &id, "ellipse"]),
                &ar::LineStrips3D::new([pts])
                    .with_colors([color])
                    .with_radii([0.02f32]),
            );
            let (cap, step) = (self.cfg.trail_points, self.cfg.trail_min_step_m);
            let trail = self
                .victim_trails
                .entry(v.id)
                .or_insert_with(|| Trail::new(cap, step));
            if trail.push(v.position_enu) && trail.len() >= 2 {
                let pts = trail.points_f32();
                self.log(
                    &path(&["world", "victims", &id, "trail"]),
                    &ar::LineStrips3D::new([pts])
                        .with_colors([[color[0], color[1], color[2], 160]])
                        .with_radii([0.02f32]),
                );
            }
            self.victim_looks.insert(v.id, look);
        }
    }

    fn log_fleet(&mut self, snap: &RobotsSnapshot, recv_ns: i64) {
        self.at(snap.stamp_ns, recv_ns);
        let mut md = String::from(
            "| robot | kind | pose source | heading ° | E, N, U m | accepted | rejected | cameras |\n|---|---|---|---|---|---|---|---|\n",
        );
        for r in &snap.robots {
            let pos = r
                .position_enu
                .map(|p| format!("{:.1}, {:.1}, {:.1}", p[0], p[1], p[2]))
                .unwrap_or_else(|| "-".into());
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.robot,
                r.kind,
                r.pose_source
                    .map(|s| format!("{s:?}").to_lowercase())
                    .unwrap_or_else(|| "-".into()),
                r.heading_deg
                    .map(|h| format!("{h:.0}"))
                    .unwrap_or_else(|| "-".into()),
                pos,
                r.accepted,
                r.rejected,
                r.cameras.join(", ")
            ));
            if self.geodetic_only.contains(&r.robot)
                && let (Some(p), Some(q)) = (r.position_enu, r.orientation)
                && p.iter().chain(q.iter()).all(|v| v.is_finite())
            {
                self.robot_seen(&r.robot);
                self.robot_transform(&r.robot, p, q);
            }
        }
        self.log(
            &path(&["mission", "robots"]),
            &ar::TextDocument::new(md).with_media_type(MediaType::markdown()),
        );
    }

    fn log_terrain(&mut self, t: &TerrainSnapshot, recv_ns: i64) {
        let d = match convert::terrain_drawing(t) {
            Ok(d) => d,
            Err(e) => return self.problem("terrain", |st| &st.not_drawable, &e.to_string()),
        };
        self.at(t.stamp_ns, recv_ns);
        let r = (t.cell_m * 0.2).clamp(0.02, 1.0) as f32;
        let labels: Vec<String> = d
            .centres
            .iter()
            .zip(&d.sigmas)
            .map(|(c, s)| match s {
                Some(s) => format!("{:.2} ± {:.2} m", c[2], s),
                None => format!("{:.2} m", c[2]),
            })
            .collect();
        self.log(
            &path(&["world", "terrain", "cells"]),
            &ar::Points3D::new(d.centres)
                .with_colors(d.colors)
                .with_radii([r])
                .with_labels(labels)
                .with_show_labels(false),
        );
        self.log(
            &path(&["world", "terrain", "surface"]),
            &ar::Mesh3D::new(d.vertices)
                .with_triangle_indices(d.triangles)
                .with_vertex_colors(d.vertex_colors),
        );
    }
}

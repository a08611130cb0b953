//! `sarmap ros2-bridge`: a ROS 2 robot speaking rmw_zenoh joins a sarmap mission as it is.
//!
//! Runs beside the robot's ROS stack (like `sarmap-agent` on a sarmap robot): subscribes to its
//! ROS topics on rmw_zenoh's key layout (CDR), publishes them as sarmap protocol messages under
//! its robot id, and publishes the server's victim map back into the ROS graph as
//! `visualization_msgs/MarkerArray` and one `sensor_msgs/NavSatFix` per victim.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use sarmap_protocol::{Encoding, Message, PoseSource, Transform, VictimsSnapshot};
use sarmap_ros2::{CameraBinding, Ros2Error};
use serde::Deserialize;

/// Arguments of `sarmap ros2-bridge`.
#[derive(clap::Args)]
pub struct Args {
    /// Bridge config (TOML; see docs/protocol.md, "ROS 2 robots").
    #[arg(long)]
    pub config: PathBuf,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Zenoh options (the session reaches both the ROS graph's router and the base station).
    #[command(flatten)]
    pub bus: crate::sim::BusArgs,
}

/// The bridge config file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// sarmap robot id the ROS robot appears as.
    pub robot: String,
    /// sarmap mission.
    pub mission: String,
    /// ROS domain id (`ROS_DOMAIN_ID`).
    #[serde(default)]
    pub domain_id: u32,
    /// Names of numeric `class_id`s (a COCO detector: `["person", …]`); by index.
    #[serde(default)]
    pub class_names: Vec<String>,
    /// The camera whose detections are bridged.
    pub camera: CameraConfig,
    /// ROS topics (empty: not bridged).
    #[serde(default)]
    pub topics: Topics,
}

/// `[camera]`: the sarmap camera id and mount (ROS keeps the mount in tf, not in CameraInfo).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// sarmap camera id.
    pub id: String,
    /// Optical frame → body (FLU) transform.
    #[serde(default)]
    pub camera_to_body: Transform,
}

/// `[topics]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Topics {
    /// `vision_msgs/msg/Detection2DArray` in.
    pub detections: String,
    /// `sensor_msgs/msg/CameraInfo` in.
    pub camera_info: String,
    /// `geometry_msgs/msg/PoseStamped` in (mission ENU frame).
    pub pose: String,
    /// `nav_msgs/msg/Odometry` in (mission ENU frame).
    pub odometry: String,
    /// `sensor_msgs/msg/NavSatFix` in.
    pub navsat: String,
    /// `hri_msgs/msg/Skeleton2D` in (REP 155): the prefix of the per-body topics
    /// `<prefix>/<body_id>/skeleton2d`, e.g. `/humans/bodies`.
    pub skeletons: String,
    /// What produced `pose` / `odometry` (`vo`, `fused`, `mocap`, …).
    pub pose_source: PoseSource,
    /// `visualization_msgs/msg/MarkerArray` out.
    pub markers: String,
    /// Frame of the markers (the ROS frame equal to the mission's ENU frame).
    pub marker_frame: String,
    /// `sensor_msgs/msg/NavSatFix` out, one per victim (`frame_id` = `victim_<id>`).
    pub victim_fixes: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            detections: String::new(),
            camera_info: String::new(),
            pose: String::new(),
            odometry: String::new(),
            navsat: String::new(),
            skeletons: String::new(),
            pose_source: PoseSource::Fused,
            markers: "/sarmap/victims".into(),
            marker_frame: "map".into(),
            victim_fixes: "/sarmap/victim_fixes".into(),
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum In {
    Detections,
    CameraInfo,
    Pose,
    Odometry,
    NavSat,
    Skeleton,
}

impl In {
    fn ros_type(self) -> &'static str {
        match self {
            In::Detections => "vision_msgs/msg/Detection2DArray",
            In::CameraInfo => "sensor_msgs/msg/CameraInfo",
            In::Pose => "geometry_msgs/msg/PoseStamped",
            In::Odometry => "nav_msgs/msg/Odometry",
            In::NavSat => "sensor_msgs/msg/NavSatFix",
            In::Skeleton => "hri_msgs/msg/Skeleton2D",
        }
    }
}

/// Counts by (topic kind, outcome), logged at the first occurrence of each refusal.
#[derive(Default)]
struct Tally {
    counts: BTreeMap<(&'static str, &'static str), u64>,
}

impl Tally {
    fn lines(&self) -> Vec<String> {
        self.counts
            .iter()
            .map(|((w, o), n)| format!("{w} {o}: {n}"))
            .collect()
    }

    fn add(&mut self, what: &'static str, outcome: &'static str, detail: &str) {
        let n = self.counts.entry((what, outcome)).or_default();
        *n += 1;
        if *n == 1 && !matches!(outcome, "converted" | "published" | "unchanged") {
            tracing::warn!("ros2-bridge: {what}: {outcome}: {detail} (counted; logged once)");
        }
    }
}

/// Runs `sarmap ros2-bridge`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = load_config(&args.config)?;
    let t = &cfg.topics;
    let mut selectors = Vec::new();
    for (kind, topic) in inputs(&cfg) {
        let sel = match kind {
            In::Skeleton => sarmap_ros2::skeleton_selector(cfg.domain_id, topic),
            _ => sarmap_ros2::topic_selector(cfg.domain_id, topic, kind.ros_type()),
        }
        .with_context(|| format!("[topics] {kind:?}"))?;
        selectors.push((kind, sel));
    }
    anyhow::ensure!(
        (t.detections.is_empty() && t.skeletons.is_empty()) == t.camera_info.is_empty(),
        "[topics] detections and skeletons need camera_info (the image size and intrinsics) and back"
    );
    let out_markers = match t.markers.as_str() {
        "" => None,
        m => Some(sarmap_ros2::topic_key(
            cfg.domain_id,
            m,
            "visualization_msgs/msg/MarkerArray",
            sarmap_ros2::MARKER_ARRAY_HASH,
        )?),
    };
    let out_fixes = match t.victim_fixes.as_str() {
        "" => None,
        f => Some(sarmap_ros2::topic_key(
            cfg.domain_id,
            f,
            "sensor_msgs/msg/NavSatFix",
            sarmap_ros2::NAVSATFIX_HASH,
        )?),
    };

    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let session = sarmap_bus::open(&args.bus.config()).await?;
        let publisher = sarmap_bus::Publisher::new(session.clone(), &cfg.mission, Encoding::Cbor);
        let (tx, mut rx) = tokio::sync::mpsc::channel::<(In, sarmap_bus::RawSample)>(4096);
        // One queue fed straight from Zenoh's callbacks, so samples keep their arrival order
        // across topics (a skeleton sent before its image's boxes must be seen before them);
        // a full queue drops the sample and counts it, never blocking Zenoh's threads.
        let full = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let mut subs = Vec::new();
        for (kind, sel) in &selectors {
            let tx = tx.clone();
            let kind = *kind;
            let full = full.clone();
            let sub = session
                .declare_subscriber(sel.as_str())
                .callback(move |sample| {
                    let raw = sarmap_bus::RawSample {
                        key: sample.key_expr().as_str().to_string(),
                        payload: sample.payload().to_bytes().into_owned(),
                        encoding: None,
                        recv_ns: sarmap_bus::now_ns(),
                    };
                    if tx.try_send((kind, raw)).is_err()
                        && full.fetch_add(1, std::sync::atomic::Ordering::Relaxed) == 0
                    {
                        tracing::warn!("ros2-bridge: queue full, ROS samples dropped (counted; logged once)");
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {sel}: {e}"))?;
            subs.push(sub);
        }
        drop(tx);
        let victims_key =
            sarmap_protocol::server_key(&cfg.mission, sarmap_protocol::ServerTopic::Victims);
        let mut victims = sarmap_bus::subscribe(&session, &victims_key, 64).await?;
        eprintln!(
            "ros2-bridge: robot {} on mission {}, ROS domain {}: {} topics in, victims out",
            cfg.robot,
            cfg.mission,
            cfg.domain_id,
            selectors.len()
        );
        let mut conv = Converter::new(&cfg);
        let deadline = args
            .duration
            .map(|d| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(d.max(0.0)));
        let stop = tokio::signal::ctrl_c();
        tokio::pin!(stop);
        let mut tally = Tally::default();
        // Gathered detections wait at most 100 ms for the other messages of their image.
        let mut tick = tokio::time::interval(std::time::Duration::from_millis(50));
        let mut seq = 0i64;
        // The GID of this bridge's publishers: stable per robot so a ROS tool sees one source.
        let gid = {
            let mut g = [0u8; 16];
            for (i, b) in cfg.robot.bytes().enumerate() {
                g[i % 16] ^= b;
            }
            g
        };
        loop {
            tokio::select! {
                biased;
                _ = &mut stop => break,
                _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => break,
                Some((kind, s)) = rx.recv() => {
                    let r = conv.convert(kind, &s.payload, sarmap_bus::now_ns());
                    count(&mut tally, kind, &r, &format!("key {}", s.key));
                    if let Ok((out, _)) = r {
                        tally.add(kind.ros_type(), "converted", "");
                        for m in out {
                            publish(&publisher, &m, &mut tally).await;
                        }
                    }
                }
                _ = tick.tick() => {
                    if let Some(m) = conv.release_older(sarmap_bus::now_ns(), 100_000_000) {
                        publish(&publisher, &m, &mut tally).await;
                    }
                }
                Some(v) = victims.rx.recv() => {
                    let snap: Result<VictimsSnapshot, String> = match v.encoding {
                        Some(Encoding::Cbor) => ciborium::from_reader(v.payload.as_slice()).map_err(|e| e.to_string()),
                        _ => serde_json::from_slice(&v.payload).map_err(|e| e.to_string()),
                    };
                    let snap = match snap {
                        Ok(s) => s,
                        Err(e) => {
                            tally.add("victims", "malformed", &e);
                            continue;
                        }
                    };
                    if let Some(k) = &out_markers {
                        seq += 1;
                        let body = sarmap_ros2::msgs::encode_marker_array(&sarmap_ros2::victim_markers(&snap, &cfg.topics.marker_frame));
                        put(&session, k, body, sarmap_ros2::attachment(seq, sarmap_bus::now_ns(), gid), &mut tally, "MarkerArray").await;
                    }
                    if let Some(k) = &out_fixes {
                        for f in sarmap_ros2::victim_fixes(&snap) {
                            seq += 1;
                            put(&session, k, f.encode(), sarmap_ros2::attachment(seq, sarmap_bus::now_ns(), gid), &mut tally, "NavSatFix").await;
                        }
                    }
                }
            }
        }
        drop(subs);
        let n = full.load(std::sync::atomic::Ordering::Relaxed);
        if n > 0 {
            tally.counts.insert(("ros", "queue_full"), n);
        }
        let summary = tally.lines();
        eprintln!("ros2-bridge: {}", if summary.is_empty() { "nothing bridged".into() } else { summary.join("; ") });
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), session.close()).await;
        anyhow::Ok(())
    })
}

/// The tally name of a sarmap message the bridge makes.
fn output_name(m: &Message) -> &'static str {
    match m {
        Message::Camera(_) => "sarmap CameraInfo",
        Message::Pose(_) => "sarmap RobotPose",
        Message::Detections(_) => "sarmap DetectionFrame",
        _ => "sarmap message",
    }
}

async fn publish(publisher: &sarmap_bus::Publisher, m: &Message, tally: &mut Tally) {
    match publisher.publish(m).await {
        Ok(()) => tally.add(output_name(m), "published", ""),
        Err(e) => tally.add(output_name(m), "publish_failed", &e.to_string()),
    }
}

async fn put(
    session: &sarmap_bus::zenoh::Session,
    key: &str,
    body: Vec<u8>,
    attachment: Vec<u8>,
    tally: &mut Tally,
    what: &'static str,
) {
    match session.put(key, body).attachment(attachment).await {
        Ok(()) => tally.add(what, "published", ""),
        Err(e) => tally.add(what, "publish_failed", &e.to_string()),
    }
}

/// The bridge's state between samples: the latest camera model (detections need its image
/// size), the latest attitude (a NavSatFix has none), the frame counter.
pub struct Converter {
    binding: CameraBinding,
    class_names: Vec<String>,
    pose_source: PoseSource,
    camera: Option<sarmap_protocol::CameraInfo>,
    camera_sent_ns: i64,
    orientation: Option<[f64; 4]>,
    frame: u64,
    // With skeletons configured, the messages of one image are gathered into one frame.
    merger: Option<sarmap_ros2::FrameMerger>,
}

impl Converter {
    /// A converter for the robot and camera of `cfg`.
    pub fn new(cfg: &BridgeConfig) -> Self {
        Converter {
            binding: CameraBinding {
                robot: cfg.robot.clone(),
                camera: cfg.camera.id.clone(),
                camera_to_body: cfg.camera.camera_to_body,
            },
            class_names: cfg.class_names.clone(),
            pose_source: cfg.topics.pose_source,
            camera: None,
            camera_sent_ns: i64::MIN,
            orientation: None,
            frame: 0,
            merger: (!cfg.topics.skeletons.is_empty())
                .then(|| sarmap_ros2::FrameMerger::new(!cfg.topics.detections.is_empty())),
        }
    }

    /// Gathered detections of an image opened more than `age_ns` before `now_ns` (the bridge's
    /// timer; nothing without skeletons configured).
    pub fn release_older(&mut self, now_ns: i64, age_ns: i64) -> Option<Message> {
        let m = self.merger.as_mut()?;
        m.release_older(now_ns, age_ns).map(Message::Detections)
    }

    /// Whatever detections are still gathered (the end of a bag).
    pub fn release(&mut self) -> Option<Message> {
        self.merger.as_mut()?.release().map(Message::Detections)
    }

    /// A detection frame made of one message: straight out, or into the merger.
    fn frame_out(
        &mut self,
        f: sarmap_protocol::DetectionFrame,
        from_box: bool,
        dropped: usize,
        now_ns: i64,
    ) -> (Vec<Message>, usize) {
        match self.merger.as_mut() {
            None => (vec![Message::Detections(f)], dropped),
            Some(m) => {
                let (out, late) = m.push(f, from_box, now_ns);
                (
                    out.into_iter().map(Message::Detections).collect(),
                    dropped + late,
                )
            }
        }
    }

    /// One ROS sample received at `now_ns` → the sarmap messages it makes, and how many
    /// detections it dropped.
    fn convert(
        &mut self,
        kind: In,
        payload: &[u8],
        now_ns: i64,
    ) -> Result<(Vec<Message>, usize), Ros2Error> {
        use sarmap_ros2::msgs;
        let b = &self.binding;
        Ok(match kind {
            In::CameraInfo => {
                let c = sarmap_ros2::camera_info(&msgs::CameraInfo::decode(payload)?, b)?;
                // Re-sent when it changes and every 5 s (a server that joins later learns it).
                let changed = self.camera.as_ref().is_none_or(|old| {
                    (old.width, old.height, old.intrinsics, old.distortion)
                        != (c.width, c.height, c.intrinsics, c.distortion)
                });
                self.camera = Some(c.clone());
                if changed || now_ns.saturating_sub(self.camera_sent_ns) > 5_000_000_000 {
                    self.camera_sent_ns = now_ns;
                    (vec![Message::Camera(c)], 0)
                } else {
                    (vec![], 0)
                }
            }
            In::Detections => {
                let d = msgs::Detection2DArray::decode(payload)?;
                let Some(c) = self.camera.as_ref() else {
                    return Ok((vec![], 0));
                };
                self.frame += 1;
                let (f, dropped) = sarmap_ros2::detections(
                    &d,
                    b,
                    self.frame,
                    (c.width, c.height),
                    &self.class_names,
                );
                self.frame_out(f, true, dropped, now_ns)
            }
            In::Skeleton => {
                let sk = msgs::Skeleton2D::decode(payload)?;
                let Some(c) = self.camera.as_ref() else {
                    return Ok((vec![], 0));
                };
                let Some(d) = sarmap_ros2::skeleton_detection(&sk, (c.width, c.height)) else {
                    return Ok((vec![], 1));
                };
                // REP 155 publishes each body on its own topic: the merger gathers them.
                self.frame += 1;
                let f = sarmap_protocol::DetectionFrame {
                    v: sarmap_protocol::PROTOCOL_VERSION,
                    robot: b.robot.clone(),
                    camera: b.camera.clone(),
                    stamp_ns: sk.header.stamp_ns(),
                    frame: self.frame,
                    image_width: c.width,
                    image_height: c.height,
                    detections: vec![d],
                };
                self.frame_out(f, false, 0, now_ns)
            }
            In::Pose | In::Odometry => {
                let p = if kind == In::Pose {
                    msgs::PoseReading::decode_pose_stamped(payload)?
                } else {
                    msgs::PoseReading::decode_odometry(payload)?
                };
                self.orientation = Some(p.pose.orientation);
                (
                    vec![Message::Pose(sarmap_ros2::pose(
                        &p,
                        &b.robot,
                        self.pose_source,
                    ))],
                    0,
                )
            }
            In::NavSat => {
                let f = msgs::NavSatFix::decode(payload)?;
                match self
                    .orientation
                    .and_then(|q| sarmap_ros2::navsat(&f, &b.robot, q))
                {
                    Some(p) => (vec![Message::Pose(p)], 0),
                    None => (vec![], 0),
                }
            }
        })
    }
}

/// Counts one conversion's outcome (and its dropped detections) in `tally`.
fn count(
    tally: &mut Tally,
    kind: In,
    result: &Result<(Vec<Message>, usize), Ros2Error>,
    source: &str,
) {
    let what = kind.ros_type();
    match result {
        Ok((out, dropped)) => {
            for _ in 0..*dropped {
                tally.add(
                    what,
                    "detection_dropped",
                    "a box with no area inside the image, no scored hypothesis, a skeleton with fewer than two visible keypoints, or a skeleton after its image's boxes (publish skeletons first) or of an image already sent",
                );
            }
            // Skeletons wait for their image's boxes: no output then is not a refusal.
            if out.is_empty() && *dropped == 0 && kind != In::Skeleton {
                let (outcome, why) = match kind {
                    In::CameraInfo => ("unchanged", "re-sent only when it changes or every 5 s"),
                    In::Detections | In::Skeleton => (
                        "no_camera_info",
                        "detections before the first CameraInfo (image size unknown): dropped",
                    ),
                    _ => (
                        "no_attitude_or_fix",
                        "a NavSatFix without a fix, or before any pose gave the attitude: dropped",
                    ),
                };
                tally.add(what, outcome, why);
            }
        }
        Err(e) => tally.add(what, e.reason(), &format!("{e} ({source})")),
    }
}

/// Reads the bridge config at `path`, checking its ids.
pub fn load_config(path: &std::path::Path) -> anyhow::Result<BridgeConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg: BridgeConfig =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    for (what, id) in [
        ("robot", &cfg.robot),
        ("mission", &cfg.mission),
        ("camera.id", &cfg.camera.id),
    ] {
        anyhow::ensure!(
            sarmap_protocol::is_valid_id(id),
            "{what} {id:?}: must be 1-64 characters of [A-Za-z0-9_-]"
        );
    }
    Ok(cfg)
}

/// The configured input topics of `cfg` with their message kinds.
fn inputs(cfg: &BridgeConfig) -> Vec<(In, &str)> {
    let t = &cfg.topics;
    [
        (In::Detections, &t.detections),
        (In::CameraInfo, &t.camera_info),
        (In::Pose, &t.pose),
        (In::Odometry, &t.odometry),
        (In::NavSat, &t.navsat),
        (In::Skeleton, &t.skeletons),
    ]
    .into_iter()
    .filter(|(_, topic)| !topic.is_empty())
    .map(|(k, t)| (k, t.as_str()))
    .collect()
}

/// A ROS 2 bag (MCAP, CDR) as sarmap records: the configured topics converted as the live
/// bridge converts them, stamped with the bag's log times, and the tally of outcomes (messages
/// on other topics count as `not_configured`).
pub fn bag_records(
    bag: &std::path::Path,
    cfg: &BridgeConfig,
) -> anyhow::Result<(Vec<sarmap_record::Record>, Vec<String>)> {
    let bytes = std::fs::read(bag).with_context(|| format!("reading {}", bag.display()))?;
    let msgs =
        sarmap_record::read_any(&bytes).with_context(|| format!("reading {}", bag.display()))?;
    let topics = inputs(cfg);
    let mut conv = Converter::new(cfg);
    let mut tally = Tally::default();
    let mut out = Vec::new();
    for m in &msgs {
        let name = m.topic.trim_matches('/');
        let found = topics.iter().find(|(k, t)| match k {
            In::Skeleton => sarmap_ros2::is_skeleton_topic(t, &m.topic),
            _ => t.trim_matches('/') == name,
        });
        let Some((kind, _)) = found else {
            tally.add(
                "bag",
                "not_configured",
                &format!("topic {} is not in [topics]", m.topic),
            );
            continue;
        };
        let what = kind.ros_type();
        if m.encoding != "cdr" || (!m.schema.is_empty() && m.schema != what) {
            tally.add(
                what,
                "wrong_type",
                &format!(
                    "{} is {} ({}), expected {what} (cdr)",
                    m.topic, m.schema, m.encoding
                ),
            );
            continue;
        }
        let r = conv.convert(*kind, &m.data, m.log_ns);
        count(&mut tally, *kind, &r, &m.topic);
        if let Ok((made, _)) = r {
            tally.add(what, "converted", "");
            for msg in made {
                tally.add(output_name(&msg), "published", "");
                out.push(sarmap_record::Record::from_message(
                    &cfg.mission,
                    &msg,
                    Encoding::Cbor,
                    m.log_ns,
                )?);
            }
        }
    }
    if let Some(msg) = conv.release() {
        tally.add(output_name(&msg), "published", "");
        let stamp = msg.stamp_ns();
        out.push(sarmap_record::Record::from_message(
            &cfg.mission,
            &msg,
            Encoding::Cbor,
            msgs.last().map_or(stamp, |m| m.log_ns),
        )?);
    }
    Ok((out, tally.lines()))
}

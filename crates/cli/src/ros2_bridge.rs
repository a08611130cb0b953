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
}

impl In {
    fn ros_type(self) -> &'static str {
        match self {
            In::Detections => "vision_msgs/msg/Detection2DArray",
            In::CameraInfo => "sensor_msgs/msg/CameraInfo",
            In::Pose => "geometry_msgs/msg/PoseStamped",
            In::Odometry => "nav_msgs/msg/Odometry",
            In::NavSat => "sensor_msgs/msg/NavSatFix",
        }
    }
}

/// Counts by (topic kind, outcome), logged at the first occurrence of each refusal.
#[derive(Default)]
struct Tally {
    counts: BTreeMap<(&'static str, &'static str), u64>,
}

impl Tally {
    fn add(&mut self, what: &'static str, outcome: &'static str, detail: &str) {
        let n = self.counts.entry((what, outcome)).or_default();
        *n += 1;
        if *n == 1 && outcome != "bridged" && outcome != "published" {
            tracing::warn!("ros2-bridge: {what}: {outcome}: {detail} (counted; logged once)");
        }
    }
}

/// Runs `sarmap ros2-bridge`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("reading {}", args.config.display()))?;
    let cfg: BridgeConfig =
        toml::from_str(&text).with_context(|| format!("parsing {}", args.config.display()))?;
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
    let t = &cfg.topics;
    let mut inputs = Vec::new();
    for (kind, topic) in [
        (In::Detections, &t.detections),
        (In::CameraInfo, &t.camera_info),
        (In::Pose, &t.pose),
        (In::Odometry, &t.odometry),
        (In::NavSat, &t.navsat),
    ] {
        if !topic.is_empty() {
            let sel = sarmap_ros2::topic_selector(cfg.domain_id, topic, kind.ros_type())
                .with_context(|| format!("[topics] {kind:?}"))?;
            inputs.push((kind, sel));
        }
    }
    anyhow::ensure!(
        t.detections.is_empty() == t.camera_info.is_empty(),
        "[topics] detections needs camera_info (the image size and intrinsics) and back"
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
        let mut subs = Vec::new();
        for (kind, sel) in &inputs {
            let mut sub = sarmap_bus::subscribe(&session, sel, 1024).await?;
            let tx = tx.clone();
            let kind = *kind;
            subs.push(tokio::spawn(async move {
                while let Some(s) = sub.rx.recv().await {
                    if tx.send((kind, s)).await.is_err() {
                        break;
                    }
                }
            }));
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
            inputs.len()
        );
        let binding = CameraBinding {
            robot: cfg.robot.clone(),
            camera: cfg.camera.id.clone(),
            camera_to_body: cfg.camera.camera_to_body,
        };
        let deadline = args
            .duration
            .map(|d| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(d.max(0.0)));
        let stop = tokio::signal::ctrl_c();
        tokio::pin!(stop);
        let mut tally = Tally::default();
        let mut camera: Option<sarmap_protocol::CameraInfo> = None;
        let mut camera_sent_ns = i64::MIN;
        let mut orientation: Option<[f64; 4]> = None;
        let mut frame = 0u64;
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
                    let msgs = bridge_one(kind, &s.payload, &binding, &cfg, &mut camera, &mut camera_sent_ns, &mut orientation, &mut frame);
                    let what = kind.ros_type();
                    match msgs {
                        Ok((out, dropped)) => {
                            for _ in 0..dropped {
                                tally.add(what, "detection_dropped", "a box with no area inside the image or no scored hypothesis");
                            }
                            if out.is_empty() {
                                tally.add(what, "waiting", "no CameraInfo yet (detections) or no attitude yet (NavSatFix), or no fix");
                            }
                            for m in out {
                                match publisher.publish(&m).await {
                                    Ok(()) => tally.add(what, "bridged", ""),
                                    Err(e) => tally.add(what, "publish_failed", &e.to_string()),
                                }
                            }
                        }
                        Err(e) => tally.add(what, e.reason(), &format!("{e} (key {})", s.key)),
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
        for s in subs {
            s.abort();
        }
        let summary: Vec<String> = tally
            .counts
            .iter()
            .map(|((w, o), n)| format!("{w} {o}: {n}"))
            .collect();
        eprintln!("ros2-bridge: {}", if summary.is_empty() { "nothing bridged".into() } else { summary.join("; ") });
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), session.close()).await;
        anyhow::Ok(())
    })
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

/// One ROS sample → the sarmap messages it makes, and how many detections it dropped.
#[allow(clippy::too_many_arguments)]
fn bridge_one(
    kind: In,
    payload: &[u8],
    b: &CameraBinding,
    cfg: &BridgeConfig,
    camera: &mut Option<sarmap_protocol::CameraInfo>,
    camera_sent_ns: &mut i64,
    orientation: &mut Option<[f64; 4]>,
    frame: &mut u64,
) -> Result<(Vec<Message>, usize), Ros2Error> {
    use sarmap_ros2::msgs;
    Ok(match kind {
        In::CameraInfo => {
            let c = sarmap_ros2::camera_info(&msgs::CameraInfo::decode(payload)?, b)?;
            // Re-sent when it changes and every 5 s (a server that joins later learns it).
            let now = sarmap_bus::now_ns();
            let changed = camera.as_ref().is_none_or(|old| {
                (old.width, old.height, old.intrinsics, old.distortion)
                    != (c.width, c.height, c.intrinsics, c.distortion)
            });
            *camera = Some(c.clone());
            if changed || now - *camera_sent_ns > 5_000_000_000 {
                *camera_sent_ns = now;
                (vec![Message::Camera(c)], 0)
            } else {
                (vec![], 0)
            }
        }
        In::Detections => {
            let d = msgs::Detection2DArray::decode(payload)?;
            let Some(c) = camera.as_ref() else {
                return Ok((vec![], 0));
            };
            *frame += 1;
            let (f, dropped) =
                sarmap_ros2::detections(&d, b, *frame, (c.width, c.height), &cfg.class_names);
            (vec![Message::Detections(f)], dropped)
        }
        In::Pose | In::Odometry => {
            let p = if kind == In::Pose {
                msgs::PoseReading::decode_pose_stamped(payload)?
            } else {
                msgs::PoseReading::decode_odometry(payload)?
            };
            *orientation = Some(p.pose.orientation);
            (
                vec![Message::Pose(sarmap_ros2::pose(
                    &p,
                    &b.robot,
                    cfg.topics.pose_source,
                ))],
                0,
            )
        }
        In::NavSat => {
            let f = msgs::NavSatFix::decode(payload)?;
            match orientation.and_then(|q| sarmap_ros2::navsat(&f, &b.robot, q)) {
                Some(p) => (vec![Message::Pose(p)], 0),
                None => (vec![], 0),
            }
        }
    })
}

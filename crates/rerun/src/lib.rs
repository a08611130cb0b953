//! Zenoh → Rerun bridge: a live Rerun view, or a `.rrd` recording, of one sarmap mission.
//!
//! The bridge is decoupled from the server's internals: it subscribes to the mission's robot
//! streams (`sarmap/@v1/<mission>/**`) and to the server's fused outputs
//! (`sarmap/@v1/<mission>/@server/{victims,robots,terrain}`) on a Zenoh session, decodes them
//! with `sarmap-protocol`, and logs what an engineer needs to see (docs/ui.md, "Rerun"):
//! robots and camera frustums, detections and keypoints in each camera's image plane, victims
//! with status colours, uncertainty ellipses and trails, terrain and markers, on the
//! `capture_time` timeline (the messages' `stamp_ns`) and the `receive_time` timeline.
//!
//! Rate limits ([`RerunConfig`]) bound what reaches the viewer so a long mission does not
//! exhaust its memory; what they skip, and every undecodable sample, is counted in
//! [`BridgeStats`], never a panic. The bridge runs in the server's process but on its own task
//! and queue, so a slow viewer sheds Rerun data (counted) and never slows ingest.
//!
//! Frames: world is the mission's local ENU frame in metres (x east, y north, z up); each robot
//! entity carries its body (FLU) → ENU pose, each camera entity its optical (x right, y down,
//! z forward) → body transform and pinhole model; pixels have their origin at the top-left
//! corner of the top-left pixel.

mod config;
mod convert;
mod limit;

pub use config::{RerunConfig, RerunConfigError, RerunMode};
pub use convert::{
    COCO_SKELETON, ConvertError, TerrainDrawing, ellipse_axes, ellipse_points, pinhole_matrix,
    ramp, skeleton_segments, status_color, status_name, terrain_drawing,
};
pub use limit::{RateLimiter, Throttle, Trail};

#[cfg(feature = "sdk")]
mod bridge;

use sarmap_protocol::CameraInfo;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use thiserror::Error;
use tokio::sync::watch;
use tokio::task::JoinHandle;

/// Timeline of capture stamps (`stamp_ns` of each message).
pub const CAPTURE_TIMELINE: &str = "capture_time";
/// Timeline of the bridge's receive time.
pub const RECEIVE_TIMELINE: &str = "receive_time";

/// Largest server snapshot decoded (a large victim list is legitimately bigger than a robot
/// message; beyond this it is refused rather than parsed).
#[cfg(feature = "sdk")]
const MAX_SNAPSHOT_BYTES: usize = 64 << 20;

/// How long shutdown waits for the recording to reach its sink (a `.rrd` flush takes
/// milliseconds; a gRPC viewer that went away must not hold the server's shutdown).
#[cfg(feature = "sdk")]
const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);

/// Errors starting the bridge.
#[derive(Debug, Error)]
pub enum RerunError {
    /// A `[rerun]` value is out of range.
    #[error(transparent)]
    Config(#[from] RerunConfigError),
    /// The Rerun sink could not be created (file not writable, bad url, no `rerun` in PATH).
    #[error("rerun {mode} to {target}: {detail}")]
    Sink {
        /// Mode.
        mode: &'static str,
        /// File, url or executable.
        target: String,
        /// Rerun's message.
        detail: String,
    },
    /// Subscribing on Zenoh failed.
    #[error(transparent)]
    Bus(#[from] sarmap_bus::BusError),
    /// This binary was built without the Rerun SDK (the quick start's default, to build faster).
    #[error(
        "rerun {mode}: this build has no Rerun support; rebuild with `--features rerun` \
         (e.g. `cargo run --features rerun --bin sarmap -- serve`)"
    )]
    NotBuilt {
        /// Mode asked for.
        mode: &'static str,
    },
}

/// Counters of a running bridge (read them at any time; they only grow).
#[derive(Debug, Default)]
pub struct BridgeStats {
    /// Samples taken from the Zenoh queues.
    pub received: AtomicU64,
    /// Samples dropped by the Zenoh queues because the bridge was behind.
    pub queue_dropped: AtomicU64,
    /// Samples that did not decode or validate (skipped).
    pub invalid: AtomicU64,
    /// Samples for another mission (skipped).
    pub wrong_mission: AtomicU64,
    /// Values decoded but not drawable (e.g. a covariance that is not PSD): skipped.
    pub not_drawable: AtomicU64,
    /// Detection frames skipped by `detections_hz`.
    pub skipped_detections: AtomicU64,
    /// Poses skipped by `poses_hz`.
    pub skipped_poses: AtomicU64,
    /// Snapshots (victims, robots, terrain) replaced by a newer one before their turn.
    pub skipped_snapshots: AtomicU64,
    /// Rerun log calls that failed.
    pub log_errors: AtomicU64,
    /// Log calls made.
    pub logged: AtomicU64,
}

#[cfg_attr(not(feature = "sdk"), allow(dead_code))]
impl BridgeStats {
    fn add(c: &AtomicU64, n: u64) {
        c.fetch_add(n, Ordering::Relaxed);
    }
    fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }
}

/// A running bridge.
pub struct RerunBridge {
    /// The bridge task; it ends after the shutdown signal, once the recording is flushed.
    pub task: JoinHandle<()>,
    /// Its counters.
    pub stats: Arc<BridgeStats>,
}

/// Starts the bridge for `mission` on `session` when `cfg.mode` is not `off` (then `None`).
///
/// `cameras` are static camera models from the server configuration (`[[robots]] cameras`),
/// drawn from the start until a robot publishes its own `CameraInfo`.
///
/// Subscriptions are declared before this returns, so nothing published afterwards is missed.
/// On `shutdown` the bridge drains its queues, logs the latest snapshots the rate limits held
/// back, flushes the recording (a `.rrd` is complete when the task ends) and stops.
pub async fn spawn(
    session: &sarmap_bus::zenoh::Session,
    mission: &str,
    cfg: &RerunConfig,
    cameras: &[CameraInfo],
    shutdown: watch::Receiver<bool>,
) -> Result<Option<RerunBridge>, RerunError> {
    if cfg.mode == RerunMode::Off {
        return Ok(None);
    }
    cfg.check()?;
    #[cfg(feature = "sdk")]
    {
        bridge::spawn(session, mission, cfg, cameras, shutdown)
            .await
            .map(Some)
    }
    #[cfg(not(feature = "sdk"))]
    {
        let _ = (session, mission, cameras, shutdown);
        Err(RerunError::NotBuilt {
            mode: cfg.mode.as_str(),
        })
    }
}

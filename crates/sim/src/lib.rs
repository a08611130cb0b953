//! Scenario engine: simulated robots, cameras and victims producing protocol messages with ground truth.
//!
//! A [`Scenario`] (TOML, see `config/scenarios/` and docs/simulation.md) describes a world,
//! robots with cameras, targets (balls, people with a 17-joint skeleton), occluders and terrain
//! markers. [`Scenario::generate`] turns it, for a seed, into the exact messages real agents
//! would publish ([`SimRun::messages`]) and the ground truth ([`Truth`]). Same scenario and seed
//! give identical messages (ChaCha8 streams per robot, camera and marker).
//!
//! Frames and units: world = ENU metres (x east, y north, z up); body = FLU; camera = optical
//! (x right, y down, z forward); poses are child -> parent isometries; times are ns since the
//! Unix epoch. With the `realtime` feature, [`publish_realtime`] publishes a run onto
//! Zenoh at wall-clock pace.

mod engine;
#[cfg(feature = "realtime")]
mod realtime;
mod scenario;

pub use engine::{
    CAMERA_INFO_PERIOD_S, POSE_LATENCY_MS, RobotTruthSample, SimRun, TRUTH_RATE_HZ, TargetTruth,
    Truth, TruthSample, calibrate_homography, camera_model, camera_to_body, lawnmower, motion_at,
    restamp,
};
#[cfg(feature = "realtime")]
pub use realtime::{RealtimeOptions, publish_realtime};
pub use scenario::{
    Activity, BUILTIN, CYBERZOO, CameraSpec, Hill, Hover, IntrinsicsSpec, MarkerSpec, Motion,
    Mount, Occluder, PoseReport, RobotSpec, Scenario, Sector, TargetKind, TargetSpec, World,
};

/// Why a scenario could not be loaded or run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The name is not a built-in scenario.
    #[error("unknown scenario {name:?}; built-in scenarios: {known}")]
    UnknownScenario {
        /// Requested name.
        name: String,
        /// Known names.
        known: String,
    },
    /// TOML syntax or schema error (the message names the line and field).
    #[error("scenario TOML: {message}")]
    Parse {
        /// Parser message.
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error("scenario field `{field}`: {reason}")]
    Invalid {
        /// Offending field path.
        field: String,
        /// Why.
        reason: String,
    },
    /// The ground homography of a calibrated camera could not be fitted.
    #[error("homography calibration failed: {reason}")]
    Calibration {
        /// Why.
        reason: String,
    },
    /// Publishing failed.
    #[error("publish: {0}")]
    Publish(String),
}

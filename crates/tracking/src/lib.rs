//! Multi-target tracking: Kalman filter with EMA output, gating, global-nearest-neighbour assignment, track life cycle.
//!
//! Frames and units: world = local ENU mission frame in metres (x east, y north); times are f64
//! seconds of capture time, on any epoch shared by all sources. Pure: no I/O, no async, no clocks:
//! the caller says what time it is with [`Tracker::advance_to`].
//!
//! ```
//! use nalgebra::{Matrix2, Vector2};
//! use sarmap_tracking::{Measurement, Tracker, TrackerConfig};
//!
//! let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
//! for k in 0..10 {
//!     let t = f64::from(k) / 30.0;
//!     tracker.push(Measurement {
//!         t,
//!         source: "drone".into(),
//!         position: Vector2::new(1.0, 2.0),
//!         covariance: Matrix2::identity() * 0.01,
//!         class: "person".into(),
//!         score: 0.9,
//!         meta: None,
//!     }).unwrap();
//!     tracker.advance_to(t).unwrap();
//! }
//! tracker.flush();
//! assert_eq!(tracker.confirmed().count(), 1);
//! ```

mod error;
mod kalman;
mod reorder;
mod tracker;
mod types;

pub use error::TrackingError;
pub use kalman::{
    COVARIANCE_LIMIT_M2, CvKalman, Ema, Innovation, POSITION_LIMIT_M, TIME_LIMIT_S,
    check_covariance, check_position, check_time, chi2_gate_2dof,
};
pub use reorder::{ReorderBuffer, Scan};
pub use tracker::{Tracker, partition_point};
pub use types::{
    Counters, DeleteReason, MAX_WINDOW, Measurement, SourceId, Track, TrackEvent, TrackId,
    TrackStatus, TrackerConfig,
};

//! Terrain elevation from dropped markers and an elevation grid with uncertainty.
//!
//! A drone drops a marker of known size (a tennis ball); a ground robot's camera sees it.
//! [`marker::estimate_marker`] turns the marker's silhouette rays, the camera pose and optionally
//! the drone's horizontal distance into the 3D marker centre and the ground elevation under it,
//! with a first-order uncertainty.
//!
//! Frames and units: world = local ENU mission frame in metres (x east, y north, z up); camera =
//! optical (x right, y down, z forward); poses are `Isometry3<f64>` mapping camera -> world;
//! pixels have their origin at the top-left corner of the top-left pixel, x right, y down.
//! Pure crate: no I/O, no async.

mod error;
mod eval;
mod grid;
mod marker;
mod pinhole;

pub use error::{Result, TerrainError};
pub use eval::{
    CellResult, ConditionResult, EvalOptions, MapError, RoughOptions, RoughReport, SensorModel,
    TerrainReport, evaluate_grid, evaluate_rough_terrain, rough_truth,
};
pub use grid::{
    CellIndex, CellProperties, ElevationGrid, Feature, FeatureCollection, GridConfig, GridSnapshot,
    HeightSample, HeightSource, LOCAL_REACH, MeanSurface, Polygon, TILE,
};
pub use marker::{
    DroneRange, MarkerEstimate, MarkerRays, MarkerSpec, ObservationNoise, Occlusion, PixelBox,
    Range, RangeSource, Ray, TENNIS_BALL_DIAMETER_M, estimate_marker,
};
pub use pinhole::{Pinhole, level_camera_pose};

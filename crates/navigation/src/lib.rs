//! Where robots are: GPS geolocation of detections, NMEA parsing, drone altitude from objects of known size.
//!
//! Pure crate: no I/O, no async. Callers read serial ports and logs and pass lines in.
//!
//! - [`nmea`] parses GGA/RMC/GNS with checksums; [`gps::GpsFixTracker`] judges fix quality and
//!   detects dropouts.
//! - [`geolocate::geolocate_pixel`] casts a detection's ground-contact ray onto flat ground or a
//!   terrain map and returns WGS84; [`geolocate::geolocate_with_covariance`] adds its 2x2
//!   horizontal covariance.
//! - [`altitude::estimate_altitude`] / [`altitude::estimate_frames`] estimate the drone's height
//!   from vehicle boxes, oriented (YOLO OBB) or axis-aligned ([`axis`]: yaw unknown), with the
//!   camera tilt known or searched ([`tilt`]: refused when the boxes cannot tell it); [`altitude_filter::AltitudeFilter`] smooths them over time;
//!   [`focal`] calibrates the focal length from known heights; [`eval::evaluate_altitude`]
//!   is the simulated evaluation behind `sarmap eval altitude`.
//!
//! Conventions, formulas and measured error curves: `docs/localization.md`.

mod altitude;
pub use altitude::{
    AltitudeConfig, AltitudeError, AltitudeEstimate, AltitudeFrame, BoxOutcome, BoxRef, BoxStatus,
    CameraAttitude, FrameAltitude, GroundVehicle, ObbBox, Tilt, VehicleBox, VehicleClass,
    VehicleDetection, estimate_altitude, estimate_altitude_detailed, estimate_altitude_tilt,
    estimate_frames, obb_of_quad, project_vehicle,
};
pub use altitude_filter::{
    AltitudeFilter, AltitudeFilterConfig, AltitudeFilterError, FilteredAltitude,
};
pub use axis::{AxisBox, axis_box_of_vehicle, project_vehicle_body};
pub use eval::{AltitudeEvalOptions, AltitudeReport, AltitudeRow, evaluate_altitude};
pub use eval_scenes::{
    SceneBoxes, SceneCondition, SceneEvalOptions, SceneFigures, SceneReport, SceneRow,
    evaluate_scenes,
};
pub use focal::{FocalError, FocalFit, FocalResidual, fit_focal, fit_focal_from_widths};
pub use geolocate::{
    ContactPoint, DronePose, GeolocateError, Geolocation, GeolocationSigmas, Ground, M_PER_DEG,
    RESEARCH_LON_M_PER_DEG, ResearchGeoInput, contact_pixel, geolocate_pixel,
    geolocate_with_covariance, research_closed_form,
};
pub use gps::{FixRejection, FixStats, FixTrackerConfig, GpsFix, GpsFixTracker, GpsState};
pub use nmea::{
    FixQuality, Gga, Gns, NmeaError, ParseOptions, Rmc, Sentence, UtcDate, UtcTime, checksum,
    parse_sentence, parse_sentence_bytes, parse_sentence_with,
};
mod altitude_filter;
mod axis;
mod eval;
mod eval_scenes;
mod focal;
mod geolocate;
mod gps;
mod nmea;
mod tilt;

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
//!   from vehicle OBBs; [`altitude_filter::AltitudeFilter`] smooths them over time;
//!   [`focal`] calibrates the focal length from known heights; [`eval::evaluate_altitude`]
//!   is the simulated evaluation behind `sarmap eval altitude`.
//!
//! Conventions, formulas and measured error curves: `docs/localization.md`.

pub mod altitude;
pub mod altitude_filter;
pub mod eval;
pub mod focal;
pub mod geolocate;
pub mod gps;
pub mod nmea;

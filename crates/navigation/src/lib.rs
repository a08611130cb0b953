//! Where robots are: GPS geolocation of detections, NMEA parsing, drone altitude from objects of known size.
//!
//! Pure crate: no I/O, no async. Callers read serial ports and logs and pass lines in.
//! See `docs/localization.md` for conventions, formulas and measured error curves.

pub mod altitude;
pub mod altitude_filter;
pub mod eval;
pub mod focal;
pub mod geolocate;
pub mod gps;
pub mod nmea;

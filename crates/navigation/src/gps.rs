//! GPS fix tracking: merges GGA/GNS/RMC (or fixes from pose messages), judges quality and
//! detects dropouts so callers can fall back to the GPS-free altitude / VO estimate.
//!
//! Time: `now_s` is the caller's receive clock in seconds (monotonic or Unix, but one clock per
//! tracker). Receiver UTC is reported but never used for dropout timing, because a receiver
//! that lost its fix may keep repeating a stale time.

use serde::{Deserialize, Serialize};

use crate::nmea::{self, FixQuality, NmeaError, Sentence, UtcDate};

/// One position fix, from NMEA or from a pose message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GpsFix {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Altitude above mean sea level, metres.
    pub alt_msl_m: Option<f64>,
    /// WGS84 ellipsoidal height, metres (MSL + geoid separation).
    pub ellipsoidal_height_m: Option<f64>,
    /// Fix quality.
    pub quality: FixQuality,
    /// Satellites used.
    pub satellites: Option<u8>,
    /// Horizontal dilution of precision.
    pub hdop: Option<f64>,
    /// Receiver UTC time of day, seconds since midnight.
    pub utc_time_of_day_s: Option<f64>,
    /// Receiver Unix time, seconds, when a date is known (from RMC).
    pub unix_time_s: Option<f64>,
    /// Speed over ground, m/s (RMC).
    pub speed_mps: Option<f64>,
    /// Course over ground, degrees clockwise from true north (RMC).
    pub course_deg: Option<f64>,
    /// Caller clock when this fix was received, seconds.
    pub received_s: f64,
}

impl GpsFix {
    /// WGS84 position with ellipsoidal height, when the receiver gave MSL altitude and geoid
    /// separation (or an ellipsoidal height directly); `None` otherwise, because MSL used as
    /// ellipsoidal height is off by the geoid undulation (up to ~100 m).
    pub fn geodetic(&self) -> Option<sarmap_geometry::Geodetic> {
        let h = self.ellipsoidal_height_m?;
        sarmap_geometry::Geodetic::new(self.lat_deg, self.lon_deg, h).ok()
    }
}

/// Thresholds for accepting a fix and declaring a dropout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FixTrackerConfig {
    /// No acceptable fix for longer than this => dropout, seconds.
    pub dropout_after_s: f64,
    /// Fixes with HDOP above this are not acceptable.
    pub max_hdop: f64,
    /// Fixes with fewer satellites are not acceptable (when the count is reported).
    pub min_satellites: u8,
}

impl Default for FixTrackerConfig {
    fn default() -> Self {
        // 2 s: a 5-10 Hz receiver has missed 10+ epochs; HDOP 5 is the usual "fair" limit.
        Self {
            dropout_after_s: 2.0,
            max_hdop: 5.0,
            min_satellites: 4,
        }
    }
}

/// Why the latest fix was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum FixRejection {
    /// Receiver reports no satellite fix (GGA 0/6/7/8, RMC `V`).
    NoSatelliteFix {
        /// Reported quality.
        quality: FixQuality,
    },
    /// Position fields empty.
    NoPosition,
    /// HDOP above the limit.
    HighHdop {
        /// Reported HDOP.
        hdop: f64,
    },
    /// Too few satellites.
    FewSatellites {
        /// Reported count.
        satellites: u8,
    },
}

/// Where the GPS stands now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum GpsState {
    /// Nothing acceptable received yet.
    NoFixYet,
    /// The latest acceptable fix is fresh.
    Valid {
        /// The fix.
        fix: GpsFix,
        /// Seconds since it was received.
        age_s: f64,
    },
    /// No acceptable fix for longer than the dropout limit: use the GPS-free estimate.
    Dropout {
        /// Last acceptable fix, if any.
        last_fix: Option<GpsFix>,
        /// Seconds since the last acceptable fix (or since the first sentence).
        since_s: f64,
    },
}

impl GpsState {
    /// True when callers should degrade to the GPS-free estimate.
    pub fn is_dropout(&self) -> bool {
        !matches!(self, Self::Valid { .. })
    }
}

/// Counters of what the tracker has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FixStats {
    /// Sentences or fixes fed in.
    pub received: u64,
    /// Fixes accepted.
    pub accepted: u64,
    /// Fixes rejected for quality.
    pub rejected: u64,
    /// Lines that failed to parse (bad checksum, bad fields).
    pub parse_errors: u64,
    /// Dropout episodes started.
    pub dropouts: u64,
}

/// Tracks GPS quality and dropouts from a stream of sentences or fixes.
#[derive(Debug, Clone)]
pub struct GpsFixTracker {
    cfg: FixTrackerConfig,
    last_fix: Option<GpsFix>,
    last_rejection: Option<FixRejection>,
    last_quality: Option<FixQuality>,
    date: Option<UtcDate>,
    last_gga_s: Option<f64>,
    first_seen_s: Option<f64>,
    in_dropout: bool,
    stats: FixStats,
}

impl GpsFixTracker {
    /// A tracker with the given thresholds.
    pub fn new(cfg: FixTrackerConfig) -> Self {
        Self {
            cfg,
            last_fix: None,
            last_rejection: None,
            last_quality: None,
            date: None,
            last_gga_s: None,
            first_seen_s: None,
            in_dropout: false,
            stats: FixStats::default(),
        }
    }

    /// Parse one NMEA line and feed it; parse errors are counted and returned.
    pub fn push_line(&mut self, line: &str, now_s: f64) -> Result<Option<FixRejection>, NmeaError> {
        match nmea::parse_sentence(line) {
            Ok(s) => Ok(self.push_sentence(&s, now_s)),
            Err(e) => {
                self.stats.parse_errors += 1;
                self.note_seen(now_s);
                Err(e)
            }
        }
    }

    /// Feed one parsed sentence. Returns the rejection reason when it carried an unacceptable fix.
    pub fn push_sentence(&mut self, s: &Sentence, now_s: f64) -> Option<FixRejection> {
        self.note_seen(now_s);
        match s {
            Sentence::Gga(g) => {
                self.last_gga_s = Some(now_s);
                self.push_position(
                    g.lat_deg.zip(g.lon_deg),
                    g.quality,
                    g.satellites,
                    g.hdop,
                    g.alt_msl_m,
                    g.ellipsoidal_height_m(),
                    g.time.map(|t| t.seconds_of_day()),
                    now_s,
                )
            }
            Sentence::Gns(g) => {
                self.last_gga_s = Some(now_s);
                self.push_position(
                    g.lat_deg.zip(g.lon_deg),
                    g.quality,
                    g.satellites,
                    g.hdop,
                    g.alt_msl_m,
                    g.ellipsoidal_height_m(),
                    g.time.map(|t| t.seconds_of_day()),
                    now_s,
                )
            }
            Sentence::Rmc(r) => {
                if let Some(d) = r.date {
                    self.date = Some(d);
                }
                let tod = r.time.map(|t| t.seconds_of_day());
                // Same epoch as the last GGA: enrich it with speed, course and date.
                if let Some(fix) = self.last_fix.as_mut()
                    && tod.is_some()
                    && fix.utc_time_of_day_s == tod
                {
                    fix.speed_mps = r.speed_mps;
                    fix.course_deg = r.course_deg;
                    if let (Some(d), Some(t)) = (r.date, r.time) {
                        fix.unix_time_s = Some(d.unix_seconds(&t));
                    }
                    return None;
                }
                // RMC-only receivers: accept a horizontal fix when no GGA/GNS stream exists.
                let gga_active = self
                    .last_gga_s
                    .is_some_and(|t| now_s - t <= self.cfg.dropout_after_s);
                if gga_active {
                    return None;
                }
                let quality = if r.valid {
                    FixQuality::Gps
                } else {
                    FixQuality::Invalid
                };
                let rej = self.push_position(
                    r.lat_deg.zip(r.lon_deg),
                    quality,
                    None,
                    None,
                    None,
                    None,
                    tod,
                    now_s,
                );
                if rej.is_none()
                    && let Some(fix) = self.last_fix.as_mut()
                {
                    fix.speed_mps = r.speed_mps;
                    fix.course_deg = r.course_deg;
                }
                rej
            }
            Sentence::Other { .. } => None,
        }
    }

    /// Feed a fix from another source (a robot pose message with WGS84 position).
    pub fn push_fix(&mut self, fix: GpsFix) -> Option<FixRejection> {
        self.note_seen(fix.received_s);
        let rej = self.judge(
            fix.quality,
            fix.satellites,
            fix.hdop,
            fix.lat_deg.is_finite() && fix.lon_deg.is_finite(),
        );
        self.accept_or_reject(fix, rej)
    }

    /// State at caller time `now_s`.
    pub fn state(&mut self, now_s: f64) -> GpsState {
        match self.last_fix.clone() {
            Some(fix) if now_s - fix.received_s <= self.cfg.dropout_after_s => GpsState::Valid {
                age_s: (now_s - fix.received_s).max(0.0),
                fix,
            },
            Some(fix) => {
                self.enter_dropout();
                GpsState::Dropout {
                    since_s: now_s - fix.received_s,
                    last_fix: Some(fix),
                }
            }
            None => match self.first_seen_s {
                Some(t0) if now_s - t0 > self.cfg.dropout_after_s => {
                    self.enter_dropout();
                    GpsState::Dropout {
                        last_fix: None,
                        since_s: now_s - t0,
                    }
                }
                _ => GpsState::NoFixYet,
            },
        }
    }

    /// Quality of the most recent position sentence, acceptable or not.
    pub fn last_quality(&self) -> Option<FixQuality> {
        self.last_quality
    }

    /// Why the most recent position was rejected, if it was.
    pub fn last_rejection(&self) -> Option<FixRejection> {
        self.last_rejection
    }

    /// Counters.
    pub fn stats(&self) -> FixStats {
        self.stats
    }

    fn note_seen(&mut self, now_s: f64) {
        self.stats.received += 1;
        if self.first_seen_s.is_none() {
            self.first_seen_s = Some(now_s);
        }
    }

    fn enter_dropout(&mut self) {
        if !self.in_dropout {
            self.in_dropout = true;
            self.stats.dropouts += 1;
        }
    }

    fn judge(
        &self,
        quality: FixQuality,
        satellites: Option<u8>,
        hdop: Option<f64>,
        has_position: bool,
    ) -> Option<FixRejection> {
        if !quality.is_satellite_fix() {
            return Some(FixRejection::NoSatelliteFix { quality });
        }
        if !has_position {
            return Some(FixRejection::NoPosition);
        }
        if let Some(h) = hdop
            && (h.is_nan() || h > self.cfg.max_hdop)
        {
            return Some(FixRejection::HighHdop { hdop: h });
        }
        if let Some(n) = satellites
            && n < self.cfg.min_satellites
        {
            return Some(FixRejection::FewSatellites { satellites: n });
        }
        None
    }

    #[allow(clippy::too_many_arguments)]
    fn push_position(
        &mut self,
        latlon: Option<(f64, f64)>,
        quality: FixQuality,
        satellites: Option<u8>,
        hdop: Option<f64>,
        alt_msl_m: Option<f64>,
        ellipsoidal_height_m: Option<f64>,
        utc_time_of_day_s: Option<f64>,
        now_s: f64,
    ) -> Option<FixRejection> {
        let rej = self.judge(quality, satellites, hdop, latlon.is_some());
        let (lat_deg, lon_deg) = latlon.unwrap_or((f64::NAN, f64::NAN));
        let fix = GpsFix {
            lat_deg,
            lon_deg,
            alt_msl_m,
            ellipsoidal_height_m,
            quality,
            satellites,
            hdop,
            utc_time_of_day_s,
            unix_time_s: self
                .date
                .zip(utc_time_of_day_s)
                .map(|(d, t)| d.days_since_epoch() as f64 * 86_400.0 + t),
            speed_mps: None,
            course_deg: None,
            received_s: now_s,
        };
        self.accept_or_reject(fix, rej)
    }

    fn accept_or_reject(&mut self, fix: GpsFix, rej: Option<FixRejection>) -> Option<FixRejection> {
        self.last_quality = Some(fix.quality);
        self.last_rejection = rej;
        if rej.is_some() {
            self.stats.rejected += 1;
        } else {
            self.stats.accepted += 1;
            self.in_dropout = false;
            self.last_fix = Some(fix);
        }
        rej
    }
}

impl Default for GpsFixTracker {
    fn default() -> Self {
        Self::new(FixTrackerConfig::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nmea::checksum;

    fn line(body: &str) -> String {
        format!("${body}*{:02X}", checksum(body.as_bytes()))
    }

    fn gga(t: &str, q: u8, sats: u8, hdop: f64) -> String {
        line(&format!(
            "GPGGA,{t},4807.038,N,01131.000,E,{q},{sats:02},{hdop},545.4,M,46.9,M,,"
        ))
    }

    #[test]
    fn valid_then_dropout_then_recovery() {
        let mut tr = GpsFixTracker::default();
        assert_eq!(tr.state(0.0), GpsState::NoFixYet);
        assert_eq!(tr.push_line(&gga("120000", 1, 8, 0.9), 0.0).unwrap(), None);
        assert!(matches!(tr.state(1.0), GpsState::Valid { .. }));
        // Receiver keeps talking but has lost the fix.
        let rej = tr.push_line(&gga("120001", 0, 0, 99.0), 1.0).unwrap();
        assert_eq!(
            rej,
            Some(FixRejection::NoSatelliteFix {
                quality: FixQuality::Invalid
            })
        );
        assert!(matches!(tr.state(1.5), GpsState::Valid { .. }));
        match tr.state(2.5) {
            GpsState::Dropout { last_fix, since_s } => {
                assert!(last_fix.is_some());
                assert!((since_s - 2.5).abs() < 1e-12);
            }
            s => panic!("{s:?}"),
        }
        assert!(tr.state(3.0).is_dropout());
        assert_eq!(tr.stats().dropouts, 1);
        tr.push_line(&gga("120004", 2, 9, 0.8), 4.0).unwrap();
        assert!(!tr.state(4.1).is_dropout());
        assert_eq!(tr.last_quality(), Some(FixQuality::Dgps));
    }

    #[test]
    fn high_hdop_and_few_satellites_rejected() {
        let mut tr = GpsFixTracker::default();
        assert_eq!(
            tr.push_line(&gga("120000", 1, 8, 7.5), 0.0).unwrap(),
            Some(FixRejection::HighHdop { hdop: 7.5 })
        );
        assert_eq!(
            tr.push_line(&gga("120001", 1, 3, 1.0), 1.0).unwrap(),
            Some(FixRejection::FewSatellites { satellites: 3 })
        );
        // Never accepted anything: after the dropout window, dropout without a last fix.
        assert_eq!(
            tr.state(2.5),
            GpsState::Dropout {
                last_fix: None,
                since_s: 2.5
            }
        );
    }

    #[test]
    fn rmc_enriches_same_epoch_gga() {
        let mut tr = GpsFixTracker::default();
        tr.push_line(&gga("123519", 1, 8, 0.9), 10.0).unwrap();
        tr.push_line(
            "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A",
            10.01,
        )
        .unwrap();
        let GpsState::Valid { fix, .. } = tr.state(10.02) else {
            panic!()
        };
        assert!((fix.speed_mps.unwrap() - 11.523_555).abs() < 1e-5);
        assert_eq!(fix.course_deg, Some(84.4));
        assert!((fix.unix_time_s.unwrap() - 764_426_119.0).abs() < 1e-6);
        assert!((fix.ellipsoidal_height_m.unwrap() - 592.3).abs() < 1e-9);
        let g = fix.geodetic().unwrap();
        assert!((g.alt_m - 592.3).abs() < 1e-9 && (g.lat_deg - fix.lat_deg).abs() < 1e-15);
    }

    #[test]
    fn rmc_only_receiver_gives_horizontal_fix() {
        let mut tr = GpsFixTracker::default();
        let r = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A";
        assert_eq!(tr.push_line(r, 0.0).unwrap(), None);
        let GpsState::Valid { fix, .. } = tr.state(0.5) else {
            panic!()
        };
        assert!(fix.alt_msl_m.is_none());
        assert!(fix.geodetic().is_none());
        assert!(fix.speed_mps.is_some());
        let v = line("GPRMC,123520,V,,,,,,,230394,,");
        assert!(tr.push_line(&v, 1.0).unwrap().is_some());
    }

    #[test]
    fn bad_checksum_counted_not_accepted() {
        let mut tr = GpsFixTracker::default();
        let s = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*00";
        assert!(tr.push_line(s, 0.0).is_err());
        assert_eq!(tr.stats().parse_errors, 1);
        assert_eq!(tr.stats().accepted, 0);
        assert!(tr.state(3.0).is_dropout());
    }
}

//! NMEA 0183 sentence parsing: GGA, RMC and GNS, with checksum validation.
//!
//! Hand-written rather than built on the `nmea` crate: the three sentences we need are a small
//! fixed grammar, and writing them lets every error name the sentence, field and offending text
//! (crews read these when a GPS misbehaves), keeps altitudes and geoid separation in `f64`
//! (`nmea` stores them as `f32`) and avoids pulling `chrono` + `nom` into a pure crate. The
//! parser is fuzzed by proptest (no panics on arbitrary input).
//!
//! Input is one sentence as text (`&str`) or raw bytes from a serial line; trailing `\r\n` and
//! surrounding whitespace are ignored. Reading the port or log file is the caller's job.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a sentence could not be parsed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NmeaError {
    /// The line is empty after trimming.
    #[error("empty NMEA line")]
    Empty,
    /// The line is not valid UTF-8 / ASCII.
    #[error("NMEA line is not ASCII text")]
    NotAscii,
    /// The line does not start with `$`.
    #[error("NMEA sentence must start with '$', got {0:?}")]
    MissingStart(String),
    /// No `*hh` checksum and checksums are required.
    #[error("NMEA sentence {sentence:?} has no '*hh' checksum")]
    MissingChecksum {
        /// The sentence text.
        sentence: String,
    },
    /// The checksum field is not two hex digits.
    #[error("NMEA checksum field {field:?} is not two hex digits")]
    BadChecksumField {
        /// The text after `*`.
        field: String,
    },
    /// The transmitted checksum does not match the XOR of the body.
    #[error(
        "NMEA checksum mismatch in {sentence:?}: transmitted {expected:02X}, computed {computed:02X}"
    )]
    ChecksumMismatch {
        /// The sentence text.
        sentence: String,
        /// Checksum written in the sentence.
        expected: u8,
        /// Checksum computed over the body.
        computed: u8,
    },
    /// The address field (talker + type) is malformed.
    #[error("NMEA address field {0:?} is not a 2-letter talker plus 3-letter sentence type")]
    BadAddress(String),
    /// Fewer fields than the sentence type requires.
    #[error("{kind} sentence has {got} fields, needs at least {need}")]
    TooFewFields {
        /// Sentence type (GGA, RMC, GNS).
        kind: &'static str,
        /// Fields present.
        got: usize,
        /// Fields required.
        need: usize,
    },
    /// A field holds text that does not parse as what it should be.
    #[error("{kind} field {field} ({name}) = {value:?}: {reason}")]
    BadField {
        /// Sentence type (GGA, RMC, GNS).
        kind: &'static str,
        /// 1-based field index after the address.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The offending text.
        value: String,
        /// What is wrong with it.
        reason: &'static str,
    },
}

/// Options for [`parse_sentence_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParseOptions {
    /// Reject sentences without a `*hh` checksum (default true; some loggers strip it).
    pub require_checksum: bool,
}

impl Default for ParseOptions {
    fn default() -> Self {
        Self {
            require_checksum: true,
        }
    }
}

/// UTC time of day as sent by the receiver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UtcTime {
    /// Hour 0..=23.
    pub hour: u8,
    /// Minute 0..=59.
    pub minute: u8,
    /// Seconds 0..61 (leap second allowed), with fraction.
    pub second: f64,
}

impl UtcTime {
    /// Seconds since UTC midnight.
    pub fn seconds_of_day(&self) -> f64 {
        f64::from(self.hour) * 3600.0 + f64::from(self.minute) * 60.0 + self.second
    }
}

/// UTC calendar date (from RMC).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct UtcDate {
    /// Full year (two-digit years map to 1980..=2079).
    pub year: i32,
    /// Month 1..=12.
    pub month: u8,
    /// Day 1..=31.
    pub day: u8,
}

impl UtcDate {
    /// Days since 1970-01-01 (proleptic Gregorian), Howard Hinnant's `days_from_civil`.
    pub fn days_since_epoch(&self) -> i64 {
        let y = i64::from(self.year) - i64::from(self.month <= 2);
        let era = y.div_euclid(400);
        let yoe = y - era * 400;
        let m = i64::from(self.month);
        let mp = (m + 9) % 12;
        let doy = (153 * mp + 2) / 5 + i64::from(self.day) - 1;
        let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
        era * 146_097 + doe - 719_468
    }

    /// Unix time in seconds of `time` on this date.
    pub fn unix_seconds(&self, time: &UtcTime) -> f64 {
        self.days_since_epoch() as f64 * 86_400.0 + time.seconds_of_day()
    }
}

/// GGA fix quality indicator (field 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FixQuality {
    /// 0: no fix.
    Invalid,
    /// 1: autonomous GNSS fix.
    Gps,
    /// 2: differential (SBAS/DGPS).
    Dgps,
    /// 3: PPS / precise.
    Pps,
    /// 4: RTK with fixed integers (cm level).
    RtkFixed,
    /// 5: RTK float (dm level).
    RtkFloat,
    /// 6: dead reckoning / estimated; not a satellite fix.
    Estimated,
    /// 7: manual input.
    Manual,
    /// 8: simulator.
    Simulation,
}

impl FixQuality {
    /// Map the GGA digit to a quality.
    pub fn from_digit(d: u8) -> Option<Self> {
        Some(match d {
            0 => Self::Invalid,
            1 => Self::Gps,
            2 => Self::Dgps,
            3 => Self::Pps,
            4 => Self::RtkFixed,
            5 => Self::RtkFloat,
            6 => Self::Estimated,
            7 => Self::Manual,
            8 => Self::Simulation,
            _ => return None,
        })
    }

    /// Map a GNS per-constellation mode character (`N A D P R F E M S`) to a quality.
    pub fn from_gns_mode(c: char) -> Option<Self> {
        Some(match c {
            'N' => Self::Invalid,
            'A' => Self::Gps,
            'D' => Self::Dgps,
            'P' => Self::Pps,
            'R' => Self::RtkFixed,
            'F' => Self::RtkFloat,
            'E' => Self::Estimated,
            'M' => Self::Manual,
            'S' => Self::Simulation,
            _ => return None,
        })
    }

    /// True when the position comes from satellites (not invalid, estimated, manual or simulated).
    pub fn is_satellite_fix(&self) -> bool {
        matches!(
            self,
            Self::Gps | Self::Dgps | Self::Pps | Self::RtkFixed | Self::RtkFloat
        )
    }

    /// Rank for picking the best of several constellations (higher is better).
    fn rank(&self) -> u8 {
        match self {
            Self::Invalid => 0,
            Self::Simulation => 1,
            Self::Manual => 2,
            Self::Estimated => 3,
            Self::Gps => 4,
            Self::Dgps => 5,
            Self::Pps => 6,
            Self::RtkFloat => 7,
            Self::RtkFixed => 8,
        }
    }
}

/// Global Positioning System fix data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gga {
    /// Talker id (`GP`, `GN`, `GL`, ...).
    pub talker: String,
    /// UTC time of the fix.
    pub time: Option<UtcTime>,
    /// Latitude in degrees, north positive.
    pub lat_deg: Option<f64>,
    /// Longitude in degrees, east positive.
    pub lon_deg: Option<f64>,
    /// Fix quality indicator.
    pub quality: FixQuality,
    /// Satellites used.
    pub satellites: Option<u8>,
    /// Horizontal dilution of precision.
    pub hdop: Option<f64>,
    /// Antenna altitude above mean sea level (geoid), metres.
    pub alt_msl_m: Option<f64>,
    /// Geoid separation: ellipsoid height of the geoid (N), metres.
    pub geoid_separation_m: Option<f64>,
    /// Age of differential corrections, seconds.
    pub dgps_age_s: Option<f64>,
}

impl Gga {
    /// WGS84 ellipsoidal height h = MSL altitude + geoid separation (h = H + N).
    ///
    /// `None` when either part is missing: a receiver that omits N reports MSL only, and
    /// silently treating that as ellipsoidal would be off by up to ~100 m.
    pub fn ellipsoidal_height_m(&self) -> Option<f64> {
        Some(self.alt_msl_m? + self.geoid_separation_m?)
    }
}

/// Recommended minimum specific GNSS data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rmc {
    /// Talker id.
    pub talker: String,
    /// UTC time of the fix.
    pub time: Option<UtcTime>,
    /// Status `A` (valid) is true, `V` (warning) is false.
    pub valid: bool,
    /// Latitude in degrees, north positive.
    pub lat_deg: Option<f64>,
    /// Longitude in degrees, east positive.
    pub lon_deg: Option<f64>,
    /// Speed over ground, metres per second (converted from knots).
    pub speed_mps: Option<f64>,
    /// Course over ground, degrees true, clockwise from north.
    pub course_deg: Option<f64>,
    /// UTC date.
    pub date: Option<UtcDate>,
    /// Magnetic variation, degrees, east positive.
    pub magnetic_variation_deg: Option<f64>,
    /// NMEA 2.3+ mode indicator (`A`, `D`, `E`, `N`, ...), if present.
    pub mode: Option<char>,
}

/// GNSS fix data (multi-constellation GGA).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gns {
    /// Talker id.
    pub talker: String,
    /// UTC time of the fix.
    pub time: Option<UtcTime>,
    /// Latitude in degrees, north positive.
    pub lat_deg: Option<f64>,
    /// Longitude in degrees, east positive.
    pub lon_deg: Option<f64>,
    /// Mode characters, one per constellation (GPS, GLONASS, Galileo, BeiDou, ...).
    pub modes: String,
    /// Best quality among the constellations.
    pub quality: FixQuality,
    /// Satellites used.
    pub satellites: Option<u8>,
    /// Horizontal dilution of precision.
    pub hdop: Option<f64>,
    /// Antenna altitude above mean sea level, metres.
    pub alt_msl_m: Option<f64>,
    /// Geoid separation, metres.
    pub geoid_separation_m: Option<f64>,
}

impl Gns {
    /// WGS84 ellipsoidal height = MSL altitude + geoid separation.
    pub fn ellipsoidal_height_m(&self) -> Option<f64> {
        Some(self.alt_msl_m? + self.geoid_separation_m?)
    }
}

/// One parsed sentence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Sentence {
    /// GGA fix data.
    Gga(Gga),
    /// RMC minimum data.
    Rmc(Rmc),
    /// GNS multi-constellation fix data.
    Gns(Gns),
    /// A well-formed sentence of a type we do not interpret (GSV, VTG, ...).
    Other {
        /// Talker id.
        talker: String,
        /// Sentence type.
        kind: String,
    },
}

/// XOR checksum of the bytes between `$` and `*`.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0u8, |acc, b| acc ^ b)
}

/// Parse one sentence, requiring a valid checksum.
pub fn parse_sentence(line: &str) -> Result<Sentence, NmeaError> {
    parse_sentence_with(line, ParseOptions::default())
}

/// Parse one sentence from raw serial bytes, requiring a valid checksum.
pub fn parse_sentence_bytes(line: &[u8]) -> Result<Sentence, NmeaError> {
    let s = std::str::from_utf8(line).map_err(|_| NmeaError::NotAscii)?;
    parse_sentence(s)
}

/// Parse one sentence with explicit options.
pub fn parse_sentence_with(line: &str, opts: ParseOptions) -> Result<Sentence, NmeaError> {
    let line = line.trim();
    if line.is_empty() {
        return Err(NmeaError::Empty);
    }
    if !line.is_ascii() {
        return Err(NmeaError::NotAscii);
    }
    let Some(rest) = line.strip_prefix('$') else {
        return Err(NmeaError::MissingStart(truncate(line)));
    };
    let body = match rest.rsplit_once('*') {
        Some((body, cs)) => {
            let expected = parse_hex2(cs).ok_or_else(|| NmeaError::BadChecksumField {
                field: truncate(cs),
            })?;
            let computed = checksum(body.as_bytes());
            if computed != expected {
                return Err(NmeaError::ChecksumMismatch {
                    sentence: truncate(line),
                    expected,
                    computed,
                });
            }
            body
        }
        None if opts.require_checksum => {
            return Err(NmeaError::MissingChecksum {
                sentence: truncate(line),
            });
        }
        None => rest,
    };
    let mut fields = body.split(',');
    let address = fields.next().unwrap_or_default();
    let (talker, kind) = split_address(address)?;
    let fields: Vec<&str> = fields.collect();
    match kind {
        "GGA" => parse_gga(talker, &fields).map(Sentence::Gga),
        "RMC" => parse_rmc(talker, &fields).map(Sentence::Rmc),
        "GNS" => parse_gns(talker, &fields).map(Sentence::Gns),
        other => Ok(Sentence::Other {
            talker: talker.to_string(),
            kind: other.to_string(),
        }),
    }
}

fn truncate(s: &str) -> String {
    // Error messages carry the offending text, but a garbage serial line can be kilobytes.
    s.chars().take(96).collect()
}

fn parse_hex2(s: &str) -> Option<u8> {
    let s = s.trim();
    if s.len() != 2 {
        return None;
    }
    u8::from_str_radix(s, 16).ok()
}

fn split_address(address: &str) -> Result<(&str, &str), NmeaError> {
    let ok = address.len() == 5 && address.bytes().all(|b| b.is_ascii_uppercase());
    // Proprietary sentences ($P...) have free-form addresses; report them as Other.
    if address.starts_with('P') && address.len() >= 2 && address.is_ascii() {
        return Ok(("P", &address[1..]));
    }
    if !ok {
        return Err(NmeaError::BadAddress(truncate(address)));
    }
    Ok((&address[..2], &address[2..]))
}

/// Field accessor with context for error messages.
struct Fields<'a> {
    kind: &'static str,
    f: &'a [&'a str],
}

impl<'a> Fields<'a> {
    fn need(kind: &'static str, f: &'a [&'a str], need: usize) -> Result<Self, NmeaError> {
        if f.len() < need {
            return Err(NmeaError::TooFewFields {
                kind,
                got: f.len(),
                need,
            });
        }
        Ok(Self { kind, f })
    }

    fn raw(&self, i: usize) -> &'a str {
        self.f.get(i - 1).map(|s| s.trim()).unwrap_or("")
    }

    fn bad(&self, i: usize, name: &'static str, reason: &'static str) -> NmeaError {
        NmeaError::BadField {
            kind: self.kind,
            field: i,
            name,
            value: truncate(self.raw(i)),
            reason,
        }
    }

    fn f64_opt(&self, i: usize, name: &'static str) -> Result<Option<f64>, NmeaError> {
        let s = self.raw(i);
        if s.is_empty() {
            return Ok(None);
        }
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(self.bad(i, name, "not a finite number")),
        }
    }

    fn u8_opt(&self, i: usize, name: &'static str) -> Result<Option<u8>, NmeaError> {
        let s = self.raw(i);
        if s.is_empty() {
            return Ok(None);
        }
        s.parse::<u8>()
            .map(Some)
            .map_err(|_| self.bad(i, name, "not an integer 0..=255"))
    }

    fn time(&self, i: usize) -> Result<Option<UtcTime>, NmeaError> {
        let s = self.raw(i);
        if s.is_empty() {
            return Ok(None);
        }
        let bad = || self.bad(i, "UTC time", "expected hhmmss[.ss]");
        if s.len() < 6 || !s.as_bytes()[..6].iter().all(u8::is_ascii_digit) {
            return Err(bad());
        }
        let hour: u8 = s[0..2].parse().map_err(|_| bad())?;
        let minute: u8 = s[2..4].parse().map_err(|_| bad())?;
        let second: f64 = s[4..].parse().map_err(|_| bad())?;
        if hour > 23 || minute > 59 || !(0.0..61.0).contains(&second) {
            return Err(self.bad(i, "UTC time", "hour, minute or second out of range"));
        }
        Ok(Some(UtcTime {
            hour,
            minute,
            second,
        }))
    }

    fn date(&self, i: usize) -> Result<Option<UtcDate>, NmeaError> {
        let s = self.raw(i);
        if s.is_empty() {
            return Ok(None);
        }
        if s.len() != 6 || !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(self.bad(i, "UTC date", "expected ddmmyy"));
        }
        let bad = || self.bad(i, "UTC date", "day or month out of range");
        let day: u8 = s[0..2].parse().map_err(|_| bad())?;
        let month: u8 = s[2..4].parse().map_err(|_| bad())?;
        let yy: i32 = s[4..6].parse().map_err(|_| bad())?;
        if !(1..=12).contains(&month) || !(1..=31).contains(&day) {
            return Err(bad());
        }
        // GPS did not exist before 1980: two-digit years pivot there.
        let year = if yy >= 80 { 1900 + yy } else { 2000 + yy };
        Ok(Some(UtcDate { year, month, day }))
    }

    /// `ddmm.mmmm` / `dddmm.mmmm` plus hemisphere letter into signed degrees.
    fn coord(
        &self,
        i: usize,
        name: &'static str,
        deg_digits: usize,
        pos: char,
        neg: char,
        max_deg: f64,
    ) -> Result<Option<f64>, NmeaError> {
        let s = self.raw(i);
        let h = self.raw(i + 1);
        if s.is_empty() && h.is_empty() {
            return Ok(None);
        }
        let dot = s.find('.').unwrap_or(s.len());
        // Degrees are fixed-width but some receivers drop leading zeros: take all digits
        // before the last two integer digits as degrees.
        if dot < 2 || dot > deg_digits + 2 || !s[..dot].bytes().all(|b| b.is_ascii_digit()) {
            return Err(self.bad(i, name, "expected (d)ddmm.mmmm"));
        }
        let deg: f64 = if dot == 2 {
            0.0
        } else {
            s[..dot - 2]
                .parse()
                .map_err(|_| self.bad(i, name, "degrees not a number"))?
        };
        let min: f64 = s[dot - 2..]
            .parse()
            .map_err(|_| self.bad(i, name, "minutes not a number"))?;
        if !(0.0..60.0).contains(&min) {
            return Err(self.bad(i, name, "minutes outside 0..60"));
        }
        let v = deg + min / 60.0;
        if v > max_deg {
            return Err(self.bad(i, name, "degrees out of range"));
        }
        match h.chars().next() {
            Some(c) if c == pos && h.len() == 1 => Ok(Some(v)),
            Some(c) if c == neg && h.len() == 1 => Ok(Some(-v)),
            _ => Err(self.bad(i + 1, "hemisphere", "expected the hemisphere letter")),
        }
    }

    fn lat(&self, i: usize) -> Result<Option<f64>, NmeaError> {
        self.coord(i, "latitude", 2, 'N', 'S', 90.0)
    }

    fn lon(&self, i: usize) -> Result<Option<f64>, NmeaError> {
        self.coord(i, "longitude", 3, 'E', 'W', 180.0)
    }
}

const KNOT_MPS: f64 = 1852.0 / 3600.0;

fn parse_gga(talker: &str, f: &[&str]) -> Result<Gga, NmeaError> {
    let f = Fields::need("GGA", f, 14)?;
    let q = f.raw(6);
    let quality = if q.is_empty() {
        FixQuality::Invalid
    } else {
        q.parse::<u8>()
            .ok()
            .and_then(FixQuality::from_digit)
            .ok_or_else(|| f.bad(6, "fix quality", "expected a digit 0..=8"))?
    };
    let hdop = f.f64_opt(8, "HDOP")?;
    if hdop.is_some_and(|h| h < 0.0) {
        return Err(f.bad(8, "HDOP", "negative"));
    }
    Ok(Gga {
        talker: talker.to_string(),
        time: f.time(1)?,
        lat_deg: f.lat(2)?,
        lon_deg: f.lon(4)?,
        quality,
        satellites: f.u8_opt(7, "satellites")?,
        hdop,
        alt_msl_m: unit_m(&f, 9, 10, "altitude")?,
        geoid_separation_m: unit_m(&f, 11, 12, "geoid separation")?,
        dgps_age_s: f.f64_opt(13, "DGPS age")?,
    })
}

fn unit_m(
    f: &Fields<'_>,
    i: usize,
    unit: usize,
    name: &'static str,
) -> Result<Option<f64>, NmeaError> {
    let v = f.f64_opt(i, name)?;
    let u = f.raw(unit);
    if v.is_some() && !(u.is_empty() || u == "M") {
        return Err(f.bad(unit, "unit", "expected M (metres)"));
    }
    Ok(v)
}

fn parse_rmc(talker: &str, f: &[&str]) -> Result<Rmc, NmeaError> {
    let f = Fields::need("RMC", f, 11)?;
    let valid = match f.raw(2) {
        "A" => true,
        "V" | "" => false,
        _ => return Err(f.bad(2, "status", "expected A or V")),
    };
    let magvar = f.f64_opt(10, "magnetic variation")?;
    let magnetic_variation_deg = match (magvar, f.raw(11)) {
        (None, _) => None,
        (Some(v), "E") => Some(v),
        (Some(v), "W") => Some(-v),
        (Some(_), _) => return Err(f.bad(11, "variation direction", "expected E or W")),
    };
    let speed = f.f64_opt(7, "speed")?;
    if speed.is_some_and(|s| s < 0.0) {
        return Err(f.bad(7, "speed", "negative"));
    }
    let course = f.f64_opt(8, "course")?;
    if course.is_some_and(|c| !(0.0..=360.0).contains(&c)) {
        return Err(f.bad(8, "course", "outside 0..=360 degrees"));
    }
    let mode = f.raw(12).chars().next();
    Ok(Rmc {
        talker: talker.to_string(),
        time: f.time(1)?,
        valid,
        lat_deg: f.lat(3)?,
        lon_deg: f.lon(5)?,
        speed_mps: speed.map(|k| k * KNOT_MPS),
        course_deg: course,
        date: f.date(9)?,
        magnetic_variation_deg,
        mode,
    })
}

fn parse_gns(talker: &str, f: &[&str]) -> Result<Gns, NmeaError> {
    let f = Fields::need("GNS", f, 12)?;
    let modes = f.raw(6).to_string();
    let mut quality = FixQuality::Invalid;
    for c in modes.chars() {
        let q = FixQuality::from_gns_mode(c)
            .ok_or_else(|| f.bad(6, "mode", "expected mode letters from NADPRFEMS"))?;
        if q.rank() > quality.rank() {
            quality = q;
        }
    }
    Ok(Gns {
        talker: talker.to_string(),
        time: f.time(1)?,
        lat_deg: f.lat(2)?,
        lon_deg: f.lon(4)?,
        modes,
        quality,
        satellites: f.u8_opt(7, "satellites")?,
        hdop: f.f64_opt(8, "HDOP")?,
        alt_msl_m: f.f64_opt(9, "altitude")?,
        geoid_separation_m: f.f64_opt(10, "geoid separation")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_checksum(body: &str) -> String {
        format!("${body}*{:02X}", checksum(body.as_bytes()))
    }

    #[test]
    fn classic_gga_example() {
        // The textbook example sentence (checksum 47 as published).
        let s = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47";
        let Sentence::Gga(g) = parse_sentence(s).unwrap() else {
            panic!("not GGA")
        };
        assert_eq!(g.talker, "GP");
        let t = g.time.unwrap();
        assert_eq!((t.hour, t.minute), (12, 35));
        assert!((t.second - 19.0).abs() < 1e-9);
        assert!((g.lat_deg.unwrap() - (48.0 + 7.038 / 60.0)).abs() < 1e-12);
        assert!((g.lon_deg.unwrap() - (11.0 + 31.0 / 60.0)).abs() < 1e-12);
        assert_eq!(g.quality, FixQuality::Gps);
        assert_eq!(g.satellites, Some(8));
        assert_eq!(g.hdop, Some(0.9));
        assert!((g.ellipsoidal_height_m().unwrap() - (545.4 + 46.9)).abs() < 1e-9);
    }

    #[test]
    fn classic_rmc_example() {
        let s = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A";
        let Sentence::Rmc(r) = parse_sentence(s).unwrap() else {
            panic!("not RMC")
        };
        assert!(r.valid);
        assert!((r.speed_mps.unwrap() - 22.4 * 1852.0 / 3600.0).abs() < 1e-9);
        assert_eq!(r.course_deg, Some(84.4));
        assert_eq!(
            r.date,
            Some(UtcDate {
                year: 1994,
                month: 3,
                day: 23
            })
        );
        assert_eq!(r.magnetic_variation_deg, Some(-3.1));
        // 1994-03-23 12:35:19 UTC
        let unix = r.date.unwrap().unix_seconds(&r.time.unwrap());
        assert!((unix - 764_426_119.0).abs() < 1e-6);
    }

    #[test]
    fn published_receiver_examples() {
        // u-blox protocol manual GGA / RMC examples and a NovAtel DGPS GGA, checksums as printed.
        let Sentence::Gga(g) = parse_sentence(
            "$GPGGA,092725.00,4717.11399,N,00833.91590,E,1,08,1.01,499.6,M,48.0,M,,*5B",
        )
        .unwrap() else {
            panic!()
        };
        assert!((g.lat_deg.unwrap() - (47.0 + 17.11399 / 60.0)).abs() < 1e-12);
        assert!((g.ellipsoidal_height_m().unwrap() - 547.6).abs() < 1e-9);
        let Sentence::Rmc(r) = parse_sentence(
            "$GPRMC,083559.00,A,4717.11437,N,00833.91522,E,0.004,77.52,091202,,,A*57",
        )
        .unwrap() else {
            panic!()
        };
        assert_eq!(r.mode, Some('A'));
        assert_eq!(r.magnetic_variation_deg, None);
        assert_eq!(r.date.unwrap().year, 2002);
        let Sentence::Gga(g) = parse_sentence(
            "$GPGGA,172814.0,3723.46587704,N,12202.26957864,W,2,6,1.2,18.893,M,-25.669,M,2.0,0031*4F",
        )
        .unwrap() else {
            panic!()
        };
        assert_eq!(g.quality, FixQuality::Dgps);
        assert!((g.lon_deg.unwrap() + (122.0 + 2.269_578_64 / 60.0)).abs() < 1e-12);
        assert!((g.ellipsoidal_height_m().unwrap() - (18.893 - 25.669)).abs() < 1e-9);
        assert_eq!(g.dgps_age_s, Some(2.0));
        let Sentence::Gns(n) = parse_sentence(
            "$GNGNS,014035.00,4332.69262,S,17235.48549,E,RR,13,0.9,25.63,11.24,,*70",
        )
        .unwrap() else {
            panic!()
        };
        assert_eq!(n.quality, FixQuality::RtkFixed);
        assert!(n.lat_deg.unwrap() < -43.5);
        assert_eq!(n.satellites, Some(13));
    }

    #[test]
    fn southern_western_hemispheres_are_negative() {
        let s = with_checksum(
            "GNGGA,010203.50,3351.5000,S,15112.7500,W,4,20,0.6,12.0,M,22.0,M,1.0,0001",
        );
        let Sentence::Gga(g) = parse_sentence(&s).unwrap() else {
            panic!()
        };
        assert!((g.lat_deg.unwrap() + 33.858_333_333).abs() < 1e-8);
        assert!((g.lon_deg.unwrap() + 151.2125).abs() < 1e-9);
        assert_eq!(g.quality, FixQuality::RtkFixed);
        assert!((g.time.unwrap().second - 3.5).abs() < 1e-12);
        assert_eq!(g.dgps_age_s, Some(1.0));
    }

    #[test]
    fn no_fix_gga_has_empty_position() {
        let s = with_checksum("GPGGA,000001.00,,,,,0,00,99.99,,,,,,");
        let Sentence::Gga(g) = parse_sentence(&s).unwrap() else {
            panic!()
        };
        assert_eq!(g.quality, FixQuality::Invalid);
        assert!(g.lat_deg.is_none() && g.lon_deg.is_none());
        assert!(g.ellipsoidal_height_m().is_none());
    }

    #[test]
    fn gns_picks_best_constellation_mode() {
        let s =
            with_checksum("GNGNS,112257.00,3844.24011,N,00908.43828,W,NDA,12,1.0,150.2,49.5,,,V");
        let Sentence::Gns(g) = parse_sentence(&s).unwrap() else {
            panic!()
        };
        assert_eq!(g.quality, FixQuality::Dgps);
        assert_eq!(g.modes, "NDA");
        assert!((g.ellipsoidal_height_m().unwrap() - 199.7).abs() < 1e-9);
    }

    #[test]
    fn checksum_mismatch_is_reported_with_both_values() {
        let s = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*48";
        match parse_sentence(s) {
            Err(NmeaError::ChecksumMismatch {
                expected, computed, ..
            }) => {
                assert_eq!(expected, 0x48);
                assert_eq!(computed, 0x47);
            }
            other => panic!("expected mismatch, got {other:?}"),
        }
    }

    #[test]
    fn missing_checksum_rejected_unless_lenient() {
        let s = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,";
        assert!(matches!(
            parse_sentence(s),
            Err(NmeaError::MissingChecksum { .. })
        ));
        let lenient = ParseOptions {
            require_checksum: false,
        };
        assert!(matches!(
            parse_sentence_with(s, lenient),
            Ok(Sentence::Gga(_))
        ));
    }

    #[test]
    fn bad_fields_name_the_field() {
        let s = with_checksum("GPGGA,123519,4807.038,Q,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        match parse_sentence(&s) {
            Err(NmeaError::BadField { field, name, .. }) => {
                assert_eq!(field, 3);
                assert_eq!(name, "hemisphere");
            }
            other => panic!("{other:?}"),
        }
        let s = with_checksum("GPGGA,126519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        assert!(matches!(
            parse_sentence(&s),
            Err(NmeaError::BadField { field: 1, .. })
        ));
        let s = with_checksum("GPGGA,123519,4867.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        assert!(matches!(
            parse_sentence(&s),
            Err(NmeaError::BadField { field: 2, .. })
        ));
        let s = with_checksum("GPGGA,123519,4807.038,N,01131.000,E,9,08,0.9,545.4,M,46.9,M,,");
        assert!(matches!(
            parse_sentence(&s),
            Err(NmeaError::BadField { field: 6, .. })
        ));
        let s = with_checksum("GPRMC,123519,A,4807.038,N");
        assert!(matches!(
            parse_sentence(&s),
            Err(NmeaError::TooFewFields { kind: "RMC", .. })
        ));
    }

    #[test]
    fn other_sentences_pass_through() {
        let s = "$GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00*74";
        assert_eq!(
            parse_sentence(s).unwrap(),
            Sentence::Other {
                talker: "GP".into(),
                kind: "GSV".into()
            }
        );
    }

    #[test]
    fn bytes_with_crlf() {
        let s = b"$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A\r\n";
        assert!(matches!(parse_sentence_bytes(s), Ok(Sentence::Rmc(_))));
        assert_eq!(
            parse_sentence_bytes(&[0xff, 0xfe]),
            Err(NmeaError::NotAscii)
        );
    }

    #[test]
    fn days_from_civil_known_dates() {
        let d = |year, month, day| UtcDate { year, month, day }.days_since_epoch();
        assert_eq!(d(1970, 1, 1), 0);
        assert_eq!(d(2000, 3, 1), 11_017);
        assert_eq!(d(2024, 2, 29), 19_782);
    }

    mod prop {
        use super::super::*;
        use proptest::prelude::*;

        proptest! {
            #[test]
            fn arbitrary_text_never_panics(s in "\\PC{0,120}") {
                let _ = parse_sentence(&s);
                let _ = parse_sentence_with(&s, ParseOptions { require_checksum: false });
            }

            #[test]
            fn mangled_gga_never_panics(fields in proptest::collection::vec("[0-9A-Z.\\-]{0,12}", 0..18)) {
                let body = format!("GPGGA,{}", fields.join(","));
                let s = format!("${body}*{:02X}", checksum(body.as_bytes()));
                let _ = parse_sentence(&s);
                let body = format!("GNRMC,{}", fields.join(","));
                let s = format!("${body}*{:02X}", checksum(body.as_bytes()));
                let _ = parse_sentence(&s);
                let body = format!("GNGNS,{}", fields.join(","));
                let s = format!("${body}*{:02X}", checksum(body.as_bytes()));
                let _ = parse_sentence(&s);
            }

            #[test]
            fn coordinates_round_trip(lat in -89.999f64..89.999, lon in -179.999f64..179.999) {
                let fmt = |v: f64, w: usize| {
                    let a = v.abs();
                    let mut d = a.floor();
                    let mut m = ((a - d) * 60.0 * 1e6).round() / 1e6;
                    if m >= 60.0 {
                        d += 1.0;
                        m -= 60.0;
                    }
                    format!("{:0w$}{:09.6}", d as u32, m, w = w)
                };
                let body = format!(
                    "GPGGA,000000,{},{},{},{},1,05,1.0,10.0,M,0.0,M,,",
                    fmt(lat, 2), if lat >= 0.0 { "N" } else { "S" },
                    fmt(lon, 3), if lon >= 0.0 { "E" } else { "W" });
                let s = format!("${body}*{:02X}", checksum(body.as_bytes()));
                let Sentence::Gga(g) = parse_sentence(&s).unwrap() else { panic!() };
                // 6 decimals of minutes = 1.7e-8 degrees.
                prop_assert!((g.lat_deg.unwrap() - lat).abs() < 2e-8);
                prop_assert!((g.lon_deg.unwrap() - lon).abs() < 2e-8);
            }
        }
    }
}

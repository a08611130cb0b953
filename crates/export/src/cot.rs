//! Cursor-on-Target (CoT 2.0) events for ATAK/WinTAK/iTAK, and a plain-TCP push to a TAK server.
//!
//! Conventions (documented in docs/exports.md):
//! - `type`: persons are `b-r-f-h-c` (the CASEVAC/medevac point ATAK shows with the casualty
//!   icon); other tracked objects are `a-u-G` (unknown ground). Robots are `a-f-G-U-C` (friendly
//!   ground unit) or `a-f-A-M-F-Q` (friendly UAV) for drones.
//! - `uid`: `sarmap.<mission>.victim.<id>` / `sarmap.<mission>.robot.<id>`: stable, so a re-sent
//!   event moves the same marker instead of adding one.
//! - `time` = when the event was generated, `start` = last seen, `stale` = last seen plus a
//!   time-to-live per status (long for confirmed victims, who must not fade from the map while
//!   nobody looks at them), never earlier than `time` + 1 s (CoT requires stale > time). A false
//!   alarm is sent with `stale` = `time` + 1 s so TAK clients drop the marker.
//! - `ce`: the CoT schema defines it as the circular 1-sigma error in metres; we send the major
//!   semi-axis of the 1-sigma ellipse, sqrt(largest eigenvalue of `covariance_xy`), which bounds
//!   the circular 1-sigma from above. (A 95 % radius would be 2.4477 times this.)
//! - `le`: we have no vertical uncertainty, so the CoT "unknown" value 9999999.
//! - `hae`: WGS84 ellipsoidal height, as CoT specifies.

use crate::{ExportError, MapView, check_finite, ellipse, rfc3339, status_label, xml_escape};
use sarmap_protocol::{Victim, VictimStatus};
use std::io::Write;
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

/// The CoT "unknown" error value.
pub const COT_UNKNOWN_ERROR: f64 = 9_999_999.0;

/// How long CoT events stay fresh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CotOptions {
    /// Time-to-live after last seen for detected and rescued victims and robots, seconds.
    pub stale_after_s: f64,
    /// Time-to-live after last seen for confirmed victims, seconds.
    pub confirmed_stale_after_s: f64,
    /// Emit robots as friendly units too.
    pub include_robots: bool,
}

impl Default for CotOptions {
    fn default() -> Self {
        Self {
            stale_after_s: 600.0,
            confirmed_stale_after_s: 86_400.0,
            include_robots: true,
        }
    }
}

fn victim_type(v: &Victim) -> &'static str {
    if v.class == "person" {
        "b-r-f-h-c"
    } else {
        "a-u-G"
    }
}

fn secs_ns(s: f64) -> i64 {
    (s * 1e9) as i64
}

/// One CoT event with what a live feed needs to tell events apart.
#[derive(Debug, Clone, PartialEq)]
pub struct CotEvent {
    /// The event's `uid` (stable per victim or robot).
    pub uid: String,
    /// The event's CoT `type`.
    pub cot_type: &'static str,
    /// The whole XML document.
    pub xml: String,
}

impl CotEvent {
    /// The document without its generation time: equal for two generations of an unchanged
    /// victim, so a feed re-sends only what moved or changed.
    pub fn content(&self) -> String {
        const ATTR: &str = " time=\"";
        match self.xml.find(ATTR) {
            Some(i) => {
                let rest = &self.xml[i + ATTR.len()..];
                let end = rest.find('"').map_or(rest.len(), |j| j + 1);
                format!("{}{}", &self.xml[..i], &rest[end..])
            }
            None => self.xml.clone(),
        }
    }
}

/// A TAK delete (`t-x-d-d` with `__forcedelete`) for the event `uid` of type `cot_type`: ATAK and
/// TAK Server remove the marker at once instead of waiting for its `stale` time.
pub fn cot_delete(uid: &str, cot_type: &str, now_ns: i64) -> String {
    let t = rfc3339(now_ns);
    format!(
        r#"<?xml version="1.0" encoding="UTF-8" standalone="yes"?><event version="2.0" uid="{u}.delete" type="t-x-d-d" how="h-g-i-g-o" time="{t}" start="{t}" stale="{sl}"><point lat="0" lon="0" hae="0" ce="{e}" le="{e}"/><detail><link uid="{u}" relation="none" type="{ty}"/><__forcedelete/></detail></event>"#,
        u = xml_escape(uid),
        ty = xml_escape(cot_type),
        sl = rfc3339(now_ns.saturating_add(20_000_000_000)),
        e = COT_UNKNOWN_ERROR,
    )
}

/// One CoT `<event>` per victim (and robot, if asked), generated at `now_ns`.
pub fn cot_events(m: &MapView, now_ns: i64, opts: &CotOptions) -> Result<Vec<String>, ExportError> {
    Ok(cot_event_list(m, now_ns, opts)?
        .into_iter()
        .map(|e| e.xml)
        .collect())
}

/// [`cot_events`] with each event's uid and type.
pub fn cot_event_list(
    m: &MapView,
    now_ns: i64,
    opts: &CotOptions,
) -> Result<Vec<CotEvent>, ExportError> {
    for (name, v) in [
        ("stale_after_s", opts.stale_after_s),
        ("confirmed_stale_after_s", opts.confirmed_stale_after_s),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(ExportError::InvalidParameter {
                name,
                value: v.to_string(),
            });
        }
    }
    if m.origin.is_none() && m.victims.victims.iter().any(|v| v.geodetic.is_none()) {
        return Err(ExportError::NoOrigin { format: "cot" });
    }
    let min_stale = now_ns.saturating_add(1_000_000_000);
    let mission = &m.victims.mission;
    let mut out = Vec::new();
    for v in &m.victims.victims {
        check_finite(|| format!("victim {} position", v.id), &v.position_enu)?;
        let Some(g) = m.victim_geodetic(v) else {
            return Err(ExportError::NoOrigin { format: "cot" });
        };
        let (ce, _, _) = ellipse(v.covariance_xy)?;
        let ttl = match v.status {
            VictimStatus::Confirmed => opts.confirmed_stale_after_s,
            _ => opts.stale_after_s,
        };
        let stale = if v.status == VictimStatus::FalseAlarm {
            min_stale
        } else {
            v.last_seen_ns.saturating_add(secs_ns(ttl)).max(min_stale)
        };
        let priority = v.priority.map(|p| format!("{p:?}").to_lowercase());
        let mut remarks = format!(
            "sarmap victim {} ({}): {}{}; last seen {} by {}; score {:.2}",
            v.id,
            v.class,
            status_label(v.status),
            priority
                .as_ref()
                .map(|p| format!(", {p}"))
                .unwrap_or_default(),
            rfc3339(v.last_seen_ns),
            v.seen_by.join(", "),
            v.score
        );
        if let Some(p) = &v.posture {
            remarks.push_str(&format!("; posture {:?}", p.class).to_lowercase());
        }
        if let Some(n) = &v.note {
            remarks.push_str("; note: ");
            remarks.push_str(n);
        }
        let uid = format!("sarmap.{mission}.victim.{}", v.id);
        let xml = format!(
            "<?xml version=\"1.0\" encoding=\"UTF-8\" standalone=\"yes\"?><event version=\"2.0\" uid=\"{uid}\" type=\"{ty}\" how=\"m-f\" time=\"{t}\" start=\"{st}\" stale=\"{sl}\"><point lat=\"{lat:.8}\" lon=\"{lon:.8}\" hae=\"{hae:.2}\" ce=\"{ce:.2}\" le=\"{le}\"/><detail><contact callsign=\"{label} {class}{mark}\"/><remarks>{rem}</remarks><sarmap status=\"{status}\" priority=\"{prio}\" observations=\"{obs}\"/></detail></event>",
            uid = xml_escape(&uid),
            label = v.label(),
            ty = victim_type(v),
            t = rfc3339(now_ns),
            st = rfc3339(v.last_seen_ns),
            sl = rfc3339(stale),
            lat = g.lat_deg,
            lon = g.lon_deg,
            hae = g.alt_m,
            le = COT_UNKNOWN_ERROR,
            class = xml_escape(&v.class),
            // The callsign is the label TAK draws on the map: a crew's decision shows there.
            mark = match v.status {
                VictimStatus::Detected => String::new(),
                s => format!(" ({})", status_label(s)),
            },
            rem = xml_escape(&remarks),
            status = status_label(v.status),
            prio = priority.unwrap_or_default(),
            obs = v.observations,
        );
        out.push(CotEvent {
            uid,
            cot_type: victim_type(v),
            xml,
        });
    }
    if let (true, Some(r)) = (opts.include_robots, m.robots) {
        for rb in &r.robots {
            let Some(p) = rb.position_enu else { continue };
            check_finite(|| format!("robot {} position", rb.robot), &p)?;
            let Some(g) = m.geodetic(p) else { continue };
            let last = rb.last_seen_ns.unwrap_or(now_ns);
            let stale = last
                .saturating_add(secs_ns(opts.stale_after_s))
                .max(min_stale);
            let ty = if rb.kind == "drone" {
                "a-f-A-M-F-Q"
            } else {
                "a-f-G-U-C"
            };
            let course = rb
                .heading_deg
                .map(|h| format!("<track course=\"{:.1}\" speed=\"0\"/>", h.rem_euclid(360.0)))
                .unwrap_or_default();
            let uid = format!("sarmap.{mission}.robot.{}", rb.robot);
            let xml = format!(
                "<?xml version=\"1.0\" encoding=\"UTF-8\" standalone=\"yes\"?><event version=\"2.0\" uid=\"{uid}\" type=\"{ty}\" how=\"m-g\" time=\"{t}\" start=\"{st}\" stale=\"{sl}\"><point lat=\"{lat:.8}\" lon=\"{lon:.8}\" hae=\"{hae:.2}\" ce=\"{ce}\" le=\"{ce}\"/><detail><contact callsign=\"{n}\"/>{course}<remarks>sarmap robot ({k})</remarks></detail></event>",
                uid = xml_escape(&uid),
                n = xml_escape(&rb.robot),
                k = xml_escape(&rb.kind),
                t = rfc3339(now_ns),
                st = rfc3339(last.min(now_ns)),
                sl = rfc3339(stale),
                lat = g.lat_deg,
                lon = g.lon_deg,
                hae = g.alt_m,
                ce = COT_UNKNOWN_ERROR,
            );
            out.push(CotEvent {
                uid,
                cot_type: ty,
                xml,
            });
        }
    }
    Ok(out)
}

/// Streams events to a TAK server's plain CoT input (TCP, usually port 8087), one XML document
/// after another, each followed by a newline. Returns the number sent.
pub fn push_to_tak(addr: &str, events: &[String], timeout: Duration) -> Result<usize, ExportError> {
    let err = |source| ExportError::Tak {
        addr: addr.to_owned(),
        source,
    };
    let sock = addr.to_socket_addrs().map_err(err)?.next().ok_or_else(|| {
        err(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "no address",
        ))
    })?;
    let mut s = TcpStream::connect_timeout(&sock, timeout).map_err(err)?;
    s.set_write_timeout(Some(timeout)).map_err(err)?;
    for e in events {
        s.write_all(e.as_bytes()).map_err(err)?;
        s.write_all(b"\n").map_err(err)?;
    }
    s.flush().map_err(err)?;
    Ok(events.len())
}

//! KML 2.2 for Google Earth and most GIS/SaR tools: one Placemark per victim with a style per
//! status, robots as a second folder, and a NetworkLink document that re-fetches the live map.

use crate::{
    ExportError, MapView, check_finite, ellipse, rfc3339, status_color, status_label, xml_escape,
};
use sarmap_protocol::VictimStatus;
use std::fmt::Write;

const STATUSES: [VictimStatus; 4] = [
    VictimStatus::Detected,
    VictimStatus::Confirmed,
    VictimStatus::Rescued,
    VictimStatus::FalseAlarm,
];

// KML colours are aabbggrr.
fn kml_color(rgb: &str) -> String {
    let h = rgb.trim_start_matches('#');
    if h.len() != 6 {
        return "ff0000ff".into();
    }
    format!("ff{}{}{}", &h[4..6], &h[2..4], &h[0..2])
}

/// The map as a KML document. Needs the mission origin (KML is WGS84 only).
pub fn kml(m: &MapView) -> Result<String, ExportError> {
    if m.origin.is_none() && m.victims.victims.iter().any(|v| v.geodetic.is_none()) {
        return Err(ExportError::NoOrigin { format: "kml" });
    }
    let mut s = String::new();
    let _ = write!(
        s,
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<Document>\n<name>sarmap {}</name>\n",
        xml_escape(&m.victims.mission)
    );
    for st in STATUSES {
        let _ = writeln!(
            s,
            "<Style id=\"status-{}\"><IconStyle><color>{}</color><scale>1.2</scale></IconStyle><LabelStyle><scale>1.0</scale></LabelStyle></Style>",
            status_label(st),
            kml_color(&status_color(st))
        );
    }
    s.push_str("<Style id=\"robot\"><IconStyle><color>ffd67e1c</color></IconStyle></Style>\n");
    s.push_str("<Folder><name>Victims</name>\n");
    for v in &m.victims.victims {
        check_finite(|| format!("victim {} position", v.id), &v.position_enu)?;
        let Some(g) = m.victim_geodetic(v) else {
            return Err(ExportError::NoOrigin { format: "kml" });
        };
        let (major, _, _) = ellipse(v.covariance_xy)?;
        let mut desc = format!(
            "Status: {}\nPriority: {}\nClass: {}\nLocal ENU: {:.1} m E, {:.1} m N\n1-sigma: {:.1} m\nLast seen: {}\nSeen by: {}\nScore: {:.2}",
            status_label(v.status),
            v.priority
                .map(|p| format!("{p:?}").to_lowercase())
                .unwrap_or_else(|| "-".into()),
            v.class,
            v.position_enu[0],
            v.position_enu[1],
            major,
            rfc3339(v.last_seen_ns),
            v.seen_by.join(", "),
            v.score
        );
        if let Some(p) = &v.posture {
            let _ = write!(desc, "\nPose: {:?} ({:.0}%)", p.class, 100.0 * p.confidence);
        }
        if let Some(n) = &v.note {
            let _ = write!(desc, "\nNote: {n}");
        }
        let _ = writeln!(
            s,
            "<Placemark id=\"victim-{id}\"><name>{label}</name><description>{}</description><TimeStamp><when>{}</when></TimeStamp><styleUrl>#status-{}</styleUrl><ExtendedData><Data name=\"status\"><value>{}</value></Data><Data name=\"sigma_major_m\"><value>{major:.3}</value></Data></ExtendedData><Point><altitudeMode>clampToGround</altitudeMode><coordinates>{:.8},{:.8},{:.3}</coordinates></Point></Placemark>",
            xml_escape(&desc),
            rfc3339(v.last_seen_ns),
            status_label(v.status),
            status_label(v.status),
            g.lon_deg,
            g.lat_deg,
            g.alt_m,
            id = v.id,
            label = xml_escape(&v.label()),
        );
    }
    s.push_str("</Folder>\n");
    if let Some(r) = m.robots {
        s.push_str("<Folder><name>Robots</name>\n");
        for rb in &r.robots {
            let (Some(p), Some(_)) = (rb.position_enu, m.origin) else {
                continue;
            };
            check_finite(|| format!("robot {} position", rb.robot), &p)?;
            let Some(g) = m.geodetic(p) else { continue };
            let _ = writeln!(
                s,
                "<Placemark id=\"robot-{n}\"><name>{n}</name><description>{}</description><styleUrl>#robot</styleUrl><Point><coordinates>{:.8},{:.8},{:.3}</coordinates></Point></Placemark>",
                xml_escape(&rb.kind),
                g.lon_deg,
                g.lat_deg,
                g.alt_m,
                n = xml_escape(&rb.robot),
            );
        }
        s.push_str("</Folder>\n");
    }
    s.push_str("</Document>\n</kml>\n");
    Ok(s)
}

/// A KML document holding one NetworkLink that re-fetches `href` (e.g. the server's live KML)
/// every `refresh_s` seconds, so Google Earth follows the mission.
pub fn kml_network_link(name: &str, href: &str, refresh_s: f64) -> Result<String, ExportError> {
    if !(refresh_s.is_finite() && refresh_s >= 1.0) {
        return Err(ExportError::InvalidParameter {
            name: "refresh_s",
            value: refresh_s.to_string(),
        });
    }
    if !(href.starts_with("http://") || href.starts_with("https://")) {
        return Err(ExportError::InvalidParameter {
            name: "href",
            value: href.to_owned(),
        });
    }
    Ok(format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<NetworkLink><name>{}</name><open>1</open><flyToView>0</flyToView><Link><href>{}</href><refreshMode>onInterval</refreshMode><refreshInterval>{}</refreshInterval></Link></NetworkLink>\n</kml>\n",
        xml_escape(name),
        xml_escape(href),
        refresh_s
    ))
}

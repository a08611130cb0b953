//! CSV: a header and one row per victim, for spreadsheets and hand-over sheets.

use crate::{ExportError, MapView, check_finite, ellipse, rfc3339, status_label};

/// Column names, in order.
pub const CSV_HEADER: [&str; 18] = [
    "id",
    "status",
    "priority",
    "class",
    "posture",
    "x_east_m",
    "y_north_m",
    "z_up_m",
    "lat_deg",
    "lon_deg",
    "alt_m",
    "sigma_major_m",
    "first_seen_utc",
    "last_seen_utc",
    "seen_by",
    "observations",
    "score",
    "note",
];

/// A text cell a spreadsheet would run as a formula (`=`, `+`, `-`, `@`, tab, CR first) gets a
/// leading `'`, which spreadsheets show as text (OWASP's CSV-injection advice). Numbers are
/// written by us and never pass through here: a negative coordinate stays a number.
fn text_cell(s: &str) -> String {
    if s.starts_with(['=', '+', '-', '@', '\t', '\r']) {
        format!("'{s}")
    } else {
        s.to_owned()
    }
}

/// CSV text; `lat_deg`/`lon_deg`/`alt_m` are empty when the mission has no origin. Robots in
/// `seen_by` are separated by `;`. Free-text cells (class, robots, crew note) are guarded
/// against formula injection.
pub fn csv(m: &MapView) -> Result<String, ExportError> {
    let mut w = ::csv::Writer::from_writer(Vec::new());
    w.write_record(CSV_HEADER)?;
    for v in &m.victims.victims {
        check_finite(|| format!("victim {} position", v.id), &v.position_enu)?;
        let (major, _, _) = ellipse(v.covariance_xy)?;
        let geo = m.victim_geodetic(v);
        let g = |f: fn(&sarmap_geometry::Geodetic) -> f64, digits: usize| {
            geo.as_ref()
                .map(|g| format!("{:.*}", digits, f(g)))
                .unwrap_or_default()
        };
        let priority = v
            .priority
            .map(|p| format!("{p:?}").to_lowercase())
            .unwrap_or_default();
        let posture = v
            .posture
            .as_ref()
            .map(|p| format!("{:?}", p.class).to_lowercase())
            .unwrap_or_default();
        w.write_record([
            v.id.to_string(),
            status_label(v.status).to_owned(),
            priority,
            text_cell(&v.class),
            posture,
            format!("{:.3}", v.position_enu[0]),
            format!("{:.3}", v.position_enu[1]),
            format!("{:.3}", v.position_enu[2]),
            g(|g| g.lat_deg, 8),
            g(|g| g.lon_deg, 8),
            g(|g| g.alt_m, 3),
            format!("{major:.3}"),
            rfc3339(v.first_seen_ns),
            rfc3339(v.last_seen_ns),
            text_cell(&v.seen_by.join(";")),
            v.observations.to_string(),
            format!("{:.3}", v.score),
            text_cell(v.note.as_deref().unwrap_or_default()),
        ])?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| ExportError::Csv(e.into_error().into()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

#[cfg(test)]
mod tests {
    use super::text_cell;

    #[test]
    fn formula_like_text_is_neutralised_and_other_text_kept() {
        for bad in [
            "=HYPERLINK(\"http://x\")",
            "+1",
            "-2+3",
            "@SUM(A1)",
            "\tx",
            "\rx",
        ] {
            assert_eq!(text_cell(bad), format!("'{bad}"));
        }
        for ok in ["person", "ugv;uav1", "needs a stretcher", "", "2 people"] {
            assert_eq!(text_cell(ok), ok);
        }
    }
}

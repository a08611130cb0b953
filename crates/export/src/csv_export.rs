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

/// CSV text; `lat_deg`/`lon_deg`/`alt_m` are empty when the mission has no origin. Robots in
/// `seen_by` are separated by `;`.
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
            v.class.clone(),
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
            v.seen_by.join(";"),
            v.observations.to_string(),
            format!("{:.3}", v.score),
            v.note.clone().unwrap_or_default(),
        ])?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| ExportError::Csv(e.into_error().into()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

//! Pure conversions from sarmap messages to what Rerun draws (no I/O, no Rerun types), so each
//! rule is unit-tested on its own.

use sarmap_protocol::{CameraInfo, Keypoint, TerrainSnapshot, VictimStatus};
use thiserror::Error;

/// Why a value could not be drawn.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConvertError {
    /// A number that must be finite was not.
    #[error("{what} is not finite: {value}")]
    NotFinite {
        /// Which value.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A covariance that is not symmetric positive semi-definite.
    #[error("covariance {cov:?} is not positive semi-definite ({reason})")]
    BadCovariance {
        /// Row-major 2×2.
        cov: [f64; 4],
        /// What is wrong.
        reason: &'static str,
    },
    /// A terrain grid whose arrays do not match its size.
    #[error("terrain grid {cols}x{rows} has {elevations} elevations and {sigmas} sigmas")]
    TerrainSize {
        /// Columns.
        cols: u32,
        /// Rows.
        rows: u32,
        /// Elevation array length.
        elevations: usize,
        /// Sigma array length.
        sigmas: usize,
    },
    /// A terrain cell size that is not a positive finite length.
    #[error("terrain cell size {0} m is not positive")]
    TerrainCell(f64),
}

fn finite(what: &'static str, value: f64) -> Result<f64, ConvertError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ConvertError::NotFinite { what, value })
    }
}

/// Semi-axes `(major, minor)` in metres and the major axis angle (radians, counter-clockwise
/// from east) of the `sigma`-standard-deviation ellipse of a row-major 2×2 covariance (m²).
pub fn ellipse_axes(cov: [f64; 4], sigma: f64) -> Result<(f64, f64, f64), ConvertError> {
    for v in cov {
        finite("covariance entry", v)?;
    }
    finite("ellipse sigma", sigma)?;
    let [a, b, c, d] = cov;
    let scale = a.abs().max(d.abs()).max(f64::MIN_POSITIVE);
    // The server computes the covariance in f64 from a symmetric filter; anything beyond
    // rounding means the data is corrupt, and drawing it would lie.
    if (b - c).abs() > 1e-9 * scale {
        return Err(ConvertError::BadCovariance {
            cov,
            reason: "not symmetric",
        });
    }
    let b = 0.5 * (b + c);
    let mean = 0.5 * (a + d);
    let half_diff = 0.5 * (a - d);
    let root = half_diff.hypot(b);
    let (l1, l2) = (mean + root, mean - root);
    if l2 < -1e-9 * scale {
        return Err(ConvertError::BadCovariance {
            cov,
            reason: "negative variance",
        });
    }
    let angle = 0.5 * (2.0 * b).atan2(a - d);
    Ok((
        sigma * l1.max(0.0).sqrt(),
        sigma * l2.max(0.0).sqrt(),
        angle,
    ))
}

/// Closed polyline (first point repeated last) of the `sigma` ellipse around `center`, at the
/// centre's height, with `segments` segments.
pub fn ellipse_points(
    center: [f64; 3],
    cov: [f64; 4],
    sigma: f64,
    segments: usize,
) -> Result<Vec<[f64; 3]>, ConvertError> {
    for v in center {
        finite("ellipse centre", v)?;
    }
    let (major, minor, angle) = ellipse_axes(cov, sigma)?;
    let (s, c) = angle.sin_cos();
    let n = segments.max(3);
    Ok((0..=n)
        .map(|i| {
            let t = std::f64::consts::TAU * (i % n) as f64 / n as f64;
            let (u, v) = (major * t.cos(), minor * t.sin());
            [
                center[0] + c * u - s * v,
                center[1] + s * u + c * v,
                center[2],
            ]
        })
        .collect())
}

/// Colour of a victim status, RGBA; the same colours as the browser UI (web/app.js).
pub fn status_color(status: VictimStatus) -> [u8; 4] {
    let [r, g, b] = status.rgb();
    [r, g, b, 0xff]
}

/// Wire name of a status (`detected`, `false_alarm`, …).
pub fn status_name(status: VictimStatus) -> &'static str {
    match status {
        VictimStatus::Detected => "detected",
        VictimStatus::Confirmed => "confirmed",
        VictimStatus::Rescued => "rescued",
        VictimStatus::FalseAlarm => "false_alarm",
    }
}

/// Column-major 3×3 `image_from_camera` matrix of a camera (Rerun's `Pinhole` layout), with skew.
pub fn pinhole_matrix(cam: &CameraInfo) -> Result<[[f32; 3]; 3], ConvertError> {
    let k = &cam.intrinsics;
    for (what, v) in [
        ("fx", k.fx),
        ("fy", k.fy),
        ("cx", k.cx),
        ("cy", k.cy),
        ("skew", k.skew),
    ] {
        finite(what, v)?;
    }
    Ok([
        [k.fx as f32, 0.0, 0.0],
        [k.skew as f32, k.fy as f32, 0.0],
        [k.cx as f32, k.cy as f32, 1.0],
    ])
}

/// COCO-17 skeleton edges (keypoint indices in wire order), as drawn by Ultralytics.
pub const COCO_SKELETON: [(usize, usize); 19] = [
    (15, 13),
    (13, 11),
    (16, 14),
    (14, 12),
    (11, 12),
    (5, 11),
    (6, 12),
    (5, 6),
    (5, 7),
    (6, 8),
    (7, 9),
    (8, 10),
    (1, 2),
    (0, 1),
    (0, 2),
    (1, 3),
    (2, 4),
    (3, 5),
    (4, 6),
];

/// Skeleton segments between located keypoints (a missing end drops the edge).
pub fn skeleton_segments(kps: &[Option<Keypoint>]) -> Vec<[[f32; 2]; 2]> {
    COCO_SKELETON
        .iter()
        .filter_map(|&(a, b)| match (kps.get(a)?, kps.get(b)?) {
            (Some(p), Some(q)) => {
                Some([[p.x() as f32, p.y() as f32], [q.x() as f32, q.y() as f32]])
            }
            _ => None,
        })
        .collect()
}

/// Blue (low) → green → yellow → red (high) ramp for `t` in [0, 1].
pub fn ramp(t: f64) -> [u8; 4] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let stops: [[f64; 3]; 4] = [
        [40.0, 80.0, 220.0],
        [40.0, 180.0, 80.0],
        [240.0, 220.0, 40.0],
        [220.0, 40.0, 40.0],
    ];
    let x = t * 3.0;
    let i = (x.floor() as usize).min(2);
    let f = x - i as f64;
    let mix = |k: usize| (stops[i][k] + (stops[i + 1][k] - stops[i][k]) * f).round() as u8;
    [mix(0), mix(1), mix(2), 255]
}

/// Terrain cells with data, drawable: centres at their elevation, one colour each, and the flat
/// quads of a surface mesh.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TerrainDrawing {
    /// Cell centres `(x, y, elevation)`, ENU metres.
    pub centres: Vec<[f32; 3]>,
    /// Colour per centre (elevation ramp between the grid's lowest and highest cell).
    pub colors: Vec<[u8; 4]>,
    /// Elevation one-sigma per centre, metres.
    pub sigmas: Vec<Option<f64>>,
    /// Mesh vertices: 4 per cell (SW, SE, NE, NW corners at the cell's elevation).
    pub vertices: Vec<[f32; 3]>,
    /// Vertex colours (the cell's colour).
    pub vertex_colors: Vec<[u8; 4]>,
    /// Two counter-clockwise triangles per cell (seen from above).
    pub triangles: Vec<[u32; 3]>,
}

/// Converts a terrain grid (row-major, row 0 at the south edge, column 0 at the west edge).
pub fn terrain_drawing(t: &TerrainSnapshot) -> Result<TerrainDrawing, ConvertError> {
    let n = t.cols as usize * t.rows as usize;
    if t.elevation_m.len() != n || t.sigma_m.len() != n {
        return Err(ConvertError::TerrainSize {
            cols: t.cols,
            rows: t.rows,
            elevations: t.elevation_m.len(),
            sigmas: t.sigma_m.len(),
        });
    }
    if !(t.cell_m.is_finite() && t.cell_m > 0.0) {
        return Err(ConvertError::TerrainCell(t.cell_m));
    }
    finite("terrain origin x", t.origin_enu[0])?;
    finite("terrain origin y", t.origin_enu[1])?;
    let mut cells = Vec::new();
    for (i, e) in t.elevation_m.iter().enumerate() {
        if let Some(z) = e {
            let z = finite("terrain elevation", *z)?;
            cells.push((i % t.cols as usize, i / t.cols as usize, z, t.sigma_m[i]));
        }
    }
    let lo = cells.iter().map(|c| c.2).fold(f64::INFINITY, f64::min);
    let hi = cells.iter().map(|c| c.2).fold(f64::NEG_INFINITY, f64::max);
    let span = hi - lo;
    let mut d = TerrainDrawing::default();
    for (col, row, z, sigma) in cells {
        let x0 = t.origin_enu[0] + col as f64 * t.cell_m;
        let y0 = t.origin_enu[1] + row as f64 * t.cell_m;
        let color = ramp(if span > 0.0 { (z - lo) / span } else { 0.5 });
        d.centres.push([
            (x0 + 0.5 * t.cell_m) as f32,
            (y0 + 0.5 * t.cell_m) as f32,
            z as f32,
        ]);
        d.colors.push(color);
        d.sigmas.push(sigma);
        let base = d.vertices.len() as u32;
        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)] {
            d.vertices.push([
                (x0 + dx * t.cell_m) as f32,
                (y0 + dy * t.cell_m) as f32,
                z as f32,
            ]);
            d.vertex_colors.push(color);
        }
        d.triangles.push([base, base + 1, base + 2]);
        d.triangles.push([base, base + 2, base + 3]);
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn dist2(p: [f64; 3], c: [f64; 3]) -> (f64, f64) {
        (p[0] - c[0], p[1] - c[1])
    }

    #[test]
    fn axis_aligned_covariance_gives_sigma_scaled_axes() {
        // var x = 4 (sd 2), var y = 1 (sd 1): 2-sigma axes 4 and 2 along east.
        let (a, b, ang) = ellipse_axes([4.0, 0.0, 0.0, 1.0], 2.0).unwrap();
        assert_relative_eq!(a, 4.0, epsilon = 1e-12);
        assert_relative_eq!(b, 2.0, epsilon = 1e-12);
        assert_relative_eq!(ang, 0.0, epsilon = 1e-12);
        let (_, _, ang) = ellipse_axes([1.0, 0.0, 0.0, 4.0], 1.0).unwrap();
        assert_relative_eq!(ang.abs(), std::f64::consts::FRAC_PI_2, epsilon = 1e-12);
    }

    #[test]
    fn correlated_covariance_tilts_the_major_axis() {
        // Equal variances, positive correlation: major axis along the north-east diagonal.
        let (a, b, ang) = ellipse_axes([2.0, 1.0, 1.0, 2.0], 1.0).unwrap();
        assert_relative_eq!(a, 3f64.sqrt(), epsilon = 1e-12);
        assert_relative_eq!(b, 1.0, epsilon = 1e-12);
        assert_relative_eq!(ang, std::f64::consts::FRAC_PI_4, epsilon = 1e-12);
    }

    #[test]
    fn ellipse_is_closed_and_on_the_mahalanobis_contour() {
        let c = [10.0, -3.0, 1.5];
        let cov = [0.5, 0.2, 0.2, 0.3];
        let pts = ellipse_points(c, cov, 2.0, 24).unwrap();
        assert_eq!(pts.len(), 25);
        assert_eq!(pts[0], pts[24]);
        // Every point is at Mahalanobis distance sigma from the centre, at the centre's height.
        let det = cov[0] * cov[3] - cov[1] * cov[2];
        for p in &pts {
            let (dx, dy) = dist2(*p, c);
            let m = (cov[3] * dx * dx - 2.0 * cov[1] * dx * dy + cov[0] * dy * dy) / det;
            assert_relative_eq!(m.sqrt(), 2.0, epsilon = 1e-9);
            assert_eq!(p[2], 1.5);
        }
    }

    #[test]
    fn bad_covariances_are_errors_not_panics() {
        assert!(matches!(
            ellipse_axes([1.0, 2.0, 2.0, 1.0], 1.0),
            Err(ConvertError::BadCovariance {
                reason: "negative variance",
                ..
            })
        ));
        assert!(matches!(
            ellipse_axes([1.0, 0.5, -0.5, 1.0], 1.0),
            Err(ConvertError::BadCovariance {
                reason: "not symmetric",
                ..
            })
        ));
        assert!(matches!(
            ellipse_axes([f64::NAN, 0.0, 0.0, 1.0], 1.0),
            Err(ConvertError::NotFinite { .. })
        ));
        assert!(ellipse_points([f64::INFINITY, 0.0, 0.0], [1.0, 0.0, 0.0, 1.0], 1.0, 8).is_err());
        // A degenerate (zero) covariance is a point, which is drawable.
        let pts = ellipse_points([1.0, 2.0, 0.0], [0.0; 4], 2.0, 8).unwrap();
        assert!(pts.iter().all(|p| p[0] == 1.0 && p[1] == 2.0));
    }

    proptest! {
        #[test]
        fn axes_recover_any_rotated_covariance(
            sx in 0.01f64..50.0, ratio in 0.01f64..1.0, theta in -1.5f64..1.5, sigma in 0.5f64..3.0
        ) {
            let sy = sx * ratio;
            let (s, c) = theta.sin_cos();
            // R diag(sx², sy²) Rᵀ
            let a = c * c * sx * sx + s * s * sy * sy;
            let d = s * s * sx * sx + c * c * sy * sy;
            let b = c * s * (sx * sx - sy * sy);
            let (maj, min, ang) = ellipse_axes([a, b, b, d], sigma).unwrap();
            prop_assert!((maj - sigma * sx).abs() <= 1e-6 * sigma * sx);
            prop_assert!((min - sigma * sy).abs() <= 1e-6 * sigma * sx);
            if ratio < 0.99 {
                // Axis direction is defined modulo pi.
                let diff = (ang - theta).rem_euclid(std::f64::consts::PI);
                prop_assert!(diff < 1e-5 || (std::f64::consts::PI - diff) < 1e-5);
            }
        }
    }

    #[test]
    fn status_colours_are_distinct_and_match_the_ui() {
        use VictimStatus::*;
        let all = [Detected, Confirmed, Rescued, FalseAlarm];
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert_ne!(status_color(*a), status_color(*b));
            }
        }
        // web/app.js STATUS_COLOR.rescued = '#2b8a3e'
        assert_eq!(status_color(Rescued), [0x2b, 0x8a, 0x3e, 0xff]);
        assert_eq!(status_name(FalseAlarm), "false_alarm");
    }

    #[test]
    fn skeleton_drops_edges_with_a_missing_end() {
        let mut kps: Vec<Option<Keypoint>> = (0..17)
            .map(|i| Some(Keypoint(i as f64, 2.0 * i as f64, 0.9)))
            .collect();
        assert_eq!(skeleton_segments(&kps).len(), COCO_SKELETON.len());
        kps[5] = None; // left shoulder: 4 edges touch it
        let segs = skeleton_segments(&kps);
        assert_eq!(segs.len(), COCO_SKELETON.len() - 4);
        assert!(segs.contains(&[[6.0, 12.0], [8.0, 16.0]]));
        assert!(
            skeleton_segments(&kps[..3]).len() < 4,
            "short arrays are not indexed out of range"
        );
    }

    #[test]
    fn pinhole_matrix_is_column_major() {
        let cam = CameraInfo {
            v: 1,
            robot: "r".into(),
            camera: "c".into(),
            stamp_ns: 0,
            width: 640,
            height: 480,
            intrinsics: sarmap_protocol::Intrinsics {
                fx: 500.0,
                fy: 510.0,
                cx: 320.0,
                cy: 240.0,
                skew: 1.5,
            },
            distortion: Default::default(),
            camera_to_body: Default::default(),
            ground_homography: None,
            ground_z_m: 0.0,
        };
        let m = pinhole_matrix(&cam).unwrap();
        assert_eq!(m[0], [500.0, 0.0, 0.0]);
        assert_eq!(m[1], [1.5, 510.0, 0.0]);
        assert_eq!(m[2], [320.0, 240.0, 1.0]);
    }

    fn grid(cols: u32, rows: u32, elev: Vec<Option<f64>>) -> TerrainSnapshot {
        let n = elev.len();
        TerrainSnapshot {
            v: 1,
            mission: "m".into(),
            stamp_ns: 0,
            origin_enu: [-1.0, 2.0],
            cell_m: 0.5,
            cols,
            rows,
            elevation_m: elev,
            sigma_m: vec![Some(0.1); n],
        }
    }

    #[test]
    fn terrain_cells_are_placed_row_major_from_the_south_west() {
        // 3 cols x 2 rows; only cells (col 2, row 0) and (col 0, row 1) have data.
        let t = grid(3, 2, vec![None, None, Some(1.0), Some(3.0), None, None]);
        let d = terrain_drawing(&t).unwrap();
        assert_eq!(d.centres, vec![[0.25, 2.25, 1.0], [-0.75, 2.75, 3.0]]);
        assert_eq!(d.colors[0], ramp(0.0));
        assert_eq!(d.colors[1], ramp(1.0));
        assert_eq!(d.vertices.len(), 8);
        assert_eq!(
            d.triangles,
            vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
        );
        assert_eq!(d.vertices[4], [-1.0, 2.5, 3.0]);
    }

    #[test]
    fn bad_terrain_is_an_error() {
        assert!(matches!(
            terrain_drawing(&grid(2, 2, vec![Some(1.0); 3])),
            Err(ConvertError::TerrainSize { .. })
        ));
        let mut t = grid(1, 1, vec![Some(1.0)]);
        t.cell_m = 0.0;
        assert!(matches!(
            terrain_drawing(&t),
            Err(ConvertError::TerrainCell(_))
        ));
        let t = grid(1, 1, vec![Some(f64::NAN)]);
        assert!(matches!(
            terrain_drawing(&t),
            Err(ConvertError::NotFinite { .. })
        ));
    }

    #[test]
    fn ramp_goes_blue_to_red_and_survives_nan() {
        assert!(ramp(0.0)[2] > ramp(0.0)[0]);
        assert!(ramp(1.0)[0] > ramp(1.0)[2]);
        assert_eq!(ramp(f64::NAN), ramp(0.0));
        assert_eq!(ramp(7.0), ramp(1.0));
    }
}

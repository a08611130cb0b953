//! Vehicle height from axis-aligned boxes, whose yaw is unknown (plain YOLO detect output,
//! COCO/VOC annotations).
//!
//! An axis-aligned box bounds the imaged body of a car turned by an unknown yaw: a car at 45°
//! gives a near-square box, so the oriented-box width cannot be read off it. Model: the car is a
//! body of known length, width and height (a belt outline at `plane_height_m`, a sill near the
//! road, a narrower roof) placed on the box centre's ray; for every candidate yaw (6° steps) and
//! five sigma points of the class's length and width spread, the depth that reproduces the
//! box's size is solved (3 fixed-point steps, the box centre re-aimed each step) and the box's
//! aspect ratio scores the hypothesis. The height is the score-weighted mean over hypotheses and
//! its spread (yaw ambiguity, length and width spread) goes into the box's sigma; a box that no
//! hypothesis explains is not car-shaped (`aspect`). The same body model renders the boxes of
//! the evaluation ([`axis_box_of_vehicle`]).

use nalgebra::{Point2, Point3, Unit, Vector3};
use sarmap_geometry::PinholeCamera;
use serde::{Deserialize, Serialize};

use crate::altitude::{
    AltitudeConfig, BoxMeasure, BoxStatus, CameraAttitude, GroundVehicle, VehicleClass, near_border,
};

/// An axis-aligned box (pixels of the raw image), as a plain detector or an annotation gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisBox {
    /// Class label (looked up in [`AltitudeConfig::classes`]).
    pub class: String,
    /// Detector confidence in [0, 1] (1 for a hand annotation).
    pub score: f64,
    /// Left edge (px).
    pub x_min: f64,
    /// Top edge (px).
    pub y_min: f64,
    /// Right edge (px).
    pub x_max: f64,
    /// Bottom edge (px).
    pub y_max: f64,
}

impl AxisBox {
    /// The axis-aligned box of a protocol detection.
    pub fn from_detection(d: &sarmap_protocol::Detection) -> Self {
        AxisBox {
            class: d.class.clone(),
            score: d.score,
            x_min: d.bbox.x_min,
            y_min: d.bbox.y_min,
            x_max: d.bbox.x_max,
            y_max: d.bbox.y_max,
        }
    }
}

/// Yaw hypotheses over half a turn (the body is symmetric under 180°).
const YAW_STEPS: usize = 30;
/// A box whose best hypothesis misses its aspect ratio by more than this many sigmas is not a
/// vehicle of the class.
const ASPECT_GATE: f64 = 3.5;

/// The body model: (fraction of the length, fraction of the width, height above the road) of
/// each corner. Belt outline at the class's plane height, a slightly smaller sill near the road,
/// a roof of half the length and 84 % of the width.
fn body_template(plane_h: f64, body_h: f64) -> [(f64, f64, f64); 12] {
    let sill = plane_h.min(0.3);
    let mut t = [(0.0, 0.0, 0.0); 12];
    let mut k = 0;
    for (fl, fw, z) in [
        (0.5, 0.5, plane_h),
        (0.49, 0.47, sill),
        (0.26, 0.42, body_h),
    ] {
        for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            t[k] = (a * fl, b * fw, z);
            k += 1;
        }
    }
    t
}

/// Axis-aligned bounds of projected points: (x_min, y_min, x_max, y_max).
fn bounds(points: impl Iterator<Item = Point2<f64>>) -> (f64, f64, f64, f64) {
    points.fold(
        (f64::MAX, f64::MAX, f64::MIN, f64::MIN),
        |(x0, y0, x1, y1), p| (x0.min(p.x), y0.min(p.y), x1.max(p.x), y1.max(p.y)),
    )
}

/// Image corners of a vehicle's body (belt, sill and roof outlines) seen from `cam_height_m`,
/// or `None` when a corner is behind the camera.
pub fn project_vehicle_body(
    cam: &PinholeCamera,
    att: &CameraAttitude,
    cam_height_m: f64,
    v: &GroundVehicle,
    body_height_m: f64,
) -> Option<[Point2<f64>; 12]> {
    let to_cam = att.camera_to_level().inverse();
    let (s, c) = v.yaw_rad.sin_cos();
    let mut out = [Point2::origin(); 12];
    for (o, (fl, fw, z)) in out
        .iter_mut()
        .zip(body_template(v.plane_height_m, body_height_m))
    {
        let (dl, dw) = (fl * v.length_m, fw * v.width_m);
        let p_level = Vector3::new(
            v.forward_m + dl * c - dw * s,
            v.left_m + dl * s + dw * c,
            z - cam_height_m,
        );
        *o = cam.project(&Point3::from(to_cam * p_level))?;
    }
    Some(out)
}

/// The axis-aligned box a detector would draw around a vehicle's body, clipped to the image
/// (so a car cut by the border gives a box touching it); `None` when it is not in view.
pub fn axis_box_of_vehicle(
    cam: &PinholeCamera,
    att: &CameraAttitude,
    cam_height_m: f64,
    v: &GroundVehicle,
    body_height_m: f64,
    class: &str,
    score: f64,
) -> Option<AxisBox> {
    let pts = project_vehicle_body(cam, att, cam_height_m, v, body_height_m)?;
    let (x0, y0, x1, y1) = bounds(pts.into_iter());
    let (w, h) = (f64::from(cam.width), f64::from(cam.height));
    let (x0, y0, x1, y1) = (x0.max(0.0), y0.max(0.0), x1.min(w), y1.min(h));
    (x1 > x0 + 1.0 && y1 > y0 + 1.0).then(|| AxisBox {
        class: class.into(),
        score,
        x_min: x0,
        y_min: y0,
        x_max: x1,
        y_max: y1,
    })
}

/// One axis-aligned box's height above ground and sigma, or why it is unusable.
pub(crate) fn axis_box_height(
    b: &AxisBox,
    cam: &PinholeCamera,
    down: &Unit<Vector3<f64>>,
    cfg: &AltitudeConfig,
) -> Result<BoxMeasure, BoxStatus> {
    let Some(class) = cfg.classes.iter().find(|c| c.name == b.class) else {
        return Err(BoxStatus::UnknownClass);
    };
    if !(b.score >= cfg.min_score && b.score <= 1.0) {
        return Err(BoxStatus::LowScore);
    }
    let finite = [b.x_min, b.y_min, b.x_max, b.y_max]
        .iter()
        .all(|v| v.is_finite());
    let (bw, bh) = (b.x_max - b.x_min, b.y_max - b.y_min);
    if !finite || bw <= 0.0 || bh <= 0.0 {
        return Err(BoxStatus::Invalid);
    }
    if bw.min(bh) < cfg.min_short_side_px {
        return Err(BoxStatus::TooSmall);
    }
    if near_border(cam, b.x_min, b.y_min, cfg.border_margin_px)
        || near_border(cam, b.x_max, b.y_max, cfg.border_margin_px)
    {
        return Err(BoxStatus::Truncated);
    }
    let obs_c = Point2::new(0.5 * (b.x_min + b.x_max), 0.5 * (b.y_min + b.y_max));
    let g_obs = (bw * bh).sqrt();
    let edge =
        |side: f64| (cfg.axis_edge_sigma_px.powi(2) + (cfg.box_sigma_rel * side).powi(2)).sqrt();
    let (sl_w, sl_h) = (
        std::f64::consts::SQRT_2 * edge(bw) / bw,
        std::f64::consts::SQRT_2 * edge(bh) / bh,
    );
    let sigma_aspect = (sl_w * sl_w + sl_h * sl_h + 2.0 * cfg.shape_sigma_rel.powi(2)).sqrt();
    let sigma_ln_size = 0.5 * (sl_w * sl_w + sl_h * sl_h).sqrt();
    let obs_aspect = (bw / bh).ln();

    // A ray through a pixel, scaled to one metre below the camera along gravity.
    let ray_at = |px: &Point2<f64>| -> Option<Vector3<f64>> {
        let n = cam.undistort_normalized(px).ok()?;
        let ray = Vector3::new(n.x, n.y, 1.0);
        let along = ray.dot(down);
        (along > 0.05 * ray.norm()).then(|| ray / along)
    };
    if ray_at(&obs_c).is_none() {
        return Err(BoxStatus::AboveHorizon);
    }
    // A horizontal basis; the yaw origin is arbitrary because every yaw is tried.
    let d = down.into_inner();
    let seed = if d.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = (seed - d * seed.dot(&d)).normalize();
    let e2 = d.cross(&e1);
    let template = body_template(class.plane_height_m, class.body_height_m);
    let focal = cam.focal_px();

    let mut nodes: Vec<(f64, f64, f64)> = Vec::with_capacity(YAW_STEPS * 5);
    let mut best_z = f64::INFINITY;
    for (len, wid, wq) in size_sigma_points(class) {
        for k in 0..YAW_STEPS {
            let psi = std::f64::consts::PI * k as f64 / YAW_STEPS as f64;
            let (s, c) = psi.sin_cos();
            let e_l = e1 * c + e2 * s;
            let e_w = d.cross(&e_l);
            let offsets: Vec<Vector3<f64>> = template
                .iter()
                .map(|&(fl, fw, z)| {
                    e_l * (fl * len) + e_w * (fw * wid) + d * (class.plane_height_m - z)
                })
                .collect();
            let mut hp = focal * (len * wid).sqrt() / g_obs;
            let mut aim = obs_c;
            let mut fit: Option<f64> = None;
            for _ in 0..3 {
                let Some(r) = ray_at(&aim) else { break };
                let centre = r * hp;
                let mut pts = [Point2::origin(); 12];
                let mut ok = true;
                for (p, o) in pts.iter_mut().zip(&offsets) {
                    match cam.project(&Point3::from(centre + o)) {
                        Some(q) => *p = q,
                        None => {
                            ok = false;
                            break;
                        }
                    }
                }
                if !ok {
                    fit = None;
                    break;
                }
                let (x0, y0, x1, y1) = bounds(pts.into_iter());
                let (pw, ph) = (x1 - x0, y1 - y0);
                if !(pw > 0.0 && ph > 0.0) {
                    fit = None;
                    break;
                }
                // Size falls as 1/depth: one ratio step is nearly exact, three are plenty.
                hp *= (pw * ph).sqrt() / g_obs;
                aim -= Point2::new(0.5 * (x0 + x1), 0.5 * (y0 + y1)) - obs_c;
                fit = Some((pw / ph).ln() - obs_aspect);
            }
            let Some(resid) = fit.filter(|r| r.is_finite() && hp.is_finite() && hp > 0.0) else {
                continue;
            };
            let z = resid / sigma_aspect;
            best_z = best_z.min(z.abs());
            nodes.push((hp, wq, -0.5 * z * z));
        }
    }
    if nodes.is_empty() {
        return Err(BoxStatus::AboveHorizon);
    }
    if best_z > ASPECT_GATE {
        return Err(BoxStatus::Aspect);
    }
    let max_ll = nodes.iter().map(|n| n.2).fold(f64::MIN, f64::max);
    let (mut sw, mut sh, mut shh) = (0.0, 0.0, 0.0);
    for &(hp, wq, ll) in &nodes {
        let w = wq * (ll - max_ll).exp();
        sw += w;
        sh += w * hp;
        shh += w * hp * hp;
    }
    let mean = sh / sw;
    let var = (shh / sw - mean * mean).max(0.0);
    // Marginal likelihood of the shape, averaged over the yaw prior (uniform).
    let log_lik = max_ll + (sw / YAW_STEPS as f64).ln();
    Ok(BoxMeasure {
        h_plane: mean,
        short_px: g_obs,
        plane_height: class.plane_height_m,
        plane_height_sigma: class.plane_height_sigma_m,
        rel_w: (var / (mean * mean) + cfg.shape_sigma_rel.powi(2)).sqrt(),
        width_sigma_px: g_obs * sigma_ln_size,
        log_lik,
    })
}

/// Five sigma points of the class's (length, width) spread with their weights: the nominal
/// car at 1/3 and ±√3 σ along each axis at 1/6 (the unscented transform for two variables).
fn size_sigma_points(c: &VehicleClass) -> [(f64, f64, f64); 5] {
    let k = 3f64.sqrt();
    let (l, w) = (c.length_m, c.width_m);
    let (sl, sw) = (c.length_sigma_m * k, c.width_sigma_m * k);
    [
        (l, w, 1.0 / 3.0),
        (l + sl, w, 1.0 / 6.0),
        ((l - sl).max(w), w, 1.0 / 6.0),
        (l, w + sw, 1.0 / 6.0),
        (l, (w - sw).max(0.1), 1.0 / 6.0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::altitude::{estimate_altitude, estimate_altitude_detailed};

    fn cam() -> PinholeCamera {
        PinholeCamera::ideal(1920, 1080, 1500.0, 1500.0, 960.0, 540.0).unwrap()
    }

    fn car(forward: f64, left: f64, yaw_deg: f64) -> GroundVehicle {
        GroundVehicle {
            forward_m: forward,
            left_m: left,
            length_m: 4.5,
            width_m: 1.85,
            plane_height_m: 0.8,
            yaw_rad: yaw_deg.to_radians(),
        }
    }

    #[test]
    fn rotated_cars_give_near_square_boxes_and_the_right_height() {
        let cam = cam();
        let att = CameraAttitude::NADIR;
        let cfg = AltitudeConfig::default();
        for (h, yaw) in [(12.0, 0.0), (20.0, 45.0), (30.0, 30.0), (30.0, 80.0)] {
            let b =
                axis_box_of_vehicle(&cam, &att, h, &car(1.0, -2.0, yaw), 1.5, "car", 0.9).unwrap();
            let e = estimate_altitude(std::slice::from_ref(&b), &cam, &att, &cfg).unwrap();
            let err = (e.height_m - h) / h;
            assert!(
                err.abs() < 0.06,
                "H {h} yaw {yaw}: {} ({err:+.3})",
                e.height_m
            );
            // The yaw ambiguity is carried: one rotated car is never claimed to 1 %.
            assert!(e.sigma_m > 0.02 * h, "sigma {} at H {h}", e.sigma_m);
            assert!((e.height_m - h).abs() < 2.0 * e.sigma_m);
            if yaw == 45.0 {
                let aspect = (b.x_max - b.x_min) / (b.y_max - b.y_min);
                assert!((0.8..1.25).contains(&aspect), "{aspect}");
            }
        }
    }

    #[test]
    fn tilted_camera_with_known_attitude() {
        let cam = cam();
        let att = CameraAttitude {
            pitch_from_nadir_rad: 35f64.to_radians(),
            roll_rad: 0.0,
        };
        let cfg = AltitudeConfig::default();
        let h = 25.0;
        let boxes: Vec<AxisBox> = [
            (22.0, -6.0, 10.0),
            (28.0, 4.0, 70.0),
            (14.0, 2.0, 135.0),
            (18.0, -8.0, 20.0),
        ]
        .iter()
        .map(|&(f, l, y)| axis_box_of_vehicle(&cam, &att, h, &car(f, l, y), 1.5, "car", 0.9))
        .collect::<Option<_>>()
        .unwrap();
        let e = estimate_altitude(&boxes, &cam, &att, &cfg).unwrap();
        assert!((e.height_m - h).abs() < 0.05 * h, "{e:?}");
        // The same boxes read as a nadir view are far off: the tilt matters.
        let nadir = estimate_altitude(&boxes, &cam, &CameraAttitude::NADIR, &cfg);
        if let Ok(n) = nadir {
            assert!((n.height_m - h).abs() > 0.15 * h, "{n:?}");
        }
    }

    #[test]
    fn truncated_and_not_car_shaped_boxes_are_skipped() {
        let cam = cam();
        let att = CameraAttitude::NADIR;
        let cfg = AltitudeConfig::default();
        let good =
            axis_box_of_vehicle(&cam, &att, 20.0, &car(0.0, 0.0, 20.0), 1.5, "car", 0.9).unwrap();
        // A car half out of the image: the clipped box touches the border.
        let cut =
            axis_box_of_vehicle(&cam, &att, 20.0, &car(-6.8, 0.0, 0.0), 1.5, "car", 0.9).unwrap();
        assert!(cut.y_max >= 1080.0 - 1e-9 || cut.y_min <= 1e-9, "{cut:?}");
        // A box five times longer than wide: no yaw of a car draws it.
        let mut thin = good.clone();
        let (cx, bh) = (0.5 * (thin.x_min + thin.x_max), thin.y_max - thin.y_min);
        thin.x_min = cx - 2.5 * bh;
        thin.x_max = cx + 2.5 * bh;
        let (e, out) = estimate_altitude_detailed(&[good, cut, thin], &cam, &att, &cfg).unwrap();
        assert_eq!(out[1].status, BoxStatus::Truncated);
        assert_eq!(out[2].status, BoxStatus::Aspect);
        assert_eq!((e.used, e.filtered), (1, 2));
        assert!((e.height_m - 20.0).abs() < 1.2, "{e:?}");
    }
}

//! Simulated evaluation of the altitude estimator over 5–200 m (`sarmap eval altitude`).
//!
//! Each frame: a camera of known intrinsics at true height H with a random forward pitch and
//! roll (the estimator is told the attitude with IMU-grade error), several vehicles of real
//! (varying) sizes placed fully inside the image, their outlines projected, corners noised,
//! and a detector-like oriented box fitted; plus false car-labelled boxes of random size. The
//! research's method (`H = f·1.85/w_pix` per box, averaged, no tilt or filtering) runs on the
//! same boxes for comparison. Seeded and deterministic.

use std::fmt;

use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use sarmap_geometry::PinholeCamera;
use serde::{Deserialize, Serialize};

use crate::altitude::{
    AltitudeConfig, AltitudeError, CameraAttitude, GroundVehicle, ObbBox, estimate_altitude,
    obb_of_quad, project_vehicle,
};

/// Simulation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AltitudeEvalOptions {
    /// True camera heights above ground (m).
    pub heights_m: Vec<f64>,
    /// Frames simulated per height.
    pub frames_per_height: usize,
    /// RNG seed.
    pub seed: u64,
    /// Image width (px).
    pub image_width: u32,
    /// Image height (px).
    pub image_height: u32,
    /// Focal length (px), square pixels, centred principal point.
    pub focal_px: f64,
    /// Vehicles attempted per frame, inclusive range (fewer fit at low height).
    pub vehicles_per_frame: (usize, usize),
    /// Detector noise on each box corner (px, 1 sigma per axis).
    pub corner_sigma_px: f64,
    /// Forward pitch from nadir drawn uniformly in [0, this] (degrees).
    pub max_pitch_deg: f64,
    /// Roll spread (degrees, 1 sigma).
    pub roll_sigma_deg: f64,
    /// Error of the attitude given to the estimator (degrees, 1 sigma per angle).
    pub attitude_error_deg: f64,
    /// Mean width of passenger cars (m).
    pub car_width_mean_m: f64,
    /// Spread of passenger car widths (m).
    pub car_width_sigma_m: f64,
    /// Share of vehicles that are vans/SUVs (2.0 ± 0.06 m wide).
    pub van_fraction: f64,
    /// Share of vans the detector labels "car".
    pub van_as_car_fraction: f64,
    /// False car-labelled boxes per frame: uniform in 0..=this.
    pub max_false_boxes: usize,
    /// Estimator settings under test.
    pub estimator: AltitudeConfig,
}

impl Default for AltitudeEvalOptions {
    fn default() -> Self {
        Self {
            heights_m: vec![5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 75.0, 100.0, 150.0, 200.0],
            frames_per_height: 200,
            seed: 7,
            image_width: 1920,
            image_height: 1080,
            focal_px: 1416.0,
            vehicles_per_frame: (3, 10),
            corner_sigma_px: 1.0,
            max_pitch_deg: 20.0,
            roll_sigma_deg: 2.0,
            attitude_error_deg: 0.3,
            car_width_mean_m: 1.85,
            car_width_sigma_m: 0.07,
            van_fraction: 0.15,
            van_as_car_fraction: 0.5,
            max_false_boxes: 2,
            estimator: AltitudeConfig::default(),
        }
    }
}

/// Error curve at one height.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AltitudeRow {
    /// True height (m).
    pub height_m: f64,
    /// Frames simulated.
    pub frames: usize,
    /// Frames with at least one vehicle fully in view.
    pub frames_with_vehicles: usize,
    /// Frames where the estimator produced a height.
    pub frames_with_estimate: usize,
    /// Mean true vehicles in view per frame.
    pub mean_vehicles: f64,
    /// Mean absolute error (m).
    pub mae_m: f64,
    /// 90th percentile of the absolute error (m).
    pub p90_m: f64,
    /// Mean signed error (m).
    pub bias_m: f64,
    /// MAE relative to height.
    pub rel_mae: f64,
    /// Mean reported sigma (m).
    pub mean_sigma_m: f64,
    /// Share of estimates within 2 reported sigmas of the truth.
    pub within_2_sigma: f64,
    /// The aim: max(0.5 m, 2 % of height).
    pub aim_m: f64,
    /// Share of estimates within the aim.
    pub within_aim: f64,
    /// The research's method on the same boxes: MAE (m).
    pub research_method_mae_m: f64,
    /// The research's method: p90 (m).
    pub research_method_p90_m: f64,
    /// The research's reported accuracy at this height (±1 m at 30–50 m), when it reported one.
    pub research_reported_m: Option<f64>,
}

/// The evaluation result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AltitudeReport {
    /// Settings used.
    pub options: AltitudeEvalOptions,
    /// One row per height.
    pub rows: Vec<AltitudeRow>,
    /// True when every row up to 50 m has its p90 error within the aim.
    pub aim_met_up_to_50m: bool,
    /// True when every row up to 50 m has its mean absolute error within the aim.
    pub aim_met_mae_up_to_50m: bool,
}

/// Run the simulated evaluation.
pub fn evaluate_altitude(opts: &AltitudeEvalOptions) -> Result<AltitudeReport, AltitudeError> {
    let cam = PinholeCamera::ideal(
        opts.image_width,
        opts.image_height,
        opts.focal_px,
        opts.focal_px,
        f64::from(opts.image_width) / 2.0,
        f64::from(opts.image_height) / 2.0,
    )?;
    let cfg = opts.estimator.clone();
    for (what, v) in [
        ("corner_sigma_px", opts.corner_sigma_px),
        ("roll_sigma_deg", opts.roll_sigma_deg),
        ("attitude_error_deg", opts.attitude_error_deg),
        ("car_width_sigma_m", opts.car_width_sigma_m),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(AltitudeError::InvalidConfig {
                what,
                value: v,
                expected: "finite and >= 0",
            });
        }
    }
    let rows = opts
        .heights_m
        .iter()
        .enumerate()
        .map(|(i, &h)| {
            if !(h.is_finite() && h > 1.0) {
                return Err(AltitudeError::InvalidConfig {
                    what: "heights_m",
                    value: h,
                    expected: "finite and > 1 m",
                });
            }
            let seed = opts.seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            Ok(eval_height(opts, &cam, &cfg, h, seed))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let aim_met_up_to_50m = rows
        .iter()
        .filter(|r| r.height_m <= 50.0 && r.frames_with_estimate > 0)
        .all(|r| r.p90_m <= r.aim_m);
    let aim_met_mae_up_to_50m = rows
        .iter()
        .filter(|r| r.height_m <= 50.0 && r.frames_with_estimate > 0)
        .all(|r| r.mae_m <= r.aim_m);
    Ok(AltitudeReport {
        options: opts.clone(),
        rows,
        aim_met_up_to_50m,
        aim_met_mae_up_to_50m,
    })
}

/// A parked car's heading: in its row (70 %, ± 8°) or anywhere.
pub(crate) fn parked_yaw(rng: &mut ChaCha8Rng, row_yaw: f64) -> f64 {
    if rng.random_bool(0.7) {
        row_yaw + gauss(rng, 0.0, 8f64.to_radians())
    } else {
        rng.random_range(0.0..std::f64::consts::TAU)
    }
}

pub(crate) fn gauss(rng: &mut ChaCha8Rng, mean: f64, sd: f64) -> f64 {
    let z: f64 = rng.sample(StandardNormal);
    mean + sd * z
}

fn eval_height(
    opts: &AltitudeEvalOptions,
    cam: &PinholeCamera,
    cfg: &AltitudeConfig,
    h: f64,
    seed: u64,
) -> AltitudeRow {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (w, hgt) = (f64::from(opts.image_width), f64::from(opts.image_height));
    let mut errs = Vec::new();
    let mut sigmas = Vec::new();
    let mut research_errs = Vec::new();
    let mut with_vehicles = 0;
    let mut total_vehicles = 0usize;
    let att_sd = opts.attitude_error_deg.to_radians();
    for _ in 0..opts.frames_per_height {
        let truth = CameraAttitude {
            pitch_from_nadir_rad: rng
                .random_range(0.0..=opts.max_pitch_deg.max(0.0))
                .to_radians(),
            roll_rad: gauss(&mut rng, 0.0, opts.roll_sigma_deg.to_radians()),
        };
        let told = CameraAttitude {
            pitch_from_nadir_rad: truth.pitch_from_nadir_rad + gauss(&mut rng, 0.0, att_sd),
            roll_rad: truth.roll_rad + gauss(&mut rng, 0.0, att_sd),
        };
        let r = truth.camera_to_level();
        let (lo, hi) = opts.vehicles_per_frame;
        let target = rng.random_range(lo.min(hi)..=hi.max(lo));
        let row_yaw: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let mut boxes: Vec<ObbBox> = Vec::new();
        let mut placed = 0;
        for _ in 0..target * 20 {
            if placed >= target {
                break;
            }
            // Ground point under a random pixel.
            let px = Point2::new(rng.random_range(0.0..w), rng.random_range(0.0..hgt));
            let Ok(ray) = cam.pixel_to_ray(&px) else {
                continue;
            };
            let rl = r * ray.into_inner();
            if rl.z >= -0.05 {
                continue;
            }
            let t = h / -rl.z;
            let van = rng.random_bool(opts.van_fraction.clamp(0.0, 1.0));
            let (width, length, plane, class) = if van {
                let label = if rng.random_bool(opts.van_as_car_fraction.clamp(0.0, 1.0)) {
                    "car"
                } else {
                    "van"
                };
                (
                    gauss(&mut rng, 2.0, 0.06),
                    gauss(&mut rng, 5.1, 0.3),
                    gauss(&mut rng, 1.0, 0.15),
                    label,
                )
            } else {
                (
                    gauss(&mut rng, opts.car_width_mean_m, opts.car_width_sigma_m),
                    gauss(&mut rng, 4.5, 0.3),
                    gauss(&mut rng, 0.8, 0.1),
                    "car",
                )
            };
            let yaw = parked_yaw(&mut rng, row_yaw);
            let v = GroundVehicle {
                forward_m: t * rl.x,
                left_m: t * rl.y,
                length_m: length,
                width_m: width,
                plane_height_m: plane,
                yaw_rad: yaw,
            };
            let Some(q) = project_vehicle(cam, &truth, h, &v) else {
                continue;
            };
            let inside = q
                .iter()
                .all(|p| p.x >= 2.0 && p.y >= 2.0 && p.x <= w - 2.0 && p.y <= hgt - 2.0);
            if !inside {
                continue;
            }
            // The detector's box hugs the imaged outline (as its training labels do); its
            // regression noise is modelled as independent noise on the four box corners
            // followed by a least-squares rectangle fit, which is unbiased. (Bounding the
            // noisy corners instead would widen every box by ~1 px: a 7 % bias at 200 m.)
            let ideal = obb_of_quad(&q, class, rng.random_range(0.5..0.95));
            let mut c = ideal.corners();
            for p in &mut c {
                p.x += gauss(&mut rng, 0.0, opts.corner_sigma_px);
                p.y += gauss(&mut rng, 0.0, opts.corner_sigma_px);
            }
            let mut b = rectangle_fit(&c, ideal.class, ideal.score);
            if rng.random_bool(0.5) {
                // Detectors report either side as w: the estimator must not care.
                std::mem::swap(&mut b.w, &mut b.h);
                b.angle_rad += std::f64::consts::FRAC_PI_2;
            }
            boxes.push(b);
            placed += 1;
        }
        total_vehicles += placed;
        if placed > 0 {
            with_vehicles += 1;
        }
        for _ in 0..rng.random_range(0..=opts.max_false_boxes) {
            let cx = rng.random_range(0.0..w);
            let cy = rng.random_range(0.0..hgt);
            let expect = opts.focal_px * 1.85 / h;
            let short = expect * rng.random_range(-1.0f64..1.0).exp();
            boxes.push(ObbBox {
                class: "car".into(),
                score: rng.random_range(0.25..0.6),
                cx,
                cy,
                w: short * rng.random_range(1.0..3.5),
                h: short,
                angle_rad: rng.random_range(0.0..std::f64::consts::PI),
            });
        }
        if let Ok(e) = estimate_altitude(&boxes, cam, &told, cfg) {
            errs.push(e.height_m - h);
            sigmas.push(e.sigma_m);
        }
        let research: Vec<f64> = boxes
            .iter()
            .filter(|b| b.class == "car" && b.score >= cfg.min_score)
            .map(|b| opts.focal_px * 1.85 / b.w.min(b.h))
            .collect();
        if !research.is_empty() {
            research_errs.push(research.iter().sum::<f64>() / research.len() as f64 - h);
        }
    }
    let aim = (0.02 * h).max(0.5);
    let n = errs.len();
    let abs: Vec<f64> = errs.iter().map(|e| e.abs()).collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let share = |pred: &dyn Fn(usize) -> bool| {
        if n == 0 {
            f64::NAN
        } else {
            (0..n).filter(|&i| pred(i)).count() as f64 / n as f64
        }
    };
    let research_abs: Vec<f64> = research_errs.iter().map(|e| e.abs()).collect();
    AltitudeRow {
        height_m: h,
        frames: opts.frames_per_height,
        frames_with_vehicles: with_vehicles,
        frames_with_estimate: n,
        mean_vehicles: total_vehicles as f64 / opts.frames_per_height.max(1) as f64,
        mae_m: mean(&abs),
        p90_m: percentile(&abs, 0.9),
        bias_m: mean(&errs),
        rel_mae: mean(&abs) / h,
        mean_sigma_m: mean(&sigmas),
        within_2_sigma: share(&|i| abs[i] <= 2.0 * sigmas[i]),
        aim_m: aim,
        within_aim: share(&|i| abs[i] <= aim),
        research_method_mae_m: mean(&research_abs),
        research_method_p90_m: percentile(&research_abs, 0.9),
        research_reported_m: (30.0..=50.0).contains(&h).then_some(1.0),
    }
}

/// Least-squares rectangle through four noisy corners in [`ObbBox::corners`] order.
pub(crate) fn rectangle_fit(c: &[Point2<f64>; 4], class: String, score: f64) -> ObbBox {
    let du = (c[1] - c[0]) + (c[2] - c[3]);
    let dv = (c[3] - c[0]) + (c[2] - c[1]);
    let a = du.y.atan2(du.x);
    let u = nalgebra::Vector2::new(a.cos(), a.sin());
    let v = nalgebra::Vector2::new(-a.sin(), a.cos());
    let centre = (c[0].coords + c[1].coords + c[2].coords + c[3].coords) / 4.0;
    ObbBox {
        class,
        score,
        cx: centre.x,
        cy: centre.y,
        w: du.dot(&u) / 2.0,
        h: dv.dot(&v).abs() / 2.0,
        angle_rad: a,
    }
}

/// Nearest-rank percentile; NaN for an empty slice.
pub(crate) fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[k - 1]
}

impl fmt::Display for AltitudeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = &self.options;
        writeln!(
            f,
            "Altitude from vehicles: {} frames/height, seed {}, {}x{} f={} px, corner noise {} px, pitch 0-{}°, attitude error {}°",
            o.frames_per_height,
            o.seed,
            o.image_width,
            o.image_height,
            o.focal_px,
            o.corner_sigma_px,
            o.max_pitch_deg,
            o.attitude_error_deg
        )?;
        writeln!(
            f,
            "{:>6} {:>6} {:>5} {:>7} {:>7} {:>7} {:>6} {:>7} {:>6} {:>6} {:>7} | {:>8} {:>8} {:>8}",
            "H m",
            "est%",
            "veh",
            "MAE m",
            "p90 m",
            "bias m",
            "rel%",
            "sigma m",
            "in2σ%",
            "aim m",
            "inAim%",
            "res.MAE",
            "res.p90",
            "reported"
        )?;
        for r in &self.rows {
            let pct = |x: f64| 100.0 * x;
            writeln!(
                f,
                "{:>6.0} {:>6.1} {:>5.1} {:>7.3} {:>7.3} {:>7.3} {:>6.2} {:>7.3} {:>6.1} {:>6.2} {:>7.1} | {:>8.3} {:>8.3} {:>8}",
                r.height_m,
                pct(r.frames_with_estimate as f64 / r.frames.max(1) as f64),
                r.mean_vehicles,
                r.mae_m,
                r.p90_m,
                r.bias_m,
                pct(r.rel_mae),
                r.mean_sigma_m,
                pct(r.within_2_sigma),
                r.aim_m,
                pct(r.within_aim),
                r.research_method_mae_m,
                r.research_method_p90_m,
                r.research_reported_m
                    .map(|m| format!("±{m:.1}"))
                    .unwrap_or_else(|| "-".into()),
            )?;
        }
        let misses = |pick: fn(&AltitudeRow) -> f64| {
            let v: Vec<String> = self
                .rows
                .iter()
                .filter(|r| r.height_m <= 50.0 && (pick(r).is_nan() || pick(r) > r.aim_m))
                .map(|r| format!("{} m", r.height_m))
                .collect();
            if v.is_empty() {
                "met".to_string()
            } else {
                format!("NOT met at {}", v.join(", "))
            }
        };
        write!(
            f,
            "aim max(0.5 m, 2 %) up to 50 m: MAE {}; p90 {}",
            misses(|r| r.mae_m),
            misses(|r| r.p90_m)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> AltitudeEvalOptions {
        AltitudeEvalOptions {
            heights_m: vec![10.0, 30.0, 50.0, 150.0],
            frames_per_height: 40,
            ..AltitudeEvalOptions::default()
        }
    }

    #[test]
    fn deterministic_and_serialisable() {
        let a = evaluate_altitude(&small()).unwrap();
        let b = evaluate_altitude(&small()).unwrap();
        assert_eq!(a, b);
        let json = serde_json::to_string(&a).unwrap();
        let back: AltitudeReport = serde_json::from_str(&json).unwrap();
        assert_eq!(back.rows.len(), 4);
        let text = a.to_string();
        assert!(text.contains("aim"));
        assert_eq!(text.lines().count(), 2 + 4 + 1);
    }

    #[test]
    fn error_grows_with_height_and_beats_research_method() {
        let r = evaluate_altitude(&small()).unwrap();
        let at = |h: f64| r.rows.iter().find(|x| x.height_m == h).unwrap();
        assert!(at(150.0).mae_m > at(30.0).mae_m);
        assert!(at(150.0).mean_sigma_m > at(30.0).mean_sigma_m);
        for h in [30.0, 50.0] {
            let row = at(h);
            assert!(row.frames_with_estimate >= 35, "{row:?}");
            assert!(row.mae_m < row.research_method_mae_m, "{row:?}");
            // Per-frame MAE within the aim and little bias; p90 is limited by the real spread of
            // car widths over ~6 cars (see docs), so it is reported, not asserted.
            assert!(row.mae_m <= row.aim_m, "{row:?}");
            assert!(row.bias_m.abs() < 0.5 * row.aim_m, "{row:?}");
        }
    }

    #[test]
    fn fleet_bias_shows_up() {
        // Cars 3 % narrower than nominal: heights come out ~3 % high; the estimator cannot see it.
        let opts = AltitudeEvalOptions {
            heights_m: vec![50.0],
            car_width_mean_m: 1.80,
            frames_per_height: 40,
            ..AltitudeEvalOptions::default()
        };
        let r = evaluate_altitude(&opts).unwrap();
        assert!(r.rows[0].bias_m > 0.5, "{:?}", r.rows[0]);
    }

    #[test]
    fn bad_options_rejected() {
        let opts = AltitudeEvalOptions {
            heights_m: vec![f64::NAN],
            ..small()
        };
        assert!(evaluate_altitude(&opts).is_err());
        let opts = AltitudeEvalOptions {
            focal_px: -1.0,
            ..small()
        };
        assert!(evaluate_altitude(&opts).is_err());
    }

    #[test]
    fn percentile_nearest_rank() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.9), 9.0);
        assert_eq!(percentile(&v, 1.0), 10.0);
        assert!(percentile(&[], 0.5).is_nan());
    }
}

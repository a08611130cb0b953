//! Rendered scenes for the altitude estimator as real footage challenges it (`sarmap eval
//! altitude`, first table): axis-aligned boxes of rotated parked cars, cars cut by the image
//! border, a camera tilted 10–45° that the estimator is or is not told, detector-style box
//! noise, one to fifteen cars, false boxes. Each condition reports coverage (frames with an
//! estimate), the error's median, 90th percentile and mean, how often the truth lies within the
//! reported 2σ, and the refusals by reason. Seeded and deterministic.

use std::collections::BTreeMap;
use std::fmt;

use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sarmap_geometry::PinholeCamera;
use serde::{Deserialize, Serialize};

use crate::altitude::{
    AltitudeConfig, AltitudeError, CameraAttitude, GroundVehicle, Tilt, VehicleBox,
    estimate_altitude_tilt, near_border, obb_of_quad, project_vehicle,
};
use crate::axis::axis_box_of_vehicle;
use crate::eval::{gauss, parked_yaw, percentile, rectangle_fit};

/// How the boxes of a condition are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneBoxes {
    /// Axis-aligned boxes of the whole body (plain detector, annotations).
    Axis,
    /// Oriented boxes of the belt outline (OBB model).
    Oriented,
}

/// One condition of the scene evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneCondition {
    /// Short name.
    pub name: String,
    /// True pitch from nadir drawn uniformly in this range (degrees).
    pub pitch_deg: (f64, f64),
    /// Whether the estimator is told the attitude (with `attitude_error_deg`) or must search it.
    pub tilt_given: bool,
    /// Box kind.
    pub boxes: SceneBoxes,
}

/// Scene evaluation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEvalOptions {
    /// Frames rendered per condition.
    pub frames_per_condition: usize,
    /// RNG seed.
    pub seed: u64,
    /// Image width (px).
    pub image_width: u32,
    /// Image height (px).
    pub image_height: u32,
    /// Focal length (px): what the real 1920×1080 drone footage fitted to (1,530–1,620 px).
    pub focal_px: f64,
    /// True height drawn uniformly in this range (m).
    pub height_m: (f64, f64),
    /// Cars placed per frame, uniform in this inclusive range (some fall across the border).
    pub cars: (usize, usize),
    /// Roll spread (degrees, 1 sigma).
    pub roll_sigma_deg: f64,
    /// Error of the attitude told to the estimator (degrees, 1 sigma per angle).
    pub attitude_error_deg: f64,
    /// Detector noise per box edge: pixels ...
    pub edge_sigma_px: f64,
    /// ... plus this fraction of the side.
    pub edge_sigma_rel: f64,
    /// Probability of one false car-labelled box in a frame.
    pub false_box_probability: f64,
    /// Conditions.
    pub conditions: Vec<SceneCondition>,
    /// Estimator settings under test.
    pub estimator: AltitudeConfig,
}

impl Default for SceneEvalOptions {
    fn default() -> Self {
        let c = |name: &str, pitch_deg, tilt_given, boxes| SceneCondition {
            name: name.into(),
            pitch_deg,
            tilt_given,
            boxes,
        };
        Self {
            frames_per_condition: 300,
            seed: 11,
            image_width: 1920,
            image_height: 1080,
            focal_px: 1550.0,
            height_m: (5.0, 50.0),
            cars: (1, 15),
            roll_sigma_deg: 1.0,
            attitude_error_deg: 0.5,
            edge_sigma_px: 1.5,
            edge_sigma_rel: 0.02,
            false_box_probability: 0.3,
            conditions: vec![
                c("nadir-given", (0.0, 2.0), true, SceneBoxes::Axis),
                c("nadir-unknown", (0.0, 2.0), false, SceneBoxes::Axis),
                c("oblique-given", (10.0, 45.0), true, SceneBoxes::Axis),
                c("oblique-unknown", (10.0, 45.0), false, SceneBoxes::Axis),
                c("nadir-obb-given", (0.0, 2.0), true, SceneBoxes::Oriented),
                c(
                    "oblique-obb-unknown",
                    (10.0, 45.0),
                    false,
                    SceneBoxes::Oriented,
                ),
            ],
            estimator: AltitudeConfig::default(),
        }
    }
}

/// Error figures over a set of frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneFigures {
    /// Frames.
    pub frames: usize,
    /// Frames with an estimate.
    pub estimates: usize,
    /// Median of |error| / height.
    pub median_rel: f64,
    /// 90th percentile of |error| / height.
    pub p90_rel: f64,
    /// Mean |error| (m).
    pub mae_m: f64,
    /// Share of estimates with the truth within 2 reported sigmas.
    pub within_2_sigma: f64,
}

/// One condition's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRow {
    /// The condition.
    pub condition: SceneCondition,
    /// All frames.
    pub all: SceneFigures,
    /// Frames with three or more cars wholly in view.
    pub three_or_more: SceneFigures,
    /// Frames refused, by [`AltitudeError::reason`].
    pub refusals: BTreeMap<String, usize>,
    /// Boxes skipped as cut by the image border.
    pub truncated_boxes: usize,
}

/// The scene evaluation's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneReport {
    /// Settings used.
    pub options: SceneEvalOptions,
    /// One row per condition.
    pub rows: Vec<SceneRow>,
    /// Nadir conditions, frames with ≥ 3 cars: median ≤ 6 % and p90 ≤ 12 %.
    pub nadir_aim_met: bool,
    /// Every condition: 2σ coverage ≥ 90 %.
    pub coverage_aim_met: bool,
}

struct Outcome {
    rel: Option<(f64, f64, f64)>,
    refusal: Option<&'static str>,
    whole_cars: usize,
    truncated: usize,
}

/// Run the scene evaluation.
pub fn evaluate_scenes(opts: &SceneEvalOptions) -> Result<SceneReport, AltitudeError> {
    let cam = PinholeCamera::ideal(
        opts.image_width,
        opts.image_height,
        opts.focal_px,
        opts.focal_px,
        f64::from(opts.image_width) / 2.0,
        f64::from(opts.image_height) / 2.0,
    )?;
    opts.estimator.validate()?;
    let (h0, h1) = opts.height_m;
    if !(h0.is_finite() && h1.is_finite() && h0 > 1.0 && h1 >= h0) {
        return Err(AltitudeError::InvalidConfig {
            what: "height_m",
            value: h0,
            expected: "1 < low <= high",
        });
    }
    let mut rows = Vec::new();
    for (ci, cond) in opts.conditions.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(
            opts.seed ^ (ci as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let outcomes: Vec<Outcome> = (0..opts.frames_per_condition)
            .map(|_| one_frame(opts, cond, &cam, &mut rng))
            .collect();
        let mut refusals = BTreeMap::new();
        for o in &outcomes {
            if let Some(r) = o.refusal {
                *refusals.entry(r.to_string()).or_insert(0) += 1;
            }
        }
        let three: Vec<&Outcome> = outcomes.iter().filter(|o| o.whole_cars >= 3).collect();
        rows.push(SceneRow {
            condition: cond.clone(),
            all: figures(outcomes.iter()),
            three_or_more: figures(three.into_iter()),
            refusals,
            truncated_boxes: outcomes.iter().map(|o| o.truncated).sum(),
        });
    }
    let nadir_aim_met = rows
        .iter()
        .filter(|r| r.condition.pitch_deg.1 <= 5.0)
        .all(|r| r.three_or_more.median_rel <= 0.06 && r.three_or_more.p90_rel <= 0.12);
    let coverage_aim_met = rows
        .iter()
        .all(|r| r.all.estimates == 0 || r.all.within_2_sigma >= 0.9);
    Ok(SceneReport {
        options: opts.clone(),
        rows,
        nadir_aim_met,
        coverage_aim_met,
    })
}

fn figures<'a>(outcomes: impl Iterator<Item = &'a Outcome>) -> SceneFigures {
    let mut frames = 0;
    let (mut rel, mut abs, mut inside) = (Vec::new(), Vec::new(), 0usize);
    for o in outcomes {
        frames += 1;
        if let Some((r, a, in2)) = o.rel {
            rel.push(r);
            abs.push(a);
            if in2 <= 2.0 {
                inside += 1;
            }
        }
    }
    let n = rel.len();
    SceneFigures {
        frames,
        estimates: n,
        median_rel: percentile(&rel, 0.5),
        p90_rel: percentile(&rel, 0.9),
        mae_m: if n == 0 {
            f64::NAN
        } else {
            abs.iter().sum::<f64>() / n as f64
        },
        within_2_sigma: if n == 0 {
            f64::NAN
        } else {
            inside as f64 / n as f64
        },
    }
}

fn one_frame(
    opts: &SceneEvalOptions,
    cond: &SceneCondition,
    cam: &PinholeCamera,
    rng: &mut ChaCha8Rng,
) -> Outcome {
    let (w, hgt) = (f64::from(opts.image_width), f64::from(opts.image_height));
    let h = rng.random_range(opts.height_m.0..=opts.height_m.1);
    let (p0, p1) = cond.pitch_deg;
    let truth = CameraAttitude {
        pitch_from_nadir_rad: rng.random_range(p0.min(p1)..=p1.max(p0)).to_radians(),
        roll_rad: gauss(rng, 0.0, opts.roll_sigma_deg.to_radians()),
    };
    let err = opts.attitude_error_deg.to_radians();
    let told = CameraAttitude {
        pitch_from_nadir_rad: (truth.pitch_from_nadir_rad + gauss(rng, 0.0, err)).max(0.0),
        roll_rad: truth.roll_rad + gauss(rng, 0.0, err),
    };
    let r = truth.camera_to_level();
    let n_cars = rng.random_range(opts.cars.0.min(opts.cars.1)..=opts.cars.1.max(opts.cars.0));
    let row_yaw: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let mut boxes: Vec<VehicleBox> = Vec::new();
    let (mut whole, mut placed) = (0, 0);
    for _ in 0..n_cars * 20 {
        if placed >= n_cars {
            break;
        }
        // Centres over the image and a margin around it: some cars are cut by the border.
        let px = Point2::new(
            rng.random_range(-0.05 * w..1.05 * w),
            rng.random_range(-0.05 * hgt..1.05 * hgt),
        );
        let Ok(ray) = cam.pixel_to_ray(&px) else {
            continue;
        };
        let rl = r * ray.into_inner();
        if rl.z >= -0.1 {
            continue;
        }
        let van = rng.random_bool(0.15);
        let (width, length, plane, body, class) = if van {
            (
                gauss(rng, 2.0, 0.06),
                gauss(rng, 5.1, 0.3),
                gauss(rng, 1.0, 0.1),
                gauss(rng, 1.95, 0.1),
                if rng.random_bool(0.5) { "car" } else { "van" },
            )
        } else {
            (
                gauss(rng, 1.83, 0.07),
                gauss(rng, 4.5, 0.35),
                gauss(rng, 0.8, 0.08),
                gauss(rng, 1.5, 0.07),
                "car",
            )
        };
        let t = (h - plane) / -rl.z;
        let yaw = parked_yaw(rng, row_yaw);
        let v = GroundVehicle {
            forward_m: t * rl.x,
            left_m: t * rl.y,
            length_m: length,
            width_m: width,
            plane_height_m: plane,
            yaw_rad: yaw,
        };
        let score = rng.random_range(0.5..0.95);
        let b = match cond.boxes {
            SceneBoxes::Axis => {
                let Some(mut b) = axis_box_of_vehicle(cam, &truth, h, &v, body, class, score)
                else {
                    continue;
                };
                let cut = b.x_min <= 0.0 || b.y_min <= 0.0 || b.x_max >= w || b.y_max >= hgt;
                let (bw, bh) = (b.x_max - b.x_min, b.y_max - b.y_min);
                let e = |side: f64| {
                    (opts.edge_sigma_px.powi(2) + (opts.edge_sigma_rel * side).powi(2)).sqrt()
                };
                // Noise on the body's extent, then the clip: a detector's box of a car cut by
                // the border ends at the border.
                let edge = |v: f64, at_border: bool, s: f64, rng: &mut ChaCha8Rng| {
                    if at_border { v } else { v + gauss(rng, 0.0, s) }
                };
                b.x_min = edge(b.x_min, b.x_min <= 0.0, e(bw), rng).max(0.0);
                b.x_max = edge(b.x_max, b.x_max >= w, e(bw), rng).min(w);
                b.y_min = edge(b.y_min, b.y_min <= 0.0, e(bh), rng).max(0.0);
                b.y_max = edge(b.y_max, b.y_max >= hgt, e(bh), rng).min(hgt);
                if !(b.x_max > b.x_min + 2.0 && b.y_max > b.y_min + 2.0) {
                    continue;
                }
                if !cut {
                    whole += 1;
                }
                VehicleBox::Axis(b)
            }
            SceneBoxes::Oriented => {
                let Some(q) = project_vehicle(cam, &truth, h, &v) else {
                    continue;
                };
                let cut = q
                    .iter()
                    .any(|p| p.x <= 0.0 || p.y <= 0.0 || p.x >= w || p.y >= hgt);
                if q.iter()
                    .all(|p| p.x <= 0.0 || p.y <= 0.0 || p.x >= w || p.y >= hgt)
                {
                    continue;
                }
                let ideal = obb_of_quad(&q, class, score);
                let mut c = ideal.corners();
                for p in &mut c {
                    let s = opts.edge_sigma_px + opts.edge_sigma_rel * ideal.w.min(ideal.h);
                    p.x += gauss(rng, 0.0, s);
                    p.y += gauss(rng, 0.0, s);
                    if cut {
                        p.x = p.x.clamp(0.0, w);
                        p.y = p.y.clamp(0.0, hgt);
                    }
                }
                if !cut {
                    whole += 1;
                }
                VehicleBox::Oriented(rectangle_fit(&c, ideal.class, ideal.score))
            }
        };
        boxes.push(b);
        placed += 1;
    }
    if rng.random_bool(opts.false_box_probability.clamp(0.0, 1.0)) {
        let expect = opts.focal_px * 2.5 / h;
        let side = expect * rng.random_range(-0.9f64..0.9).exp();
        let aspect = rng.random_range(1.0..3.0);
        let (cx, cy) = (
            rng.random_range(0.1 * w..0.9 * w),
            rng.random_range(0.1 * hgt..0.9 * hgt),
        );
        let (bw, bh) = if rng.random_bool(0.5) {
            (side * aspect, side)
        } else {
            (side, side * aspect)
        };
        let score = rng.random_range(0.3..0.6);
        boxes.push(match cond.boxes {
            SceneBoxes::Axis => VehicleBox::Axis(crate::axis::AxisBox {
                class: "car".into(),
                score,
                x_min: (cx - bw / 2.0).max(0.0),
                y_min: (cy - bh / 2.0).max(0.0),
                x_max: (cx + bw / 2.0).min(w),
                y_max: (cy + bh / 2.0).min(hgt),
            }),
            SceneBoxes::Oriented => VehicleBox::Oriented(crate::altitude::ObbBox {
                class: "car".into(),
                score,
                cx,
                cy,
                w: bw,
                h: bh,
                angle_rad: rng.random_range(0.0..std::f64::consts::PI),
            }),
        });
    }
    let tilt = if cond.tilt_given {
        Tilt::Known(told)
    } else {
        Tilt::UNKNOWN
    };
    // The estimator's own border rule and margin, so the count is what it skips as truncated.
    let margin = opts.estimator.border_margin_px;
    let truncated = boxes
        .iter()
        .filter(|b| match b {
            VehicleBox::Axis(a) => {
                near_border(cam, a.x_min, a.y_min, margin)
                    || near_border(cam, a.x_max, a.y_max, margin)
            }
            VehicleBox::Oriented(o) => o
                .corners()
                .iter()
                .any(|p| near_border(cam, p.x, p.y, margin)),
        })
        .count();
    let res = estimate_altitude_tilt(&boxes, cam, &tilt, &opts.estimator);
    match res {
        Ok(e) => Outcome {
            rel: Some((
                (e.height_m - h).abs() / h,
                (e.height_m - h).abs(),
                (e.height_m - h).abs() / e.sigma_m,
            )),
            refusal: None,
            whole_cars: whole,
            truncated,
        },
        Err(e) => Outcome {
            rel: None,
            refusal: Some(e.reason()),
            whole_cars: whole,
            truncated,
        },
    }
}

impl fmt::Display for SceneReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = &self.options;
        writeln!(
            f,
            "Altitude on rendered scenes: {} frames/condition, seed {}, {}x{} f={} px, H {}-{} m, {}-{} cars, edge noise {} px + {} %, false box p={}",
            o.frames_per_condition,
            o.seed,
            o.image_width,
            o.image_height,
            o.focal_px,
            o.height_m.0,
            o.height_m.1,
            o.cars.0,
            o.cars.1,
            o.edge_sigma_px,
            100.0 * o.edge_sigma_rel,
            o.false_box_probability
        )?;
        writeln!(
            f,
            "{:<20} {:>6} {:>6} {:>6} {:>6} {:>7} {:>6} | {:>6} {:>6} {:>6} {:>6} | refusals",
            "condition",
            "est%",
            "med%",
            "p90%",
            "MAE m",
            "in2σ%",
            "trunc",
            "≥3 n",
            "est%",
            "med%",
            "p90%"
        )?;
        let pct = |x: f64| 100.0 * x;
        for r in &self.rows {
            let a = &r.all;
            let t = &r.three_or_more;
            let refusals = if r.refusals.is_empty() {
                "-".to_string()
            } else {
                r.refusals
                    .iter()
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            writeln!(
                f,
                "{:<20} {:>6.1} {:>6.1} {:>6.1} {:>6.2} {:>7.1} {:>6} | {:>6} {:>6.1} {:>6.1} {:>6.1} | {}",
                r.condition.name,
                pct(a.estimates as f64 / a.frames.max(1) as f64),
                pct(a.median_rel),
                pct(a.p90_rel),
                a.mae_m,
                pct(a.within_2_sigma),
                r.truncated_boxes,
                t.frames,
                pct(t.estimates as f64 / t.frames.max(1) as f64),
                pct(t.median_rel),
                pct(t.p90_rel),
                refusals
            )?;
        }
        write!(
            f,
            "aims: nadir, >=3 cars: median <= 6 %, p90 <= 12 %: {}; 2σ coverage >= 90 % in every condition: {}",
            if self.nadir_aim_met { "met" } else { "NOT met" },
            if self.coverage_aim_met {
                "met"
            } else {
                "NOT met"
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_honest() {
        let opts = SceneEvalOptions {
            frames_per_condition: 30,
            ..SceneEvalOptions::default()
        };
        let a = evaluate_scenes(&opts).unwrap();
        assert_eq!(a, evaluate_scenes(&opts).unwrap());
        let text = a.to_string();
        assert_eq!(
            text.lines().count(),
            2 + opts.conditions.len() + 1,
            "{text}"
        );
        let row = |n: &str| a.rows.iter().find(|r| r.condition.name == n).unwrap();
        // Truncated cars exist and are skipped, frames get estimates.
        assert!(a.rows.iter().map(|r| r.truncated_boxes).sum::<usize>() > 0);
        let nadir = row("nadir-given");
        assert!(nadir.three_or_more.estimates >= 10, "{nadir:?}");
        assert!(nadir.three_or_more.median_rel < 0.08, "{nadir:?}");
        for r in &a.rows {
            if r.all.estimates >= 10 {
                assert!(r.all.within_2_sigma >= 0.8, "{r:?}");
            }
        }
        let json = serde_json::to_string(&a).unwrap();
        let back: SceneReport = serde_json::from_str(&json).unwrap();
        assert_eq!(back.rows.len(), a.rows.len());
    }
}

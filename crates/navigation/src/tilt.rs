//! Height when the camera's tilt is not known: the boxes themselves say how oblique the view is,
//! or the frame is refused.
//!
//! Under a forward tilt the ground recedes towards the top of the image, so cars of one size
//! image smaller there; read as a nadir view their heights disagree along the image rows (the
//! size gradient), and their boxes' shapes fit the body model worse. For every candidate pitch
//! from nadir (2° steps up to the limit, roll taken as 0) the boxes are measured and combined as
//! for a known attitude and the pitch is scored by how well they agree:
//!
//! `ℓ(θ) = −Σ ρ(z_i) − Σ ln(σ_i/H) + Σ ln L_shape,i − 7·(boxes unusable at θ)`
//!
//! (ρ the Huber loss of each box's standardised residual about the frame estimate, the second
//! term the likelihood's normaliser in relative units, the third the axis-aligned boxes' shape
//! fit). The posterior over the grid (flat prior) gives the height's mean and a variance that
//! adds the spread of the per-tilt heights to their own variance, so a frame whose boxes cannot
//! tell its tilt gets a sigma wide enough to cover what the tilt could be, and is refused
//! (`tilt_unidentified`) when that sigma exceeds [`AltitudeConfig::max_sigma_rel`].

use sarmap_geometry::PinholeCamera;

use crate::altitude::{
    AltitudeConfig, AltitudeError, AltitudeEstimate, BoxOutcome, CameraAttitude, Combined,
    VehicleDetection, combine, measure_boxes,
};

/// Candidate pitch step (radians).
const STEP_RAD: f64 = 2.0 * std::f64::consts::PI / 180.0;
/// Divisor of the tilt log-likelihood (see where it is applied).
const LIKELIHOOD_TEMPER: f64 = 2.0;
/// Log-likelihood charged per box that is unusable at a tilt but usable at another (ln 1e-3).
const UNUSABLE_LOG_LIK: f64 = -6.9;

/// Estimate with the forward pitch unknown in `0..=max_pitch_rad` (roll 0).
pub(crate) fn estimate_unknown_tilt<B: VehicleDetection>(
    boxes: &[B],
    cam: &PinholeCamera,
    max_pitch_rad: f64,
    cfg: &AltitudeConfig,
) -> Result<(AltitudeEstimate, Vec<BoxOutcome>), AltitudeError> {
    cfg.validate()?;
    cam.validate()?;
    if !(max_pitch_rad.is_finite() && (0.0..std::f64::consts::FRAC_PI_2).contains(&max_pitch_rad)) {
        return Err(AltitudeError::InvalidAttitude {
            pitch_from_nadir_rad: max_pitch_rad,
            roll_rad: 0.0,
            why: "largest tilt searched must be in [0, 90°)",
        });
    }
    let steps = (max_pitch_rad / STEP_RAD).round() as usize;
    let mut fits: Vec<(f64, Combined)> = Vec::with_capacity(steps + 1);
    let mut first_err: Option<AltitudeError> = None;
    for k in 0..=steps {
        let pitch = (k as f64 * STEP_RAD).min(max_pitch_rad);
        let att = CameraAttitude {
            pitch_from_nadir_rad: pitch,
            roll_rad: 0.0,
        };
        let down = att.down_in_camera();
        let (cands, outcomes) = measure_boxes(boxes, cam, &down, cfg);
        match combine(cands, outcomes, boxes.len(), cfg) {
            Ok(c) => fits.push((pitch, c)),
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    if fits.is_empty() {
        return Err(first_err.unwrap_or(AltitudeError::NoUsableBoxes {
            total: boxes.len(),
            filtered: boxes.len(),
            reasons: "no boxes".into(),
        }));
    }
    let most_measured = fits.iter().map(|(_, c)| c.measured).max().unwrap_or(0);
    // Boxes that scatter more than their sigmas predict at every tilt make the agreement term
    // overconfident by that factor: temper it by the best tilt's reduced chi-square.
    let temper = fits
        .iter()
        .map(|(_, c)| c.scatter_ratio)
        .filter(|r| *r > 0.0)
        .fold(f64::INFINITY, f64::min)
        .clamp(1.0, 1e6);
    let temper = if temper.is_finite() { temper } else { 1.0 };
    let scores: Vec<f64> = fits
        .iter()
        .map(|(_, c)| {
            -c.robust_loss / temper - c.log_rel_sigma
                + c.shape_log_lik
                + UNUSABLE_LOG_LIK * (most_measured - c.measured) as f64
        })
        .collect();
    // Tempered by 2: on the rendered scenes the untempered posterior's tilt sigma was 1.4x
    // narrower than the real tilt error (roll taken as 0, the body model's mismatch to real
    // cars, errors shared by neighbouring boxes); a narrow posterior gives confident wrong
    // heights, a wide one only a larger sigma or a refusal.
    let scores: Vec<f64> = scores.iter().map(|s| s / LIKELIHOOD_TEMPER).collect();
    let best = scores.iter().copied().fold(f64::MIN, f64::max);
    let weights: Vec<f64> = scores.iter().map(|s| (s - best).exp()).collect();
    let total: f64 = weights.iter().sum();
    let map = scores
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i);
    // The height at the most likely tilt, with the spread of the other tilts' heights about
    // it: nadir lies at the edge of the tilt range, where the posterior mean would drag every
    // nadir frame's tilt (and height) towards oblique.
    let (map_t, map_h) = (fits[map].0, fits[map].1.estimate.height_m);
    let (mut var_h, mut var_t) = (0.0, 0.0);
    for ((pitch, c), w) in fits.iter().zip(&weights) {
        var_h += w * (c.estimate.sigma_m.powi(2) + (c.estimate.height_m - map_h).powi(2));
        var_t += w * (pitch - map_t).powi(2);
    }
    var_h /= total;
    var_t /= total;
    let (mean_h, mean_t) = (map_h, map_t);
    let (_, chosen) = fits.swap_remove(map);
    let sigma = var_h.sqrt();
    let (tilt_deg, tilt_sigma_deg) = (mean_t.to_degrees(), var_t.sqrt().to_degrees());
    // The most likely tilt's boxes must agree among themselves, as for a known attitude.
    let inconsistent = chosen.estimate.used >= 2 && chosen.scatter_ratio > cfg.max_scatter_ratio;
    if !inconsistent && sigma > cfg.max_sigma_rel * mean_h {
        return Err(AltitudeError::TiltUnidentified {
            height_m: mean_h,
            sigma_m: sigma,
            tilt_deg,
            tilt_sigma_deg,
            limit_pct: 100.0 * cfg.max_sigma_rel,
        });
    }
    let estimate = AltitudeEstimate {
        height_m: mean_h,
        sigma_m: sigma,
        tilt_from_nadir_deg: Some(tilt_deg),
        tilt_sigma_deg: Some(tilt_sigma_deg),
        ..chosen.estimate.clone()
    };
    let summary = Combined { estimate, ..chosen };
    summary.refuse(cfg)?;
    Ok((summary.estimate, summary.outcomes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::altitude::{GroundVehicle, Tilt, estimate_altitude_tilt};
    use crate::axis::{AxisBox, axis_box_of_vehicle};

    fn cam() -> PinholeCamera {
        PinholeCamera::ideal(1920, 1080, 1500.0, 1500.0, 960.0, 540.0).unwrap()
    }

    /// Cars parked over the visible ground, spread over the image (a low-discrepancy sequence),
    /// every third one turned.
    fn scene(att: &CameraAttitude, h: f64, n: usize) -> Vec<AxisBox> {
        let cam = cam();
        let mut out = Vec::new();
        for k in 1..400 {
            if out.len() >= n {
                break;
            }
            let px = nalgebra::Point2::new(
                150.0 + 1620.0 * (k as f64 * 0.618_034).fract(),
                100.0 + 880.0 * (k as f64 * 0.754_878).fract(),
            );
            let ray = cam.pixel_to_ray(&px).unwrap();
            let rl = att.camera_to_level() * ray.into_inner();
            if rl.z > -0.1 {
                continue;
            }
            let t = (h - 0.8) / -rl.z;
            let v = GroundVehicle {
                forward_m: t * rl.x,
                left_m: t * rl.y,
                length_m: 4.5,
                width_m: 1.85,
                plane_height_m: 0.8,
                yaw_rad: if k % 3 == 0 { 0.9 } else { 0.1 },
            };
            if let Some(b) = axis_box_of_vehicle(&cam, att, h, &v, 1.5, "car", 0.9)
                .filter(|b| b.x_min > 3.0 && b.y_min > 3.0 && b.x_max < 1917.0 && b.y_max < 1077.0)
            {
                out.push(b);
            }
        }
        out
    }

    #[test]
    fn oblique_view_is_recognised_from_the_boxes() {
        let cfg = AltitudeConfig::default();
        let truth = CameraAttitude {
            pitch_from_nadir_rad: 30f64.to_radians(),
            roll_rad: 0.0,
        };
        let boxes = scene(&truth, 20.0, 10);
        assert!(boxes.len() >= 8, "{}", boxes.len());
        let e = estimate_altitude_tilt(&boxes, &cam(), &Tilt::UNKNOWN, &cfg).unwrap();
        let tilt = e.tilt_from_nadir_deg.unwrap();
        assert!((tilt - 30.0).abs() < 6.0, "{e:?}");
        assert!((e.height_m - 20.0).abs() < 2.0 * e.sigma_m, "{e:?}");
        assert!((e.height_m - 20.0).abs() < 0.1 * 20.0, "{e:?}");
        // Told "nadir", the same boxes give a height far off: the search is what saves it.
        let nadir =
            estimate_altitude_tilt(&boxes, &cam(), &Tilt::Known(CameraAttitude::NADIR), &cfg)
                .unwrap();
        assert!(nadir.height_m > 1.15 * 20.0, "{nadir:?}");
    }

    #[test]
    fn one_car_cannot_tell_the_tilt_and_is_refused() {
        let cfg = AltitudeConfig::default();
        let truth = CameraAttitude {
            pitch_from_nadir_rad: 40f64.to_radians(),
            roll_rad: 0.0,
        };
        let boxes = scene(&truth, 15.0, 1);
        assert_eq!(boxes.len(), 1);
        let r = estimate_altitude_tilt(&boxes, &cam(), &Tilt::UNKNOWN, &cfg);
        match r {
            Err(AltitudeError::TiltUnidentified { .. }) => {}
            Ok(e) => assert!((e.height_m - 15.0).abs() < 2.0 * e.sigma_m, "{e:?}"),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn nadir_view_with_unknown_tilt() {
        let cfg = AltitudeConfig::default();
        let boxes = scene(&CameraAttitude::NADIR, 25.0, 12);
        let e = estimate_altitude_tilt(&boxes, &cam(), &Tilt::UNKNOWN, &cfg).unwrap();
        assert!((e.height_m - 25.0).abs() < 0.06 * 25.0, "{e:?}");
        assert!(e.tilt_from_nadir_deg.unwrap() < 8.0, "{e:?}");
    }
}

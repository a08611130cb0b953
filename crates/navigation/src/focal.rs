//! Focal-length calibration from frames taken at known heights.
//!
//! Two fits: [`fit_focal_from_widths`], the research's closed-form least squares of
//! `H = f·W/w_pix` over (height, width-in-pixels) pairs, and [`fit_focal`], which fits the
//! focal scale of a full camera model by running the altitude estimator itself (tilt,
//! off-axis boxes, plane heights and robust stages included), so the calibrated focal length
//! is the one that makes *this* estimator right.

use sarmap_geometry::PinholeCamera;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::altitude::{AltitudeConfig, AltitudeError, AltitudeFrame, Tilt, estimate_altitude_tilt};

/// A frame whose tilt was not given is trusted to separate focal length from tilt only when
/// its boxes pin the tilt to this 1-sigma (degrees).
const MAX_TILT_SIGMA_DEG: f64 = 3.0;
/// A fit whose focal 1-sigma exceeds this fraction of the focal is refused.
const MAX_FOCAL_SIGMA_REL: f64 = 0.1;

/// Why the focal length could not be fitted.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FocalError {
    /// Not enough usable frames with a known height.
    #[error("focal fit needs at least {need} usable samples with a known height, got {got}")]
    TooFewSamples {
        /// Usable samples.
        got: usize,
        /// Required.
        need: usize,
    },
    /// A sample is not finite or not positive.
    #[error(
        "focal sample {index}: height {height_m} m, width {width_px} px must be finite and > 0"
    )]
    BadSample {
        /// Sample index.
        index: usize,
        /// Its height.
        height_m: f64,
        /// Its width in pixels.
        width_px: f64,
    },
    /// The best focal length lies at the edge of the search range.
    #[error(
        "best focal {focal_px:.1} px is at the edge of the search range {lo:.1}..{hi:.1} px: initial guess too far off"
    )]
    AtSearchEdge {
        /// The edge value.
        focal_px: f64,
        /// Range low end.
        lo: f64,
        /// Range high end.
        hi: f64,
    },
    /// Frames without a given tilt whose boxes cannot tell it: a tilt makes cars look farther
    /// away, exactly as a shorter focal length does, so such frames would bend the fit.
    #[error(
        "frames {frames:?} give no camera tilt and their boxes cannot tell it (tilt 1σ above {limit_deg}° or refused): focal length and tilt cannot be separated; give each frame's tilt (`pitch_from_nadir_deg`, --pitch-from-nadir-deg) or frames with cars spread across the image"
    )]
    TiltConfounded {
        /// The frames.
        frames: Vec<u64>,
        /// The tilt 1-sigma limit (degrees).
        limit_deg: f64,
    },
    /// The data leave the focal length this uncertain.
    #[error(
        "the frames leave the focal length at {focal_px:.0} ± {sigma_px:.0} px (over {limit_pct:.0} %): more frames at known heights, or heights further apart"
    )]
    Unconstrained {
        /// Best focal (px).
        focal_px: f64,
        /// Its 1-sigma (px).
        sigma_px: f64,
        /// The limit, per cent.
        limit_pct: f64,
    },
    /// The camera or configuration is invalid.
    #[error(transparent)]
    Altitude(#[from] AltitudeError),
}

/// One frame's residual at the fitted focal length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FocalResidual {
    /// Frame number (or sample index).
    pub frame: u64,
    /// Known height (m).
    pub known_height_m: f64,
    /// Height estimated with the fitted focal (m).
    pub estimated_height_m: f64,
    /// Estimated minus known (m).
    pub residual_m: f64,
}

/// Result of a focal fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FocalFit {
    /// Fitted focal length (px; mean of fx and fy for a camera model).
    pub focal_px: f64,
    /// 1-sigma uncertainty of the focal length (px).
    pub sigma_px: f64,
    /// RMS of the height residuals (m).
    pub rms_residual_m: f64,
    /// RMS of the relative height residuals (fraction).
    pub rms_relative: f64,
    /// Samples used.
    pub used: usize,
    /// Per-sample residuals.
    pub residuals: Vec<FocalResidual>,
}

/// The research's fit: least squares of `H_i = f·W/w_i` over (known height, short side px).
pub fn fit_focal_from_widths(samples: &[(f64, f64)], width_m: f64) -> Result<FocalFit, FocalError> {
    for (index, &(h, w)) in samples.iter().enumerate() {
        if !(h.is_finite() && w.is_finite() && h > 0.0 && w > 0.0) {
            return Err(FocalError::BadSample {
                index,
                height_m: h,
                width_px: w,
            });
        }
    }
    if samples.is_empty() {
        return Err(FocalError::TooFewSamples { got: 0, need: 1 });
    }
    if !(width_m.is_finite() && width_m > 0.0) {
        return Err(FocalError::BadSample {
            index: 0,
            height_m: f64::NAN,
            width_px: width_m,
        });
    }
    let a: Vec<f64> = samples.iter().map(|&(_, w)| width_m / w).collect();
    let saa: f64 = a.iter().map(|x| x * x).sum();
    let f = samples
        .iter()
        .zip(&a)
        .map(|(&(h, _), x)| h * x)
        .sum::<f64>()
        / saa;
    let residuals: Vec<FocalResidual> = samples
        .iter()
        .zip(&a)
        .enumerate()
        .map(|(i, (&(h, _), x))| FocalResidual {
            frame: i as u64,
            known_height_m: h,
            estimated_height_m: f * x,
            residual_m: f * x - h,
        })
        .collect();
    let n = samples.len();
    let ss: f64 = residuals.iter().map(|r| r.residual_m.powi(2)).sum();
    // Var(f) = s² / Σa², with s² the residual variance (n − 1 dof); undefined for one sample.
    let sigma_px = if n > 1 {
        (ss / (n - 1) as f64 / saa).sqrt()
    } else {
        f64::NAN
    };
    Ok(summarise(f, sigma_px, residuals))
}

fn summarise(focal_px: f64, sigma_px: f64, residuals: Vec<FocalResidual>) -> FocalFit {
    let n = residuals.len().max(1) as f64;
    let rms = (residuals.iter().map(|r| r.residual_m.powi(2)).sum::<f64>() / n).sqrt();
    let rel = (residuals
        .iter()
        .map(|r| (r.residual_m / r.known_height_m).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    FocalFit {
        focal_px,
        sigma_px,
        rms_residual_m: rms,
        rms_relative: rel,
        used: residuals.len(),
        residuals,
    }
}

fn scaled(cam: &PinholeCamera, s: f64) -> PinholeCamera {
    let mut c = *cam;
    c.intrinsics.fx *= s;
    c.intrinsics.fy *= s;
    c
}

/// Fit the focal scale of `cam` (fx and fy together, principal point and distortion kept) so
/// the altitude estimator reproduces the known heights of `frames`, searching 0.5–2× the
/// initial focal. Frames without a known height or without an estimate are skipped. A frame
/// uses its own attitude, else `default_tilt`; frames of unknown tilt are refused
/// ([`FocalError::TiltConfounded`]) unless their boxes pin the tilt at the initial and at the
/// fitted focal.
///
/// Weighted least squares with weights 1/σ² from the estimator at the initial focal (so high
/// frames, whose estimates are noisier, count less); the focal sigma comes from the curvature
/// of the objective, inflated by the reduced chi-square when residuals exceed their sigmas.
pub fn fit_focal(
    frames: &[AltitudeFrame],
    cam: &PinholeCamera,
    default_tilt: &Tilt,
    cfg: &AltitudeConfig,
) -> Result<FocalFit, FocalError> {
    cam.validate().map_err(AltitudeError::from)?;
    let f0 = cam.focal_px();
    let tilt_of = |f: &AltitudeFrame| f.attitude.map(Tilt::Known).unwrap_or(*default_tilt);
    let mut used: Vec<(&AltitudeFrame, f64, f64)> = Vec::new();
    let mut confounded = Vec::new();
    for f in frames {
        let Some(h) = f.known_height_m.filter(|h| h.is_finite() && *h > 0.0) else {
            continue;
        };
        match estimate_altitude_tilt(&f.boxes, cam, &tilt_of(f), cfg) {
            Ok(e) => {
                if e.tilt_sigma_deg.is_some_and(|s| s > MAX_TILT_SIGMA_DEG) {
                    confounded.push(f.frame);
                }
                used.push((f, h, 1.0 / (e.sigma_m * e.sigma_m)));
            }
            Err(AltitudeError::TiltUnidentified { .. }) => confounded.push(f.frame),
            Err(
                AltitudeError::NoUsableBoxes { .. }
                | AltitudeError::TooFewBoxes { .. }
                | AltitudeError::Inconsistent { .. }
                | AltitudeError::TooUncertain { .. },
            ) => {}
            Err(e) => return Err(e.into()),
        }
    }
    if !confounded.is_empty() {
        return Err(FocalError::TiltConfounded {
            frames: confounded,
            limit_deg: MAX_TILT_SIGMA_DEG,
        });
    }
    if used.is_empty() {
        return Err(FocalError::TooFewSamples { got: 0, need: 1 });
    }
    let fits = |s: f64| -> Vec<Option<crate::altitude::AltitudeEstimate>> {
        let c = scaled(cam, s);
        used.iter()
            .map(|(f, _, _)| estimate_altitude_tilt(&f.boxes, &c, &tilt_of(f), cfg).ok())
            .collect()
    };
    let estimates = |s: f64| -> Vec<Option<f64>> {
        fits(s)
            .iter()
            .map(|e| e.as_ref().map(|e| e.height_m))
            .collect()
    };
    let objective = |s: f64| -> f64 {
        estimates(s)
            .iter()
            .zip(&used)
            .map(|(e, (_, h, w))| match e {
                Some(e) => w * (e - h).powi(2),
                // A frame that loses all boxes at this focal is as bad as a 100 % error.
                None => w * h * h,
            })
            .sum()
    };
    // Golden-section search on log(scale): the objective is smooth and unimodal in practice
    // (for a nadir camera every estimate is proportional to f).
    let (mut a, mut b) = (0.5f64.ln(), 2.0f64.ln());
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut x1 = b - g * (b - a);
    let mut x2 = a + g * (b - a);
    let (mut j1, mut j2) = (objective(x1.exp()), objective(x2.exp()));
    for _ in 0..80 {
        if j1 <= j2 {
            b = x2;
            x2 = x1;
            j2 = j1;
            x1 = b - g * (b - a);
            j1 = objective(x1.exp());
        } else {
            a = x1;
            x1 = x2;
            j1 = j2;
            x2 = a + g * (b - a);
            j2 = objective(x2.exp());
        }
        // 1e-6 in log focal is 0.0001 %: far below any focal's real uncertainty.
        if (b - a).abs() < 1e-6 {
            break;
        }
    }
    let s = (0.5 * (a + b)).exp();
    if !(0.5 * 1.001..=2.0 / 1.001).contains(&s) {
        return Err(FocalError::AtSearchEdge {
            focal_px: s * f0,
            lo: 0.5 * f0,
            hi: 2.0 * f0,
        });
    }
    // Curvature by central differences in the scale.
    let ds = 1e-3 * s;
    let (jm, j0, jp) = (objective(s - ds), objective(s), objective(s + ds));
    let curv = (jp - 2.0 * j0 + jm) / (ds * ds);
    let n = used.len();
    let chi2_red = if n > 1 { j0 / (n - 1) as f64 } else { 1.0 };
    let sigma_s = if curv > 0.0 {
        (2.0 / curv * chi2_red.max(1.0)).sqrt()
    } else {
        f64::NAN
    };
    let at_fit = fits(s);
    // The fitted focal moves the tilts the boxes imply: they must still be pinned there.
    let confounded: Vec<u64> = at_fit
        .iter()
        .zip(&used)
        .filter(|(e, (f, _, _))| {
            matches!(tilt_of(f), Tilt::Unknown { .. })
                && e.as_ref()
                    .is_none_or(|e| e.tilt_sigma_deg.is_none_or(|t| t > MAX_TILT_SIGMA_DEG))
        })
        .map(|(_, (f, _, _))| f.frame)
        .collect();
    if !confounded.is_empty() {
        return Err(FocalError::TiltConfounded {
            frames: confounded,
            limit_deg: MAX_TILT_SIGMA_DEG,
        });
    }
    if !(sigma_s.is_finite() && sigma_s <= MAX_FOCAL_SIGMA_REL * s) && n > 1 {
        return Err(FocalError::Unconstrained {
            focal_px: s * f0,
            sigma_px: sigma_s * f0,
            limit_pct: 100.0 * MAX_FOCAL_SIGMA_REL,
        });
    }
    let residuals = at_fit
        .iter()
        .map(|e| e.as_ref().map(|e| e.height_m))
        .collect::<Vec<_>>()
        .iter()
        .zip(&used)
        .filter_map(|(e, (f, h, _))| {
            e.map(|e| FocalResidual {
                frame: f.frame,
                known_height_m: *h,
                estimated_height_m: e,
                residual_m: e - h,
            })
        })
        .collect();
    Ok(summarise(s * f0, sigma_s * f0, residuals))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::altitude::{CameraAttitude, GroundVehicle, obb_of_quad, project_vehicle};

    #[test]
    fn research_style_fit_recovers_focal() {
        // The research's heights; widths as a 1416 px camera sees a 1.85 m car, ±1 px.
        let samples: Vec<(f64, f64)> = [(30.0, 0.6), (36.0, -0.8), (45.0, 0.3)]
            .iter()
            .map(|&(h, e)| (h, 1416.0 * 1.85 / h + e))
            .collect();
        let fit = fit_focal_from_widths(&samples, 1.85).unwrap();
        assert!((fit.focal_px - 1416.0).abs() < 25.0, "{}", fit.focal_px);
        assert!(fit.sigma_px > 0.0 && fit.sigma_px < 40.0);
        assert_eq!(fit.residuals.len(), 3);
        // Residuals are measured, not zero: noise was added.
        assert!(fit.rms_residual_m > 0.05);
        let exact: Vec<(f64, f64)> = [30.0, 36.0, 45.0]
            .iter()
            .map(|&h| (h, 1416.0 * 1.85 / h))
            .collect();
        let fit = fit_focal_from_widths(&exact, 1.85).unwrap();
        assert!((fit.focal_px - 1416.0).abs() < 1e-9);
        assert!(fit.rms_residual_m < 1e-9);
    }

    #[test]
    fn bad_samples_rejected() {
        assert!(matches!(
            fit_focal_from_widths(&[(30.0, 0.0)], 1.85),
            Err(FocalError::BadSample { index: 0, .. })
        ));
        assert!(matches!(
            fit_focal_from_widths(&[], 1.85),
            Err(FocalError::TooFewSamples { .. })
        ));
    }

    #[test]
    fn model_fit_recovers_focal_under_tilt() {
        let truth = PinholeCamera::ideal(1920, 1080, 1416.0, 1416.0, 960.0, 540.0).unwrap();
        let guess = PinholeCamera::ideal(1920, 1080, 1200.0, 1200.0, 960.0, 540.0).unwrap();
        let att = CameraAttitude {
            pitch_from_nadir_rad: 15f64.to_radians(),
            roll_rad: 0.0,
        };
        let frames: Vec<AltitudeFrame> = [30.0, 36.0, 45.0]
            .iter()
            .enumerate()
            .map(|(i, &h)| {
                let boxes = (0..4)
                    .map(|k| {
                        let v = GroundVehicle {
                            forward_m: h * 0.1 + 3.0 * k as f64,
                            left_m: -5.0 + 3.0 * k as f64,
                            length_m: 4.5,
                            width_m: 1.85,
                            plane_height_m: 0.8,
                            yaw_rad: 0.4 * k as f64,
                        };
                        obb_of_quad(&project_vehicle(&truth, &att, h, &v).unwrap(), "car", 0.9)
                            .into()
                    })
                    .collect();
                AltitudeFrame {
                    frame: i as u64,
                    stamp_ns: 0,
                    boxes,
                    attitude: Some(att),
                    known_height_m: Some(h),
                }
            })
            .collect();
        let fit = fit_focal(
            &frames,
            &guess,
            &Tilt::Known(CameraAttitude::NADIR),
            &AltitudeConfig::default(),
        )
        .unwrap();
        assert!((fit.focal_px - 1416.0).abs() < 3.0, "{}", fit.focal_px);
        assert!(fit.rms_residual_m < 0.1, "{}", fit.rms_residual_m);
        assert_eq!(fit.used, 3);
    }
}

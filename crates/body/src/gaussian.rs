//! Learned shape prior: a mixture of Gaussians over torso-normalised COCO-17 skeletons,
//! completing hidden points by the conditional mean given the visible ones.
//!
//! Fitting: each training skeleton is centred on its four torso points and scaled by their RMS
//! distance from that centre; mirrored copies (left/right swapped) double the data. A single
//! Gaussian is fitted by EM with missing data (unlabelled points are integrated out, not
//! zero-filled); with more components, k-means++ on the imputed shapes seeds an EM over the
//! mixture, again with missing data. Covariances shrink toward the pooled one.
//!
//! Completion does not need the torso: the unknown image scale and translation are fitted by
//! generalised least squares of the visible points against each component's mean (flat prior), the
//! hidden points are the conditional mean given the residual, and components are weighted by their
//! evidence (with the scale/translation integrated out). A one-component model is the plain
//! Gaussian prior.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::linalg::{chol_forward, chol_logdet, chol_solve, cholesky, dot};
use crate::rng::SplitMix64;
use crate::skeleton::{Joint, NUM_JOINTS, Skeleton};
use crate::{BodyError, Completer};

const D: usize = 2 * NUM_JOINTS;

/// The deployed prior's parameters (see [`GaussianCompleter::coco`]).
const COCO_PRIOR: &str = include_str!("shape_prior_coco.json");

/// Torso frame of a skeleton: centre of the four torso points and their RMS distance from it.
pub fn torso_frame(s: &Skeleton) -> Option<((f64, f64), f64)> {
    let pts: Option<Vec<_>> = [
        Joint::LeftShoulder,
        Joint::RightShoulder,
        Joint::LeftHip,
        Joint::RightHip,
    ]
    .iter()
    .map(|j| s.get(*j))
    .collect();
    let pts = pts?;
    let cx = pts.iter().map(|p| p.x).sum::<f64>() / 4.0;
    let cy = pts.iter().map(|p| p.y).sum::<f64>() / 4.0;
    let ms = pts
        .iter()
        .map(|p| (p.x - cx).powi(2) + (p.y - cy).powi(2))
        .sum::<f64>()
        / 4.0;
    let scale = ms.sqrt();
    (scale > 1e-6 && scale.is_finite()).then_some(((cx, cy), scale))
}

/// One mixture component (normalised coordinates, `[x0, y0, x1, y1, ...]` in COCO order).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Component {
    /// Mixing weight.
    pub weight: f64,
    /// Mean shape (34 values).
    pub mean: Vec<f64>,
    /// Covariance, row-major 34 x 34.
    pub cov: Vec<f64>,
}

/// A fitted shape prior; serialisable so a service can embed one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShapeModel {
    /// Mixture components (one: plain Gaussian prior).
    pub components: Vec<Component>,
    /// Variance added to visible points (normalised units squared): keypoint noise.
    pub obs_noise: f64,
    /// Exponent on the component evidence (1 = Bayes; < 1 softens an over-confident posterior).
    pub temperature: f64,
    /// Standard deviation (normalised units) at which a completed point's confidence is 1/e.
    pub conf_scale: f64,
    /// Shapes are stored upright (torso axis up); completion estimates the in-plane rotation of the
    /// visible points (similarity least squares), so lying or tilted persons get the same prior.
    #[serde(default)]
    pub upright: bool,
}

/// Options of [`ShapeModel::fit`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitOptions {
    /// Mixture components.
    pub components: usize,
    /// EM iterations (per stage).
    pub em_iters: usize,
    /// Pseudo-count pulling each component covariance toward the pooled one.
    pub shrinkage: f64,
    /// Variance floor added to every covariance diagonal.
    pub min_var: f64,
    /// See [`ShapeModel::obs_noise`].
    pub obs_noise: f64,
    /// See [`ShapeModel::temperature`].
    pub temperature: f64,
    /// Seed of the k-means++ initialisation.
    pub seed: u64,
    /// Fit in an upright frame (torso axis turned to image up) and estimate the rotation at
    /// completion time; see [`ShapeModel::upright`].
    pub upright: bool,
}

impl FitOptions {
    /// A plain Gaussian prior.
    pub fn gaussian() -> Self {
        FitOptions {
            components: 1,
            em_iters: 15,
            shrinkage: 0.0,
            min_var: 1e-4,
            obs_noise: 1e-3,
            temperature: 1.0,
            seed: 1,
            upright: false,
        }
    }

    /// The mixture used as the crate's best learned completer.
    pub fn mixture() -> Self {
        FitOptions {
            components: 8,
            em_iters: 4,
            shrinkage: 40.0,
            temperature: 0.5,
            ..Self::gaussian()
        }
    }
}

struct Sample {
    x: [f64; D],
    mask: u32,
}

fn obs_dims(mask: u32) -> (Vec<usize>, Vec<usize>) {
    let (mut o, mut m) = (Vec::new(), Vec::new());
    for j in 0..NUM_JOINTS {
        let v = if mask & (1 << j) != 0 { &mut o } else { &mut m };
        v.push(2 * j);
        v.push(2 * j + 1);
    }
    (o, m)
}

/// Cholesky factor (lower, row-major) of the visible block `Sigma_oo + noise I` of a component;
/// `None` when it is not positive definite.
fn visible_factor(c: &Component, o: &[usize], noise: f64) -> Option<Vec<f64>> {
    let no = o.len();
    let mut l = vec![0.0; no * no];
    for (a, &i) in o.iter().enumerate() {
        for (b, &k) in o.iter().enumerate() {
            l[a * no + b] = c.cov[i * D + k];
        }
        l[a * no + a] += noise;
    }
    cholesky(&mut l, no).then_some(l)
}

/// Conditional of a Gaussian on an observed set (training E-step, known frame).
struct Cond {
    o: Vec<usize>,
    m: Vec<usize>,
    l: Vec<f64>,
    logdet: f64,
    /// Sigma_mm - Sigma_mo C^-1 Sigma_om, m x m.
    ccov: Vec<f64>,
}

fn condition(c: &Component, mask: u32, noise: f64) -> Option<Cond> {
    let (o, m) = obs_dims(mask);
    let (no, nm) = (o.len(), m.len());
    let l = visible_factor(c, &o, noise)?;
    let logdet = chol_logdet(&l, no);
    // V = L^-1 Sigma_om (one forward solve per missing dim); Sigma_mo C^-1 Sigma_om = V^T V.
    let mut v = vec![0.0; nm * no];
    for (b, &kk) in m.iter().enumerate() {
        let col = &mut v[b * no..(b + 1) * no];
        for (a, &i) in o.iter().enumerate() {
            col[a] = c.cov[i * D + kk];
        }
        chol_forward(&l, no, col);
    }
    let mut ccov = vec![0.0; nm * nm];
    for a2 in 0..nm {
        for b in a2..nm {
            let s = dot(&v[a2 * no..(a2 + 1) * no], &v[b * no..(b + 1) * no]);
            let val = c.cov[m[a2] * D + m[b]] - s;
            ccov[a2 * nm + b] = val;
            ccov[b * nm + a2] = val;
        }
    }
    Some(Cond {
        o,
        m,
        l,
        logdet,
        ccov,
    })
}

impl ShapeModel {
    /// Fits the prior on annotated skeletons (those with all four torso points and at least eight
    /// located points are used).
    pub fn fit(train: &[Skeleton], opts: &FitOptions) -> Result<ShapeModel, BodyError> {
        let mut samples = Vec::new();
        for s in train {
            if s.located_count() < 8 {
                continue;
            }
            let Some(((cx, cy), sc)) = torso_frame(s) else {
                continue;
            };
            for flip in [false, true] {
                let s2 = if flip { s.flipped(cx) } else { s.clone() };
                let mut x = [0.0; D];
                let mut mask = 0u32;
                // Rotation that turns the hip-to-shoulder axis to image up (-y).
                let (c, sn) = match (
                    s2.midpoint(Joint::LeftShoulder, Joint::RightShoulder),
                    s2.midpoint(Joint::LeftHip, Joint::RightHip),
                ) {
                    (Some(a), Some(b))
                        if opts.upright && (a.0 - b.0).hypot(a.1 - b.1) > 1e-3 * sc =>
                    {
                        let d = -std::f64::consts::FRAC_PI_2 - (a.1 - b.1).atan2(a.0 - b.0);
                        (d.cos(), d.sin())
                    }
                    _ => (1.0, 0.0),
                };
                for (j, p) in s2.located() {
                    let (u, v) = ((p.x - cx) / sc, (p.y - cy) / sc);
                    x[2 * j.index()] = c * u - sn * v;
                    x[2 * j.index() + 1] = sn * u + c * v;
                    mask |= 1 << j.index();
                }
                samples.push(Sample { x, mask });
            }
        }
        let k = opts.components.max(1);
        let need = 20 * k;
        if samples.len() < need {
            return Err(BodyError::NotEnoughData {
                what: "shape model",
                have: samples.len(),
                need,
            });
        }
        // Single Gaussian init: per-dimension observed mean and variance.
        let mut mean = vec![0.0; D];
        let mut var = vec![0.0f64; D];
        let mut cnt = vec![0.0f64; D];
        for s in &samples {
            for d in 0..D {
                if s.mask & (1 << (d / 2)) != 0 {
                    mean[d] += s.x[d];
                    cnt[d] += 1.0;
                }
            }
        }
        for d in 0..D {
            mean[d] /= cnt[d].max(1.0);
        }
        for s in &samples {
            for d in 0..D {
                if s.mask & (1 << (d / 2)) != 0 {
                    var[d] += (s.x[d] - mean[d]).powi(2);
                }
            }
        }
        let mut cov = vec![0.0; D * D];
        for d in 0..D {
            cov[d * D + d] = (var[d] / cnt[d].max(1.0)).max(1e-2);
        }
        let mut model = ShapeModel {
            components: vec![Component {
                weight: 1.0,
                mean,
                cov,
            }],
            obs_noise: opts.obs_noise,
            temperature: opts.temperature,
            conf_scale: 0.5,
            upright: opts.upright,
        };
        let groups = group_by_mask(&samples);
        let single = FitOptions {
            shrinkage: 0.0,
            ..opts.clone()
        };
        for _ in 0..opts.em_iters {
            model.em_step(&samples, &groups, &single, None)?;
        }
        if k == 1 {
            return Ok(model);
        }
        let pooled = model.components[0].cov.clone();
        // Impute with the single Gaussian, then k-means++ for the initial partition.
        let imputed = model.impute(&samples, &groups)?;
        let assign = kmeans(&imputed, k, opts.seed, 20);
        let mut comps = Vec::new();
        for c in 0..k {
            let members: Vec<&[f64; D]> = imputed
                .iter()
                .zip(&assign)
                .filter(|(_, a)| **a == c)
                .map(|(x, _)| x)
                .collect();
            let n = members.len().max(1) as f64;
            let mut mu = vec![0.0; D];
            for x in &members {
                for d in 0..D {
                    mu[d] += x[d] / n;
                }
            }
            let mut cv = vec![0.0; D * D];
            for x in &members {
                for a in 0..D {
                    for b in 0..D {
                        cv[a * D + b] += (x[a] - mu[a]) * (x[b] - mu[b]);
                    }
                }
            }
            for i in 0..D * D {
                cv[i] =
                    (cv[i] + opts.shrinkage.max(1.0) * pooled[i]) / (n + opts.shrinkage.max(1.0));
            }
            comps.push(Component {
                weight: n / imputed.len() as f64,
                mean: mu,
                cov: cv,
            });
        }
        model.components = comps;
        for _ in 0..opts.em_iters {
            model.em_step(&samples, &groups, opts, Some(&pooled))?;
        }
        Ok(model)
    }

    fn impute(
        &self,
        samples: &[Sample],
        groups: &BTreeMap<u32, Vec<usize>>,
    ) -> Result<Vec<[f64; D]>, BodyError> {
        let c = &self.components[0];
        let mut out: Vec<[f64; D]> = samples.iter().map(|s| s.x).collect();
        for (&mask, idx) in groups {
            let cd = condition(c, mask, self.obs_noise).ok_or_else(|| {
                BodyError::InvalidModel("covariance not positive definite".into())
            })?;
            for &i in idx {
                let (xm, _) = cond_mean(c, &cd, &samples[i].x);
                for (a, &d) in cd.m.iter().enumerate() {
                    out[i][d] = xm[a];
                }
            }
        }
        Ok(out)
    }

    fn em_step(
        &mut self,
        samples: &[Sample],
        groups: &BTreeMap<u32, Vec<usize>>,
        opts: &FitOptions,
        pooled: Option<&[f64]>,
    ) -> Result<(), BodyError> {
        let k = self.components.len();
        let n = samples.len();
        // E-step: responsibilities, imputed vectors and conditional covariances per component.
        let mut logp = vec![0.0; n * k];
        let mut xhat: Vec<Vec<[f64; D]>> = vec![vec![[0.0; D]; n]; k];
        let mut conds: Vec<BTreeMap<u32, Cond>> = (0..k).map(|_| BTreeMap::new()).collect();
        for (c, comp) in self.components.iter().enumerate() {
            for (&mask, idx) in groups {
                let cd = condition(comp, mask, self.obs_noise).ok_or_else(|| {
                    BodyError::InvalidModel("covariance not positive definite".into())
                })?;
                for &i in idx {
                    let (xm, quad) = cond_mean(comp, &cd, &samples[i].x);
                    logp[i * k + c] = comp.weight.max(1e-300).ln() - 0.5 * (quad + cd.logdet);
                    let mut v = samples[i].x;
                    for (a, &d) in cd.m.iter().enumerate() {
                        v[d] = xm[a];
                    }
                    xhat[c][i] = v;
                }
                conds[c].insert(mask, cd);
            }
        }
        let mut resp = vec![0.0; n * k];
        for i in 0..n {
            let row = &logp[i * k..(i + 1) * k];
            let mx = row.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let z: f64 = row.iter().map(|v| (v - mx).exp()).sum();
            for c in 0..k {
                resp[i * k + c] = (row[c] - mx).exp() / z;
            }
        }
        // M-step.
        for c in 0..k {
            let nk: f64 = (0..n).map(|i| resp[i * k + c]).sum::<f64>().max(1e-9);
            let mut mu = vec![0.0; D];
            for i in 0..n {
                let r = resp[i * k + c];
                for d in 0..D {
                    mu[d] += r * xhat[c][i][d];
                }
            }
            for v in &mut mu {
                *v /= nk;
            }
            let mut cv = vec![0.0; D * D];
            for (&mask, idx) in groups {
                let cd = &conds[c][&mask];
                let nm = cd.m.len();
                let mut rsum = 0.0;
                for &i in idx {
                    let r = resp[i * k + c];
                    rsum += r;
                    // Negligible responsibilities change nothing but cost D^2 each.
                    if r < 1e-6 {
                        continue;
                    }
                    let x = &xhat[c][i];
                    let mut dx = [0.0; D];
                    for a in 0..D {
                        dx[a] = x[a] - mu[a];
                    }
                    for a in 0..D {
                        let da = r * dx[a];
                        let row = &mut cv[a * D..(a + 1) * D];
                        for b in a..D {
                            row[b] += da * dx[b];
                        }
                    }
                }
                for (a, &ia) in cd.m.iter().enumerate() {
                    for (b, &ib) in cd.m.iter().enumerate() {
                        cv[ia * D + ib] += rsum * cd.ccov[a * nm + b];
                    }
                }
            }
            for a in 0..D {
                for b in 0..a {
                    cv[a * D + b] = cv[b * D + a];
                }
            }
            let lam = if pooled.is_some() {
                opts.shrinkage
            } else {
                0.0
            };
            for i in 0..D * D {
                let p = pooled.map_or(0.0, |p| p[i]);
                cv[i] = (cv[i] + lam * p) / (nk + lam);
            }
            for d in 0..D {
                cv[d * D + d] += opts.min_var;
            }
            self.components[c] = Component {
                weight: nk / n as f64,
                mean: mu,
                cov: cv,
            };
        }
        Ok(())
    }

    /// Checks dimensions and values of a (deserialised) model.
    pub fn validate(&self) -> Result<(), BodyError> {
        if self.components.is_empty() {
            return Err(BodyError::InvalidModel("no components".into()));
        }
        for (i, c) in self.components.iter().enumerate() {
            if c.mean.len() != D || c.cov.len() != D * D {
                return Err(BodyError::InvalidModel(format!(
                    "component {i}: mean has {} values and covariance {}, expected {D} and {}",
                    c.mean.len(),
                    c.cov.len(),
                    D * D
                )));
            }
            if !(c.weight.is_finite() && c.weight > 0.0)
                || c.mean.iter().chain(&c.cov).any(|v| !v.is_finite())
            {
                return Err(BodyError::InvalidModel(format!(
                    "component {i}: non-finite values or weight {}",
                    c.weight
                )));
            }
            let mut l = c.cov.clone();
            if !cholesky(&mut l, D) {
                return Err(BodyError::InvalidModel(format!(
                    "component {i}: covariance not positive definite"
                )));
            }
        }
        for (name, v) in [
            ("obs_noise", self.obs_noise),
            ("temperature", self.temperature),
            ("conf_scale", self.conf_scale),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(BodyError::InvalidModel(format!(
                    "{name} = {v} must be positive"
                )));
            }
        }
        Ok(())
    }

    /// Completes a skeleton: hidden points get the mixture's conditional mean, `None` if fewer than
    /// two points are located or no component gives a valid alignment. `cache` memoises the
    /// per-pattern work of a model stored in the image frame (upright models align per call).
    fn complete_points(
        &self,
        s: &Skeleton,
        cache: Option<&PatternCache>,
    ) -> Option<Vec<(Joint, f64, f64, f64)>> {
        let mut mask = 0u32;
        let mut x = [0.0; D];
        for (j, p) in s.located() {
            mask |= 1 << j.index();
            x[2 * j.index()] = p.x;
            x[2 * j.index() + 1] = p.y;
        }
        if mask.count_ones() < 2 || mask.count_ones() as usize == NUM_JOINTS {
            return None;
        }
        let make = || {
            self.components
                .iter()
                .map(|c| pattern(c, mask, self.obs_noise))
                .collect::<Vec<_>>()
        };
        let patterns: Option<Arc<[Option<Pattern>]>> = match (self.upright, cache) {
            (true, _) => None,
            (false, Some(cache)) => Some(cache.get_or_insert(mask, make)),
            (false, None) => Some(make().into()),
        };
        let single = self.components.len() == 1;
        let run = |i: usize, comp: &Component| match &patterns {
            Some(p) => p.get(i)?.as_ref().and_then(|p| apply(comp, p, &x, !single)),
            None => rotated_align(comp, mask, &x, self.obs_noise),
        };
        let mut results = Vec::with_capacity(self.components.len());
        for (i, comp) in self.components.iter().enumerate() {
            if let Some(r) = run(i, comp) {
                results.push((comp, r));
            }
        }
        if results.is_empty() {
            return None;
        }
        let mx = results
            .iter()
            .map(|r| r.1.logev)
            .fold(f64::NEG_INFINITY, f64::max);
        // Posterior weight: mixing weight times the tempered evidence.
        let w: Vec<f64> = results
            .iter()
            .map(|(c, r)| c.weight * (self.temperature * (r.logev - mx)).exp())
            .collect();
        let z: f64 = w.iter().sum();
        if !(z.is_finite() && z > 0.0) {
            return None;
        }
        let (results, w): (Vec<_>, Vec<_>) = results
            .into_iter()
            .zip(w)
            .filter(|(_, wi)| wi / z >= 1e-3)
            .map(|((_, r), wi)| (r, wi))
            .unzip();
        let z: f64 = w.iter().sum();
        if results.is_empty() || z.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let (_, m) = obs_dims(mask);
        let mut out = Vec::new();
        for (a, pair) in m.chunks(2).enumerate() {
            let j = Joint::from_index(pair[0] / 2)?;
            let (mut px, mut py) = (0.0, 0.0);
            for (r, wi) in results.iter().zip(&w) {
                px += wi / z * r.xm[2 * a];
                py += wi / z * r.xm[2 * a + 1];
            }
            // Mixture variance in normalised units: within-component plus between-component spread.
            let mut var = 0.0;
            for (r, wi) in results.iter().zip(&w) {
                let dx = (r.xm[2 * a] - px) / r.scale;
                let dy = (r.xm[2 * a + 1] - py) / r.scale;
                var += wi / z * (r.var[a] + 0.5 * (dx * dx + dy * dy));
            }
            let conf = (-var.max(0.0).sqrt() / self.conf_scale).exp();
            out.push((j, px, py, conf));
        }
        Some(out)
    }
}

/// Result of aligning the visible points to one component.
struct Aligned {
    xm: Vec<f64>,
    var: Vec<f64>,
    scale: f64,
    logev: f64,
}

/// Everything of the alignment to one component that depends only on which points are visible,
/// not where they are. A robot's detections repeat a few visibility patterns, so the server
/// computes this once per pattern (see [`PatternCache`]) and a completion is then a handful of
/// matrix-vector products instead of a 34 x 34 factorisation.
struct Pattern {
    o: Vec<usize>,
    m: Vec<usize>,
    /// `C^-1` with `C = Sigma_oo + noise I` (no x no).
    cinv: Vec<f64>,
    /// `(A^T C^-1 A)^-1 A^T C^-1` (3 x no): scale and translation are `proj x_o`.
    proj: Vec<f64>,
    /// `Sigma_mo C^-1` (nm x no): the conditional mean's gain on the residual.
    gain: Vec<f64>,
    /// Conditional variance per hidden joint (normalised units, mean of x and y).
    var: Vec<f64>,
    /// `log det C + log det (A^T C^-1 A)`: the pattern's part of the evidence.
    logdet: f64,
}

impl Pattern {
    /// Floats held, for the cache's memory budget.
    fn floats(&self) -> usize {
        self.cinv.len() + self.proj.len() + self.gain.len() + self.var.len() + self.o.len() * 2
    }
}

fn pattern(c: &Component, mask: u32, noise: f64) -> Option<Pattern> {
    let (o, m) = obs_dims(mask);
    let (no, nm) = (o.len(), m.len());
    let l = visible_factor(c, &o, noise)?;
    let mut cinv = vec![0.0; no * no];
    let mut e = vec![0.0; no];
    for a in 0..no {
        e.fill(0.0);
        e[a] = 1.0;
        chol_solve(&l, no, &mut e);
        cinv[a * no..(a + 1) * no].copy_from_slice(&e);
    }
    // Design columns: scale (mean shape), x translation, y translation.
    let mut cols: [Vec<f64>; 3] = [vec![0.0; no], vec![0.0; no], vec![0.0; no]];
    for (a, &i) in o.iter().enumerate() {
        cols[0][a] = c.mean[i];
        cols[1][a] = if i % 2 == 0 { 1.0 } else { 0.0 };
        cols[2][a] = if i % 2 == 1 { 1.0 } else { 0.0 };
    }
    let mut cinv_cols = cols.clone();
    for col in &mut cinv_cols {
        chol_solve(&l, no, col);
    }
    let mut g = [0.0; 9];
    for r in 0..3 {
        for s in 0..3 {
            g[r * 3 + s] = dot(&cols[r], &cinv_cols[s]);
        }
    }
    let mut gl = g.to_vec();
    if !cholesky(&mut gl, 3) {
        return None;
    }
    let mut proj = vec![0.0; 3 * no];
    for a in 0..no {
        let mut v = [cinv_cols[0][a], cinv_cols[1][a], cinv_cols[2][a]];
        chol_solve(&gl, 3, &mut v);
        for r in 0..3 {
            proj[r * no + a] = v[r];
        }
    }
    let mut gain = vec![0.0; nm * no];
    let mut var = vec![0.0; nm / 2];
    let mut col = vec![0.0; no];
    for (b, &mi) in m.iter().enumerate() {
        let row = &c.cov[mi * D..(mi + 1) * D];
        let gb = &mut gain[b * no..(b + 1) * no];
        for (a, &i) in o.iter().enumerate() {
            col[a] = row[i];
        }
        for (a2, gv) in gb.iter_mut().enumerate() {
            *gv = dot(&col, &cinv[a2 * no..(a2 + 1) * no]);
        }
        chol_forward(&l, no, &mut col);
        var[b / 2] += (c.cov[mi * D + mi] - dot(&col, &col)).max(0.0) / 2.0;
    }
    let logdet = chol_logdet(&l, no) + chol_logdet(&gl, 3);
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    (finite(&cinv) && finite(&proj) && finite(&gain) && logdet.is_finite()).then_some(Pattern {
        o,
        m,
        cinv,
        proj,
        gain,
        var,
        logdet,
    })
}

/// Aligns the visible points of `x` to a component through its pattern precomputation: scale
/// and translation by generalised least squares, hidden points by the conditional mean, and the
/// evidence with scale and translation integrated out.
/// `evidence` false skips the evidence (a one-component model needs no posterior weight):
/// `logev` is then 0.
fn apply(c: &Component, p: &Pattern, x: &[f64; D], evidence: bool) -> Option<Aligned> {
    let no = p.o.len();
    let xo: Vec<f64> = p.o.iter().map(|&i| x[i]).collect();
    let theta: [f64; 3] = std::array::from_fn(|r| dot(&p.proj[r * no..(r + 1) * no], &xo));
    let (alpha, tx, ty) = (theta[0], theta[1], theta[2]);
    if !(alpha.is_finite() && alpha > 1e-9 && tx.is_finite() && ty.is_finite()) {
        return None;
    }
    let resid: Vec<f64> =
        p.o.iter()
            .zip(&xo)
            .map(|(&i, &xi)| xi - alpha * c.mean[i] - if i % 2 == 0 { tx } else { ty })
            .collect();
    let logev = if evidence {
        let resid_q: f64 = (0..no)
            .map(|a| resid[a] * dot(&p.cinv[a * no..(a + 1) * no], &resid))
            .sum();
        let a2 = alpha * alpha;
        -0.5 * (resid_q / a2 + (no as f64 - 3.0) * a2.ln() + p.logdet)
    } else {
        0.0
    };
    let xm: Vec<f64> =
        p.m.iter()
            .enumerate()
            .map(|(b, &mi)| {
                let t = if mi % 2 == 0 { tx } else { ty };
                alpha * c.mean[mi] + t + dot(&p.gain[b * no..(b + 1) * no], &resid)
            })
            .collect();
    if xm.iter().any(|v| !v.is_finite()) || !logev.is_finite() {
        return None;
    }
    Some(Aligned {
        xm,
        var: p.var.clone(),
        scale: alpha,
        logev,
    })
}

fn align_and_condition(c: &Component, mask: u32, x: &[f64; D], noise: f64) -> Option<Aligned> {
    apply(c, &pattern(c, mask, noise)?, x, true)
}

/// Pattern precomputations of one model's components, shared by every completion that sees the
/// same visible points. Bounded by [`PatternCache::MAX_FLOATS`]: past it, completions compute
/// the pattern afresh (same result, slower) instead of growing, so a source that sends every
/// possible pattern cannot exhaust memory.
#[derive(Default)]
pub struct PatternCache {
    map: std::sync::Mutex<HashMap<u32, Arc<[Option<Pattern>]>>>,
    floats: std::sync::atomic::AtomicUsize,
}

impl PatternCache {
    /// Memory budget: 2^21 floats (16 MiB), a few hundred patterns of the plain Gaussian prior.
    pub const MAX_FLOATS: usize = 1 << 21;

    /// Patterns cached now.
    pub fn len(&self) -> usize {
        self.map.lock().map_or(0, |m| m.len())
    }

    /// True when nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn get_or_insert(
        &self,
        mask: u32,
        make: impl FnOnce() -> Vec<Option<Pattern>>,
    ) -> Arc<[Option<Pattern>]> {
        use std::sync::atomic::Ordering;
        if let Some(p) = self.map.lock().ok().and_then(|m| m.get(&mask).cloned()) {
            return p;
        }
        let p: Arc<[Option<Pattern>]> = make().into();
        let size: usize = p.iter().flatten().map(Pattern::floats).sum();
        if self.floats.load(Ordering::Relaxed) + size <= Self::MAX_FLOATS
            && let Ok(mut m) = self.map.lock()
            && m.insert(mask, p.clone()).is_none()
        {
            self.floats.fetch_add(size, Ordering::Relaxed);
        }
        p
    }
}

impl Clone for PatternCache {
    /// A clone starts empty: the cache is derived data, rebuilt on use.
    fn clone(&self) -> Self {
        PatternCache::default()
    }
}

impl std::fmt::Debug for PatternCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PatternCache")
            .field("patterns", &self.len())
            .finish()
    }
}

/// Similarity least squares of the visible points against the component mean: in-plane angle.
fn rotation_of(c: &Component, mask: u32, x: &[f64; D], noise: f64) -> Option<f64> {
    let (o, _) = obs_dims(mask);
    let no = o.len();
    let l = visible_factor(c, &o, noise)?;
    // Columns: a * mean, b * (mean rotated by 90 degrees), x and y translation.
    let mut cols = vec![vec![0.0; no]; 4];
    for (a, &i) in o.iter().enumerate() {
        let (mx, my) = (c.mean[i - i % 2], c.mean[i - i % 2 + 1]);
        let even = i % 2 == 0;
        cols[0][a] = if even { mx } else { my };
        cols[1][a] = if even { -my } else { mx };
        cols[2][a] = if even { 1.0 } else { 0.0 };
        cols[3][a] = if even { 0.0 } else { 1.0 };
    }
    let mut cinv = cols.clone();
    for col in &mut cinv {
        chol_solve(&l, no, col);
    }
    let mut g = vec![0.0; 16];
    let mut h = vec![0.0; 4];
    for r in 0..4 {
        for s in 0..4 {
            g[r * 4 + s] = cols[r].iter().zip(&cinv[s]).map(|(u, v)| u * v).sum();
        }
        h[r] = o.iter().zip(&cinv[r]).map(|(&i, v)| x[i] * v).sum();
    }
    let th = crate::linalg::solve_spd(&g, &h, 4)?;
    let phi = th[1].atan2(th[0]);
    phi.is_finite().then_some(phi)
}

/// Estimates the rotation, de-rotates the visible points about their centroid, completes in the
/// upright frame and rotates the result back.
fn rotated_align(c: &Component, mask: u32, x: &[f64; D], noise: f64) -> Option<Aligned> {
    let (o, m) = obs_dims(mask);
    let n = (o.len() / 2) as f64;
    let cx = o.iter().filter(|i| *i % 2 == 0).map(|&i| x[i]).sum::<f64>() / n;
    let cy = o.iter().filter(|i| *i % 2 == 1).map(|&i| x[i]).sum::<f64>() / n;
    let rot = |x: &mut [f64; D], dims: &[usize], ang: f64| {
        let (cs, sn) = (ang.cos(), ang.sin());
        for p in dims.chunks(2) {
            let (u, v) = (x[p[0]] - cx, x[p[1]] - cy);
            x[p[0]] = cx + cs * u - sn * v;
            x[p[1]] = cy + sn * u + cs * v;
        }
    };
    let mut xr = *x;
    let mut phi = 0.0;
    // Two rounds: the second corrects the first for the unrotated covariance it used.
    for _ in 0..2 {
        let d = rotation_of(c, mask, &xr, noise)?;
        phi += d;
        xr = *x;
        rot(&mut xr, &o, -phi);
    }
    let mut r = align_and_condition(c, mask, &xr, noise)?;
    let mut full = [0.0; D];
    for (a, &mi) in m.iter().enumerate() {
        full[mi] = r.xm[a];
    }
    rot(&mut full, &m, phi);
    for (a, &mi) in m.iter().enumerate() {
        r.xm[a] = full[mi];
    }
    Some(r)
}

/// Conditional mean of the missing dims and the Mahalanobis term of the observed ones.
fn cond_mean(c: &Component, cd: &Cond, x: &[f64; D]) -> (Vec<f64>, f64) {
    let no = cd.o.len();
    let r: Vec<f64> = cd.o.iter().map(|&i| x[i] - c.mean[i]).collect();
    let mut a = r.clone();
    chol_solve(&cd.l, no, &mut a);
    let quad = dot(&r, &a);
    let mut xm = Vec::with_capacity(cd.m.len());
    for &mi in &cd.m {
        let row = &c.cov[mi * D..(mi + 1) * D];
        let mut s = c.mean[mi];
        for t in 0..no {
            s += row[cd.o[t]] * a[t];
        }
        xm.push(s);
    }
    (xm, quad)
}

fn group_by_mask(samples: &[Sample]) -> BTreeMap<u32, Vec<usize>> {
    let mut g: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, s) in samples.iter().enumerate() {
        g.entry(s.mask).or_default().push(i);
    }
    g
}

fn kmeans(x: &[[f64; D]], k: usize, seed: u64, iters: usize) -> Vec<usize> {
    let d2 =
        |a: &[f64; D], b: &[f64; D]| a.iter().zip(b).map(|(u, v)| (u - v).powi(2)).sum::<f64>();
    let mut rng = SplitMix64::new(seed);
    let mut centres: Vec<[f64; D]> = vec![x[rng.index(x.len())]];
    while centres.len() < k {
        let dist: Vec<f64> = x
            .iter()
            .map(|p| {
                centres
                    .iter()
                    .map(|c| d2(p, c))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let total: f64 = dist.iter().sum();
        let mut t = rng.uniform() * total;
        let mut pick = x.len() - 1;
        for (i, d) in dist.iter().enumerate() {
            t -= d;
            if t <= 0.0 {
                pick = i;
                break;
            }
        }
        centres.push(x[pick]);
    }
    let mut assign = vec![0; x.len()];
    for _ in 0..iters {
        for (i, p) in x.iter().enumerate() {
            assign[i] = (0..k)
                .min_by(|&a, &b| d2(p, &centres[a]).total_cmp(&d2(p, &centres[b])))
                .unwrap_or(0);
        }
        for (c, centre) in centres.iter_mut().enumerate() {
            let members: Vec<&[f64; D]> = x
                .iter()
                .zip(&assign)
                .filter(|(_, a)| **a == c)
                .map(|(p, _)| p)
                .collect();
            if members.is_empty() {
                continue;
            }
            let n = members.len() as f64;
            *centre = [0.0; D];
            for p in members {
                for d in 0..D {
                    centre[d] += p[d] / n;
                }
            }
        }
    }
    assign
}

/// Completer backed by one [`ShapeModel`] or an equal-weight ensemble of several (the hidden
/// points are the average of the members' conditional means).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GaussianCompleter {
    /// The priors (at least one).
    pub models: Vec<ShapeModel>,
    /// Name shown in reports.
    pub name: String,
    /// One pattern cache per model, made on first use (a deserialised completer gets them too).
    #[serde(skip)]
    caches: std::sync::OnceLock<Vec<PatternCache>>,
}

impl GaussianCompleter {
    /// Wraps a model after validating it.
    pub fn new(model: ShapeModel, name: impl Into<String>) -> Result<Self, BodyError> {
        Self::ensemble(vec![model], name)
    }

    /// Equal-weight ensemble of models, validated.
    pub fn ensemble(models: Vec<ShapeModel>, name: impl Into<String>) -> Result<Self, BodyError> {
        if models.is_empty() {
            return Err(BodyError::InvalidModel("ensemble without models".into()));
        }
        for m in &models {
            m.validate()?;
        }
        Ok(GaussianCompleter {
            models,
            name: name.into(),
            caches: std::sync::OnceLock::new(),
        })
    }

    /// The plain Gaussian prior fitted on the even-id (fitting) half of the COCO keypoint slice,
    /// the completer the server deploys (`src/shape_prior_coco.json`, written by `cargo run
    /// --release -p sarmap-body --example fit_models -- FILE gaussian`). The evaluation's odd-id
    /// half was not used to fit it, so `sarmap eval keypoints`' "gaussian prior" row is its
    /// held-out accuracy.
    pub fn coco() -> Self {
        #[allow(clippy::expect_used)]
        let model: ShapeModel = serde_json::from_str(COCO_PRIOR)
            .expect("built-in shape_prior_coco.json parses (tested)");
        #[allow(clippy::expect_used)]
        Self::new(model, "gaussian prior (COCO)").expect("built-in prior is valid (tested)")
    }

    /// Visibility patterns cached so far, over all models.
    pub fn cached_patterns(&self) -> usize {
        self.caches
            .get()
            .map_or(0, |c| c.iter().map(PatternCache::len).sum())
    }

    /// Completes without the pattern caches: the reference the cached path must equal.
    pub fn complete_uncached(&self, skeleton: &Skeleton) -> Skeleton {
        self.complete_with(skeleton, None)
    }

    fn complete_with(&self, skeleton: &Skeleton, caches: Option<&[PatternCache]>) -> Skeleton {
        let mut out = skeleton.clone();
        let mut acc = [(0.0, 0.0, 0.0, 0usize); NUM_JOINTS];
        for (i, m) in self.models.iter().enumerate() {
            let cache = caches.and_then(|c| c.get(i));
            for (j, x, y, c) in m.complete_points(skeleton, cache).unwrap_or_default() {
                let a = &mut acc[j.index()];
                *a = (a.0 + x, a.1 + y, a.2 + c, a.3 + 1);
            }
        }
        for (j, a) in Joint::ALL.iter().zip(acc) {
            if a.3 > 0 {
                let n = a.3 as f64;
                // A non-finite result leaves the point missing rather than inventing one.
                let _ = out.set_completed(*j, a.0 / n, a.1 / n, a.2 / n);
            }
        }
        out
    }
}

impl Completer for GaussianCompleter {
    fn name(&self) -> &str {
        &self.name
    }

    fn complete(&self, skeleton: &Skeleton) -> Skeleton {
        let caches = self.caches.get_or_init(|| {
            self.models
                .iter()
                .map(|_| PatternCache::default())
                .collect()
        });
        self.complete_with(skeleton, Some(caches))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PointStatus;
    use crate::body3d::{Posture, synthetic_view};
    use crate::rules::{RuleCompleter, RuleTable};

    fn views(n: usize, seed: u64) -> Vec<Skeleton> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .filter_map(|_| {
                synthetic_view(&mut rng, Posture::Standing, (0.0, 20.0)).map(|v| v.skeleton)
            })
            .collect()
    }

    fn head_error(c: &dyn Completer, test: &[Skeleton]) -> f64 {
        let head = [
            Joint::Nose,
            Joint::LeftEye,
            Joint::RightEye,
            Joint::LeftEar,
            Joint::RightEar,
        ];
        let mut e = 0.0;
        for s in test {
            let mut inp = s.clone();
            for j in head {
                inp.set_missing(j);
            }
            let out = c.complete(&inp);
            let torso = torso_frame(s).unwrap().1;
            for j in head {
                let (p, t) = (out.get(j).unwrap(), s.get(j).unwrap());
                e += (p.x - t.x).hypot(p.y - t.y) / torso;
            }
        }
        e / (test.len() * head.len()) as f64
    }

    #[test]
    fn fitted_prior_beats_convex_rules_on_held_out_synthetic_people() {
        let train = views(200, 1);
        let test = views(50, 2);
        let g = GaussianCompleter::new(
            ShapeModel::fit(&train, &FitOptions::gaussian()).unwrap(),
            "g",
        )
        .unwrap();
        let mix = GaussianCompleter::new(
            ShapeModel::fit(
                &train,
                &FitOptions {
                    components: 3,
                    ..FitOptions::mixture()
                },
            )
            .unwrap(),
            "m",
        )
        .unwrap();
        let rules = RuleCompleter::new(RuleTable::published(), "r");
        let (eg, em, er) = (
            head_error(&g, &test),
            head_error(&mix, &test),
            head_error(&rules, &test),
        );
        assert!(
            eg < 0.5 * er && em < 0.5 * er,
            "gaussian {eg:.3} mixture {em:.3} rules {er:.3}"
        );
    }

    #[test]
    fn cached_completion_equals_uncached_and_the_cache_stays_bounded() {
        let train = views(150, 5);
        let mix = GaussianCompleter::ensemble(
            vec![
                ShapeModel::fit(
                    &train,
                    &FitOptions {
                        components: 3,
                        ..FitOptions::mixture()
                    },
                )
                .unwrap(),
                ShapeModel::fit(&train, &FitOptions::gaussian()).unwrap(),
            ],
            "m",
        )
        .unwrap();
        let mut rng = SplitMix64::new(9);
        let test = views(60, 6);
        let mut masks = std::collections::HashSet::new();
        for (k, s) in test.iter().enumerate() {
            let mut inp = s.clone();
            // Every third person repeats an earlier pattern (the cache's hit path), the others
            // hide a random subset.
            let hide: Vec<Joint> = if k % 3 == 0 {
                vec![Joint::LeftWrist, Joint::LeftElbow]
            } else {
                Joint::ALL
                    .iter()
                    .copied()
                    .filter(|_| rng.uniform() < 0.3)
                    .collect()
            };
            for j in &hide {
                inp.set_missing(*j);
            }
            let located = inp.located().count();
            if (2..NUM_JOINTS).contains(&located) {
                masks.insert(inp.located().fold(0u32, |m, (j, _)| m | 1 << j.index()));
            }
            for _ in 0..2 {
                let (a, b) = (mix.complete(&inp), mix.complete_uncached(&inp));
                for j in Joint::ALL {
                    match (a.get(j), b.get(j)) {
                        (Some(p), Some(q)) => {
                            assert!(
                                (p.x - q.x).abs() < 1e-9 && (p.y - q.y).abs() < 1e-9,
                                "{j:?}"
                            );
                            assert!((p.conf - q.conf).abs() < 1e-9);
                        }
                        (None, None) => {}
                        other => panic!("{j:?}: cached and uncached disagree: {other:?}"),
                    }
                }
            }
        }
        assert_eq!(
            mix.cached_patterns(),
            2 * masks.len(),
            "one entry per model and pattern"
        );
        // Every possible pattern: the budget caps what is kept, completions still work.
        let g = GaussianCompleter::new(
            ShapeModel::fit(&train, &FitOptions::gaussian()).unwrap(),
            "g",
        )
        .unwrap();
        let full = &test[0];
        let (mut tried, mut last) = (0, full.clone());
        for mask in (3u32..(1 << NUM_JOINTS)).step_by(7) {
            let mut inp = full.clone();
            for j in Joint::ALL {
                if mask & (1 << j.index()) == 0 {
                    inp.set_missing(j);
                }
            }
            tried += 1;
            let _ = g.complete(&inp);
            last = inp;
        }
        let kept = g.cached_patterns();
        let floats = g.caches.get().unwrap()[0]
            .floats
            .load(std::sync::atomic::Ordering::Relaxed);
        // At most 34 x 34 + 3 x 34 + 17 + 68 floats per pattern: a full budget holds at least this.
        let per_pattern_max = 34 * 34 + 3 * 34 + 17 + 68;
        assert!(floats <= PatternCache::MAX_FLOATS, "{floats} floats cached");
        assert!(kept < tried / 2, "kept {kept} of {tried} patterns");
        assert!(
            kept >= PatternCache::MAX_FLOATS / per_pattern_max,
            "kept only {kept}"
        );
        // Past the budget a completion is still right, just computed afresh.
        let (a, b) = (g.complete(&last), g.complete_uncached(&last));
        assert_eq!(a.located().count(), b.located().count());
        assert_eq!(g.cached_patterns(), kept);
    }

    #[test]
    fn deployed_coco_prior_loads_and_completes_a_hidden_arm() {
        let g = GaussianCompleter::coco();
        assert_eq!(g.models[0].components.len(), 1);
        let test = views(30, 8);
        let mut err = 0.0;
        for s in &test {
            let mut inp = s.clone();
            inp.set_missing(Joint::LeftWrist);
            inp.set_missing(Joint::LeftElbow);
            let out = g.complete(&inp);
            let torso = torso_frame(s).unwrap().1;
            for j in [Joint::LeftWrist, Joint::LeftElbow] {
                let (p, t) = (out.get(j).unwrap(), s.get(j).unwrap());
                assert!(matches!(out.status(j), PointStatus::Completed { .. }));
                err += (p.x - t.x).hypot(p.y - t.y) / torso / (2.0 * test.len() as f64);
            }
        }
        // Synthetic standing people, arms down: COCO's prior puts the arm within ~1 RMS torso
        // radius (the rule tables land near 1.5).
        assert!(err < 1.2, "mean arm error {err:.3} torso radii");
    }

    #[test]
    fn completion_is_equivariant_to_image_scale_and_shift() {
        let train = views(120, 3);
        let g = GaussianCompleter::new(
            ShapeModel::fit(&train, &FitOptions::gaussian()).unwrap(),
            "g",
        )
        .unwrap();
        let mut s = views(1, 4).remove(0);
        s.set_missing(Joint::LeftWrist);
        let mut moved = Skeleton::empty();
        for (j, p) in s.located() {
            moved
                .set_observed(
                    j,
                    crate::Keypoint::new(2.0 * p.x + 100.0, 2.0 * p.y - 50.0, 1.0),
                )
                .unwrap();
        }
        let (a, b) = (g.complete(&s), g.complete(&moved));
        let (pa, pb) = (
            a.get(Joint::LeftWrist).unwrap(),
            b.get(Joint::LeftWrist).unwrap(),
        );
        assert!(
            (2.0 * pa.x + 100.0 - pb.x).abs() < 1e-6 && (2.0 * pa.y - 50.0 - pb.y).abs() < 1e-6
        );
        assert!(
            matches!(a.status(Joint::LeftWrist), PointStatus::Completed { confidence } if confidence > 0.0 && confidence < 1.0)
        );
    }

    #[test]
    fn model_round_trips_through_json_and_bad_models_are_rejected() {
        let m = ShapeModel::fit(&views(60, 5), &FitOptions::gaussian()).unwrap();
        let js = serde_json::to_string(&m).unwrap();
        let back: ShapeModel = serde_json::from_str(&js).unwrap();
        assert!(back.validate().is_ok());
        let mut bad = back.clone();
        bad.components[0].mean.pop();
        assert!(GaussianCompleter::new(bad, "x").is_err());
        let mut bad = back.clone();
        bad.components[0].cov[0] = f64::NAN;
        assert!(bad.validate().is_err());
        let mut bad = back;
        bad.components[0].cov[0] = -1.0;
        assert!(bad.validate().is_err());
        assert!(matches!(
            ShapeModel::fit(&[], &FitOptions::gaussian()),
            Err(BodyError::NotEnoughData { .. })
        ));
    }

    #[test]
    fn upright_model_is_rotation_equivariant() {
        let opts = FitOptions {
            upright: true,
            ..FitOptions::gaussian()
        };
        let g =
            GaussianCompleter::new(ShapeModel::fit(&views(120, 7), &opts).unwrap(), "u").unwrap();
        let mut s = views(1, 8).remove(0);
        s.set_missing(Joint::LeftKnee);
        // The same person turned by 90 degrees (as if lying): x' = -y, y' = x.
        let mut turned = Skeleton::empty();
        for (j, p) in s.located() {
            turned
                .set_observed(j, crate::Keypoint::new(-p.y, p.x, 1.0))
                .unwrap();
        }
        let (a, b) = (g.complete(&s), g.complete(&turned));
        let (pa, pb) = (
            a.get(Joint::LeftKnee).unwrap(),
            b.get(Joint::LeftKnee).unwrap(),
        );
        assert!(
            (-pa.y - pb.x).abs() < 1e-3 && (pa.x - pb.y).abs() < 1e-3,
            "{pa:?} {pb:?}"
        );
    }

    #[test]
    fn one_point_gives_nothing_to_align() {
        let g = GaussianCompleter::new(
            ShapeModel::fit(&views(60, 6), &FitOptions::gaussian()).unwrap(),
            "g",
        )
        .unwrap();
        let mut s = Skeleton::empty();
        s.set_observed(Joint::Nose, crate::Keypoint::new(5.0, 5.0, 1.0))
            .unwrap();
        assert_eq!(g.complete(&s), s);
    }
}

//! Plane-to-plane homographies: estimation (normalised DLT, least squares, RANSAC,
//! Levenberg–Marquardt refinement), application with covariance, inversion, and the
//! plane-induced homography of a posed pinhole camera.
//!
//! Sign convention: estimated homographies are scaled so that |h33| = 1 and the homogeneous
//! scale `w` is positive at the source points. For a pixel -> ground homography this means
//! `w > 0` below the horizon; [`Homography::apply_in_front`] rejects the other side.

use nalgebra::{Isometry3, Matrix2, Matrix3, OMatrix, Point2, SMatrix, SVector, U9, Vector3};
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::error::GeometryError;
use crate::error::finite;

/// Relative scale below which `w` counts as zero (point on the vanishing line).
const W_EPS: f64 = 1e-12;
/// Normalised-coordinate triangle area below which three points count as collinear.
const COLLINEAR_EPS: f64 = 1e-9;
/// σ8/σ1 of the normalised DLT system below which the configuration is rank deficient.
const RANK_EPS: f64 = 1e-9;
/// Reciprocal condition number below which a homography is treated as singular.
const SINGULAR_EPS: f64 = 1e-13;
/// RANSAC confidence used for adaptive termination.
const RANSAC_CONFIDENCE: f64 = 0.995;

/// A 3x3 projective map between planes (e.g. undistorted pixel -> ground (x, y) in metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Homography {
    /// The matrix acting on homogeneous points `[x, y, 1]`.
    pub m: Matrix3<f64>,
}

/// Hartley normalisation: centroid to the origin, mean distance sqrt(2).
fn normalizer(pts: &[Point2<f64>]) -> Result<Matrix3<f64>, GeometryError> {
    let n = pts.len() as f64;
    let c = pts
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
        / n;
    let mean_dist = pts.iter().map(|p| (p.coords - c).norm()).sum::<f64>() / n;
    if mean_dist.is_nan() || mean_dist <= f64::EPSILON * (1.0 + c.norm()) {
        return Err(GeometryError::DegenerateConfiguration {
            reason: format!("all {} points coincide at ({}, {})", pts.len(), c.x, c.y),
        });
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Ok(Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

fn transform(t: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    let v = t * Vector3::new(p.x, p.y, 1.0);
    Point2::new(v.x / v.z, v.y / v.z)
}

fn tri_area(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>) -> f64 {
    0.5 * ((b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x))
}

/// Rejects three collinear (or two coincident) points among four normalised points.
fn check_four(p: &[Point2<f64>], which: &str) -> Result<(), GeometryError> {
    const TRIPLES: [[usize; 3]; 4] = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]];
    for t in TRIPLES {
        let a = tri_area(&p[t[0]], &p[t[1]], &p[t[2]]);
        if a.abs() < COLLINEAR_EPS {
            return Err(GeometryError::DegenerateConfiguration {
                reason: format!(
                    "{which} points {}, {}, {} are collinear or coincident (normalised area {a:e})",
                    t[0], t[1], t[2]
                ),
            });
        }
    }
    Ok(())
}

/// Rejects point sets that all lie on one line.
fn check_not_collinear(p: &[Point2<f64>], which: &str) -> Result<(), GeometryError> {
    let n = p.len() as f64;
    let c = p
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, q| a + q.coords)
        / n;
    let mut s = Matrix2::zeros();
    for q in p {
        let d = q.coords - c;
        s += d * d.transpose();
    }
    let ev = s.symmetric_eigenvalues();
    let (lo, hi) = (ev.min(), ev.max());
    if lo <= COLLINEAR_EPS * hi {
        return Err(GeometryError::DegenerateConfiguration {
            reason: format!(
                "all {} {which} points are collinear (scatter eigenvalues {lo:e}, {hi:e})",
                p.len()
            ),
        });
    }
    Ok(())
}

fn check_input(src: &[Point2<f64>], dst: &[Point2<f64>]) -> Result<(), GeometryError> {
    if src.len() != dst.len() {
        return Err(GeometryError::LengthMismatch {
            src: src.len(),
            dst: dst.len(),
        });
    }
    if src.len() < 4 {
        return Err(GeometryError::TooFewPoints {
            needed: 4,
            got: src.len(),
        });
    }
    for p in src {
        finite("source point x", p.x)?;
        finite("source point y", p.y)?;
    }
    for p in dst {
        finite("destination point x", p.x)?;
        finite("destination point y", p.y)?;
    }
    Ok(())
}

/// DLT on already-normalised points; returns the null vector as a matrix and σ8/σ1.
fn dlt_normalized(
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
) -> Result<(Matrix3<f64>, f64), GeometryError> {
    // At least 9 rows so the thin SVD yields the full right singular basis (4 points give 8).
    let rows = (2 * src.len()).max(9);
    let mut a = OMatrix::<f64, nalgebra::Dyn, U9>::zeros(rows);
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let (x, y, u, v) = (s.x, s.y, d.x, d.y);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for k in 0..9 {
            a[(2 * i, k)] = r0[k];
            a[(2 * i + 1, k)] = r1[k];
        }
    }
    // QR first: R (9x9) has A's singular values and right singular vectors, and a static
    // 9x9 SVD is ~10x faster than nalgebra's dynamic SVD of the tall 2n x 9 matrix.
    let r: SMatrix<f64, 9, 9> = a.qr().r().fixed_view::<9, 9>(0, 0).into_owned();
    let svd = r.svd(false, true);
    let vt = svd.v_t.ok_or(GeometryError::Singular {
        what: "DLT system (SVD failed)",
        condition: f64::INFINITY,
    })?;
    let sv = &svd.singular_values;
    let mut order: Vec<usize> = (0..sv.len()).collect();
    order.sort_by(|&p, &q| sv[q].total_cmp(&sv[p]));
    let (imax, i8, imin) = (order[0], order[7], order[8]);
    let h = vt.row(imin);
    let m = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    Ok((m, sv[i8] / sv[imax]))
}

/// Exact 4-point solve in normalised coordinates with h33 = 1 (8x8 LU, no SVD). `None` when
/// the system is (near) singular, e.g. when h33 ≈ 0; callers then fall back to the SVD.
fn four_point_normalized(src: &[Point2<f64>], dst: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let (x, y, u, v) = (s.x, s.y, d.x, d.y);
        a.row_mut(2 * i)
            .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
        a.row_mut(2 * i + 1)
            .copy_from_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
        b[2 * i] = u;
        b[2 * i + 1] = v;
    }
    let lu = a.lu();
    // Pivot-ratio guard: normalised data has O(1) entries, so tiny pivots mean near-singular.
    let u = lu.u();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for k in 0..8 {
        lo = lo.min(u[(k, k)].abs());
        hi = hi.max(u[(k, k)].abs());
    }
    if lo.is_nan() || lo <= 1e-10 * hi {
        return None;
    }
    let h = lu.solve(&b)?;
    let m = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
    m.iter().all(|v| v.is_finite()).then_some(m)
}

/// Scales so |h33| = 1 (or unit Frobenius norm when h33 ≈ 0) and `w > 0` at the given points.
fn normalize_sign(m: Matrix3<f64>, pts: &[Point2<f64>]) -> Matrix3<f64> {
    let fro = m.norm();
    let mut m = if m[(2, 2)].abs() > 1e-10 * fro {
        m / m[(2, 2)].abs()
    } else {
        m / fro
    };
    let wsum: f64 = pts
        .iter()
        .map(|p| m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)])
        .map(f64::signum)
        .sum();
    if wsum < 0.0 {
        m = -m;
    }
    m
}

/// Levenberg–Marquardt on the forward transfer error, 8 parameters (h33 fixed to 1),
/// in normalised coordinates. Accepts only cost-reducing steps, so it never worsens the fit.
fn refine_lm(m: Matrix3<f64>, src: &[Point2<f64>], dst: &[Point2<f64>]) -> Matrix3<f64> {
    if m[(2, 2)].abs() < 1e-8 * m.norm() {
        return m;
    }
    let m = m / m[(2, 2)];
    // Row-major parameters (nalgebra storage is column-major).
    let mut h = SVector::<f64, 8>::from_row_slice(&[
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
    ]);
    let cost_and_normal = |h: &SVector<f64, 8>, want_normal: bool| {
        let mut cost = 0.0;
        let mut jtj = SMatrix::<f64, 8, 8>::zeros();
        let mut jtr = SVector::<f64, 8>::zeros();
        for (s, d) in src.iter().zip(dst) {
            let (x, y) = (s.x, s.y);
            let w = h[6] * x + h[7] * y + 1.0;
            let u = (h[0] * x + h[1] * y + h[2]) / w;
            let v = (h[3] * x + h[4] * y + h[5]) / w;
            let (ru, rv) = (u - d.x, v - d.y);
            cost += ru * ru + rv * rv;
            if want_normal {
                let iw = 1.0 / w;
                let ju = SVector::<f64, 8>::from([
                    x * iw,
                    y * iw,
                    iw,
                    0.0,
                    0.0,
                    0.0,
                    -u * x * iw,
                    -u * y * iw,
                ]);
                let jv = SVector::<f64, 8>::from([
                    0.0,
                    0.0,
                    0.0,
                    x * iw,
                    y * iw,
                    iw,
                    -v * x * iw,
                    -v * y * iw,
                ]);
                jtj += ju * ju.transpose() + jv * jv.transpose();
                jtr += ju * ru + jv * rv;
            }
        }
        (cost, jtj, jtr)
    };
    let mut lambda = 1e-3;
    let (mut cost, mut jtj, mut jtr) = cost_and_normal(&h, true);
    for _ in 0..100 {
        if !cost.is_finite() || cost < 1e-30 {
            break;
        }
        let mut a = jtj;
        for k in 0..8 {
            a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
        }
        let Some(step) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
            lambda *= 10.0;
            continue;
        };
        let cand = h + step;
        let (c_new, _, _) = cost_and_normal(&cand, false);
        if c_new.is_finite() && c_new < cost {
            let rel = (cost - c_new) / cost;
            h = cand;
            (cost, jtj, jtr) = cost_and_normal(&h, true);
            lambda = (lambda * 0.1).max(1e-12);
            // Gauss–Newton converges about quadratically here, so a 1e-12 relative gain
            // leaves a negligible remainder.
            if rel < 1e-12 || step.norm() < 1e-15 * (1.0 + h.norm()) {
                break;
            }
        } else {
            // A step that changes the cost only at round-off level means we are at the minimum.
            if c_new.is_finite() && (c_new - cost).abs() <= 1e-12 * cost {
                break;
            }
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
        }
    }
    Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0)
}

/// Checks the configuration and fits by normalised DLT; `refine` adds LM for > 4 points.
fn fit(
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
    refine: bool,
) -> Result<Matrix3<f64>, GeometryError> {
    let ts = normalizer(src)?;
    let td = normalizer(dst)?;
    let ns: Vec<_> = src.iter().map(|p| transform(&ts, p)).collect();
    let nd: Vec<_> = dst.iter().map(|p| transform(&td, p)).collect();
    if src.len() == 4 {
        check_four(&ns, "source")?;
        check_four(&nd, "destination")?;
    } else {
        check_not_collinear(&ns, "source")?;
        check_not_collinear(&nd, "destination")?;
    }
    // Four points in general position (checked above) determine H exactly.
    let fast = if src.len() == 4 {
        four_point_normalized(&ns, &nd)
    } else {
        None
    };
    let (mut hn, ratio) = match fast {
        Some(m) => (m, 1.0),
        None => dlt_normalized(&ns, &nd)?,
    };
    if ratio.is_nan() || ratio <= RANK_EPS {
        return Err(GeometryError::DegenerateConfiguration {
            reason: format!(
                "{} correspondences do not determine a homography (sigma8/sigma1 = {ratio:e})",
                src.len()
            ),
        });
    }
    if refine && src.len() > 4 {
        hn = refine_lm(hn, &ns, &nd);
    }
    let td_inv = td.try_inverse().ok_or(GeometryError::Singular {
        what: "normalisation",
        condition: f64::INFINITY,
    })?;
    let m = td_inv * hn * ts;
    if m.iter().any(|v| !v.is_finite()) {
        return Err(GeometryError::DegenerateConfiguration {
            reason: "estimate is not finite".into(),
        });
    }
    Ok(normalize_sign(m, src))
}

/// Squared forward transfer error |H s - d|², infinite if s maps to infinity.
fn transfer_err2(m: &Matrix3<f64>, s: &Point2<f64>, d: &Point2<f64>) -> f64 {
    let v = m * Vector3::new(s.x, s.y, 1.0);
    if v.z.abs()
        < W_EPS
            * (m[(2, 0)] * s.x)
                .abs()
                .max((m[(2, 1)] * s.y).abs())
                .max(m[(2, 2)].abs())
    {
        return f64::INFINITY;
    }
    let (u, w) = (v.x / v.z, v.y / v.z);
    (u - d.x).powi(2) + (w - d.y).powi(2)
}

/// OpenCV-style sample check: the four triangle orientations agree between src and dst
/// (all equal or all mirrored); otherwise no homography with w of one sign fits them.
fn good_sample(s: &[Point2<f64>; 4], d: &[Point2<f64>; 4]) -> bool {
    const T: [[usize; 3]; 4] = [[0, 1, 2], [1, 2, 3], [2, 3, 0], [3, 0, 1]];
    let mut negative = 0;
    for t in T {
        let a = tri_area(&s[t[0]], &s[t[1]], &s[t[2]]);
        let b = tri_area(&d[t[0]], &d[t[1]], &d[t[2]]);
        if a == 0.0 || b == 0.0 {
            return false;
        }
        if a * b < 0.0 {
            negative += 1;
        }
    }
    negative == 0 || negative == 4
}

impl Homography {
    /// Identity map.
    pub fn identity() -> Self {
        Self {
            m: Matrix3::identity(),
        }
    }

    /// Wraps a matrix after checking it is finite and well conditioned.
    pub fn from_matrix(m: Matrix3<f64>) -> Result<Self, GeometryError> {
        let h = Self { m };
        h.check()?;
        Ok(h)
    }

    fn check(&self) -> Result<(), GeometryError> {
        if let Some(v) = self.m.iter().find(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "homography entry",
                value: *v,
            });
        }
        let rc = self.reciprocal_condition();
        if rc.is_nan() || rc <= SINGULAR_EPS {
            return Err(GeometryError::Singular {
                what: "homography",
                condition: 1.0 / rc,
            });
        }
        Ok(())
    }

    /// σmin/σmax of the matrix (0 when singular): a scale-free conditioning measure.
    pub fn reciprocal_condition(&self) -> f64 {
        let sv = self.m.singular_values();
        let hi = sv.max();
        if hi > 0.0 { sv.min() / hi } else { 0.0 }
    }

    /// Fits a homography mapping `src[i]` to `dst[i]`: exact normalised DLT for four points,
    /// least squares (SVD) plus Levenberg–Marquardt refinement of the forward reprojection
    /// error for more. Collinear, coincident, too few or non-finite points are an error.
    pub fn from_correspondences(
        src: &[Point2<f64>],
        dst: &[Point2<f64>],
    ) -> Result<Self, GeometryError> {
        check_input(src, dst)?;
        Self::from_matrix(fit(src, dst, true)?)
    }

    /// Robust fit: seeded (deterministic) RANSAC over 4-point samples with adaptive
    /// termination at 99.5 % confidence, capped at `max_iters`; then a refit on the inliers
    /// with refinement. `threshold` is the inlier distance in destination units. Returns the
    /// model and the inlier mask.
    pub fn ransac(
        src: &[Point2<f64>],
        dst: &[Point2<f64>],
        threshold: f64,
        max_iters: usize,
        seed: u64,
    ) -> Result<(Self, Vec<bool>), GeometryError> {
        check_input(src, dst)?;
        if !(threshold.is_finite() && threshold > 0.0) {
            return Err(GeometryError::InvalidParameter {
                what: "RANSAC threshold",
                value: threshold,
                expected: "finite and > 0",
            });
        }
        if max_iters == 0 {
            return Err(GeometryError::InvalidParameter {
                what: "RANSAC max_iters",
                value: 0.0,
                expected: ">= 1",
            });
        }
        let n = src.len();
        let thr2 = threshold * threshold;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut best: Option<(usize, f64, Matrix3<f64>)> = None;
        let mut needed = max_iters;
        let mut it = 0;
        while it < needed.min(max_iters) {
            it += 1;
            let idx = sample(&mut rng, n, 4);
            let s: [Point2<f64>; 4] = std::array::from_fn(|k| src[idx.index(k)]);
            let d: [Point2<f64>; 4] = std::array::from_fn(|k| dst[idx.index(k)]);
            if !good_sample(&s, &d) {
                continue;
            }
            let Ok(m) = fit(&s, &d, false) else {
                continue;
            };
            // MSAC score breaks ties between equal inlier counts.
            let (mut count, mut score) = (0usize, 0.0);
            for (a, b) in src.iter().zip(dst) {
                let e = transfer_err2(&m, a, b);
                if e < thr2 {
                    count += 1;
                    score += e;
                } else {
                    score += thr2;
                }
            }
            let better = match &best {
                None => true,
                Some((c, sc, _)) => count > *c || (count == *c && score < *sc),
            };
            if better {
                best = Some((count, score, m));
                let w = count as f64 / n as f64;
                let p_fail = 1.0 - w.powi(4);
                needed = if p_fail <= f64::EPSILON {
                    it
                } else {
                    let k = (1.0 - RANSAC_CONFIDENCE).ln() / p_fail.ln();
                    if k.is_finite() {
                        k.ceil() as usize
                    } else {
                        max_iters
                    }
                };
            }
        }
        let no_consensus = |best_inliers| GeometryError::NoConsensus {
            best_inliers,
            total: n,
            threshold,
        };
        let Some((count, _, mut m)) = best else {
            return Err(no_consensus(0));
        };
        if count < 4 {
            return Err(no_consensus(count));
        }
        let mut mask: Vec<bool> = src
            .iter()
            .zip(dst)
            .map(|(a, b)| transfer_err2(&m, a, b) < thr2)
            .collect();
        // Refit on the consensus set; repeat while the set grows (bounded).
        for _ in 0..5 {
            let (s, d): (Vec<_>, Vec<_>) = src
                .iter()
                .zip(dst)
                .zip(&mask)
                .filter(|(_, k)| **k)
                .map(|((a, b), _)| (*a, *b))
                .unzip();
            let refit = fit(&s, &d, true)?;
            let new_mask: Vec<bool> = src
                .iter()
                .zip(dst)
                .map(|(a, b)| transfer_err2(&refit, a, b) < thr2)
                .collect();
            let grew = new_mask.iter().filter(|k| **k).count() > s.len();
            if new_mask.iter().filter(|k| **k).count() < 4 {
                break;
            }
            m = refit;
            let changed = new_mask != mask;
            mask = new_mask;
            if !grew || !changed {
                break;
            }
        }
        Ok((Self::from_matrix(m)?, mask))
    }

    fn apply_h(&self, p: &Point2<f64>) -> Result<(Point2<f64>, f64), GeometryError> {
        finite("point x", p.x)?;
        finite("point y", p.y)?;
        let v = self.m * Vector3::new(p.x, p.y, 1.0);
        let scale = (self.m[(2, 0)] * p.x)
            .abs()
            .max((self.m[(2, 1)] * p.y).abs())
            .max(self.m[(2, 2)].abs());
        if v.z.is_nan() || v.z.abs() <= W_EPS * scale {
            return Err(GeometryError::PointAtInfinity {
                x: p.x,
                y: p.y,
                w: v.z,
            });
        }
        Ok((Point2::new(v.x / v.z, v.y / v.z), v.z))
    }

    /// Maps a point; errors if it maps to infinity.
    pub fn apply(&self, p: &Point2<f64>) -> Result<Point2<f64>, GeometryError> {
        self.apply_h(p).map(|(q, _)| q)
    }

    /// Maps a point and also requires `w > 0` (the side of the vanishing line that holds the
    /// fitted data; for pixel -> ground, below the horizon).
    pub fn apply_in_front(&self, p: &Point2<f64>) -> Result<Point2<f64>, GeometryError> {
        let (q, w) = self.apply_h(p)?;
        if w < 0.0 {
            return Err(GeometryError::BeyondHorizon { x: p.x, y: p.y, w });
        }
        Ok(q)
    }

    /// A pixel -> ground homography as a calibration tool hands it over (any scale, any sign:
    /// OpenCV's `findHomography` normalises h33 = 1), rescaled so that `w > 0` exactly for
    /// pixels whose rays meet the ground in front of the camera.
    ///
    /// H and -H are the same projective map, so the sign carries no information of its own; the
    /// physical set-up does. With `H⁻¹ = μ K [r1 r2 t]` (plane coordinates x, y of a right-handed
    /// frame with z up, pixels with y down, fx, fy > 0) the camera centre's height above the
    /// plane is `C_z = -(r1 × r2)·t`, so a camera above the plane has `det(K⁻¹ H⁻¹ / μ) < 0`, and
    /// since `det K > 0` the correctly signed H has `det H < 0`, whatever K is. The sign is set
    /// from that; the magnitude is normalised like [`Homography::from_camera_pose`].
    pub fn pixel_to_ground_oriented(m: Matrix3<f64>) -> Result<Self, GeometryError> {
        let h = Self::from_matrix(m)?;
        let det = h.m.determinant();
        // `check` refused singular matrices, so det is finite and non-zero here.
        let s = -det.signum() / h.m.norm();
        Self::from_matrix(h.m * s)
    }

    /// Maps a point through the projective line even on the far side of the vanishing line
    /// (`w < 0`, e.g. a pixel above the horizon whose ray meets the ground behind the camera),
    /// returning the point and `w`; errors only at infinity.
    pub fn apply_projective(&self, p: &Point2<f64>) -> Result<(Point2<f64>, f64), GeometryError> {
        self.apply_h(p)
    }

    /// d(apply)/d(p) at `p` (2x2).
    pub fn jacobian(&self, p: &Point2<f64>) -> Result<Matrix2<f64>, GeometryError> {
        let (q, _) = self.apply_h(p)?;
        let m = &self.m;
        let w = m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)];
        Ok(Matrix2::new(
            m[(0, 0)] - q.x * m[(2, 0)],
            m[(0, 1)] - q.x * m[(2, 1)],
            m[(1, 0)] - q.y * m[(2, 0)],
            m[(1, 1)] - q.y * m[(2, 1)],
        ) / w)
    }

    /// Maps a point and propagates its 2x2 covariance to first order (`J Σ Jᵀ`).
    pub fn apply_with_covariance(
        &self,
        p: &Point2<f64>,
        cov_px: &Matrix2<f64>,
    ) -> Result<(Point2<f64>, Matrix2<f64>), GeometryError> {
        check_covariance(cov_px)?;
        let q = self.apply(p)?;
        let j = self.jacobian(p)?;
        let c = j * cov_px * j.transpose();
        Ok((q, 0.5 * (c + c.transpose())))
    }

    /// The inverse map (keeps the `w > 0` side convention).
    pub fn inverse(&self) -> Result<Self, GeometryError> {
        self.check()?;
        let inv = self.m.try_inverse().ok_or(GeometryError::Singular {
            what: "homography",
            condition: f64::INFINITY,
        })?;
        // Positive rescaling only: a sign flip would swap the valid side.
        let s = if inv[(2, 2)].abs() > 1e-10 * inv.norm() {
            inv[(2, 2)].abs()
        } else {
            inv.norm()
        };
        Self::from_matrix(inv / s)
    }

    /// Homography of a posed camera mapping undistorted pixels to world-plane `z = plane_z`
    /// coordinates `(x, y)` in metres. `cam_to_world` maps optical-frame points to world.
    /// Scaled so `w > 0` exactly for pixels whose rays hit the plane in front of the camera.
    pub fn from_camera_pose(
        cam: &Intrinsics,
        cam_to_world: &Isometry3<f64>,
        plane_z: f64,
    ) -> Result<Self, GeometryError> {
        cam.validate()?;
        finite("plane_z", plane_z)?;
        let w2c = cam_to_world.inverse();
        let r = w2c.rotation.to_rotation_matrix();
        let r = r.matrix();
        let t = w2c.translation.vector + r.column(2) * plane_z;
        let mut g = Matrix3::zeros();
        g.set_column(0, &r.column(0));
        g.set_column(1, &r.column(1));
        g.set_column(2, &t);
        // G maps (x, y, 1) on the plane to depth * (u, v, 1); its inverse gives (x, y, 1)/depth.
        let g = cam.matrix() * g;
        let gh = Self { m: g };
        let rc = gh.reciprocal_condition();
        if rc.is_nan() || rc <= SINGULAR_EPS {
            return Err(GeometryError::Singular {
                what: "plane-induced homography (camera centre on the plane?)",
                condition: 1.0 / rc,
            });
        }
        let inv = g.try_inverse().ok_or(GeometryError::Singular {
            what: "plane-induced homography",
            condition: f64::INFINITY,
        })?;
        Self::from_matrix(inv / inv.norm())
    }
}

/// Rejects non-finite, asymmetric or indefinite 2x2 covariances.
pub(crate) fn check_covariance(c: &Matrix2<f64>) -> Result<(), GeometryError> {
    if c.iter().any(|v| !v.is_finite()) {
        return Err(GeometryError::InvalidCovariance {
            reason: format!("non-finite entries {c:?}"),
        });
    }
    let scale = c.abs().max().max(f64::MIN_POSITIVE);
    if (c[(0, 1)] - c[(1, 0)]).abs() > 1e-9 * scale {
        return Err(GeometryError::InvalidCovariance {
            reason: format!("not symmetric: {} vs {}", c[(0, 1)], c[(1, 0)]),
        });
    }
    let det = c[(0, 0)] * c[(1, 1)] - c[(0, 1)] * c[(1, 0)];
    if c[(0, 0)] < 0.0 || c[(1, 1)] < 0.0 || det < -1e-12 * scale * scale {
        return Err(GeometryError::InvalidCovariance {
            reason: format!(
                "not positive semi-definite (diag {}, {}, det {det:e})",
                c[(0, 0)],
                c[(1, 1)]
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn truth() -> Matrix3<f64> {
        Matrix3::new(0.9, 0.05, 12.0, -0.08, 1.1, -7.0, 2e-4, -1e-4, 1.0)
    }

    fn map(m: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
        transform(m, p)
    }

    fn grid() -> Vec<Point2<f64>> {
        (0..5)
            .flat_map(|i| {
                (0..4).map(move |j| Point2::new(40.0 + 150.0 * i as f64, 30.0 + 140.0 * j as f64))
            })
            .collect()
    }

    #[test]
    fn four_points_recover_truth_exactly() {
        let src = [
            Point2::new(10.0, 10.0),
            Point2::new(600.0, 20.0),
            Point2::new(620.0, 470.0),
            Point2::new(5.0, 460.0),
        ];
        let dst: Vec<_> = src.iter().map(|p| map(&truth(), p)).collect();
        let h = Homography::from_correspondences(&src, &dst).unwrap();
        let rel = (h.m / h.m[(2, 2)] - truth()).norm() / truth().norm();
        assert!(rel < 1e-12, "relative error {rel:e}");
    }

    #[test]
    fn least_squares_with_noise_beats_dlt_reprojection() {
        let src = grid();
        // Deterministic pseudo-noise of ±0.5 units.
        let dst: Vec<_> = src
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let q = map(&truth(), p);
                Point2::new(
                    q.x + 0.5 * ((i * 7 % 5) as f64 - 2.0) / 2.0,
                    q.y + 0.5 * ((i * 3 % 5) as f64 - 2.0) / 2.0,
                )
            })
            .collect();
        let refined = Homography::from_correspondences(&src, &dst).unwrap();
        let dlt = fit(&src, &dst, false).unwrap();
        let cost = |m: &Matrix3<f64>| {
            src.iter()
                .zip(&dst)
                .map(|(a, b)| transfer_err2(m, a, b))
                .sum::<f64>()
        };
        assert!(cost(&refined.m) <= cost(&dlt) * (1.0 + 1e-12));
        // Still close to the truth at the points.
        for p in &src {
            assert!((refined.apply(p).unwrap() - map(&truth(), p)).norm() < 0.5);
        }
    }

    #[test]
    fn degenerate_inputs_error() {
        let line: Vec<_> = (0..6)
            .map(|i| Point2::new(i as f64, 2.0 * i as f64 + 1.0))
            .collect();
        let ok: Vec<_> = grid()[..6].to_vec();
        assert!(matches!(
            Homography::from_correspondences(&line, &ok),
            Err(GeometryError::DegenerateConfiguration { .. })
        ));
        let three_on_line = [
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(2.0, 2.0),
            Point2::new(0.0, 5.0),
        ];
        assert!(Homography::from_correspondences(&three_on_line, &ok[..4]).is_err());
        let dup = [ok[0], ok[0], ok[2], ok[3]];
        assert!(Homography::from_correspondences(&dup, &ok[..4]).is_err());
        assert!(matches!(
            Homography::from_correspondences(&ok[..3], &ok[..3]),
            Err(GeometryError::TooFewPoints { needed: 4, got: 3 })
        ));
        let mut nan = ok.clone();
        nan[2].x = f64::NAN;
        assert!(matches!(
            Homography::from_correspondences(&nan, &ok),
            Err(GeometryError::NonFinite { .. })
        ));
        assert!(matches!(
            Homography::from_correspondences(&ok, &ok[..5]),
            Err(GeometryError::LengthMismatch { src: 6, dst: 5 })
        ));
        assert!(Homography::from_matrix(Matrix3::zeros()).is_err());
        // RANSAC on collinear data finds no valid sample and reports it.
        assert!(matches!(
            Homography::ransac(&line, &ok, 1.0, 200, 3),
            Err(GeometryError::NoConsensus {
                best_inliers: 0,
                ..
            })
        ));
    }

    #[test]
    fn camera_pose_homography_agrees_with_ray_casting() {
        let k = Intrinsics {
            fx: 800.0,
            fy: 800.0,
            cx: 640.0,
            cy: 360.0,
            skew: 0.0,
        };
        let cam = crate::PinholeCamera::new(1280, 720, k, crate::Distortion::NONE).unwrap();
        let pose = Isometry3::from_parts(
            Translation3::new(3.0, -4.0, 15.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7)
                * UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2 - 0.6, 0.0, 0.0),
        );
        let h = Homography::from_camera_pose(&k, &pose, 1.5).unwrap();
        for px in [
            Point2::new(640.0, 500.0),
            Point2::new(100.0, 700.0),
            Point2::new(1200.0, 400.0),
        ] {
            let ray = cam.pixel_to_ray(&px).unwrap();
            let g = crate::ground::intersect_ground(&pose, &ray, 1.5).unwrap();
            let q = h.apply_in_front(&px).unwrap();
            assert!((q - g.xy()).norm() < 1e-9, "{px}: {q} vs {g}");
        }
        // A pixel far above the image centre sees the sky (68° above the optical axis).
        let sky = Point2::new(640.0, -2000.0);
        assert!(matches!(
            h.apply_in_front(&sky),
            Err(GeometryError::BeyondHorizon { .. })
        ));
        let back = h.inverse().unwrap();
        let p = Point2::new(300.0, 600.0);
        let q = back.apply_in_front(&h.apply(&p).unwrap()).unwrap();
        assert!((q - p).norm() < 1e-9);
    }

    #[test]
    fn covariance_uses_the_local_jacobian() {
        let h = Homography::from_matrix(truth()).unwrap();
        let p = Point2::new(200.0, 150.0);
        let j = h.jacobian(&p).unwrap();
        let e = 1e-5;
        for k in 0..2 {
            let mut a = p;
            let mut b = p;
            a[k] += e;
            b[k] -= e;
            let fd = (h.apply(&a).unwrap() - h.apply(&b).unwrap()) / (2.0 * e);
            assert!((fd - j.column(k)).norm() < 1e-7);
        }
        let cov = Matrix2::new(4.0, 1.0, 1.0, 2.0);
        let (_, c) = h.apply_with_covariance(&p, &cov).unwrap();
        assert!((c - j * cov * j.transpose()).norm() < 1e-12);
        assert!(
            h.apply_with_covariance(&p, &Matrix2::new(1.0, 0.0, 0.0, -1.0))
                .is_err()
        );
        assert!(
            h.apply_with_covariance(&p, &Matrix2::new(1.0, 2.0, 0.0, 1.0))
                .is_err()
        );
    }

    #[test]
    fn ransac_is_deterministic_and_flags_outliers() {
        let src = grid();
        let mut dst: Vec<_> = src.iter().map(|p| map(&truth(), p)).collect();
        for i in [1, 5, 9, 13, 17] {
            dst[i].x += 80.0;
        }
        let (h1, m1) = Homography::ransac(&src, &dst, 1.0, 2000, 7).unwrap();
        let (h2, m2) = Homography::ransac(&src, &dst, 1.0, 2000, 7).unwrap();
        assert_eq!(h1, h2);
        assert_eq!(m1, m2);
        for (i, inlier) in m1.iter().enumerate() {
            assert_eq!(*inlier, ![1, 5, 9, 13, 17].contains(&i), "point {i}");
        }
        assert!(Homography::ransac(&src, &dst, 0.0, 10, 1).is_err());
        assert!(Homography::ransac(&src, &dst, 1.0, 0, 1).is_err());
    }

    /// Camera → world pose looking along `forward` (world), with image-down along `down`.
    fn look(centre: Vector3<f64>, forward: Vector3<f64>, down: Vector3<f64>) -> Isometry3<f64> {
        let z = forward.normalize();
        let y = (down - z * down.dot(&z)).normalize();
        let x = y.cross(&z);
        let r = nalgebra::Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        Isometry3::from_parts(
            Translation3::from(centre),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    #[test]
    fn a_calibration_of_either_sign_is_oriented_to_the_ground_in_front() {
        let k = Intrinsics {
            fx: 427.0,
            fy: 431.0,
            cx: 427.0,
            cy: 240.0,
            skew: 0.0,
        };
        let cases = [
            // The CyberZoo ground robot: 0.10 m up, level, looking north (sees the horizon).
            look(Vector3::new(0.0, -3.0, 0.1), Vector3::y(), -Vector3::z()),
            // A drone looking straight down, yawed, world origin behind nobody.
            look(
                Vector3::new(4.0, 2.0, 30.0),
                -Vector3::z(),
                Vector3::new(1.0, 1.0, 0.0),
            ),
            // Tilted 30° down, looking away from the world origin.
            look(
                Vector3::new(-20.0, 10.0, 5.0),
                Vector3::new(-0.87, 0.0, -0.5),
                -Vector3::z(),
            ),
            // Mounted upside down (image-down points up in the world).
            look(
                Vector3::new(1.0, 1.0, 2.0),
                Vector3::new(0.0, 0.9, -0.44),
                Vector3::z(),
            ),
        ];
        for pose in cases {
            let truth = Homography::from_camera_pose(&k, &pose, 0.0).unwrap();
            // Pixels whose rays really meet the ground in front of the camera.
            let mut floor = Vec::new();
            for u in (0..854).step_by(61) {
                for v in (0..480).step_by(37) {
                    let p = Point2::new(u as f64, v as f64);
                    let ray =
                        pose.rotation * Vector3::new((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy, 1.0);
                    if ray.z < -1e-3 {
                        floor.push(p);
                    }
                }
            }
            assert!(floor.len() > 10);
            let h33 = truth.m / truth.m[(2, 2)];
            for m in [truth.m, -truth.m, h33, -h33, truth.m * 1e-6] {
                let h = Homography::pixel_to_ground_oriented(m).unwrap();
                for p in &floor {
                    let q = h
                        .apply_in_front(p)
                        .unwrap_or_else(|e| panic!("{pose:?} {p}: {e}"));
                    let r = truth.apply(p).unwrap();
                    assert!((q - r).norm() < 1e-6 * (1.0 + r.coords.norm()));
                }
            }
        }
    }
}

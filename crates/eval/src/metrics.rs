//! Accuracy metrics against ground truth: position error statistics (RMSE, RMSE/r, extreme
//! deviation, mean error), the research's area ratio of a circular trajectory, GOSPA for sets of
//! targets, and identity switches.
//!
//! Pure functions on plain `[f64; 2]` points in the world ENU frame (metres). Every function checks
//! its input and returns [`MetricsError`] instead of panicking.
//!
//! Definitions (see docs/tracking.md, "Metrics"):
//! - **Area ratio (covered)**: area of (trajectory polygon ∩ true disc) / area of the true disc. The
//!   trajectory is closed by the segment from its last point to its first. A trajectory crossing
//!   itself or going round several times is filled by the *non-zero winding rule*: a point counts
//!   as inside when the trajectory winds around it at least once in either direction. That is the
//!   union of all the loops, what "the area enclosed by the estimated trajectory" means for a path
//!   driven round a circle many times; the even-odd rule would punch holes where laps overlap.
//! - **Area ratio (polygon)**: area of the trajectory polygon (same fill rule) / area of the true
//!   disc; it exceeds 1 when the estimate balloons outward. Both are reported because the research's
//!   wording ("share of the true circle's area covered by the polygon") matches the first while some
//!   of its figures may be the second.
//!
//! Areas are computed by exact horizontal chords per scanline (the polygon's non-zero spans
//! intersected with the disc's chord) integrated with the midpoint rule over
//! [`AREA_SCANLINES`] rows over the joint bounding box. The error comes from rows cut by a vertex
//! or a near-horizontal edge: below 1e-4 of the disc area for the shapes in the tests, far under
//! the percent resolution the research reports.

use thiserror::Error;

/// A point in the ground plane (m).
pub type Point = [f64; 2];

/// Rows of the scanline integration used by the area metrics.
pub const AREA_SCANLINES: usize = 8192;

/// Why a metric could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MetricsError {
    /// No samples were given.
    #[error("{what}: no samples")]
    Empty {
        /// Which input.
        what: &'static str,
    },
    /// A coordinate or time is NaN or infinite.
    #[error("{what}[{index}] is not finite: {value:?}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Index of the offending sample.
        index: usize,
        /// The sample.
        value: [f64; 2],
    },
    /// A parameter is out of range.
    #[error("parameter `{name}` = {value} is invalid: {reason}")]
    BadParameter {
        /// Parameter name.
        name: &'static str,
        /// Given value.
        value: f64,
        /// What is expected.
        reason: &'static str,
    },
    /// Truth samples are not strictly increasing in time.
    #[error("truth times must be strictly increasing: t[{index}] = {t} after {prev}")]
    UnsortedTruth {
        /// Index of the offending sample.
        index: usize,
        /// Its time.
        t: f64,
        /// The time before it.
        prev: f64,
    },
    /// Estimates are not in time order.
    #[error("estimate times must not decrease: t[{index}] = {t} after {prev}")]
    UnsortedEstimates {
        /// Index of the offending sample.
        index: usize,
        /// Its time.
        t: f64,
        /// The time before it.
        prev: f64,
    },
    /// A polygon needs at least three vertices.
    #[error("trajectory polygon needs at least 3 points, got {n}")]
    TooFewVertices {
        /// Points given.
        n: usize,
    },
}

fn check_points(
    what: &'static str,
    pts: impl IntoIterator<Item = Point>,
) -> Result<(), MetricsError> {
    for (index, p) in pts.into_iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(MetricsError::NonFinite {
                what,
                index,
                value: p,
            });
        }
    }
    Ok(())
}

fn positive(name: &'static str, value: f64) -> Result<(), MetricsError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(MetricsError::BadParameter {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

fn dist(a: Point, b: Point) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Error statistics of time-aligned (estimate, truth) pairs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorStats {
    /// Number of pairs.
    pub n: usize,
    /// Root-mean-square Euclidean error (m).
    pub rmse: f64,
    /// Mean Euclidean error (m).
    pub mean: f64,
    /// Extreme deviation: the largest Euclidean error (m).
    pub max: f64,
}

impl ErrorStats {
    /// RMSE divided by the radius of the true circle, the research's normalised error.
    pub fn rmse_over_radius(&self, r: f64) -> Result<f64, MetricsError> {
        positive("r", r)?;
        Ok(self.rmse / r)
    }
}

/// RMSE, mean and maximum of the Euclidean errors of `(estimate, truth)` pairs.
pub fn position_errors(pairs: &[(Point, Point)]) -> Result<ErrorStats, MetricsError> {
    if pairs.is_empty() {
        return Err(MetricsError::Empty { what: "pairs" });
    }
    check_points("estimates", pairs.iter().map(|p| p.0))?;
    check_points("truth", pairs.iter().map(|p| p.1))?;
    let (mut sq, mut sum, mut max) = (0.0, 0.0, 0.0_f64);
    for &(e, t) in pairs {
        let d = dist(e, t);
        sq += d * d;
        sum += d;
        max = max.max(d);
    }
    let n = pairs.len();
    Ok(ErrorStats {
        n,
        rmse: (sq / n as f64).sqrt(),
        mean: sum / n as f64,
        max,
    })
}

/// Largest radial deviation `| |p − c| − r |` of a trajectory from a circle: the extreme
/// deviation when estimates cannot be time-aligned with the truth.
pub fn max_radial_deviation(traj: &[Point], center: Point, r: f64) -> Result<f64, MetricsError> {
    if traj.is_empty() {
        return Err(MetricsError::Empty { what: "trajectory" });
    }
    check_points("trajectory", traj.iter().copied())?;
    check_points("center", [center])?;
    positive("r", r)?;
    Ok(traj
        .iter()
        .map(|&p| (dist(p, center) - r).abs())
        .fold(0.0, f64::max))
}

/// Pairs each timed estimate with the truth linearly interpolated at its time; estimates outside
/// the truth's time span are dropped. `truth` must be strictly increasing in time.
pub fn align_linear(
    estimates: &[(f64, Point)],
    truth: &[(f64, Point)],
) -> Result<Vec<(Point, Point)>, MetricsError> {
    if truth.is_empty() {
        return Err(MetricsError::Empty { what: "truth" });
    }
    check_points("truth", truth.iter().map(|s| s.1))?;
    check_points("truth time", truth.iter().map(|s| [s.0, 0.0]))?;
    for (i, w) in truth.windows(2).enumerate() {
        if w[1].0 <= w[0].0 {
            return Err(MetricsError::UnsortedTruth {
                index: i + 1,
                t: w[1].0,
                prev: w[0].0,
            });
        }
    }
    check_points("estimates", estimates.iter().map(|s| s.1))?;
    check_points("estimate time", estimates.iter().map(|s| [s.0, 0.0]))?;
    let mut out = Vec::with_capacity(estimates.len());
    for &(t, e) in estimates {
        let k = truth.partition_point(|s| s.0 < t);
        let p = if k < truth.len() && truth[k].0 == t {
            truth[k].1
        } else if k == 0 || k == truth.len() {
            continue;
        } else {
            let ((t0, a), (t1, b)) = (truth[k - 1], truth[k]);
            let f = (t - t0) / (t1 - t0);
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
        };
        out.push((e, p));
    }
    Ok(out)
}

/// The research's area metrics of a trajectory against a true circle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AreaRatio {
    /// Area of (trajectory polygon ∩ true disc) / disc area, in [0, 1].
    pub covered: f64,
    /// Area of the trajectory polygon / disc area (can exceed 1).
    pub polygon: f64,
}

/// Area ratios of the closed trajectory polygon (non-zero winding fill) against the disc of radius
/// `r` around `center`. See the module docs for the definitions.
pub fn area_ratio(traj: &[Point], center: Point, r: f64) -> Result<AreaRatio, MetricsError> {
    if traj.len() < 3 {
        return Err(MetricsError::TooFewVertices { n: traj.len() });
    }
    check_points("trajectory", traj.iter().copied())?;
    check_points("center", [center])?;
    positive("r", r)?;
    let (mut y0, mut y1) = (center[1] - r, center[1] + r);
    for p in traj {
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    let h = (y1 - y0) / AREA_SCANLINES as f64;
    let n = traj.len();
    let (mut inter, mut poly) = (0.0, 0.0);
    let mut xs: Vec<(f64, i32)> = Vec::new();
    for row in 0..AREA_SCANLINES {
        let y = y0 + (row as f64 + 0.5) * h;
        xs.clear();
        for i in 0..n {
            let (a, b) = (traj[i], traj[(i + 1) % n]);
            // Half-open rule [min, max) so a vertex on the scanline is counted once.
            let (up, down) = (a[1] <= y && b[1] > y, b[1] <= y && a[1] > y);
            if up || down {
                let x = a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
                xs.push((x, if up { 1 } else { -1 }));
            }
        }
        xs.sort_by(|p, q| p.0.total_cmp(&q.0));
        let dy = y - center[1];
        let half = (r * r - dy * dy).max(0.0).sqrt();
        let (c0, c1) = (center[0] - half, center[0] + half);
        let mut wind = 0;
        for w in xs.windows(2) {
            wind += w[0].1;
            if wind != 0 {
                let (a, b) = (w[0].0, w[1].0);
                poly += b - a;
                inter += (b.min(c1) - a.max(c0)).max(0.0);
            }
        }
    }
    let disc = std::f64::consts::PI * r * r;
    Ok(AreaRatio {
        covered: inter * h / disc,
        polygon: poly * h / disc,
    })
}

/// Minimum-cost assignment of rows to distinct columns (rows ≤ columns), O(n²m) shortest
/// augmenting paths. Hand-written because this crate does not depend on `pathfinding` and the
/// costs here are real numbers; returns the column of each row.
fn hungarian(cost: &[Vec<f64>], cols: usize) -> Vec<usize> {
    let rows = cost.len();
    debug_assert!(rows <= cols);
    let inf = f64::INFINITY;
    let (mut u, mut v) = (vec![0.0; rows + 1], vec![0.0; cols + 1]);
    let (mut p, mut way) = (vec![0usize; cols + 1], vec![0usize; cols + 1]);
    for i in 1..=rows {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; cols + 1];
        let mut used = vec![false; cols + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let (mut delta, mut j1) = (inf, 0);
            for j in 1..=cols {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=cols {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![0; rows];
    for j in 1..=cols {
        if p[j] != 0 {
            out[p[j] - 1] = j - 1;
        }
    }
    out
}

/// Pairs `(index in a, index in b, distance)` with distance < c from the assignment minimising
/// Σ min(d, c)^p; pairs at the cut-off are not matches.
fn cutoff_assignment(a: &[Point], b: &[Point], c: f64, p: f64) -> Vec<(usize, usize, f64)> {
    let d: Vec<Vec<f64>> = a
        .iter()
        .map(|&x| b.iter().map(|&y| dist(x, y)).collect())
        .collect();
    match_within(&d, b.len(), c, p)
}

/// One-to-one matching of rows to columns of a distance matrix (`d[row][col]`, `cols` columns;
/// non-finite = never matched) minimising Σ min(d, c)^p; returns `(row, col, d)` for the pairs
/// closer than `c`.
pub fn match_within(d: &[Vec<f64>], cols: usize, c: f64, p: f64) -> Vec<(usize, usize, f64)> {
    let rows = d.len();
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let at = |i: usize, j: usize| {
        let x = d[i][j];
        if x.is_nan() { f64::INFINITY } else { x }
    };
    let swap = rows > cols;
    let (nr, nc) = if swap { (cols, rows) } else { (rows, cols) };
    let cost: Vec<Vec<f64>> = (0..nr)
        .map(|i| {
            (0..nc)
                .map(|j| {
                    let x = if swap { at(j, i) } else { at(i, j) };
                    x.min(c).powf(p)
                })
                .collect()
        })
        .collect();
    let sol = hungarian(&cost, nc);
    sol.iter()
        .enumerate()
        .filter_map(|(i, &j)| {
            let (r, col) = if swap { (j, i) } else { (i, j) };
            let x = at(r, col);
            (x < c).then_some((r, col, x))
        })
        .collect()
}

/// GOSPA of one time step, before and after the p-th root, with its decomposition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gospa {
    /// GOSPA distance (m): `(localization + missed + false)^(1/p)`.
    pub distance: f64,
    /// Σ d^p over matched pairs (m^p).
    pub localization: f64,
    /// `c^p / 2` per missed truth (m^p).
    pub missed: f64,
    /// `c^p / 2` per false estimate (m^p).
    pub false_targets: f64,
    /// Matched pairs.
    pub matched: usize,
    /// Missed truths.
    pub n_missed: usize,
    /// False estimates.
    pub n_false: usize,
}

fn check_gospa_params(c: f64, p: f64) -> Result<(), MetricsError> {
    positive("c", c)?;
    if !(p.is_finite() && p >= 1.0) {
        return Err(MetricsError::BadParameter {
            name: "p",
            value: p,
            reason: "must be finite and >= 1",
        });
    }
    Ok(())
}

/// GOSPA (α = 2) between estimated and true positions at one time (Rahmathullah et al., 2017):
/// `min over assignments γ of Σ_γ d^p + c^p/2 · (|X| + |Y| − 2|γ|)`, only pairs closer than `c`
/// assignable, to the power 1/p.
pub fn gospa(estimates: &[Point], truth: &[Point], c: f64, p: f64) -> Result<Gospa, MetricsError> {
    check_gospa_params(c, p)?;
    check_points("estimates", estimates.iter().copied())?;
    check_points("truth", truth.iter().copied())?;
    let pairs = cutoff_assignment(estimates, truth, c, p);
    let localization: f64 = pairs.iter().map(|x| x.2.powf(p)).sum();
    let half = c.powf(p) / 2.0;
    let n_missed = truth.len() - pairs.len();
    let n_false = estimates.len() - pairs.len();
    let (missed, false_targets) = (half * n_missed as f64, half * n_false as f64);
    Ok(Gospa {
        distance: (localization + missed + false_targets).powf(1.0 / p),
        localization,
        missed,
        false_targets,
        matched: pairs.len(),
        n_missed,
        n_false,
    })
}

/// GOSPA averaged over time steps.
#[derive(Debug, Clone, PartialEq)]
pub struct GospaSummary {
    /// Mean GOSPA distance over steps (m).
    pub mean: f64,
    /// Mean localization term (m^p).
    pub mean_localization: f64,
    /// Mean missed term (m^p).
    pub mean_missed: f64,
    /// Mean false term (m^p).
    pub mean_false: f64,
    /// Each step's result.
    pub steps: Vec<Gospa>,
}

/// GOSPA for each `(estimates, truth)` step, and the means.
pub fn gospa_series(
    steps: &[(Vec<Point>, Vec<Point>)],
    c: f64,
    p: f64,
) -> Result<GospaSummary, MetricsError> {
    if steps.is_empty() {
        return Err(MetricsError::Empty { what: "steps" });
    }
    let per: Vec<Gospa> = steps
        .iter()
        .map(|(e, t)| gospa(e, t, c, p))
        .collect::<Result<_, _>>()?;
    let n = per.len() as f64;
    let mean_of = |f: fn(&Gospa) -> f64| per.iter().map(f).sum::<f64>() / n;
    Ok(GospaSummary {
        mean: mean_of(|g| g.distance),
        mean_localization: mean_of(|g| g.localization),
        mean_missed: mean_of(|g| g.missed),
        mean_false: mean_of(|g| g.false_targets),
        steps: per,
    })
}

/// A position with an identity (track id or truth id).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Labeled {
    /// Identity.
    pub id: u64,
    /// Position (m).
    pub p: Point,
}

/// Identity bookkeeping over a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdentityReport {
    /// Times a truth was matched to a different track than the one it was last matched to.
    pub switches: usize,
    /// (truth, step) matches in total.
    pub matches: usize,
    /// Distinct truths ever matched.
    pub truths_matched: usize,
}

/// Identity switches: at each step estimates are matched to truths by the GOSPA assignment (cut-off
/// `c`, p = 2); a switch is counted when a truth's matched track id differs from the track it was
/// last matched to (a truth going unmatched for a while and coming back on the same id is no switch).
pub fn identity_switches(
    steps: &[(Vec<Labeled>, Vec<Labeled>)],
    c: f64,
) -> Result<IdentityReport, MetricsError> {
    positive("c", c)?;
    let mut last: std::collections::BTreeMap<u64, u64> = std::collections::BTreeMap::new();
    let (mut switches, mut matches) = (0, 0);
    for (est, truth) in steps {
        check_points("estimates", est.iter().map(|l| l.p))?;
        check_points("truth", truth.iter().map(|l| l.p))?;
        let e: Vec<Point> = est.iter().map(|l| l.p).collect();
        let t: Vec<Point> = truth.iter().map(|l| l.p).collect();
        for (i, j, _) in cutoff_assignment(&e, &t, c, 2.0) {
            matches += 1;
            let (track, gt) = (est[i].id, truth[j].id);
            if let Some(prev) = last.insert(gt, track)
                && prev != track
            {
                switches += 1;
            }
        }
    }
    Ok(IdentityReport {
        switches,
        matches,
        truths_matched: last.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_1_SQRT_2, PI};

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn error_stats_by_hand() {
        // Errors 3, 4 (a 3-4-5 triangle split into axes) and 0.
        let pairs = [
            ([3.0, 0.0], [0.0, 0.0]),
            ([1.0, 5.0], [1.0, 1.0]),
            ([2.0, 2.0], [2.0, 2.0]),
        ];
        let s = position_errors(&pairs).unwrap();
        assert_eq!(s.n, 3);
        assert!(close(s.rmse, (25.0f64 / 3.0).sqrt(), 1e-12));
        assert!(close(s.mean, 7.0 / 3.0, 1e-12));
        assert_eq!(s.max, 4.0);
        assert!(close(
            s.rmse_over_radius(2.0).unwrap(),
            (25.0f64 / 3.0).sqrt() / 2.0,
            1e-12
        ));
        assert!(s.rmse_over_radius(0.0).is_err());
        assert!(matches!(
            position_errors(&[]),
            Err(MetricsError::Empty { .. })
        ));
        assert!(matches!(
            position_errors(&[([f64::NAN, 0.0], [0.0, 0.0])]),
            Err(MetricsError::NonFinite { index: 0, .. })
        ));
    }

    #[test]
    fn radial_deviation_by_hand() {
        let traj = [[1.0, 0.0], [0.0, 1.5], [-0.2, 0.0]];
        assert!(close(
            max_radial_deviation(&traj, [0.0, 0.0], 1.0).unwrap(),
            0.8,
            1e-12
        ));
    }

    #[test]
    fn alignment_interpolates_and_drops_outside() {
        let truth = [(0.0, [0.0, 0.0]), (1.0, [2.0, 4.0]), (2.0, [2.0, 4.0])];
        let est = [
            (-0.5, [9.0, 9.0]),
            (0.25, [1.0, 1.0]),
            (1.0, [2.0, 2.0]),
            (3.0, [0.0, 0.0]),
        ];
        let pairs = align_linear(&est, &truth).unwrap();
        assert_eq!(
            pairs,
            vec![([1.0, 1.0], [0.5, 1.0]), ([2.0, 2.0], [2.0, 4.0])]
        );
        let unsorted = [(1.0, [0.0, 0.0]), (1.0, [1.0, 1.0])];
        assert!(matches!(
            align_linear(&est, &unsorted),
            Err(MetricsError::UnsortedTruth { .. })
        ));
    }

    /// Area tolerance: see the module docs on the scanline error.
    const TOL: f64 = 1e-4;

    fn regular_polygon(n: usize, r: f64, laps: usize) -> Vec<Point> {
        (0..n * laps)
            .map(|k| {
                let a = k as f64 / n as f64 * 2.0 * PI;
                [r * a.cos(), r * a.sin()]
            })
            .collect()
    }

    #[test]
    fn inscribed_square_covers_two_over_pi() {
        let s = FRAC_1_SQRT_2;
        let sq = [[s, s], [-s, s], [-s, -s], [s, -s]];
        let a = area_ratio(&sq, [0.0, 0.0], 1.0).unwrap();
        assert!(close(a.covered, 2.0 / PI, TOL), "{a:?}");
        assert!(close(a.polygon, 2.0 / PI, TOL), "{a:?}");
        // Orientation does not matter.
        let rev: Vec<Point> = sq.iter().rev().copied().collect();
        assert!(close(
            area_ratio(&rev, [0.0, 0.0], 1.0).unwrap().covered,
            2.0 / PI,
            TOL
        ));
    }

    #[test]
    fn enclosing_and_half_planes() {
        // A 4 × 4 square around the unit disc covers all of it and is 16/π times its area.
        let big = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]];
        let a = area_ratio(&big, [0.0, 0.0], 1.0).unwrap();
        assert!(close(a.covered, 1.0, TOL));
        assert!(close(a.polygon, 16.0 / PI, TOL));
        // The right half plane (clipped to a 2 × 4 box) covers exactly half.
        let half = [[0.0, -2.0], [2.0, -2.0], [2.0, 2.0], [0.0, 2.0]];
        assert!(close(
            area_ratio(&half, [0.0, 0.0], 1.0).unwrap().covered,
            0.5,
            TOL
        ));
        // Disjoint: nothing covered.
        let far = [[5.0, 5.0], [6.0, 5.0], [6.0, 6.0]];
        let a = area_ratio(&far, [0.0, 0.0], 1.0).unwrap();
        assert_eq!(a.covered, 0.0);
        assert!(close(a.polygon, 0.5 / PI, TOL));
    }

    #[test]
    fn many_laps_and_self_intersection_use_nonzero_winding() {
        // A fine 512-gon of radius 1 (area (n/2) sin(2π/n)) driven three times is filled once.
        let n = 512;
        let exact = n as f64 / 2.0 * (2.0 * PI / n as f64).sin() / PI;
        let three = area_ratio(&regular_polygon(n, 1.0, 3), [0.0, 0.0], 1.0).unwrap();
        assert!(close(three.covered, exact, TOL), "{three:?} vs {exact}");
        assert!(close(three.polygon, exact, TOL));
        // A smaller circle of radius 0.5 off-centre by 0.5, touching the unit circle inside: 1/4.
        let small: Vec<Point> = regular_polygon(n, 0.5, 1)
            .into_iter()
            .map(|p| [p[0] + 0.5, p[1]])
            .collect();
        assert!(close(
            area_ratio(&small, [0.0, 0.0], 1.0).unwrap().covered,
            0.25 * exact,
            TOL
        ));
        // Bow tie: two triangles of area 1 each, wound in opposite directions; both count.
        let bow = [[-1.0, -1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, 1.0]];
        let a = area_ratio(&bow, [0.0, 0.0], 10.0).unwrap();
        assert!(close(a.polygon * 100.0 * PI, 2.0, TOL), "{a:?}");
        assert!(matches!(
            area_ratio(&bow[..2], [0.0, 0.0], 1.0),
            Err(MetricsError::TooFewVertices { n: 2 })
        ));
        assert!(area_ratio(&bow, [0.0, 0.0], -1.0).is_err());
    }

    #[test]
    fn gospa_by_hand() {
        let (c, p) = (2.0, 2.0);
        // Perfect match.
        let g = gospa(&[[0.0, 0.0]], &[[0.0, 0.0]], c, p).unwrap();
        assert_eq!(g.distance, 0.0);
        // One miss: c^p / 2 = 2 before the root.
        let g = gospa(&[], &[[0.0, 0.0]], c, p).unwrap();
        assert!(close(g.distance.powf(p), c.powf(p) / 2.0, 1e-12));
        assert_eq!((g.n_missed, g.n_false, g.matched), (1, 0, 0));
        // One false target and one localization error of 1 m: 1 + 2 = 3.
        let g = gospa(&[[1.0, 0.0], [9.0, 9.0]], &[[0.0, 0.0]], c, p).unwrap();
        assert!(close(g.distance, 3.0f64.sqrt(), 1e-12));
        assert_eq!((g.n_missed, g.n_false, g.matched), (0, 1, 1));
        // Beyond the cut-off a pair is a miss plus a false target: c^p/2 + c^p/2 = c^p.
        let g = gospa(&[[3.0, 0.0]], &[[0.0, 0.0]], c, p).unwrap();
        assert!(close(g.distance, c, 1e-12));
        assert_eq!(g.matched, 0);
        // The assignment is optimal, not greedy: greedy would pair (0.9) with truth 1 (d = 0.1)
        // and leave (0, 0) for truth 2 at d = 2 (cut-off); optimal pairs crosswise: 0.9² + 1.1².
        let g = gospa(
            &[[0.9, 0.0], [0.0, 0.0]],
            &[[1.0, 0.0], [-1.1, 0.0]],
            5.0,
            2.0,
        )
        .unwrap();
        assert!(close(g.localization, 0.01 + 1.21, 1e-12), "{g:?}");
        // Average over steps: (0 + sqrt(2)) / 2.
        let s = gospa_series(
            &[
                (vec![[0.0, 0.0]], vec![[0.0, 0.0]]),
                (vec![], vec![[0.0, 0.0]]),
            ],
            c,
            p,
        )
        .unwrap();
        assert!(close(s.mean, 2.0f64.sqrt() / 2.0, 1e-12));
        assert!(close(s.mean_missed, 1.0, 1e-12));
        assert!(gospa(&[], &[], 0.0, 2.0).is_err());
        assert!(gospa(&[], &[], 1.0, 0.5).is_err());
    }

    #[test]
    fn match_within_is_one_to_one_with_a_cutoff_either_way_round() {
        // Three victims, two people: the greedy pair (1, 0) at 0.4 m would leave victim 0 to
        // person 1 at 3 m, past the cut-off; the optimum pairs 0-0 and 1-1.
        let d = vec![vec![0.5, 3.0], vec![0.4, 0.6], vec![5.0, f64::NAN]];
        let mut m = match_within(&d, 2, 2.0, 2.0);
        m.sort_by_key(|x| x.0);
        assert_eq!(m, vec![(0, 0, 0.5), (1, 1, 0.6)]);
        // Transposed: two people, three victims.
        let t: Vec<Vec<f64>> = (0..2).map(|j| d.iter().map(|r| r[j]).collect()).collect();
        let mut m = match_within(&t, 3, 2.0, 2.0);
        m.sort_by_key(|x| x.0);
        assert_eq!(m, vec![(0, 0, 0.5), (1, 1, 0.6)]);
        assert!(match_within(&[vec![2.5]], 1, 2.0, 2.0).is_empty());
    }

    #[test]
    fn hungarian_finds_the_optimum_on_a_rectangular_case() {
        let cost = vec![
            vec![4.0, 1.0, 3.0, 9.0],
            vec![2.0, 0.0, 5.0, 9.0],
            vec![3.0, 2.0, 2.0, 0.5],
        ];
        let sol = hungarian(&cost, 4);
        let total: f64 = sol.iter().enumerate().map(|(i, &j)| cost[i][j]).sum();
        // Brute force over all injective maps.
        let mut best = f64::INFINITY;
        for a in 0..4 {
            for b in 0..4 {
                for c in 0..4 {
                    if a != b && b != c && a != c {
                        best = best.min(cost[0][a] + cost[1][b] + cost[2][c]);
                    }
                }
            }
        }
        assert_eq!(total, best);
    }

    #[test]
    fn identity_switches_by_hand() {
        let l = |id, x: f64| Labeled { id, p: [x, 0.0] };
        let steps = vec![
            (vec![l(10, 0.0), l(20, 5.0)], vec![l(1, 0.1), l(2, 5.1)]),
            // Truth 1 unmatched for a step (nothing near it): no switch.
            (vec![l(20, 5.0)], vec![l(1, 0.1), l(2, 5.1)]),
            (vec![l(10, 0.0), l(20, 5.0)], vec![l(1, 0.1), l(2, 5.1)]),
            // Ids swapped: both truths switch.
            (vec![l(20, 0.0), l(10, 5.0)], vec![l(1, 0.1), l(2, 5.1)]),
        ];
        let r = identity_switches(&steps, 1.0).unwrap();
        assert_eq!(
            r,
            IdentityReport {
                switches: 2,
                matches: 7,
                truths_matched: 2
            }
        );
    }
}

//! The foreign-streams folder's `metrics.py`, ported: a live display's sample-and-hold of the
//! estimate against the truth, and the area of the region a trajectory encloses.
//!
//! Definitions (`shared/data/cyberzoo-foreign/metrics.py`):
//! - [`sample_hold`]: at each truth time, the latest estimate at or before it (none before the
//!   first); estimates must be in time order (ties: the later in the list wins, as numpy's
//!   `searchsorted(side="right")`).
//! - [`evaluate`]: truth samples at `t >= t0`; errors of the held estimate where there is one;
//!   RMSE/r %, max, mean, area % and coverage % (share of those truth times that had an estimate).
//! - [`enclosed_area_ratio`]: the held points (consecutive repeats removed) closed into a ring;
//!   the region is the union of all faces of its noded linework, i.e. everything not reachable
//!   from far away without crossing the line ("filled outline": a lap inside another does not
//!   cancel it, unlike a winding or even-odd fill). metrics.py gets it from shapely's
//!   `polygonize(unary_union(...))`; here the linework is noded exactly (all segment crossings
//!   and collinear overlaps, O(n²) pruned by a sweep over x), the faces of the planar graph are
//!   traced, and the outer face's boundary walk is the region's outline. Its intersection with
//!   the true disc is integrated by [`metrics::area_ratio`]'s scanlines (error below 1e-4 of the
//!   disc; metrics.py's disc is a 1024-gon, 6e-6 smaller).

use std::collections::HashMap;

use crate::metrics::{self, MetricsError, Point};

/// Errors of a held estimate against the truth (metrics.py's `evaluate`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HeldErrors {
    /// 100 · RMSE / radius.
    pub rmse_r_pct: f64,
    /// Largest error, m.
    pub max_err_m: f64,
    /// Mean error, m.
    pub mean_err_m: f64,
    /// % of the true disc covered by the region the held trajectory encloses.
    pub area_pct: f64,
}

/// metrics.py's `evaluate` result: coverage always, errors when any truth time had an estimate.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Held {
    /// % of the truth times (t >= t0) at which an estimate was shown.
    pub coverage_pct: f64,
    /// The errors; `None` when nothing was shown.
    pub errors: Option<HeldErrors>,
}

/// Latest estimate at or before each time `t` (what a live display shows); `None` before the
/// first. `est` must be in non-decreasing time order.
pub fn sample_hold(est: &[(f64, Point)], t: &[f64]) -> Result<Vec<Option<Point>>, MetricsError> {
    for (i, w) in est.windows(2).enumerate() {
        if w[1].0 < w[0].0 || w[1].0.is_nan() {
            return Err(MetricsError::UnsortedEstimates {
                index: i + 1,
                t: w[1].0,
                prev: w[0].0,
            });
        }
    }
    Ok(t.iter()
        .map(|&ti| {
            let n = est.partition_point(|e| e.0 <= ti);
            n.checked_sub(1).map(|i| est[i].1)
        })
        .collect())
}

/// metrics.py's `evaluate`: the held estimate against `truth` (`[t, x, y]`) at `t >= t0`, for a
/// circle of `radius` about the origin.
pub fn evaluate(
    est: &[(f64, Point)],
    truth: &[[f64; 3]],
    radius: f64,
    t0: f64,
) -> Result<Held, MetricsError> {
    if !(radius.is_finite() && radius > 0.0) {
        return Err(MetricsError::BadParameter {
            name: "radius",
            value: radius,
            reason: "must be finite and > 0",
        });
    }
    let g: Vec<&[f64; 3]> = truth.iter().filter(|g| g[0] >= t0 - 1e-9).collect();
    if g.is_empty() {
        return Err(MetricsError::Empty { what: "truth" });
    }
    let times: Vec<f64> = g.iter().map(|g| g[0]).collect();
    let held = sample_hold(est, &times)?;
    let mut shown = Vec::new();
    let mut err = Vec::new();
    for (h, gt) in held.iter().zip(&g) {
        if let Some(p) = h {
            err.push((p[0] - gt[1]).hypot(p[1] - gt[2]));
            shown.push(*p);
        }
    }
    let coverage_pct = 100.0 * shown.len() as f64 / g.len() as f64;
    if err.is_empty() {
        return Ok(Held {
            coverage_pct,
            errors: None,
        });
    }
    let n = err.len() as f64;
    let rmse = (err.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    Ok(Held {
        coverage_pct,
        errors: Some(HeldErrors {
            rmse_r_pct: 100.0 * rmse / radius,
            max_err_m: err.iter().copied().fold(0.0, f64::max),
            mean_err_m: err.iter().sum::<f64>() / n,
            area_pct: enclosed_area_ratio(&shown, radius)?,
        }),
    })
}

/// % of the disc of `radius` about the origin covered by the region the closed trajectory `xy`
/// encloses (see the module docs); 0 for fewer than 3 distinct consecutive points.
pub fn enclosed_area_ratio(xy: &[Point], radius: f64) -> Result<f64, MetricsError> {
    let ring = enclosed_outline(xy)?;
    if ring.len() < 3 {
        return Ok(0.0);
    }
    Ok(100.0 * metrics::area_ratio(&ring, [0.0, 0.0], radius)?.covered)
}

fn cross(a: Point, b: Point) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

fn norm(a: Point) -> f64 {
    a[0].hypot(a[1])
}

/// Vertex identity after noding: 1 nm cells (intersection points are computed once and shared,
/// so equal points are bit-equal; the grid only merges what rounding split).
fn key(p: Point) -> (i64, i64) {
    ((p[0] * 1e9).round() as i64, (p[1] * 1e9).round() as i64)
}

/// Splits of segments `i` (a→b) and `j` (c→d) where they meet: crossings, touches and the ends
/// of collinear overlaps, as `(segment, parameter along it, point)`.
fn meet(
    (i, a, b): (usize, Point, Point),
    (j, c, d): (usize, Point, Point),
    out: &mut Vec<(usize, f64, Point)>,
) {
    let (r, s, qp) = (sub(b, a), sub(d, c), sub(c, a));
    let (lr, ls) = (norm(r), norm(s));
    let denom = cross(r, s);
    const EPS: f64 = 1e-12;
    if denom.abs() > EPS * lr * ls {
        let t = cross(qp, s) / denom;
        let u = cross(qp, r) / denom;
        if (-EPS..=1.0 + EPS).contains(&t) && (-EPS..=1.0 + EPS).contains(&u) {
            let (t, u) = (t.clamp(0.0, 1.0), u.clamp(0.0, 1.0));
            // An end touching the other segment is that end itself, bit for bit.
            let p = if u == 0.0 {
                c
            } else if u == 1.0 {
                d
            } else if t == 0.0 {
                a
            } else if t == 1.0 {
                b
            } else {
                [a[0] + t * r[0], a[1] + t * r[1]]
            };
            out.push((i, t, p));
            out.push((j, u, p));
        }
        return;
    }
    // Parallel: only collinear overlaps meet; each segment is split at the other's ends.
    if cross(qp, r).abs() > EPS * lr * lr.max(norm(qp)) {
        return;
    }
    let on = |p: Point, o: Point, v: Point, lv: f64| {
        let t = (sub(p, o)[0] * v[0] + sub(p, o)[1] * v[1]) / (lv * lv);
        (t > 0.0 && t < 1.0).then_some(t)
    };
    for p in [c, d] {
        if let Some(t) = on(p, a, r, lr) {
            out.push((i, t, p));
        }
    }
    for p in [a, b] {
        if let Some(u) = on(p, c, s, ls) {
            out.push((j, u, p));
        }
    }
}

/// The outline of the region the closed trajectory encloses: the boundary walk of the outer
/// face of its noded linework (clockwise; bridges walked both ways, so they add no area).
/// Empty when the trajectory encloses nothing.
pub fn enclosed_outline(xy: &[Point]) -> Result<Vec<Point>, MetricsError> {
    for (index, p) in xy.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(MetricsError::NonFinite {
                what: "trajectory",
                index,
                value: *p,
            });
        }
    }
    let mut pts: Vec<Point> = Vec::with_capacity(xy.len());
    for (i, p) in xy.iter().enumerate() {
        if i == 0 || *p != xy[i - 1] {
            pts.push(*p);
        }
    }
    if pts.len() < 3 {
        return Ok(Vec::new());
    }
    let n = pts.len();
    let segs: Vec<(Point, Point)> = (0..n)
        .map(|i| (pts[i], pts[(i + 1) % n]))
        .filter(|(a, b)| a != b)
        .collect();
    // Node: every segment split where another meets it.
    let mut splits: Vec<(usize, f64, Point)> = Vec::new();
    for (i, (a, b)) in segs.iter().enumerate() {
        splits.push((i, 0.0, *a));
        splits.push((i, 1.0, *b));
    }
    let bbox = |s: &(Point, Point)| {
        (
            s.0[0].min(s.1[0]),
            s.0[0].max(s.1[0]),
            s.0[1].min(s.1[1]),
            s.0[1].max(s.1[1]),
        )
    };
    let boxes: Vec<(f64, f64, f64, f64)> = segs.iter().map(bbox).collect();
    let mut order: Vec<usize> = (0..segs.len()).collect();
    order.sort_by(|&p, &q| boxes[p].0.total_cmp(&boxes[q].0));
    for (k, &i) in order.iter().enumerate() {
        let bi = boxes[i];
        for &j in &order[k + 1..] {
            let bj = boxes[j];
            if bj.0 > bi.1 {
                break;
            }
            if bj.2 > bi.3 || bj.3 < bi.2 {
                continue;
            }
            meet(
                (i, segs[i].0, segs[i].1),
                (j, segs[j].0, segs[j].1),
                &mut splits,
            );
        }
    }
    splits.sort_by(|p, q| p.0.cmp(&q.0).then(p.1.total_cmp(&q.1)));
    // Planar graph: vertices by key, undirected edges deduplicated (collinear overlaps coincide).
    let mut ids: HashMap<(i64, i64), usize> = HashMap::new();
    let mut verts: Vec<Point> = Vec::new();
    let mut vid = |p: Point| -> usize {
        *ids.entry(key(p)).or_insert_with(|| {
            verts.push(p);
            verts.len() - 1
        })
    };
    let mut edges: std::collections::BTreeSet<(usize, usize)> = Default::default();
    let mut prev: Option<(usize, usize)> = None;
    for &(s, _, p) in &splits {
        let v = vid(p);
        if let Some((ps, pv)) = prev
            && ps == s
            && pv != v
        {
            edges.insert((pv.min(v), pv.max(v)));
        }
        prev = Some((s, v));
    }
    if edges.len() < 3 {
        return Ok(Vec::new());
    }
    // Neighbours of each vertex counter-clockwise by angle.
    let mut adj: Vec<Vec<(f64, usize)>> = vec![Vec::new(); verts.len()];
    let angle = |from: usize, to: usize| {
        let d = sub(verts[to], verts[from]);
        d[1].atan2(d[0])
    };
    for &(u, v) in &edges {
        adj[u].push((angle(u, v), v));
        adj[v].push((angle(v, u), u));
    }
    for a in adj.iter_mut() {
        a.sort_by(|p, q| p.0.total_cmp(&q.0));
    }
    let mut pos: HashMap<(usize, usize), usize> = HashMap::with_capacity(2 * edges.len());
    for (u, a) in adj.iter().enumerate() {
        for (k, &(_, v)) in a.iter().enumerate() {
            pos.insert((u, v), k);
        }
    }
    // Trace every face: after u→v, turn to v's next neighbour clockwise from u. Bounded faces
    // come out counter-clockwise (positive area), the outer face clockwise (negative).
    let mut seen: std::collections::HashSet<(usize, usize)> = Default::default();
    let mut best: (f64, Vec<usize>) = (0.0, Vec::new());
    for (u0, a) in adj.iter().enumerate() {
        for &(_, v0) in a {
            if seen.contains(&(u0, v0)) {
                continue;
            }
            let mut walk = Vec::new();
            let (mut u, mut v) = (u0, v0);
            let mut area2 = 0.0;
            loop {
                seen.insert((u, v));
                walk.push(u);
                area2 += cross(verts[u], verts[v]);
                let av = &adj[v];
                let k = pos[&(v, u)];
                let w = av[(k + av.len() - 1) % av.len()].1;
                (u, v) = (v, w);
                if (u, v) == (u0, v0) || walk.len() > 4 * edges.len() + 4 {
                    break;
                }
            }
            if area2 < best.0 {
                best = (area2, walk);
            }
        }
    }
    Ok(best.1.into_iter().map(|i| verts[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// An n-gon lap about (cx, 0) from angle `a0`, back to its first point; `dir` ±1 sets the
    /// direction.
    fn lap(n: usize, r: f64, cx: f64, a0: f64, dir: f64) -> Vec<Point> {
        (0..=n)
            .map(|k| {
                let a = a0 + dir * k as f64 / n as f64 * 2.0 * PI;
                [cx + r * a.cos(), r * a.sin()]
            })
            .collect()
    }

    fn ngon(n: usize, r: f64) -> f64 {
        n as f64 / 2.0 * (2.0 * PI / n as f64).sin() * r * r
    }

    #[test]
    fn a_lap_inside_another_is_filled_not_cancelled() {
        // A closed lap counter-clockwise (r = 1), over to a closed lap clockwise (r = 0.5) and
        // back: a winding fill leaves the inner disc empty (1 − 1 = 0); the filled outline
        // covers the whole disc (shapely agrees: 99.9959 %).
        let mut xy = lap(400, 1.0, 0.0, 0.0, 1.0);
        xy.extend(lap(400, 0.5, 0.0, 0.0, -1.0));
        let exact = 100.0 * ngon(400, 1.0) / PI;
        let a = enclosed_area_ratio(&xy, 1.0).unwrap();
        assert!((a - exact).abs() < 0.02, "{a} vs {exact}");
        let winding = metrics::area_ratio(&xy, [0.0, 0.0], 1.0).unwrap().covered * 100.0;
        assert!(
            winding < 80.0,
            "the winding fill would cancel the inner lap: {winding}"
        );
        // Without closing the outer lap, the gap between the two crossings joins the inner disc
        // to the outside: a simple ring around the annulus only (shapely: 74.8099 %).
        let mut open: Vec<Point> = lap(400, 1.0, 0.0, 0.0, 1.0)[..400].to_vec();
        open.extend(lap(400, 0.5, 0.0, 0.0, -1.0)[..400].iter().copied());
        let a = enclosed_area_ratio(&open, 1.0).unwrap();
        assert!((a - 74.80987).abs() < 0.02, "{a}");
    }

    #[test]
    fn figure_eight_and_bridges() {
        // Two loops of diameter 1 meeting at the origin; the second reached over a 0.2 m
        // bridge walked both ways.
        let mut xy = lap(256, 0.5, 0.5, PI, 1.0);
        xy.extend(lap(256, 0.5, -0.7, 0.0, 1.0));
        let a = enclosed_area_ratio(&xy, 2.0).unwrap();
        let want = 100.0 * 2.0 * ngon(256, 0.5) / (PI * 4.0);
        assert!((a - want).abs() < 0.02, "{a} vs {want}");
    }

    #[test]
    fn retraced_and_degenerate_paths_enclose_nothing() {
        let line = [[0.0, 0.0], [1.0, 0.0], [0.5, 0.0], [2.0, 0.0]];
        assert_eq!(enclosed_area_ratio(&line, 1.0).unwrap(), 0.0);
        assert_eq!(
            enclosed_area_ratio(&[[0.0, 0.0], [1.0, 1.0]], 1.0).unwrap(),
            0.0
        );
        assert!(enclosed_area_ratio(&[[f64::NAN, 0.0], [1.0, 1.0], [0.0, 1.0]], 1.0).is_err());
        // A square with an exactly retraced side is still the square.
        let sq = [
            [-2.0, -2.0],
            [2.0, -2.0],
            [2.0, 2.0],
            [-2.0, 2.0],
            [-2.0, 0.0],
            [-2.0, 1.0],
            [-2.0, -2.0],
        ];
        assert!((enclosed_area_ratio(&sq, 1.0).unwrap() - 100.0).abs() < 0.01);
    }

    #[test]
    fn sample_hold_matches_searchsorted_right() {
        let est = [(1.0, [1.0, 0.0]), (2.0, [2.0, 0.0]), (2.0, [3.0, 0.0])];
        let h = sample_hold(&est, &[0.5, 1.0, 1.5, 2.0, 9.0]).unwrap();
        assert_eq!(
            h,
            vec![
                None,
                Some([1.0, 0.0]),
                Some([1.0, 0.0]),
                Some([3.0, 0.0]),
                Some([3.0, 0.0])
            ]
        );
        assert!(sample_hold(&[(2.0, [0.0, 0.0]), (1.0, [0.0, 0.0])], &[1.0]).is_err());
    }

    #[test]
    fn evaluate_by_hand() {
        // Truth still at (1, 0) at 0, 1, 2, 3 s; estimate (1, 1) from 1.5 s: t0 = 1 leaves 3
        // truth times, 2 shown, each 1 m off.
        let truth = [
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [2.0, 1.0, 0.0],
            [3.0, 1.0, 0.0],
        ];
        let h = evaluate(&[(1.5, [1.0, 1.0])], &truth, 2.0, 1.0).unwrap();
        assert!((h.coverage_pct - 200.0 / 3.0).abs() < 1e-12);
        let e = h.errors.unwrap();
        assert_eq!((e.rmse_r_pct, e.max_err_m, e.mean_err_m), (50.0, 1.0, 1.0));
        assert_eq!(e.area_pct, 0.0);
        let none = evaluate(&[], &truth, 2.0, 1.0).unwrap();
        assert_eq!((none.coverage_pct, none.errors), (0.0, None));
        assert!(evaluate(&[], &truth, 0.0, 1.0).is_err());
    }
}

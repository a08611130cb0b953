//! Rule-based keypoint completion (the research's algorithm) with the rules as data.
//!
//! Each missing keypoint has an ordered list of dependency sets with weights. The first set whose
//! points are all located gives the weighted average; passes repeat (up to 10) so completed points
//! can serve others. A `mirror` rule copies the other side's limb segment, reflected across the
//! body's mid-line, which covers unusual poses where the same-side rules have nothing to work with.
//!
//! Table syntax, one rule per line (`#` starts a comment):
//! ```text
//! left_elbow <- 0.5 left_wrist + 0.5 left_shoulder     # weighted set (weights sum to one)
//! left_elbow <- mirror right_elbow                      # reflect the other side's segment
//! left_knee  <- 1.0 left_hip  [0.3]                     # optional confidence factor in (0, 1]
//! ```
//! Rows for a `left_*` target are mirrored into the `right_*` rows automatically (same order), so
//! the table lists the nose and the left side only.

use serde::{Deserialize, Serialize};

use crate::skeleton::{Joint, NUM_JOINTS, Skeleton};
use crate::{BodyError, Completer};

/// Convex rules in the style of the published algorithm (weights in [0, 1], summing to one).
/// The elbow rows are the research's examples; a convex rule cannot place a point outside its
/// neighbours, so heads sink onto shoulders and legs fold onto the hips.
pub const PUBLISHED_RULES: &str = "\
# target        <- dependency set (first set with all points located wins)
nose            <- 0.5 left_eye + 0.5 right_eye
nose            <- 0.5 left_ear + 0.5 right_ear
nose            <- 0.6 left_eye + 0.4 left_ear
nose            <- 0.6 right_eye + 0.4 right_ear
nose            <- 0.5 left_shoulder + 0.5 right_shoulder
left_eye        <- 0.5 nose + 0.5 left_ear
left_eye        <- 0.7 nose + 0.3 right_eye
left_eye        <- mirror right_eye
left_eye        <- 0.5 left_shoulder + 0.5 right_shoulder
left_ear        <- 0.6 left_eye + 0.4 right_ear
left_ear        <- 0.5 nose + 0.5 left_shoulder
left_ear        <- mirror right_ear
left_ear        <- 0.5 left_shoulder + 0.5 right_shoulder
left_shoulder   <- 0.4 right_shoulder + 0.3 left_hip + 0.3 left_elbow
left_shoulder   <- 0.5 left_elbow + 0.5 left_ear
left_shoulder   <- 0.5 right_shoulder + 0.5 left_hip
left_shoulder   <- 1.0 right_shoulder
left_elbow      <- 0.5 left_wrist + 0.5 left_shoulder
left_elbow      <- 0.2 left_shoulder + 0.4 right_shoulder + 0.4 right_elbow
left_elbow      <- mirror right_elbow
left_elbow      <- 0.5 left_shoulder + 0.5 left_hip
left_wrist      <- 0.5 left_elbow + 0.5 left_hip
left_wrist      <- mirror right_wrist
left_wrist      <- 1.0 left_elbow
left_hip        <- 0.4 right_hip + 0.3 left_shoulder + 0.3 left_knee
left_hip        <- 0.5 left_shoulder + 0.5 left_knee
left_hip        <- 0.5 right_hip + 0.5 left_shoulder
left_hip        <- 1.0 left_shoulder
left_knee       <- 0.5 left_hip + 0.5 left_ankle
left_knee       <- 0.2 left_hip + 0.4 right_hip + 0.4 right_knee
left_knee       <- mirror right_knee
left_knee       <- 1.0 left_hip
left_ankle      <- 0.5 left_knee + 0.5 right_ankle
left_ankle      <- mirror right_ankle
left_ankle      <- 1.0 left_knee
";

/// Dependency sets of the affine rule table, with uniform starting weights;
/// [`RuleTable::fit_affine`] fits them on annotations, and [`AFFINE_RULES`] holds weights fitted
/// on the training half of the COCO slice. Sets have three non-collinear points where possible,
/// so an affine combination can extrapolate (head above the shoulders, knee below the hip).
pub const AFFINE_RULE_SETS: &str = include_str!("rules_affine_sets.txt");

/// The affine rule table with weights fitted (least squares, sum to one, ridge toward uniform) on
/// the even-id half of the COCO val2017 slice; regenerate with `RuleTable::fit_affine`.
pub const AFFINE_RULES: &str = include_str!("rules_affine_fitted.txt");

/// How a rule computes its target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum RuleKind {
    /// Weighted sum of located points (weights sum to one).
    Weighted(Vec<(Joint, f64)>),
    /// The other side's segment reflected across the body mid-line.
    Mirror(Joint),
}

/// One row of the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rule {
    /// Point the rule fills.
    pub target: Joint,
    /// How.
    pub kind: RuleKind,
    /// Confidence factor of this rule in (0, 1].
    pub quality: f64,
}

/// An ordered rule table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RuleTable {
    /// Rules in priority order (per target, the first applicable one is used).
    pub rules: Vec<Rule>,
}

/// Anchor a segment hangs from, for mirror rules (the point the reflected offset starts at).
fn anchor(j: Joint) -> Option<Joint> {
    use Joint::*;
    Some(match j {
        LeftEye | RightEye | LeftEar | RightEar => Nose,
        LeftElbow => LeftShoulder,
        RightElbow => RightShoulder,
        LeftWrist => LeftElbow,
        RightWrist => RightElbow,
        LeftKnee => LeftHip,
        RightKnee => RightHip,
        LeftAnkle => LeftKnee,
        RightAnkle => RightKnee,
        Nose | LeftShoulder | RightShoulder | LeftHip | RightHip => return None,
    })
}

impl RuleTable {
    /// Parses a table (see the module docs for the syntax).
    pub fn parse(text: &str) -> Result<Self, BodyError> {
        let mut rules = Vec::new();
        let mut counts = [0usize; NUM_JOINTS];
        for (n, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let err = |reason: &str| BodyError::RuleTable {
                line: n + 1,
                reason: reason.to_string(),
                text: raw.to_string(),
            };
            let (lhs, rhs) = line.split_once("<-").ok_or_else(|| err("missing `<-`"))?;
            let target = Joint::from_name(lhs.trim()).ok_or_else(|| err("unknown target joint"))?;
            let mut rhs = rhs.trim();
            let mut quality_given = None;
            if let Some(open) = rhs.rfind('[')
                && rhs.ends_with(']')
            {
                let q: f64 = rhs[open + 1..rhs.len() - 1]
                    .trim()
                    .parse()
                    .map_err(|_| err("quality `[q]` is not a number"))?;
                if !(q > 0.0 && q <= 1.0) {
                    return Err(err("quality must be in (0, 1]"));
                }
                quality_given = Some(q);
                rhs = rhs[..open].trim();
            }
            let kind = if let Some(src) = rhs.strip_prefix("mirror") {
                let src =
                    Joint::from_name(src.trim()).ok_or_else(|| err("unknown mirror source"))?;
                if src != target.mirror() || anchor(target).is_none() {
                    return Err(err(
                        "mirror needs a limb or face joint and its other-side joint",
                    ));
                }
                RuleKind::Mirror(src)
            } else {
                let mut terms = Vec::new();
                for term in rhs.split('+') {
                    let mut it = term.split_whitespace();
                    let (w, j) = match (it.next(), it.next(), it.next()) {
                        (Some(w), Some(j), None) => (w, j),
                        _ => return Err(err("term must be `<weight> <joint>`")),
                    };
                    let w: f64 = w.parse().map_err(|_| err("weight is not a number"))?;
                    let j = Joint::from_name(j).ok_or_else(|| err("unknown source joint"))?;
                    if !w.is_finite() || j == target || terms.iter().any(|(k, _)| *k == j) {
                        return Err(err(
                            "weight not finite, or source repeated or equal to target",
                        ));
                    }
                    terms.push((j, w));
                }
                let sum: f64 = terms.iter().map(|t| t.1).sum();
                if (sum - 1.0).abs() > 1e-3 {
                    return Err(err("weights must sum to one"));
                }
                RuleKind::Weighted(terms)
            };
            let rank = counts[target.index()];
            counts[target.index()] += 1;
            let quality = quality_given.unwrap_or(match kind {
                RuleKind::Mirror(_) => 0.5,
                RuleKind::Weighted(_) => 0.9 * 0.85f64.powi(rank as i32),
            });
            rules.push(Rule {
                target,
                kind,
                quality,
            });
        }
        // Right-side rows are the mirror images of the left-side rows, unless listed explicitly.
        let explicit_right: Vec<bool> = Joint::ALL.iter().map(|j| counts[j.index()] > 0).collect();
        let mirrored: Vec<Rule> = rules
            .iter()
            .filter(|r| {
                r.target.name().starts_with("left_") && !explicit_right[r.target.mirror().index()]
            })
            .map(|r| Rule {
                target: r.target.mirror(),
                kind: match &r.kind {
                    RuleKind::Weighted(t) => {
                        RuleKind::Weighted(t.iter().map(|(j, w)| (j.mirror(), *w)).collect())
                    }
                    RuleKind::Mirror(j) => RuleKind::Mirror(j.mirror()),
                },
                quality: r.quality,
            })
            .collect();
        rules.extend(mirrored);
        let table = RuleTable { rules };
        if let Some(j) = Joint::ALL
            .iter()
            .find(|j| !table.rules.iter().any(|r| r.target == **j))
        {
            return Err(BodyError::RuleTable {
                line: 0,
                reason: format!("no rule for {}", j.name()),
                text: String::new(),
            });
        }
        Ok(table)
    }

    /// The published-style convex table.
    pub fn published() -> Self {
        #[allow(clippy::expect_used)]
        Self::parse(PUBLISHED_RULES).expect("built-in PUBLISHED_RULES parses (tested)")
    }

    /// The affine table with weights fitted on the COCO training half.
    pub fn affine() -> Self {
        #[allow(clippy::expect_used)]
        Self::parse(AFFINE_RULES).expect("built-in AFFINE_RULES parses (tested)")
    }

    /// Writes the table back in its text syntax (all rows, right side included).
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        for r in &self.rules {
            let rhs = match &r.kind {
                RuleKind::Mirror(j) => format!("mirror {}", j.name()),
                RuleKind::Weighted(t) => t
                    .iter()
                    .map(|(j, w)| format!("{w:.4} {}", j.name()))
                    .collect::<Vec<_>>()
                    .join(" + "),
            };
            s.push_str(&format!(
                "{:<15} <- {rhs}  [{:.3}]\n",
                r.target.name(),
                r.quality
            ));
        }
        s
    }

    /// Refits the weights of every weighted rule on annotated skeletons: least squares on the
    /// torso-normalised positions with the weights constrained to sum to one (so they may
    /// extrapolate) and a ridge pulling them toward uniform weights (`ridge` per sample-free unit;
    /// 1.0 works). Training skeletons are also used mirrored, so left and right rules get the same
    /// weights. Rules with fewer than 20 complete samples keep uniform weights.
    /// Rule quality becomes `exp(-rms)` of the fitted residual (torso-normalised).
    pub fn fit_affine(&self, train: &[Skeleton], ridge: f64) -> RuleTable {
        let mut data: Vec<Skeleton> = Vec::with_capacity(train.len() * 2);
        for s in train {
            if let Some((c, scale)) = crate::gaussian::torso_frame(s) {
                let n = normalise(s, c, scale);
                data.push(n.flipped(0.0));
                data.push(n);
            }
        }
        let rules = self
            .rules
            .iter()
            .map(|r| match &r.kind {
                RuleKind::Mirror(_) => r.clone(),
                RuleKind::Weighted(terms) => {
                    let src: Vec<Joint> = terms.iter().map(|t| t.0).collect();
                    let (w, rms) = fit_weights(&data, r.target, &src, ridge);
                    Rule {
                        target: r.target,
                        kind: RuleKind::Weighted(src.into_iter().zip(w).collect()),
                        quality: (-rms).exp().clamp(0.05, 0.95),
                    }
                }
            })
            .collect();
        RuleTable { rules }
    }

    /// Applies a rule to a skeleton; `None` when a needed point is not located.
    fn apply(&self, rule: &Rule, s: &Skeleton) -> Option<(f64, f64, f64)> {
        match &rule.kind {
            RuleKind::Weighted(terms) => {
                let (mut x, mut y, mut c) = (0.0, 0.0, 1.0f64);
                for (j, w) in terms {
                    let p = s.get(*j)?;
                    x += w * p.x;
                    y += w * p.y;
                    c = c.min(p.conf);
                }
                Some((x, y, c * rule.quality))
            }
            RuleKind::Mirror(src) => {
                let a_t = s.get(anchor(rule.target)?)?;
                let q = s.get(*src)?;
                let a_q = s.get(anchor(*src)?)?;
                // Body left-right direction: the shoulder line, else the hip line.
                let (ux, uy) = line_dir(s, Joint::LeftShoulder, Joint::RightShoulder)
                    .or_else(|| line_dir(s, Joint::LeftHip, Joint::RightHip))?;
                let (vx, vy) = (q.x - a_q.x, q.y - a_q.y);
                let along = vx * ux + vy * uy;
                let (rx, ry) = (vx - 2.0 * along * ux, vy - 2.0 * along * uy);
                Some((a_t.x + rx, a_t.y + ry, q.conf.min(a_t.conf) * rule.quality))
            }
        }
    }
}

fn line_dir(s: &Skeleton, a: Joint, b: Joint) -> Option<(f64, f64)> {
    let (pa, pb) = (s.get(a)?, s.get(b)?);
    let (dx, dy) = (pb.x - pa.x, pb.y - pa.y);
    let n = dx.hypot(dy);
    (n > 1e-9).then(|| (dx / n, dy / n))
}

fn normalise(s: &Skeleton, c: (f64, f64), scale: f64) -> Skeleton {
    let mut out = Skeleton::empty();
    for (j, p) in s.located() {
        // Values come from a valid skeleton and a positive scale: stays finite.
        let _ = out.set_observed(
            j,
            crate::Keypoint::new((p.x - c.0) / scale, (p.y - c.1) / scale, 1.0),
        );
    }
    out
}

/// Least squares for weights summing to one, ridge toward uniform; returns (weights, rms).
fn fit_weights(data: &[Skeleton], target: Joint, src: &[Joint], ridge: f64) -> (Vec<f64>, f64) {
    let n = src.len();
    let uniform = vec![1.0 / n as f64; n];
    if n == 1 {
        return (vec![1.0], rms(data, target, src, &uniform));
    }
    // Substitute w_last = 1 - sum(others): x_t - x_l = sum_i w_i (x_i - x_l), i < n-1.
    let m = n - 1;
    let mut ata = vec![0.0; m * m];
    let mut atb = vec![0.0; m];
    let mut count = 0usize;
    for s in data {
        let Some(t) = s.get(target) else { continue };
        let Some(pts): Option<Vec<_>> = src.iter().map(|j| s.get(*j)).collect() else {
            continue;
        };
        count += 1;
        let last = pts[n - 1];
        for (bx, ax) in [(t.x - last.x, 0), (t.y - last.y, 1)] {
            let a: Vec<f64> = pts[..m]
                .iter()
                .map(|p| if ax == 0 { p.x - last.x } else { p.y - last.y })
                .collect();
            for i in 0..m {
                atb[i] += a[i] * bx;
                for k in 0..m {
                    ata[i * m + k] += a[i] * a[k];
                }
            }
        }
    }
    if count < 20 {
        return (uniform.clone(), rms(data, target, src, &uniform));
    }
    for i in 0..m {
        ata[i * m + i] += ridge;
        atb[i] += ridge * uniform[i];
    }
    let Some(sol) = crate::linalg::solve_spd(&ata, &atb, m) else {
        return (uniform.clone(), rms(data, target, src, &uniform));
    };
    let mut w = sol;
    let last = 1.0 - w.iter().sum::<f64>();
    w.push(last);
    let r = rms(data, target, src, &w);
    (w, r)
}

fn rms(data: &[Skeleton], target: Joint, src: &[Joint], w: &[f64]) -> f64 {
    let (mut acc, mut n) = (0.0, 0usize);
    for s in data {
        let Some(t) = s.get(target) else { continue };
        let Some(pts): Option<Vec<_>> = src.iter().map(|j| s.get(*j)).collect() else {
            continue;
        };
        let x: f64 = pts.iter().zip(w).map(|(p, w)| p.x * w).sum();
        let y: f64 = pts.iter().zip(w).map(|(p, w)| p.y * w).sum();
        acc += (x - t.x).powi(2) + (y - t.y).powi(2);
        n += 1;
    }
    if n == 0 { 1.0 } else { (acc / n as f64).sqrt() }
}

/// Rule-based completer.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RuleCompleter {
    /// Rules used.
    pub table: RuleTable,
    /// Passes at most (the research uses 10).
    pub max_passes: usize,
    /// Name shown in reports.
    pub name: String,
}

impl RuleCompleter {
    /// A completer over a table with 10 passes.
    pub fn new(table: RuleTable, name: impl Into<String>) -> Self {
        RuleCompleter {
            table,
            max_passes: 10,
            name: name.into(),
        }
    }
}

impl Completer for RuleCompleter {
    fn name(&self) -> &str {
        &self.name
    }

    fn complete(&self, skeleton: &Skeleton) -> Skeleton {
        let mut cur = skeleton.clone();
        for _ in 0..self.max_passes {
            // Each pass reads the previous pass's result, so the outcome does not depend on
            // the order of targets in the table.
            let prev = cur.clone();
            let mut changed = false;
            for j in Joint::ALL {
                if prev.get(j).is_some() {
                    continue;
                }
                let hit = self
                    .table
                    .rules
                    .iter()
                    .filter(|r| r.target == j)
                    .find_map(|r| self.table.apply(r, &prev));
                if let Some((x, y, c)) = hit
                    && cur.set_completed(j, x, y, c).is_ok()
                {
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        cur
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Keypoint, PointStatus};

    /// A hand-made frontal standing person, ~170 px tall (x right, y down; person's left on the
    /// image right as when facing the camera).
    fn person() -> Skeleton {
        let pts: [(f64, f64); NUM_JOINTS] = [
            (100.0, 20.0),  // nose
            (104.0, 16.0),  // left eye
            (96.0, 16.0),   // right eye
            (110.0, 19.0),  // left ear
            (90.0, 19.0),   // right ear
            (119.0, 40.0),  // left shoulder
            (81.0, 40.0),   // right shoulder
            (124.0, 70.0),  // left elbow
            (76.0, 70.0),   // right elbow
            (126.0, 95.0),  // left wrist
            (74.0, 95.0),   // right wrist
            (110.0, 90.0),  // left hip
            (90.0, 90.0),   // right hip
            (111.0, 132.0), // left knee
            (89.0, 132.0),  // right knee
            (112.0, 173.0), // left ankle
            (88.0, 173.0),  // right ankle
        ];
        let mut s = Skeleton::empty();
        for (j, (x, y)) in Joint::ALL.iter().zip(pts) {
            s.set_observed(*j, Keypoint::new(x, y, 1.0)).unwrap();
        }
        s
    }

    fn sources(r: &Rule) -> Vec<Joint> {
        match &r.kind {
            RuleKind::Weighted(t) => t.iter().map(|x| x.0).collect(),
            RuleKind::Mirror(j) => {
                let mut v = vec![*j, anchor(*j).unwrap(), anchor(r.target).unwrap()];
                v.extend([Joint::LeftShoulder, Joint::RightShoulder]);
                v
            }
        }
    }

    fn only(s: &Skeleton, keep: &[Joint]) -> Skeleton {
        let mut out = Skeleton::empty();
        for j in keep {
            out.set_observed(*j, *s.get(*j).unwrap()).unwrap();
        }
        out
    }

    fn apply_single(r: &Rule, s: &Skeleton) -> Keypoint {
        let c = RuleCompleter::new(
            RuleTable {
                rules: vec![r.clone()],
            },
            "one rule",
        );
        let out = c.complete(&only(s, &sources(r)));
        assert!(
            matches!(out.status(r.target), PointStatus::Completed { .. }),
            "{:?} did not fire",
            r
        );
        *out.get(r.target).unwrap()
    }

    #[test]
    fn every_published_rule_is_convex_and_computes_its_weighted_average() {
        let p = person();
        for r in &RuleTable::published().rules {
            let got = apply_single(r, &p);
            if let RuleKind::Weighted(terms) = &r.kind {
                let (ex, ey) = terms.iter().fold((0.0, 0.0), |a, (j, w)| {
                    let q = p.get(*j).unwrap();
                    (a.0 + w * q.x, a.1 + w * q.y)
                });
                assert!(
                    (got.x - ex).abs() < 1e-9 && (got.y - ey).abs() < 1e-9,
                    "{r:?}"
                );
                // Convex: inside the sources' bounding box.
                let xs: Vec<f64> = terms.iter().map(|(j, _)| p.get(*j).unwrap().x).collect();
                let ys: Vec<f64> = terms.iter().map(|(j, _)| p.get(*j).unwrap().y).collect();
                let inside = |v: f64, s: &[f64]| {
                    v >= s.iter().cloned().fold(f64::INFINITY, f64::min) - 1e-9
                        && v <= s.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + 1e-9
                };
                assert!(inside(got.x, &xs) && inside(got.y, &ys), "{r:?}");
                assert!(terms.iter().all(|(_, w)| (0.0..=1.0).contains(w)));
            }
            assert!(got.conf > 0.0 && got.conf < 1.0);
        }
    }

    #[test]
    fn every_affine_rule_lands_near_the_true_point() {
        let p = person();
        let torso = 50.0;
        for r in &RuleTable::affine().rules {
            let got = apply_single(r, &p);
            let t = p.get(r.target).unwrap();
            let err = (got.x - t.x).hypot(got.y - t.y) / torso;
            // Copy-style last resorts (low fitted quality) are allowed to be rough.
            let bound = if r.quality >= 0.5 { 0.6 } else { 1.6 };
            assert!(
                err < bound,
                "{} err {err:.2} torso lengths: {r:?}",
                r.target.name()
            );
        }
    }

    #[test]
    fn mirror_rule_reflects_the_other_side_across_the_mid_line() {
        let p = person();
        let rule = Rule {
            target: Joint::RightElbow,
            kind: RuleKind::Mirror(Joint::LeftElbow),
            quality: 0.5,
        };
        let got = apply_single(&rule, &p);
        // The hand-made person is symmetric about x = 100.
        assert!(
            (got.x - 76.0).abs() < 1e-9 && (got.y - 70.0).abs() < 1e-9,
            "{got:?}"
        );
    }

    #[test]
    fn affine_rules_extrapolate_the_head_above_the_shoulders() {
        let p = person();
        let keep = [
            Joint::LeftShoulder,
            Joint::RightShoulder,
            Joint::LeftHip,
            Joint::RightHip,
        ];
        let convex = RuleCompleter::new(RuleTable::published(), "c").complete(&only(&p, &keep));
        let affine = RuleCompleter::new(RuleTable::affine(), "a").complete(&only(&p, &keep));
        let nose_y = |s: &Skeleton| s.get(Joint::Nose).unwrap().y;
        // Convex rules sink the head onto the shoulder line (y = 40); affine ones lift it.
        assert!((nose_y(&convex) - 40.0).abs() < 1e-9);
        assert!(nose_y(&affine) < 35.0, "{}", nose_y(&affine));
    }

    #[test]
    fn passes_chain_completions_and_keep_observed_points() {
        let p = person();
        let keep = [
            Joint::LeftShoulder,
            Joint::RightShoulder,
            Joint::LeftHip,
            Joint::RightHip,
            Joint::LeftElbow,
        ];
        for table in [RuleTable::published(), RuleTable::affine()] {
            let out = RuleCompleter::new(table, "t").complete(&only(&p, &keep));
            assert_eq!(out.located_count(), NUM_JOINTS);
            for j in keep {
                assert_eq!(out.status(j), PointStatus::Observed);
                assert_eq!(out.get(j), p.get(j));
            }
            // The ankle needs the knee, which needs the hip: a later pass, lower confidence.
            let (
                PointStatus::Completed { confidence: knee },
                PointStatus::Completed { confidence: ankle },
            ) = (out.status(Joint::LeftKnee), out.status(Joint::LeftAnkle))
            else {
                panic!("knee and ankle should be completed");
            };
            assert!(ankle < knee);
        }
        // One pass only: the ankle cannot be reached.
        let mut one = RuleCompleter::new(RuleTable::published(), "1");
        one.max_passes = 1;
        let out = one.complete(&only(&p, &keep));
        assert!(out.get(Joint::LeftAnkle).is_none());
    }

    #[test]
    fn unreachable_points_stay_missing_not_zero() {
        let p = person();
        let out =
            RuleCompleter::new(RuleTable::published(), "c").complete(&only(&p, &[Joint::Nose]));
        assert_eq!(out.located_count(), 1);
        assert!(
            Joint::ALL
                .iter()
                .filter(|j| **j != Joint::Nose)
                .all(|j| out.status(*j) == PointStatus::Missing)
        );
    }

    #[test]
    fn tables_parse_cover_all_joints_and_round_trip_as_text() {
        for t in [
            RuleTable::published(),
            RuleTable::affine(),
            RuleTable::parse(AFFINE_RULE_SETS).unwrap(),
        ] {
            for j in Joint::ALL {
                assert!(t.rules.iter().any(|r| r.target == j), "{}", j.name());
            }
            let back = RuleTable::parse(&t.to_text()).unwrap();
            assert_eq!(back.rules.len(), t.rules.len());
            for (a, b) in back.rules.iter().zip(&t.rules) {
                assert_eq!(a.target, b.target);
                assert!((a.quality - b.quality).abs() < 1e-3);
            }
        }
    }

    #[test]
    fn parse_rejects_bad_rows_with_line_numbers() {
        let bad = [
            "nose <- 0.5 left_eye + 0.4 right_eye",
            "nose <- 0.5 left_eye 0.5 right_eye",
            "nosee <- 1.0 left_eye",
            "left_eye <- mirror left_ear",
            "nose <- 1.0 nose",
            "left_eye <- 1.0 nose [1.5]",
        ];
        for b in bad {
            let err = RuleTable::parse(b).unwrap_err();
            assert!(
                matches!(err, BodyError::RuleTable { line: 1, .. }),
                "{b}: {err}"
            );
        }
        // A table missing joints is rejected too.
        assert!(RuleTable::parse("nose <- 0.5 left_eye + 0.5 right_eye").is_err());
    }

    #[test]
    fn affine_fit_recovers_known_weights() {
        // Targets that are an exact affine combination of the sources: nose = 1.5 * mid-shoulder
        // - 0.5 * mid-hip (extrapolated above the shoulders).
        let mut rng = crate::rng::SplitMix64::new(3);
        let mut train = Vec::new();
        for _ in 0..200 {
            let mut s = person();
            for j in Joint::ALL {
                let p = *s.get(j).unwrap();
                s.set_observed(
                    j,
                    Keypoint::new(p.x + 6.0 * rng.normal(), p.y + 6.0 * rng.normal(), 1.0),
                )
                .unwrap();
            }
            let (sx, sy) = s
                .midpoint(Joint::LeftShoulder, Joint::RightShoulder)
                .unwrap();
            let (hx, hy) = s.midpoint(Joint::LeftHip, Joint::RightHip).unwrap();
            s.set_observed(
                Joint::Nose,
                Keypoint::new(1.5 * sx - 0.5 * hx, 1.5 * sy - 0.5 * hy, 1.0),
            )
            .unwrap();
            train.push(s);
        }
        let sets = RuleTable::parse(AFFINE_RULE_SETS).unwrap();
        let fitted = sets.fit_affine(&train, 1e-6);
        let rule = fitted
            .rules
            .iter()
            .find(|r| {
                r.target == Joint::Nose
                    && matches!(&r.kind, RuleKind::Weighted(t) if t.len() == 4 && t[0].0 == Joint::LeftShoulder && t[2].0 == Joint::LeftHip)
            })
            .unwrap();
        let RuleKind::Weighted(t) = &rule.kind else {
            unreachable!()
        };
        for (got, want) in t.iter().map(|x| x.1).zip([0.75, 0.75, -0.25, -0.25]) {
            assert!((got - want).abs() < 0.02, "{t:?}");
        }
        assert!(rule.quality > 0.9);
    }
}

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
use crate::{Completer, PoseError};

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

/// Dependency sets of the affine rule table. The weights here are placeholders (uniform);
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
    pub fn parse(text: &str) -> Result<Self, PoseError> {
        let mut rules = Vec::new();
        let mut counts = [0usize; NUM_JOINTS];
        for (n, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let err = |reason: &str| PoseError::RuleTable {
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
                let src = Joint::from_name(src.trim()).ok_or_else(|| err("unknown mirror source"))?;
                if src != target.mirror() || anchor(target).is_none() {
                    return Err(err("mirror needs a limb or face joint and its other-side joint"));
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
                        return Err(err("weight not finite, or source repeated or equal to target"));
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
            rules.push(Rule { target, kind, quality });
        }
        // Right-side rows are the mirror images of the left-side rows, unless listed explicitly.
        let explicit_right: Vec<bool> = Joint::ALL.iter().map(|j| counts[j.index()] > 0).collect();
        let mirrored: Vec<Rule> = rules
            .iter()
            .filter(|r| r.target.name().starts_with("left_") && !explicit_right[r.target.mirror().index()])
            .map(|r| Rule {
                target: r.target.mirror(),
                kind: match &r.kind {
                    RuleKind::Weighted(t) => RuleKind::Weighted(t.iter().map(|(j, w)| (j.mirror(), *w)).collect()),
                    RuleKind::Mirror(j) => RuleKind::Mirror(j.mirror()),
                },
                quality: r.quality,
            })
            .collect();
        rules.extend(mirrored);
        let table = RuleTable { rules };
        if let Some(j) = Joint::ALL.iter().find(|j| !table.rules.iter().any(|r| r.target == **j)) {
            return Err(PoseError::RuleTable {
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
            s.push_str(&format!("{:<15} <- {rhs}  [{:.3}]\n", r.target.name(), r.quality));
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
        let _ = out.set_observed(j, crate::Keypoint::new((p.x - c.0) / scale, (p.y - c.1) / scale, 1.0));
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
        let Some(pts): Option<Vec<_>> = src.iter().map(|j| s.get(*j)).collect() else { continue };
        count += 1;
        let last = pts[n - 1];
        for (bx, ax) in [(t.x - last.x, 0), (t.y - last.y, 1)] {
            let a: Vec<f64> = pts[..m].iter().map(|p| if ax == 0 { p.x - last.x } else { p.y - last.y }).collect();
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
        let Some(pts): Option<Vec<_>> = src.iter().map(|j| s.get(*j)).collect() else { continue };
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
        RuleCompleter { table, max_passes: 10, name: name.into() }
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

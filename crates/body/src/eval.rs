//! Evaluation of keypoint completers on COCO annotations.
//!
//! Fixed split: annotations with an even id fit the models, odd ids are evaluated. Persons need
//! at least `min_labelled` labelled points and all four torso points (the error normaliser).
//! For every masking regime, labelled points are hidden, the skeleton is completed, and the
//! distance of each filled hidden point from its label is divided by the torso length (distance
//! from the shoulder midpoint to the hip midpoint of the labels).

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::coco::{Annotation, parse_annotations};
use crate::gaussian::{FitOptions, GaussianCompleter, ShapeModel};
use crate::rng::SplitMix64;
use crate::rules::{AFFINE_RULE_SETS, RuleCompleter, RuleTable};
use crate::skeleton::{Joint, Skeleton};
use crate::{BodyError, Completer};

/// Fewest usable persons each half of the split must hold: the plain Gaussian prior needs 20
/// samples (10 persons and their mirror images), and fewer evaluated persons give no meaningful
/// statistics.
pub const MIN_PERSONS_PER_HALF: usize = 10;

/// Fitting persons per mixture component: the shape fit needs 20 samples per component and every
/// person gives two (itself and its mirror image).
const FIT_PERSONS_PER_COMPONENT: usize = 10;

/// Masking regimes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Regime {
    /// 30 % of the labelled points (at least one), at random.
    Random30,
    /// Elbow and wrist of one side.
    OneArm,
    /// Knees and ankles.
    BothLegs,
    /// Nose, eyes and ears.
    Head,
    /// Elbow, wrist, knee and ankle of one side.
    ArmAndLeg,
}

impl Regime {
    /// All regimes in report order.
    pub const ALL: [Regime; 5] = [
        Regime::Random30,
        Regime::OneArm,
        Regime::BothLegs,
        Regime::Head,
        Regime::ArmAndLeg,
    ];

    /// Short label.
    pub fn label(self) -> &'static str {
        match self {
            Regime::Random30 => "random 30%",
            Regime::OneArm => "one arm",
            Regime::BothLegs => "both legs",
            Regime::Head => "head",
            Regime::ArmAndLeg => "arm+leg",
        }
    }

    /// Joints hidden by a block regime (for side: false = left, true = right).
    fn block(self, right: bool) -> Vec<Joint> {
        use Joint::*;
        let side = |l: Joint| if right { l.mirror() } else { l };
        match self {
            Regime::Random30 => vec![],
            Regime::OneArm => vec![side(LeftElbow), side(LeftWrist)],
            Regime::BothLegs => vec![LeftKnee, RightKnee, LeftAnkle, RightAnkle],
            Regime::Head => vec![Nose, LeftEye, RightEye, LeftEar, RightEar],
            Regime::ArmAndLeg => vec![
                side(LeftElbow),
                side(LeftWrist),
                side(LeftKnee),
                side(LeftAnkle),
            ],
        }
    }
}

/// Options of [`evaluate`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalOptions {
    /// Persons need this many labelled points.
    pub min_labelled: usize,
    /// Share hidden in the random regime.
    pub random_fraction: f64,
    /// Seed of the random masks.
    pub seed: u64,
    /// Evaluate at most this many persons (first by id); `None` = all.
    pub max_eval_persons: Option<usize>,
    /// Fit on at most this many persons (first by id); `None` = all.
    pub max_fit_persons: Option<usize>,
    /// Plain Gaussian prior options.
    pub gaussian: FitOptions,
    /// Learned mixture options.
    pub mixture: FitOptions,
    /// Ridge of the affine rule fit.
    pub affine_ridge: f64,
    /// The learned completer may also fit on fitting-half persons with fewer labelled points
    /// (and the torso); the baselines keep `min_labelled`. Cross-validation showed no gain below
    /// 10, so the default equals `min_labelled`.
    pub learned_min_labelled: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            min_labelled: 10,
            random_fraction: 0.3,
            seed: 2024,
            max_eval_persons: None,
            max_fit_persons: None,
            gaussian: FitOptions::gaussian(),
            mixture: FitOptions::mixture(),
            affine_ridge: 1.0,
            learned_min_labelled: 10,
        }
    }
}

/// Error statistics of one completer in one regime (errors in torso lengths).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Completer name.
    pub completer: String,
    /// Mean error.
    pub mean: f64,
    /// Median error.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Share of hidden points the completer filled.
    pub filled_share: f64,
    /// Hidden points.
    pub hidden: usize,
}

/// Results of one regime.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegimeReport {
    /// Regime.
    pub regime: Regime,
    /// Persons evaluated in this regime.
    pub persons: usize,
    /// Per completer.
    pub stats: Vec<Stats>,
}

/// Evaluation report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Persons used for fitting (even ids).
    pub fit_persons: usize,
    /// Persons evaluated (odd ids).
    pub eval_persons: usize,
    /// Per regime.
    pub regimes: Vec<RegimeReport>,
}

impl Report {
    /// Stats of a completer (by name prefix) in a regime.
    pub fn get(&self, regime: Regime, completer_prefix: &str) -> Option<&Stats> {
        self.regimes
            .iter()
            .find(|r| r.regime == regime)?
            .stats
            .iter()
            .find(|s| s.completer.starts_with(completer_prefix))
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "keypoint completion: {} persons fitted (even ids), {} evaluated (odd ids); error / torso length",
            self.fit_persons, self.eval_persons
        )?;
        writeln!(
            f,
            "{:<11} {:<24} {:>6} {:>7} {:>6} {:>7} {:>7}",
            "regime", "completer", "mean", "median", "p90", "filled", "hidden"
        )?;
        for r in &self.regimes {
            for s in &r.stats {
                // A regime no evaluated person can be masked in (no labels there) has no errors.
                let num = |v: f64, w: usize| {
                    if v.is_finite() {
                        format!("{v:>w$.3}")
                    } else {
                        format!("{:>w$}", "-")
                    }
                };
                writeln!(
                    f,
                    "{:<11} {:<24} {} {} {} {:>6.1}% {:>7}",
                    r.regime.label(),
                    s.completer,
                    num(s.mean, 6),
                    num(s.median, 7),
                    num(s.p90, 6),
                    100.0 * s.filled_share,
                    s.hidden
                )?;
            }
        }
        Ok(())
    }
}

fn torso_length(s: &Skeleton) -> Option<f64> {
    let (sx, sy) = s.midpoint(Joint::LeftShoulder, Joint::RightShoulder)?;
    let (hx, hy) = s.midpoint(Joint::LeftHip, Joint::RightHip)?;
    let l = (sx - hx).hypot(sy - hy);
    (l >= 1.0).then_some(l)
}

/// Hidden joints of a person under a regime (empty: person not usable in this regime).
fn mask_for(regime: Regime, a: &Annotation, opts: &EvalOptions) -> Vec<Joint> {
    let labelled: Vec<Joint> = a.skeleton.located().map(|(j, _)| j).collect();
    let mut rng = SplitMix64::new(opts.seed ^ a.id.wrapping_mul(0x2545_F491_4F6C_DD1D));
    if regime == Regime::Random30 {
        let k = ((labelled.len() as f64 * opts.random_fraction).round() as usize).max(1);
        let mut pool = labelled;
        let mut out = Vec::new();
        for _ in 0..k.min(pool.len()) {
            out.push(pool.swap_remove(rng.index(pool.len())));
        }
        return out;
    }
    let right = rng.next_u64() & 1 == 1;
    for side in [right, !right] {
        let hidden: Vec<Joint> = regime
            .block(side)
            .into_iter()
            .filter(|j| labelled.contains(j))
            .collect();
        if !hidden.is_empty() {
            return hidden;
        }
    }
    Vec::new()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Runs the evaluation on a COCO keypoints JSON string.
pub fn evaluate(annotations_json: &str, opts: &EvalOptions) -> Result<Report, BodyError> {
    evaluate_annotations(&parse_annotations(annotations_json)?, opts)
}

/// Persons of the fitting half (even ids) with enough labels, sorted by id.
pub fn fit_split(anns: &[Annotation], min_labelled: usize) -> Vec<Skeleton> {
    split(anns, min_labelled, 0)
        .into_iter()
        .map(|a| a.skeleton.clone())
        .collect()
}

fn split(anns: &[Annotation], min_labelled: usize, parity: u64) -> Vec<&Annotation> {
    let mut v: Vec<&Annotation> = anns
        .iter()
        .filter(|a| {
            a.id % 2 == parity
                && a.skeleton.located_count() >= min_labelled
                && torso_length(&a.skeleton).is_some()
        })
        .collect();
    v.sort_by_key(|a| a.id);
    v
}

/// Builds the four completers of the report from the fitting persons.
pub fn build_completers(
    fit: &[Skeleton],
    fit_learned: &[Skeleton],
    opts: &EvalOptions,
) -> Result<Vec<Box<dyn Completer>>, BodyError> {
    let affine = RuleTable::parse(AFFINE_RULE_SETS)?.fit_affine(fit, opts.affine_ridge);
    let gauss = ShapeModel::fit(fit, &opts.gaussian)?;
    let gauss_learned = if fit_learned.len() == fit.len() {
        gauss.clone()
    } else {
        ShapeModel::fit(fit_learned, &opts.gaussian)?
    };
    let mix = ShapeModel::fit(fit_learned, &opts.mixture)?;
    Ok(vec![
        Box::new(RuleCompleter::new(
            RuleTable::published(),
            "rules (published, convex)",
        )),
        Box::new(RuleCompleter::new(affine, "rules (affine, fitted)")),
        Box::new(GaussianCompleter::new(gauss, "gaussian prior")?),
        Box::new(GaussianCompleter::ensemble(
            vec![mix, gauss_learned],
            format!("mixture+gaussian (K={})", opts.mixture.components),
        )?),
    ])
}

/// Runs the evaluation on parsed annotations.
pub fn evaluate_annotations(anns: &[Annotation], opts: &EvalOptions) -> Result<Report, BodyError> {
    let mut fit: Vec<Skeleton> = split(anns, opts.min_labelled, 0)
        .into_iter()
        .map(|a| a.skeleton.clone())
        .collect();
    if let Some(n) = opts.max_fit_persons {
        fit.truncate(n);
    }
    let mut eval = split(anns, opts.min_labelled, 1);
    if let Some(n) = opts.max_eval_persons {
        eval.truncate(n);
    }
    let mut fit_learned: Vec<Skeleton> =
        split(anns, opts.learned_min_labelled.min(opts.min_labelled), 0)
            .into_iter()
            .map(|a| a.skeleton.clone())
            .collect();
    if let Some(n) = opts.max_fit_persons {
        fit_learned.truncate(n);
    }
    for (half, have) in [("even", fit.len()), ("odd", eval.len())] {
        if have < MIN_PERSONS_PER_HALF {
            return Err(BodyError::TooFewPersons {
                half,
                have,
                need: MIN_PERSONS_PER_HALF,
                min_labelled: opts.min_labelled,
            });
        }
    }
    // A small file cannot support the full mixture: use as many components as it can fit (the
    // completer's name says how many), down to one.
    let mut opts = opts.clone();
    opts.mixture.components = opts
        .mixture
        .components
        .min(fit_learned.len() / FIT_PERSONS_PER_COMPONENT)
        .max(1);
    let opts = &opts;
    let completers = build_completers(&fit, &fit_learned, opts)?;
    let mut regimes = Vec::new();
    for regime in Regime::ALL {
        let mut errs: Vec<Vec<f64>> = vec![Vec::new(); completers.len()];
        let mut hidden_total = 0usize;
        let mut persons = 0usize;
        for a in &eval {
            let hidden = mask_for(regime, a, opts);
            let Some(torso) = torso_length(&a.skeleton) else {
                continue;
            };
            if hidden.is_empty() {
                continue;
            }
            persons += 1;
            hidden_total += hidden.len();
            let mut input = a.skeleton.clone();
            for j in &hidden {
                input.set_missing(*j);
            }
            for (c, completer) in completers.iter().enumerate() {
                let out = completer.complete(&input);
                for j in &hidden {
                    if let (Some(p), Some(t)) = (out.get(*j), a.skeleton.get(*j)) {
                        errs[c].push((p.x - t.x).hypot(p.y - t.y) / torso);
                    }
                }
            }
        }
        let stats = completers
            .iter()
            .zip(errs)
            .map(|(c, mut e)| {
                e.sort_by(f64::total_cmp);
                Stats {
                    completer: c.name().to_string(),
                    mean: if e.is_empty() {
                        f64::NAN
                    } else {
                        e.iter().sum::<f64>() / e.len() as f64
                    },
                    median: percentile(&e, 0.5),
                    p90: percentile(&e, 0.9),
                    filled_share: if hidden_total == 0 {
                        0.0
                    } else {
                        e.len() as f64 / hidden_total as f64
                    },
                    hidden: hidden_total,
                }
            })
            .collect();
        regimes.push(RegimeReport {
            regime,
            persons,
            stats,
        });
    }
    Ok(Report {
        fit_persons: fit.len(),
        eval_persons: eval.len(),
        regimes,
    })
}

//! Scoring the pipeline on foreign-stream clips ([`crate::foreign`]) with metrics.py's
//! definitions ([`crate::trajectory`]), offline in-process or from what a live server showed.
//!
//! The estimate is what a crew's display shows: each time a victim's displayed position
//! (`Victim::position_enu`, the smoothed track) or its last update changes, one sample
//! [`Shown`]. Every victim counts as an estimate of the one ball (metrics.py), so samples of all
//! victims are merged in time order. Two clocks: **capture** (the sample at the victim's
//! `last_seen_ns`, the capture stamp of the measurement behind it; offline and live agree on it
//! up to what a poll misses) and **display** (the sample at the moment it was seen; live, this
//! adds the server's latency and the poll period).

use std::collections::BTreeMap;

use sarmap_fusion::{Counters, RobotKind};
use sarmap_protocol::{Message, Victim};
use serde::{Deserialize, Serialize};

use crate::foreign::{self, Clip, ImportOptions};
use crate::trajectory::{self, Held};
use crate::{EvalError, MeanSd, mean_sd};

/// Truth before this clip time is not scored (metrics.py's `t0`, the README's "t ≥ 2 s").
pub const T0_S: f64 = 2.0;

/// Robot sets evaluated: name and kind filter (`None` = every robot).
pub const ROBOT_SETS: [(&str, Option<RobotKind>); 3] = [
    ("ground", Some(RobotKind::Ground)),
    ("air", Some(RobotKind::Drone)),
    ("both", None),
];

fn clip_err(clip: &Clip, reason: String) -> EvalError {
    EvalError::Foreign(foreign::ForeignError::Format {
        what: clip.label(),
        reason,
    })
}

/// The robot ids of a robot set (`ground`, `air`, `both`) of a clip.
pub fn robot_set(clip: &Clip, set: &str) -> Result<Vec<String>, EvalError> {
    let kind = ROBOT_SETS
        .iter()
        .find(|(n, _)| *n == set)
        .ok_or_else(|| {
            clip_err(
                clip,
                format!("unknown robot set {set:?} (ground, air, both)"),
            )
        })?
        .1;
    let ids = match kind {
        Some(k) => clip.ids_of(k),
        None => clip.robots.iter().map(|r| r.calib.robot.clone()).collect(),
    };
    if ids.is_empty() {
        return Err(clip_err(clip, format!("no robot for the set {set:?}")));
    }
    Ok(ids)
}

/// One change of a victim on the map, as a display saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Shown {
    /// When the display saw it (receive / poll clock), ns.
    pub seen_ns: i64,
    /// Victim id.
    pub id: u64,
    /// The victim's last update (capture stamp), ns.
    pub last_seen_ns: i64,
    /// Displayed position, ENU x, y (m).
    pub position: [f64; 2],
}

/// Turns successive victim lists into [`Shown`] samples (one per change of a victim).
#[derive(Debug, Clone, Default)]
pub struct DisplayLog {
    last: BTreeMap<u64, (i64, [f64; 2])>,
    /// Samples in the order seen.
    pub shown: Vec<Shown>,
}

impl DisplayLog {
    /// Notes the map as seen at `seen_ns`; victims last updated before `since_ns` are ignored
    /// (a live server's map may hold victims of earlier runs).
    pub fn observe(&mut self, seen_ns: i64, victims: &[Victim], since_ns: i64) {
        for v in victims {
            if v.last_seen_ns < since_ns {
                continue;
            }
            let now = (v.last_seen_ns, [v.position_enu[0], v.position_enu[1]]);
            if self.last.get(&v.id) != Some(&now) {
                self.last.insert(v.id, now);
                self.shown.push(Shown {
                    seen_ns,
                    id: v.id,
                    last_seen_ns: now.0,
                    position: now.1,
                });
            }
        }
    }
}

/// Which time a [`Shown`] sample is scored at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// The capture stamp of the victim's last update.
    Capture,
    /// When the display saw the change.
    Display,
}

/// The estimate sequence `(clip time s, [x, y])` of samples, in time order (stable: samples at
/// one time keep the order they were seen in, so the last seen is the one held).
pub fn estimates(shown: &[Shown], epoch_ns: i64, clock: Clock) -> Vec<(f64, [f64; 2])> {
    let mut e: Vec<(f64, [f64; 2])> = shown
        .iter()
        .map(|s| {
            let t = match clock {
                Clock::Capture => s.last_seen_ns,
                Clock::Display => s.seen_ns,
            };
            ((t - epoch_ns) as f64 * 1e-9, s.position)
        })
        .collect();
    e.sort_by(|a, b| a.0.total_cmp(&b.0));
    e
}

/// Detections of one robot and what became of them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RobotTally {
    /// Detection frames sent.
    pub frames: u64,
    /// Detections in them.
    pub detections: u64,
    /// Detections localized and given to the tracker.
    pub localized: u64,
    /// Detections of accepted frames not localized or not tracked (reasons in the counters).
    pub skipped: u64,
    /// Frames the pipeline rejected whole (reasons in the counters).
    pub rejected_frames: u64,
    /// Detections in those frames.
    pub rejected_detections: u64,
}

impl RobotTally {
    fn add(&mut self, o: &RobotTally) {
        self.frames += o.frames;
        self.detections += o.detections;
        self.localized += o.localized;
        self.skipped += o.skipped;
        self.rejected_frames += o.rejected_frames;
        self.rejected_detections += o.rejected_detections;
    }
}

/// One clip, one robot set, scored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipScore {
    /// Scenario folder name.
    pub scenario: String,
    /// Seed.
    pub seed: Option<u64>,
    /// Robot set (`ground`, `air`, `both`).
    pub robots: String,
    /// Radius scored against, m.
    pub radius_m: f64,
    /// metrics.py's figures on the capture clock.
    pub held: Held,
    /// Victims on the map at the end.
    pub victims: usize,
    /// Per robot: detections localized and dropped.
    pub tally: BTreeMap<String, RobotTally>,
    /// The pipeline's counters at the end (rejections, skip and failure reasons).
    pub counters: Counters,
    /// Display samples scored.
    pub samples: usize,
}

/// Runs a clip's robot set through the pipeline in-process (the server's fusion, offline, every
/// message received at its capture time) and scores what a display would have shown.
///
/// `noise`: per-robot detector noise (from [`foreign::estimate_noise`] on the folder's
/// calibration clip, as a live server's `[[robots]] noise` would hold it); robots not in it get
/// the fleet default.
pub fn evaluate_clip(
    clip: &Clip,
    set: &str,
    duration_s: Option<f64>,
    noise: &BTreeMap<String, sarmap_fusion::DetectionNoise>,
) -> Result<(ClipScore, Vec<Shown>), EvalError> {
    let robots = robot_set(clip, set)?;
    let opts = ImportOptions {
        duration_s,
        ..ImportOptions::default()
    };
    let msgs = foreign::messages(clip, &robots, &opts)?;
    let mut cfg = foreign::fusion_config(clip, "foreign");
    for r in &mut cfg.robots {
        r.noise = noise.get(&r.id).copied();
    }
    let mut log = DisplayLog::default();
    let mut tally: BTreeMap<String, RobotTally> = robots
        .iter()
        .map(|r| (r.clone(), RobotTally::default()))
        .collect();
    let out = crate::run_fusion_observed(&msgs, cfg, |f, t, ing| {
        if let Some((Message::Detections(d), res)) = ing {
            let e = tally.entry(d.robot.clone()).or_default();
            e.frames += 1;
            e.detections += d.detections.len() as u64;
            match res {
                Ok(o) => {
                    e.localized += o.localized as u64;
                    e.skipped += o.skipped as u64;
                }
                Err(_) => {
                    e.rejected_frames += 1;
                    e.rejected_detections += d.detections.len() as u64;
                }
            }
        }
        log.observe(t, &f.victims(), i64::MIN);
    })?;
    let score = score_shown(
        clip,
        set,
        &log.shown,
        opts.epoch_ns,
        Clock::Capture,
        duration_s,
    )?;
    Ok((
        ClipScore {
            victims: out.victims.len(),
            tally,
            counters: out.counters,
            ..score
        },
        log.shown,
    ))
}

/// Scores display samples of a clip on one clock against the truth up to `duration_s` (a cut
/// clip is not scored where nothing was sent); the victims, tally and counters are left empty
/// for the caller.
pub fn score_shown(
    clip: &Clip,
    set: &str,
    shown: &[Shown],
    epoch_ns: i64,
    clock: Clock,
    duration_s: Option<f64>,
) -> Result<ClipScore, EvalError> {
    let radius = clip.radius_m.ok_or_else(|| {
        clip_err(
            clip,
            "no circle radius in the scenario name (r<radius>...)".into(),
        )
    })?;
    let est = estimates(shown, epoch_ns, clock);
    let truth: Vec<[f64; 3]> = clip
        .truth
        .iter()
        .filter(|g| duration_s.is_none_or(|d| g[0] < d))
        .copied()
        .collect();
    let held = trajectory::evaluate(&est, &truth, radius, T0_S)?;
    Ok(ClipScore {
        scenario: clip.scenario.clone(),
        seed: clip.seed,
        robots: set.to_string(),
        radius_m: radius,
        held,
        victims: 0,
        tally: BTreeMap::new(),
        counters: Counters::default(),
        samples: est.len(),
    })
}

/// One scenario and robot set over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForeignSummary {
    /// Scenario.
    pub scenario: String,
    /// Robot set.
    pub robots: String,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// RMSE / radius, % (over the seeds that showed anything).
    pub rmse_r_pct: Option<MeanSd>,
    /// Largest error, m.
    pub max_err_m: Option<MeanSd>,
    /// Mean error, m.
    pub mean_err_m: Option<MeanSd>,
    /// Area covered, %.
    pub area_pct: Option<MeanSd>,
    /// Coverage, % of scored truth times with an estimate shown.
    pub coverage_pct: Option<MeanSd>,
    /// Victims on the map at the end.
    pub victims: Option<MeanSd>,
    /// Per robot, summed over seeds.
    pub tally: BTreeMap<String, RobotTally>,
    /// Detections skipped by reason, summed over seeds.
    pub skipped: BTreeMap<String, u64>,
    /// Localization failures by method, summed over seeds.
    pub failures: BTreeMap<String, u64>,
    /// Rejected messages by robot and reason, summed over seeds.
    pub rejected: BTreeMap<String, BTreeMap<String, u64>>,
}

fn add_all(into: &mut BTreeMap<String, u64>, from: &BTreeMap<String, u64>) {
    for (k, v) in from {
        *into.entry(k.clone()).or_insert(0) += v;
    }
}

/// Groups clip scores by (scenario, robot set), in first-seen order, mean ± sample sd over seeds.
pub fn summarize_foreign(scores: &[ClipScore]) -> Vec<ForeignSummary> {
    let mut keys: Vec<(String, String)> = Vec::new();
    for s in scores {
        let k = (s.scenario.clone(), s.robots.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys.into_iter()
        .map(|(scenario, robots)| {
            let g: Vec<&ClipScore> = scores
                .iter()
                .filter(|s| s.scenario == scenario && s.robots == robots)
                .collect();
            let col = |f: &dyn Fn(&ClipScore) -> Option<f64>| {
                mean_sd(&g.iter().filter_map(|s| f(s)).collect::<Vec<_>>())
            };
            let mut sum = ForeignSummary {
                seeds: g.iter().filter_map(|s| s.seed).collect(),
                rmse_r_pct: col(&|s| s.held.errors.map(|e| e.rmse_r_pct)),
                max_err_m: col(&|s| s.held.errors.map(|e| e.max_err_m)),
                mean_err_m: col(&|s| s.held.errors.map(|e| e.mean_err_m)),
                area_pct: col(&|s| s.held.errors.map(|e| e.area_pct)),
                coverage_pct: col(&|s| Some(s.held.coverage_pct)),
                victims: col(&|s| Some(s.victims as f64)),
                tally: BTreeMap::new(),
                skipped: BTreeMap::new(),
                failures: BTreeMap::new(),
                rejected: BTreeMap::new(),
                scenario: scenario.clone(),
                robots: robots.clone(),
            };
            for s in &g {
                for (r, t) in &s.tally {
                    sum.tally.entry(r.clone()).or_default().add(t);
                }
                add_all(&mut sum.skipped, &s.counters.detections_skipped);
                add_all(&mut sum.failures, &s.counters.localization_failures);
                for (r, rc) in &s.counters.robots {
                    if !rc.rejected.is_empty() {
                        add_all(sum.rejected.entry(r.clone()).or_default(), &rc.rejected);
                    }
                }
            }
            sum
        })
        .collect()
}

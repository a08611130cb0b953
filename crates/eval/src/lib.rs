//! Evaluation metrics and runners comparing the fusion pipeline against simulated ground truth.
//!
//! [`run_fusion`] feeds a message stream (a simulated run or a decoded recording) through the
//! real pipeline ([`sarmap_fusion::Fusion`]) as fast as possible and keeps what the evaluation
//! needs; [`evaluate_run`] scores ground robot alone, drone alone and both fused against the
//! truth with the [`metrics`] (RMSE/r, extreme deviation, area ratio, mean error; GOSPA and
//! identity switches for several targets); [`evaluate_scenario`] repeats over seeds and reports
//! mean ± sd. Positions are ENU metres.

mod foreign;
pub use foreign::{
    CAMERA_ID, Calib, Clip, ClipRobot, ForeignError, FrameLine, ImportOptions, LineDetection,
    OFFLINE_EPOCH_NS, ReferenceRow, camera_info, detection_frame, estimate_noise, find_calibration,
    fusion_config, list_clips, load_clip, messages, parse_calib, parse_frames,
    parse_reference_table, parse_truth, radius_from_name, robot_pose, split_rotation, stamp_ns,
};
pub use foreign_eval::{
    ClipScore, Clock, DisplayLog, ForeignSummary, ROBOT_SETS, RobotTally, Shown, T0_S, estimates,
    evaluate_clip, robot_set, score_shown, summarize_foreign,
};
pub use metrics::{
    AREA_SCANLINES, AreaRatio, ErrorStats, Gospa, GospaSummary, IdentityReport, Labeled,
    MetricsError, Point, align_linear, area_ratio, gospa, gospa_series, identity_switches,
    match_within, max_radial_deviation, position_errors,
};
pub use trajectory::{
    Held, HeldErrors, enclosed_area_ratio, enclosed_outline, evaluate, sample_hold,
};
mod foreign_eval;
mod metrics;
mod trajectory;

use std::collections::BTreeMap;

use sarmap_fusion::{
    Fusion, FusionConfig, IngestOutcome, Localized, Rejection, RobotConfig, RobotKind,
};
use sarmap_protocol::Message;
use sarmap_sim::{Motion, Scenario, SimError, SimRun, Truth};
use serde::{Deserialize, Serialize};

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Scenario problem.
    #[error("scenario: {0}")]
    Sim(#[from] SimError),
    /// Fusion configuration refused.
    #[error("fusion: {0}")]
    Fusion(String),
    /// A metric could not be computed.
    #[error("metric: {0}")]
    Metric(#[from] metrics::MetricsError),
    /// Recording problem.
    #[error("recording: {0}")]
    Record(#[from] sarmap_record::RecordError),
    /// A foreign data folder could not be imported.
    #[error("foreign data: {0}")]
    Foreign(#[from] foreign::ForeignError),
}

/// The fusion configuration type (re-exported so callers need not depend on sarmap-fusion).
pub type FusionConfigAlias = FusionConfig;

/// Live victims at one time: `(t_ns, [(victim id, [x, y])])`.
pub type Snapshot = (i64, Vec<(u64, [f64; 2])>);

/// Reads one metric of a score.
type Field<'a> = (&'a str, &'a dyn Fn(&VariantScore) -> Option<f64>);

/// What a pipeline run produced.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct FusionOutput {
    /// Victims at the end (live and kept-lost).
    pub victims: Vec<sarmap_protocol::Victim>,
    /// Filtered track positions per victim id, `(stamp_ns, [x, y, z])`.
    pub histories: BTreeMap<u64, Vec<(i64, [f64; 3])>>,
    /// Every accepted, localized detection.
    pub localizations: Vec<Localized>,
    /// Live victims sampled once per second: `(t_ns, [(id, [x, y])])`.
    pub snapshots: Vec<Snapshot>,
    /// Messages ingested / rejected.
    pub accepted: u64,
    /// Messages rejected (any reason).
    pub rejected: u64,
    /// The pipeline's counters at the end (per-robot rejections, skipped detections and
    /// localization failures by reason).
    #[serde(default)]
    pub counters: sarmap_fusion::Counters,
}

/// Fusion configuration for a scenario: its mission, its robots (drone when hovering or flying,
/// else ground), unbounded track history so the whole trajectory can be scored.
pub fn fusion_config_for(s: &Scenario) -> FusionConfig {
    let mut cfg = FusionConfig {
        mission: s.mission.clone(),
        ..FusionConfig::default()
    };
    cfg.accept_unknown_robots = true;
    cfg.ground_z = s.world.ground_z_m;
    cfg.tracker.history_len = 1_000_000;
    cfg.robots = s
        .robots
        .iter()
        .map(|r| RobotConfig {
            id: r.id.clone(),
            kind: robot_kind(r),
            cameras: Vec::new(),
            noise: None,
        })
        .collect();
    cfg
}

/// Drone or ground robot, from the scenario.
pub fn robot_kind(r: &sarmap_sim::RobotSpec) -> RobotKind {
    let flying = match &r.motion {
        Motion::Static { position, .. } => position[2] > 1.0,
        Motion::Circle { z, .. } | Motion::Lawnmower { z, .. } => *z > 1.0,
        Motion::Waypoints { points, .. } => points.iter().any(|p| p[2] > 1.0),
    };
    if r.hover.is_some() || flying {
        RobotKind::Drone
    } else {
        RobotKind::Ground
    }
}

/// Feeds `(recv_ns, message)` pairs in order through a fresh pipeline, advancing its clock to each
/// receive time (offline batch ingestion of a run or recording).
pub fn run_fusion(
    messages: &[(i64, Message)],
    cfg: FusionConfig,
) -> Result<FusionOutput, EvalError> {
    run_fusion_observed(messages, cfg, |_, _, _| {})
}

/// What [`run_fusion_observed`] shows its observer for one message: the message and what
/// ingesting it did.
pub type Ingested<'a> = (&'a Message, &'a Result<IngestOutcome, Rejection>);

/// [`run_fusion`], calling `observe(pipeline, recv_ns, Some((message, outcome)))` after each
/// message has been ingested and the clock advanced to its receive time (what a display polling
/// the map would see then), and `observe(pipeline, last recv_ns, None)` after the final flush.
pub fn run_fusion_observed(
    messages: &[(i64, Message)],
    cfg: FusionConfig,
    mut observe: impl FnMut(&Fusion, i64, Option<Ingested<'_>>),
) -> Result<FusionOutput, EvalError> {
    let mut f = Fusion::new(cfg).map_err(|e| EvalError::Fusion(e.to_string()))?;
    let mut out = FusionOutput::default();
    let mut next_snap = messages.first().map_or(0, |(t, _)| *t);
    for (t, m) in messages {
        let res = f.ingest(m, *t);
        match &res {
            Ok(_) => out.accepted += 1,
            Err(_) => out.rejected += 1,
        }
        f.advance(*t);
        observe(&f, *t, Some((m, &res)));
        out.localizations.extend(f.drain_localizations());
        if *t >= next_snap {
            out.snapshots.push((*t, live_positions(&f)));
            next_snap = *t + 1_000_000_000;
        }
    }
    f.flush();
    observe(&f, messages.last().map_or(0, |(t, _)| *t), None);
    out.localizations.extend(f.drain_localizations());
    out.victims = f.victims();
    for v in &out.victims {
        if let Some(h) = f.victim_history(v.id) {
            out.histories.insert(v.id, h);
        }
    }
    out.counters = f.counters().clone();
    Ok(out)
}

fn live_positions(f: &Fusion) -> Vec<(u64, [f64; 2])> {
    f.victims()
        .into_iter()
        .filter(|v| f.is_live(v.id) == Some(true))
        .map(|v| (v.id, [v.position_enu[0], v.position_enu[1]]))
        .collect()
}

/// Feeds a recording through the pipeline as fast as possible (what the server does for
/// offline ingestion); undecodable records are counted as rejected.
pub fn ingest_recording(
    records: &[sarmap_record::Record],
    cfg: FusionConfig,
) -> Result<FusionOutput, EvalError> {
    let (msgs, bad) = sarmap_record::decode_all(records);
    let mut out = run_fusion(&msgs, cfg)?;
    out.rejected += bad as u64;
    Ok(out)
}

/// Scores of one variant (robot subset) of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantScore {
    /// `ground`, `drone` or `fused`.
    pub variant: String,
    /// Track (map) estimates scored.
    pub n: usize,
    /// Victims on the map at the end.
    pub victims: usize,
    /// RMSE of the track against the truth at the same time, m.
    pub rmse_m: Option<f64>,
    /// RMSE / circle radius.
    pub rmse_over_r: Option<f64>,
    /// Extreme deviation: largest error, m.
    pub extreme_m: Option<f64>,
    /// Mean error, m.
    pub mean_m: Option<f64>,
    /// Share of the true disc covered by the trajectory polygon.
    pub area_covered: Option<f64>,
    /// Trajectory polygon area / disc area.
    pub area_polygon: Option<f64>,
    /// RMSE of the raw localized detections (before tracking), m.
    pub raw_rmse_m: Option<f64>,
    /// Mean GOSPA (c = 2 m, p = 2) over 1 s snapshots (several targets).
    pub gospa_m: Option<f64>,
    /// Identity switches (several targets).
    pub id_switches: Option<usize>,
    /// Several targets, the final map: mean error of the victims matched one-to-one to a person
    /// (closer than 2 m, each at its last update), m. Unlike `mean_m`, false victims and
    /// duplicates do not enter it; they are counted below.
    pub matched_mean_m: Option<f64>,
    /// Several targets, the final map: victims matched to no person (false or duplicate).
    pub false_victims: Option<usize>,
    /// Several targets, the final map: people matched by no victim.
    pub missed_people: Option<usize>,
}

/// Measurement dump for external trackers (Stone Soup): the localized detections of one variant.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MeasurementDump {
    /// Scenario.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// Variant.
    pub variant: String,
    /// Circle radius, when a circle scenario.
    pub radius_m: Option<f64>,
    /// `(t_s, x, y, cov_xx, cov_xy, cov_yy)` from the run start, one per localized detection.
    pub measurements: Vec<[f64; 6]>,
    /// Truth of the first target `(t_s, x, y)` at 50 Hz.
    pub truth: Vec<[f64; 3]>,
    /// sarmap's own track `(t_s, x, y)`.
    pub track: Vec<[f64; 3]>,
}

/// The variants of a run: (name, robot ids).
pub fn variants(s: &Scenario) -> Vec<(String, Vec<String>)> {
    let ids = |k: RobotKind| -> Vec<String> {
        s.robots
            .iter()
            .filter(|r| robot_kind(r) == k)
            .map(|r| r.id.clone())
            .collect()
    };
    let mut v = Vec::new();
    let (g, d) = (ids(RobotKind::Ground), ids(RobotKind::Drone));
    if !g.is_empty() {
        v.push(("ground".to_string(), g.clone()));
    }
    if !d.is_empty() {
        v.push(("drone".to_string(), d.clone()));
    }
    if !g.is_empty() && !d.is_empty() {
        v.push((
            "fused".to_string(),
            s.robots.iter().map(|r| r.id.clone()).collect(),
        ));
    }
    v
}

/// The circle of the first ball on a circle: (centre, radius).
pub fn circle_of(s: &Scenario) -> Option<([f64; 2], f64)> {
    s.targets.iter().find_map(|t| match t.motion {
        Motion::Circle {
            center, radius_m, ..
        } => Some((center, radius_m)),
        _ => None,
    })
}

fn opt<T>(r: Result<T, metrics::MetricsError>) -> Option<T> {
    r.ok()
}

/// Scores one pipeline output against the truth.
pub fn score(variant: &str, s: &Scenario, out: &FusionOutput, truth: &Truth) -> VariantScore {
    let circle = circle_of(s);
    let mut sc = VariantScore {
        variant: variant.to_string(),
        n: 0,
        victims: out.victims.len(),
        rmse_m: None,
        rmse_over_r: None,
        extreme_m: None,
        mean_m: None,
        area_covered: None,
        area_polygon: None,
        raw_rmse_m: None,
        gospa_m: None,
        id_switches: None,
        matched_mean_m: None,
        false_victims: None,
        missed_people: None,
    };
    let single = truth.targets.len() == 1;
    if let (true, Some(first)) = (single, truth.targets.keys().next()) {
        // One target: every track point of every victim is an estimate of it.
        let mut traj: Vec<(i64, [f64; 2])> = out
            .histories
            .values()
            .flatten()
            .map(|(t, p)| (*t, [p[0], p[1]]))
            .collect();
        traj.sort_by_key(|x| x.0);
        let pairs: Vec<(metrics::Point, metrics::Point)> = traj
            .iter()
            .filter_map(|(t, p)| truth.position_at(first, *t).map(|q| (*p, [q[0], q[1]])))
            .collect();
        sc.n = pairs.len();
        if let Some(e) = opt(metrics::position_errors(&pairs)) {
            sc.rmse_m = Some(e.rmse);
            sc.extreme_m = Some(e.max);
            sc.mean_m = Some(e.mean);
            if let Some((_, r)) = circle {
                sc.rmse_over_r = opt(e.rmse_over_radius(r));
            }
        }
        if let Some((c, r)) = circle {
            let pts: Vec<metrics::Point> = traj.iter().map(|x| x.1).collect();
            if let Some(a) = opt(metrics::area_ratio(&pts, c, r)) {
                sc.area_covered = Some(a.covered);
                sc.area_polygon = Some(a.polygon);
            }
        }
        let raw: Vec<(metrics::Point, metrics::Point)> = out
            .localizations
            .iter()
            .filter_map(|l| {
                truth
                    .position_at(first, l.stamp_ns)
                    .map(|q| ([l.position[0], l.position[1]], [q[0], q[1]]))
            })
            .collect();
        sc.raw_rmse_m = opt(metrics::position_errors(&raw)).map(|e| e.rmse);
    } else {
        let ids: BTreeMap<&String, u64> = truth
            .targets
            .keys()
            .enumerate()
            .map(|(i, k)| (k, i as u64))
            .collect();
        let mut steps = Vec::new();
        let mut lsteps = Vec::new();
        for (t, est) in &out.snapshots {
            let tr: Vec<metrics::Labeled> = truth
                .targets
                .keys()
                .filter_map(|k| {
                    truth.position_at(k, *t).map(|p| metrics::Labeled {
                        id: ids[k],
                        p: [p[0], p[1]],
                    })
                })
                .collect();
            let e: Vec<metrics::Labeled> = est
                .iter()
                .map(|(id, p)| metrics::Labeled { id: *id, p: *p })
                .collect();
            steps.push((
                e.iter().map(|l| l.p).collect::<Vec<_>>(),
                tr.iter().map(|l| l.p).collect::<Vec<_>>(),
            ));
            lsteps.push((e, tr));
        }
        sc.n = steps.len();
        sc.gospa_m = opt(metrics::gospa_series(&steps, 2.0, 2.0)).map(|g| g.mean);
        sc.id_switches = opt(metrics::identity_switches(&lsteps, 2.0)).map(|r| r.switches);
        // Every person's position at each victim's last update (None where the truth has no
        // sample then), and the distances to it: both scores below read them.
        let people_at: Vec<Vec<Option<metrics::Point>>> = out
            .victims
            .iter()
            .map(|v| {
                truth
                    .targets
                    .keys()
                    .map(|k| truth.position_at(k, v.last_seen_ns).map(|q| [q[0], q[1]]))
                    .collect()
            })
            .collect();
        let d: Vec<Vec<f64>> = people_at
            .iter()
            .zip(&out.victims)
            .map(|(ps, v)| {
                ps.iter()
                    .map(|q| {
                        q.map_or(f64::INFINITY, |q| {
                            (q[0] - v.position_enu[0]).hypot(q[1] - v.position_enu[1])
                        })
                    })
                    .collect()
            })
            .collect();
        // Mean error of each victim to its nearest truth at its last update.
        let errs: Vec<(metrics::Point, metrics::Point)> = people_at
            .iter()
            .zip(&d)
            .zip(&out.victims)
            .filter_map(|((ps, ds), v)| {
                ps.iter()
                    .zip(ds)
                    .filter_map(|(q, dq)| q.map(|q| (q, *dq)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(q, _)| ([v.position_enu[0], v.position_enu[1]], q))
            })
            .collect();
        if let Some(e) = opt(metrics::position_errors(&errs)) {
            sc.rmse_m = Some(e.rmse);
            sc.mean_m = Some(e.mean);
            sc.extreme_m = Some(e.max);
        }
        // The crew's question of the final map: which victims are people, how far off, and
        // which victims and people are left over.
        let pairs = metrics::match_within(&d, truth.targets.len(), MATCH_CUTOFF_M, 2.0);
        sc.matched_mean_m = (!pairs.is_empty())
            .then(|| pairs.iter().map(|p| p.2).sum::<f64>() / pairs.len() as f64);
        sc.false_victims = Some(out.victims.len() - pairs.len());
        sc.missed_people = Some(truth.targets.len() - pairs.len());
    }
    sc
}

/// Distance within which a victim on the final map counts as a given person (the GOSPA cut-off).
pub const MATCH_CUTOFF_M: f64 = 2.0;

/// Runs every variant of one generated run.
pub fn evaluate_run(
    s: &Scenario,
    run: &SimRun,
) -> Result<Vec<(VariantScore, FusionOutput)>, EvalError> {
    let cfg = fusion_config_for(s);
    variants(s)
        .into_iter()
        .map(|(name, robots)| {
            let ids: Vec<&str> = robots.iter().map(String::as_str).collect();
            let sub = run.filter_robots(&ids);
            let out = run_fusion(&sub.messages, cfg.clone())?;
            Ok((score(&name, s, &out, &run.truth), out))
        })
        .collect()
}

/// Builds the measurement dump of one variant's output.
pub fn dump(s: &Scenario, run: &SimRun, variant: &str, out: &FusionOutput) -> MeasurementDump {
    let t0 = run.start_ns;
    let ts = |t: i64| (t - t0) as f64 * 1e-9;
    let mut track: Vec<[f64; 3]> = out
        .histories
        .values()
        .flatten()
        .map(|(t, p)| [ts(*t), p[0], p[1]])
        .collect();
    track.sort_by(|a, b| a[0].total_cmp(&b[0]));
    MeasurementDump {
        scenario: s.name.clone(),
        seed: run.seed,
        variant: variant.to_string(),
        radius_m: circle_of(s).map(|c| c.1),
        measurements: out
            .localizations
            .iter()
            .map(|l| {
                [
                    ts(l.stamp_ns),
                    l.position[0],
                    l.position[1],
                    l.covariance_xy[0],
                    l.covariance_xy[1],
                    l.covariance_xy[3],
                ]
            })
            .collect(),
        truth: run
            .truth
            .targets
            .values()
            .next()
            .map(|t| {
                t.samples
                    .iter()
                    .map(|s| [ts(s.t_ns), s.position[0], s.position[1]])
                    .collect()
            })
            .unwrap_or_default(),
        track,
    }
}

/// Mean and sample standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one value).
    pub sd: f64,
    /// Values averaged.
    pub n: usize,
}

/// Mean and sample sd of `v`; `None` when empty.
pub fn mean_sd(v: &[f64]) -> Option<MeanSd> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let sd = if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    Some(MeanSd {
        mean: m,
        sd,
        n: v.len(),
    })
}

/// One variant over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantSummary {
    /// Variant.
    pub variant: String,
    /// Metric name -> mean ± sd over seeds (metrics missing in a seed are left out of it).
    pub metrics: BTreeMap<String, MeanSd>,
}

/// A scenario over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioReport {
    /// Scenario name.
    pub scenario: String,
    /// Seeds run.
    pub seeds: Vec<u64>,
    /// Per seed, per variant.
    pub runs: Vec<Vec<VariantScore>>,
    /// Mean ± sd per variant.
    pub summary: Vec<VariantSummary>,
}

/// Summarizes per-seed scores.
pub fn summarize(runs: &[Vec<VariantScore>]) -> Vec<VariantSummary> {
    let names: Vec<String> = runs
        .first()
        .map(|r| r.iter().map(|v| v.variant.clone()).collect())
        .unwrap_or_default();
    names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let mut m = BTreeMap::new();
            let col = |f: &dyn Fn(&VariantScore) -> Option<f64>| -> Vec<f64> {
                runs.iter().filter_map(|r| r.get(i)).filter_map(f).collect()
            };
            let fields: [Field; 13] = [
                ("rmse_over_r", &|v| v.rmse_over_r),
                ("rmse_m", &|v| v.rmse_m),
                ("extreme_m", &|v| v.extreme_m),
                ("mean_m", &|v| v.mean_m),
                ("area_covered", &|v| v.area_covered),
                ("area_polygon", &|v| v.area_polygon),
                ("raw_rmse_m", &|v| v.raw_rmse_m),
                ("gospa_m", &|v| v.gospa_m),
                ("id_switches", &|v| v.id_switches.map(|x| x as f64)),
                ("victims", &|v| Some(v.victims as f64)),
                ("matched_mean_m", &|v| v.matched_mean_m),
                ("false_victims", &|v| v.false_victims.map(|x| x as f64)),
                ("missed_people", &|v| v.missed_people.map(|x| x as f64)),
            ];
            for (k, f) in fields {
                if let Some(ms) = mean_sd(&col(f)) {
                    m.insert(k.to_string(), ms);
                }
            }
            VariantSummary {
                variant: name.clone(),
                metrics: m,
            }
        })
        .collect()
}

/// Generates and scores a scenario for seeds `0..seeds`; `dump_into` collects measurement dumps.
pub fn evaluate_scenario(
    s: &Scenario,
    seeds: u64,
    mut dump_into: Option<&mut Vec<MeasurementDump>>,
) -> Result<ScenarioReport, EvalError> {
    let mut runs = Vec::new();
    for seed in 0..seeds {
        let run = s.generate(seed)?;
        let res = evaluate_run(s, &run)?;
        if let Some(d) = dump_into.as_deref_mut() {
            for (v, out) in &res {
                d.push(dump(s, &run, &v.variant, out));
            }
        }
        runs.push(res.into_iter().map(|(v, _)| v).collect());
    }
    Ok(ScenarioReport {
        scenario: s.name.clone(),
        seeds: (0..seeds).collect(),
        summary: summarize(&runs),
        runs,
    })
}

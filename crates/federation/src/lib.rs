//! One mission map from several base stations, without I/O.
//!
//! Each station fuses its own robots into its own map (`sarmap-fusion`) and shares that map;
//! every station merges the maps it has heard into the *mission map* with [`mission_map`], a
//! pure function of those maps and of the crew's decisions ([`ActionLog`]). Stations that have
//! heard the same maps and the same decisions therefore show the same mission map: the maps
//! converge as soon as the links let the inputs through, with no coordinator and no election.
//!
//! - **Association across stations.** Two stations' tracks of the same class are one victim when
//!   they lie within a gate that grows with their uncertainty ([`AssociationConfig`]); a victim
//!   holds at most one track per station (two tracks of one station are two victims there, and
//!   that station saw both). Greedy on distance, ties broken by station and track id, so the
//!   result does not depend on the order the maps arrived in.
//! - **Position.** Covariance intersection of the members (fast weights by the inverse trace):
//!   consistent whatever the correlation between the stations' estimates, which is unknown when
//!   a robot is listed at two stations.
//! - **Identity.** A victim's mission id is that of its earliest-seen member,
//!   [`mission_id`]`(station number, track id)`: unique without coordination, stable as tracks
//!   join, and the same at every station.
//! - **Crew decisions.** Every action is one entry of a replicated log, identified by its origin
//!   station and that station's sequence number, so a copy received twice is one entry. It names
//!   the station tracks the victim had when it was taken. Status, priority and note are each a
//!   last-writer-wins register ordered by a hybrid logical clock (`hlc`, then origin, then seq):
//!   a station stamps an action later than every action it has seen, so a decision taken after
//!   seeing another always wins over it, whatever the stations' clocks say.

use sarmap_fusion::{CrewAction, CrewActionKind};
use sarmap_protocol::{Priority, StationTrack, Victim, VictimStatus, is_valid_id};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// Mission ids are `number * ID_STRIDE + track`: a station's own track ids stay below it.
pub const ID_STRIDE: u64 = sarmap_protocol::MISSION_ID_STRIDE;

/// Highest station number (mission ids stay below 2⁵³, exact in the browser's numbers).
pub const MAX_STATION_NUMBER: u32 = 999_999;

/// Most station tracks one action may name.
pub const MAX_TARGETS: usize = 64;

/// The mission-wide id of a station's track.
pub fn mission_id(number: u32, track: u64) -> u64 {
    u64::from(number) * ID_STRIDE + track
}

/// The station number of a mission id, and the track id within it.
pub fn split_mission_id(id: u64) -> (u32, u64) {
    (
        u32::try_from(id / ID_STRIDE).unwrap_or(u32::MAX),
        id % ID_STRIDE,
    )
}

/// A station's track: the address crew decisions are kept under.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct TrackRef {
    /// Station id.
    pub station: String,
    /// Track (victim) id on that station's own map.
    pub track: u64,
}

/// What one station shares of its own map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationMap {
    /// Protocol version.
    pub v: u32,
    /// Mission id.
    pub mission: String,
    /// Station id.
    pub station: String,
    /// Station number (mission ids of its tracks, [`mission_id`]).
    pub number: u32,
    /// When the station sent it (its clock).
    pub sent_ns: i64,
    /// The station's own victims, with their ids on its own map.
    pub victims: Vec<Victim>,
}

/// A victim as a station shares it with the others: without its skeleton, two thirds of its
/// size (the crews who need the skeleton are at the station whose robots see the person).
pub fn shareable(v: &Victim) -> Victim {
    Victim {
        skeleton: None,
        ..v.clone()
    }
}

/// Why a station map or an action from another station was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// Stable label (metrics).
    pub reason: &'static str,
    /// Human-readable detail.
    pub detail: String,
}

fn refuse(reason: &'static str, detail: impl Into<String>) -> Refusal {
    Refusal {
        reason,
        detail: detail.into(),
    }
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl StationMap {
    /// Checks a map received from another station: the mission, ids, numbers in range and every
    /// victim's numbers finite (one bad victim refuses the map: the sender is faulty).
    pub fn check(&self, mission: &str, max_victims: usize) -> Result<(), Refusal> {
        if self.mission != mission {
            return Err(refuse(
                "wrong_mission",
                format!("map of mission {:?}", self.mission),
            ));
        }
        if !is_valid_id(&self.station) {
            return Err(refuse(
                "bad_station",
                format!("station id {:?}", self.station),
            ));
        }
        if self.number == 0 || self.number > MAX_STATION_NUMBER {
            return Err(refuse(
                "bad_station",
                format!(
                    "station number {} outside 1..={MAX_STATION_NUMBER}",
                    self.number
                ),
            ));
        }
        if self.victims.len() > max_victims {
            return Err(refuse(
                "too_many_victims",
                format!("{} victims, limit {max_victims}", self.victims.len()),
            ));
        }
        for v in &self.victims {
            if v.id >= ID_STRIDE {
                return Err(refuse(
                    "bad_victim",
                    format!("victim id {} too large", v.id),
                ));
            }
            if !finite(&v.position_enu) || !finite(&v.velocity_enu) || !finite(&v.covariance_xy) {
                return Err(refuse(
                    "bad_victim",
                    format!("victim {} has a non-finite number", v.id),
                ));
            }
            if v.covariance_xy[0] < 0.0 || v.covariance_xy[3] < 0.0 {
                return Err(refuse(
                    "bad_victim",
                    format!("victim {} has a negative variance", v.id),
                ));
            }
        }
        Ok(())
    }
}

/// One crew decision in the replicated log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshAction {
    /// Station where the crew took it.
    pub origin: String,
    /// Its sequence number at that station (1, 2, …).
    pub seq: u64,
    /// Hybrid logical clock: after every action the origin had seen, and not before its clock.
    pub hlc: i64,
    /// The station tracks the victim had when the action was taken.
    pub targets: Vec<TrackRef>,
    /// The action (its `victim` is the mission id the crew saw).
    pub action: CrewAction,
}

impl MeshAction {
    /// Checks an action received from another station (ids, bounds, note length).
    pub fn check(&self, max_author_bytes: usize) -> Result<(), Refusal> {
        if !is_valid_id(&self.origin) {
            return Err(refuse("bad_action", format!("origin {:?}", self.origin)));
        }
        if self.seq == 0 {
            return Err(refuse("bad_action", "sequence number 0"));
        }
        if self.targets.is_empty() || self.targets.len() > MAX_TARGETS {
            return Err(refuse(
                "bad_action",
                format!("{} targets (1..={MAX_TARGETS})", self.targets.len()),
            ));
        }
        if let Some(t) = self.targets.iter().find(|t| !is_valid_id(&t.station)) {
            return Err(refuse(
                "bad_action",
                format!("target station {:?}", t.station),
            ));
        }
        let a = &self.action;
        if a.author.trim().is_empty() || a.author.len() > max_author_bytes {
            return Err(refuse(
                "bad_action",
                format!(
                    "author of {} bytes (1..={max_author_bytes})",
                    a.author.len()
                ),
            ));
        }
        if let CrewActionKind::Note(n) = &a.kind
            && n.len() > sarmap_fusion::MAX_NOTE_BYTES
        {
            return Err(refuse(
                "bad_action",
                format!(
                    "note of {} bytes, limit {}",
                    n.len(),
                    sarmap_fusion::MAX_NOTE_BYTES
                ),
            ));
        }
        Ok(())
    }
}

/// The crew's decisions on a set of tracks, folded from the log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Crew {
    /// Latest status decision, if any.
    pub status: Option<VictimStatus>,
    /// Latest priority, if any.
    pub priority: Option<Priority>,
    /// Latest note decision (`Some(None)`: cleared), if any.
    pub note: Option<Option<String>>,
}

impl Crew {
    fn apply(&mut self, kind: &CrewActionKind) {
        match kind {
            CrewActionKind::Confirm => self.status = Some(VictimStatus::Confirmed),
            CrewActionKind::Rescued => self.status = Some(VictimStatus::Rescued),
            CrewActionKind::FalseAlarm => self.status = Some(VictimStatus::FalseAlarm),
            CrewActionKind::Reopen => self.status = Some(VictimStatus::Detected),
            CrewActionKind::SetPriority(p) => self.priority = Some(*p),
            CrewActionKind::Note(n) => {
                self.note = Some(if n.is_empty() { None } else { Some(n.clone()) })
            }
        }
    }

    /// The actions that set a station's own fusion to this state (status, priority, note).
    pub fn as_actions(&self) -> Vec<CrewActionKind> {
        let mut out = Vec::new();
        if let Some(s) = self.status {
            out.push(match s {
                VictimStatus::Detected => CrewActionKind::Reopen,
                VictimStatus::Confirmed => CrewActionKind::Confirm,
                VictimStatus::Rescued => CrewActionKind::Rescued,
                VictimStatus::FalseAlarm => CrewActionKind::FalseAlarm,
            });
        }
        if let Some(p) = self.priority {
            out.push(CrewActionKind::SetPriority(p));
        }
        if let Some(n) = &self.note {
            out.push(CrewActionKind::Note(n.clone().unwrap_or_default()));
        }
        out
    }
}

/// The replicated log of crew decisions; inserting is idempotent and commutative.
#[derive(Debug, Clone, Default)]
pub struct ActionLog {
    by_origin: BTreeMap<String, BTreeMap<u64, MeshAction>>,
    by_target: BTreeMap<TrackRef, BTreeSet<(i64, String, u64)>>,
    hlc: i64,
}

impl ActionLog {
    /// Adds an action; false when it was already there (same origin and seq).
    pub fn insert(&mut self, a: MeshAction) -> bool {
        let slot = self.by_origin.entry(a.origin.clone()).or_default();
        if slot.contains_key(&a.seq) {
            return false;
        }
        self.hlc = self.hlc.max(a.hlc);
        for t in &a.targets {
            self.by_target
                .entry(t.clone())
                .or_default()
                .insert((a.hlc, a.origin.clone(), a.seq));
        }
        slot.insert(a.seq, a);
        true
    }

    /// Whether the log holds that action.
    pub fn contains(&self, origin: &str, seq: u64) -> bool {
        self.by_origin
            .get(origin)
            .is_some_and(|m| m.contains_key(&seq))
    }

    /// Number of actions held.
    pub fn len(&self) -> usize {
        self.by_origin.values().map(BTreeMap::len).sum()
    }

    /// Whether the log is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The next sequence number of `origin`'s own actions.
    pub fn next_seq(&self, origin: &str) -> u64 {
        self.by_origin
            .get(origin)
            .and_then(|m| m.keys().next_back())
            .map_or(1, |s| s + 1)
    }

    /// The clock for a new action taken now: after every action seen, not before `now_ns`.
    pub fn next_hlc(&self, now_ns: i64) -> i64 {
        now_ns.max(self.hlc.saturating_add(1))
    }

    /// Per origin, the highest seq up to which the log has every action (1..=n, no gap).
    pub fn known(&self) -> BTreeMap<String, u64> {
        self.by_origin
            .iter()
            .map(|(o, m)| {
                let mut n = 0;
                for s in m.keys() {
                    if *s != n + 1 {
                        break;
                    }
                    n = *s;
                }
                (o.clone(), n)
            })
            .collect()
    }

    /// The actions a peer that has `known` (see [`ActionLog::known`]) may lack, oldest first
    /// per origin, at most `limit`.
    pub fn missing_for(&self, known: &BTreeMap<String, u64>, limit: usize) -> Vec<MeshAction> {
        let mut out = Vec::new();
        for (o, m) in &self.by_origin {
            let after = known.get(o).copied().unwrap_or(0);
            for (_, a) in m.range(after + 1..) {
                if out.len() >= limit {
                    return out;
                }
                out.push(a.clone());
            }
        }
        out
    }

    /// Every action, by origin then seq.
    pub fn iter(&self) -> impl Iterator<Item = &MeshAction> {
        self.by_origin.values().flat_map(BTreeMap::values)
    }

    /// The decisions on any of `refs`, latest-writer-wins per field in clock order.
    pub fn crew_of<'a>(&self, refs: impl IntoIterator<Item = &'a TrackRef>) -> Crew {
        let mut keys: BTreeSet<&(i64, String, u64)> = BTreeSet::new();
        for r in refs {
            if let Some(k) = self.by_target.get(r) {
                keys.extend(k.iter());
            }
        }
        let mut crew = Crew::default();
        for (_, origin, seq) in keys {
            if let Some(a) = self.by_origin.get(origin).and_then(|m| m.get(seq)) {
                crew.apply(&a.action.kind);
            }
        }
        crew
    }
}

/// When two stations' tracks are one victim.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssociationConfig {
    /// Gate floor, metres: tracks closer than this are always one victim (class permitting).
    pub gate_m: f64,
    /// Gate in standard deviations of the two tracks' combined position uncertainty.
    pub gate_sigmas: f64,
    /// Gate ceiling, metres: however uncertain, tracks farther apart stay two victims.
    pub max_gate_m: f64,
}

impl Default for AssociationConfig {
    fn default() -> Self {
        AssociationConfig {
            gate_m: 1.5,
            gate_sigmas: 3.0,
            max_gate_m: 5.0,
        }
    }
}

impl AssociationConfig {
    /// Checks the settings (finite, 0 < gate ≤ max gate).
    pub fn check(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.gate_m) || !ok(self.max_gate_m) || !ok(self.gate_sigmas) {
            return Err("gate_m, gate_sigmas and max_gate_m must be finite and positive".into());
        }
        if self.gate_m > self.max_gate_m {
            return Err(format!(
                "gate_m {} is above max_gate_m {}",
                self.gate_m, self.max_gate_m
            ));
        }
        Ok(())
    }

    fn gate(&self, a: &Victim, b: &Victim) -> f64 {
        let tr = |v: &Victim| (v.covariance_xy[0] + v.covariance_xy[3]).max(0.0);
        let sigma = ((tr(a) + tr(b)) / 2.0).sqrt();
        (self.gate_sigmas * sigma).clamp(self.gate_m, self.max_gate_m)
    }
}

struct Member<'a> {
    station: &'a str,
    number: u32,
    victim: &'a Victim,
}

fn dist_xy(a: &Victim, b: &Victim) -> f64 {
    let dx = a.position_enu[0] - b.position_enu[0];
    let dy = a.position_enu[1] - b.position_enu[1];
    dx.hypot(dy)
}

/// Inverse of a row-major 2×2 matrix, `None` when singular or not positive definite.
fn inv2(m: [f64; 4]) -> Option<[f64; 4]> {
    let det = m[0] * m[3] - m[1] * m[2];
    if !(det.is_finite() && det > 1e-18 && m[0] > 0.0) {
        return None;
    }
    Some([m[3] / det, -m[1] / det, -m[2] / det, m[0] / det])
}

/// Covariance intersection of the members' positions (fast weights ∝ 1/trace); `None` when a
/// covariance is degenerate (the caller keeps the most certain member's estimate).
fn intersect(members: &[&Member<'_>]) -> Option<([f64; 3], [f64; 2], [f64; 4])> {
    let traces: Vec<f64> = members
        .iter()
        .map(|m| m.victim.covariance_xy[0] + m.victim.covariance_xy[3])
        .collect();
    let inv_sum: f64 = traces.iter().map(|t| 1.0 / t).sum();
    if !inv_sum.is_finite() || inv_sum <= 0.0 {
        return None;
    }
    let mut info = [0.0; 4];
    let mut info_x = [0.0; 2];
    let mut pos_z = 0.0;
    let mut vel = [0.0; 2];
    for (m, t) in members.iter().zip(&traces) {
        let w = (1.0 / t) / inv_sum;
        let i = inv2(m.victim.covariance_xy)?;
        let p = m.victim.position_enu;
        for k in 0..4 {
            info[k] += w * i[k];
        }
        info_x[0] += w * (i[0] * p[0] + i[1] * p[1]);
        info_x[1] += w * (i[2] * p[0] + i[3] * p[1]);
        pos_z += w * p[2];
        vel[0] += w * m.victim.velocity_enu[0];
        vel[1] += w * m.victim.velocity_enu[1];
    }
    let cov = inv2(info)?;
    let x = cov[0] * info_x[0] + cov[1] * info_x[1];
    let y = cov[2] * info_x[0] + cov[3] * info_x[1];
    // Symmetric by construction; written so to keep exact equality across stations.
    let cov = [
        cov[0],
        0.5 * (cov[1] + cov[2]),
        0.5 * (cov[1] + cov[2]),
        cov[3],
    ];
    Some(([x, y, pos_z], vel, cov))
}

fn find(parent: &mut [usize], i: usize) -> usize {
    let mut r = i;
    while parent[r] != r {
        r = parent[r];
    }
    let mut i = i;
    while parent[i] != r {
        let next = parent[i];
        parent[i] = r;
        i = next;
    }
    r
}

/// The mission map: every station's victims, one per person across stations, with crew
/// decisions from `log`. `maps` holds at most one map per station (the latest heard). A pure
/// function of its inputs, whatever their order: stations that heard the same maps and log show
/// the same victims, ids, positions and crew states.
pub fn mission_map(maps: &[&StationMap], log: &ActionLog, cfg: &AssociationConfig) -> Vec<Victim> {
    let mut members: Vec<Member<'_>> = maps
        .iter()
        .flat_map(|m| {
            m.victims.iter().map(move |v| Member {
                station: m.station.as_str(),
                number: m.number,
                victim: v,
            })
        })
        .collect();
    members.sort_by(|a, b| (a.station, a.victim.id).cmp(&(b.station, b.victim.id)));
    let n = members.len();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    let mut close: BTreeSet<(usize, usize)> = BTreeSet::new();
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (&members[i], &members[j]);
            if a.station == b.station || a.victim.class != b.victim.class {
                continue;
            }
            let d = dist_xy(a.victim, b.victim);
            if d <= cfg.gate(a.victim, b.victim) {
                pairs.push((d, i, j));
                close.insert((i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    let mut parent: Vec<usize> = (0..n).collect();
    let mut groups: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
    for (_, i, j) in pairs {
        let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
        if ri == rj {
            continue;
        }
        let (gi, gj) = (&groups[ri], &groups[rj]);
        let stations_apart = gi
            .iter()
            .all(|&x| gj.iter().all(|&y| members[x].station != members[y].station));
        // Every cross pair within its gate (complete linkage): a chain of near pairs must not
        // join two victims metres apart.
        let all_close = gi
            .iter()
            .all(|&x| gj.iter().all(|&y| close.contains(&(x.min(y), x.max(y)))));
        if stations_apart && all_close {
            let (keep, gone) = (ri.min(rj), ri.max(rj));
            parent[gone] = keep;
            let moved = std::mem::take(&mut groups[gone]);
            groups[keep].extend(moved);
        }
    }
    let mut out: Vec<Victim> = Vec::new();
    for (root, g) in groups.iter().enumerate() {
        if g.is_empty() || find(&mut parent, root) != root {
            continue;
        }
        let mut g: Vec<&Member<'_>> = g.iter().map(|&i| &members[i]).collect();
        g.sort_by(|a, b| (a.station, a.victim.id).cmp(&(b.station, b.victim.id)));
        out.push(join(&g, log));
    }
    out.sort_by_key(|v| v.id);
    out
}

/// One mission victim from its members (sorted by station, track).
fn join(g: &[&Member<'_>], log: &ActionLog) -> Victim {
    let rep = g
        .iter()
        .min_by(|a, b| {
            (a.victim.first_seen_ns, a.number, a.victim.id).cmp(&(
                b.victim.first_seen_ns,
                b.number,
                b.victim.id,
            ))
        })
        .copied()
        .unwrap_or(g[0]);
    let freshest = g
        .iter()
        .max_by(|a, b| {
            (
                a.victim.last_seen_ns,
                std::cmp::Reverse((a.station, a.victim.id)),
            )
                .cmp(&(
                    b.victim.last_seen_ns,
                    std::cmp::Reverse((b.station, b.victim.id)),
                ))
        })
        .copied()
        .unwrap_or(g[0]);
    let mut v = rep.victim.clone();
    v.id = mission_id(rep.number, rep.victim.id);
    if g.len() > 1 {
        let certain = g
            .iter()
            .min_by(|a, b| {
                let t = |m: &Member<'_>| m.victim.covariance_xy[0] + m.victim.covariance_xy[3];
                t(a).total_cmp(&t(b))
            })
            .copied()
            .unwrap_or(rep);
        let (p, vel, cov) = intersect(g).unwrap_or((
            certain.victim.position_enu,
            certain.victim.velocity_enu,
            certain.victim.covariance_xy,
        ));
        v.position_enu = p;
        v.velocity_enu = vel;
        v.covariance_xy = cov;
        // Where the stations agree on one point, its geodetic position is recomputed by the
        // caller from the mission origin; a member's own would be off by the fused shift.
        v.geodetic = None;
        v.first_seen_ns = g.iter().map(|m| m.victim.first_seen_ns).min().unwrap_or(0);
        v.last_seen_ns = g.iter().map(|m| m.victim.last_seen_ns).max().unwrap_or(0);
        v.observations = g.iter().map(|m| m.victim.observations).sum();
        v.score = g.iter().map(|m| m.victim.score).fold(0.0, f64::max);
        v.seen_by = g
            .iter()
            .flat_map(|m| m.victim.seen_by.iter().cloned())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        // Other stations share no skeleton: the freshest member that has one.
        let drawn = g
            .iter()
            .filter(|m| m.victim.skeleton.is_some())
            .max_by_key(|m| m.victim.last_seen_ns)
            .unwrap_or(&freshest);
        v.posture = freshest.victim.posture.clone();
        v.skeleton = drawn.victim.skeleton.clone();
        // The stations' own crew states (each applied what reached it), most decided first.
        let decided = g
            .iter()
            .find(|m| m.victim.status != VictimStatus::Detected)
            .unwrap_or(&rep);
        v.status = decided.victim.status;
        v.priority = g.iter().filter_map(|m| m.victim.priority).min();
        v.note = g.iter().find_map(|m| m.victim.note.clone());
    }
    let refs: Vec<TrackRef> = g
        .iter()
        .map(|m| TrackRef {
            station: m.station.to_string(),
            track: m.victim.id,
        })
        .collect();
    let crew = log.crew_of(&refs);
    if let Some(s) = crew.status {
        v.status = s;
    }
    if let Some(p) = crew.priority {
        v.priority = Some(p);
    }
    if let Some(n) = crew.note {
        v.note = n;
    }
    v.stations = g
        .iter()
        .map(|m| StationTrack {
            station: m.station.to_string(),
            track: m.victim.id,
            seen_by: m.victim.seen_by.clone(),
            last_seen_ns: m.victim.last_seen_ns,
        })
        .collect();
    v
}

/// The station tracks of the mission victim `id` in `map` (the targets of an action on it).
pub fn targets_of(map: &[Victim], id: u64) -> Option<Vec<TrackRef>> {
    map.iter().find(|v| v.id == id).map(|v| {
        v.stations
            .iter()
            .map(|s| TrackRef {
                station: s.station.clone(),
                track: s.track,
            })
            .collect()
    })
}

#[cfg(test)]
mod tests;

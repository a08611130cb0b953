//! Multi-target tracker: reordering, gating, global-nearest-neighbour assignment and life cycle.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Vector2;
use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;
use serde::{Deserialize, Serialize};

use crate::error::TrackingError;
use crate::kalman::{CvKalman, Ema, check_time, chi2_gate_2dof};
use crate::reorder::{ReorderBuffer, Scan};
use crate::types::{
    Counters, DeleteReason, Measurement, SourceId, Track, TrackEvent, TrackId, TrackStatus,
    TrackerConfig,
};

/// Hit/miss record of the last scans of one source for one track; newest in bit 0.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
struct Window {
    bits: u128,
    len: u32,
}

impl Window {
    fn push(&mut self, hit: bool) {
        self.bits = (self.bits << 1) | u128::from(hit);
        self.len = (self.len + 1).min(128);
    }

    fn hits_in_last(&self, n: u32) -> u32 {
        let mask = if n >= 128 {
            u128::MAX
        } else {
            (1u128 << n) - 1
        };
        (self.bits & mask).count_ones()
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrackState {
    kf: CvKalman,
    ema: Ema,
    windows: BTreeMap<SourceId, Window>,
    class_votes: BTreeMap<String, u64>,
    score_sum: f64,
    snap: Track,
}

impl TrackState {
    fn refresh_state(&mut self) {
        self.snap.t = self.kf.time();
        self.snap.position = self.kf.position();
        self.snap.velocity = self.kf.velocity();
        self.snap.covariance = *self.kf.covariance();
    }

    fn record(&mut self, m: &Measurement, history_len: usize) {
        let p = self.kf.position();
        self.snap.smoothed_position = self.ema.push(p);
        self.snap.last_seen = self.snap.last_seen.max(m.t);
        self.snap.hits += 1;
        // get_mut first: the keys are Strings and this runs for every associated measurement.
        match self.snap.sources.get_mut(&m.source) {
            Some(n) => *n += 1,
            None => {
                self.snap.sources.insert(m.source.clone(), 1);
            }
        }
        match self.class_votes.get_mut(&m.class) {
            Some(n) => *n += 1,
            None => {
                self.class_votes.insert(m.class.clone(), 1);
            }
        }
        // Highest count wins; among equals the alphabetically first, so the label is deterministic.
        let best =
            self.class_votes
                .iter()
                .fold(None::<(&String, u64)>, |best, (c, &n)| match best {
                    Some((_, bn)) if bn >= n => best,
                    _ => Some((c, n)),
                });
        if let Some((c, _)) = best
            && *c != self.snap.class
        {
            self.snap.class = c.clone();
        }
        self.score_sum += f64::from(m.score);
        self.snap.max_score = self.snap.max_score.max(m.score);
        self.snap.mean_score = (self.score_sum / self.snap.hits as f64) as f32;
        self.snap.last_meta = m.meta;
        if self.snap.history.len() >= history_len {
            self.snap.history.pop_front();
        }
        // Out-of-sequence measurements go where their time says, so the history stays in order.
        // (The in-order case first: a binary search over a cold history costs cache misses.)
        if self.snap.history.back().is_none_or(|h| h.0 <= m.t) {
            self.snap.history.push_back((m.t, p.x, p.y));
        } else {
            let at = partition_point(&self.snap.history, |h| h.0 <= m.t);
            self.snap.history.insert(at, (m.t, p.x, p.y));
        }
        self.refresh_state();
    }
}

/// What ruling a track in or out for a scan needs, packed densely: with thousands of tracks,
/// walking the map of full track states for every scan was dominated by cache misses.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct Bound {
    id: TrackId,
    /// Filter time (s).
    t: f64,
    /// `[x, y, vx, vy]`.
    x: [f64; 4],
    /// `[P_xx, P_x,vx, P_vx,vx, P_yy, P_y,vy, P_vy,vy]`.
    p: [f64; 6],
    last_seen: f64,
}

impl Bound {
    fn of(id: TrackId, s: &TrackState) -> Self {
        let kf = &s.kf;
        let (pos, vel, c) = (kf.position(), kf.velocity(), kf.covariance());
        Self {
            id,
            t: kf.time(),
            x: [pos.x, pos.y, vel.x, vel.y],
            p: [
                c[(0, 0)],
                c[(0, 2)],
                c[(2, 2)],
                c[(1, 1)],
                c[(1, 3)],
                c[(3, 3)],
            ],
            last_seen: s.snap.last_seen,
        }
    }

    /// Position and x / y variances predicted to `t`, the diagonal of [`CvKalman::predict_to`].
    fn peek(&self, t: f64, q: f64) -> (f64, f64, f64, f64) {
        let dt = (t - self.t).max(0.0);
        let grow = q * dt * dt * dt / 3.0;
        let p = &self.p;
        (
            self.x[0] + dt * self.x[2],
            self.x[1] + dt * self.x[3],
            p[0] + 2.0 * dt * p[1] + dt * dt * p[2] + grow,
            p[3] + 2.0 * dt * p[4] + dt * dt * p[5] + grow,
        )
    }
}

/// Cost scale from squared Mahalanobis distance to the integer weights the Hungarian solver needs.
const COST_SCALE: f64 = 1.0e6;
/// Weight of a forbidden pairing; far above any gated cost so the solver never picks it.
const FORBIDDEN: i64 = 1_000_000_000_000;
/// Tracks not seen for this long (s) are predicted to the horizon after each batch, so a
/// coasting track's covariance grows in what readers see. Tracks seen more recently are
/// predicted when a scan may concern them: prediction is exact in any number of steps, so this
/// only saves work (with thousands of tracks, predicting every track for every scan dominated).
const COAST_REFRESH_S: f64 = 0.05;

/// Multi-target tracker on the ground plane. Feed it with [`Tracker::push`], drive it with
/// [`Tracker::advance_to`], read it with [`Tracker::tracks`]. Serialisable whole (the base
/// station's snapshots): a restored tracker continues exactly as the original would.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Tracker {
    cfg: TrackerConfig,
    gate: f64,
    buffer: ReorderBuffer,
    tracks: BTreeMap<TrackId, TrackState>,
    // Tracks each source has a hit/miss window for: a scan's bookkeeping touches these and the
    // tracks near its measurements, not every track.
    by_source: BTreeMap<SourceId, BTreeSet<TrackId>>,
    // Capture times of the scans the latest advance or flush processed.
    released: Vec<f64>,
    // One per track, sorted by id (ids only grow, so births append), kept in step with `tracks`.
    bounds: Vec<Bound>,
    next_id: u64,
    counters: Counters,
    // Pairs of confirmed tracks (lower id first) that took turns on measurements inside both
    // gates: (scans in a row, capture time of the latest). See `merge_after_scans`.
    rivals: BTreeMap<(TrackId, TrackId), (u32, f64)>,
}

impl Tracker {
    /// New tracker; fails if a configuration value is out of range.
    pub fn new(cfg: TrackerConfig) -> Result<Self, TrackingError> {
        cfg.validate()?;
        let gate = chi2_gate_2dof(cfg.gate_probability)?;
        let buffer = ReorderBuffer::new(
            cfg.reorder_window_s,
            cfg.source_timeout_s,
            cfg.independence_margin_m,
            cfg.max_buffered,
        );
        Ok(Self {
            cfg,
            gate,
            buffer,
            tracks: BTreeMap::new(),
            by_source: BTreeMap::new(),
            released: Vec::new(),
            bounds: Vec::new(),
            next_id: 1,
            counters: Counters::default(),
            rivals: BTreeMap::new(),
        })
    }

    /// Configuration in use.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// Squared-Mahalanobis gate in use.
    pub fn gate(&self) -> f64 {
        self.gate
    }

    /// Counters since creation.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Current release horizon (s): everything captured at or before it has been processed.
    pub fn horizon(&self) -> f64 {
        self.buffer.horizon()
    }

    /// Measurements waiting in the reordering buffer.
    pub fn buffered(&self) -> usize {
        self.buffer.len()
    }

    /// All tracks, tentative included, by id.
    pub fn tracks(&self) -> impl Iterator<Item = &Track> {
        self.tracks.values().map(|s| &s.snap)
    }

    /// Confirmed tracks only: what should be reported as victims.
    pub fn confirmed(&self) -> impl Iterator<Item = &Track> {
        self.tracks().filter(|t| t.is_confirmed())
    }

    /// One track by id.
    pub fn track(&self, id: TrackId) -> Option<&Track> {
        self.tracks.get(&id).map(|s| &s.snap)
    }

    /// Records that `source` delivered a frame captured at `t` even if it held nothing for this
    /// tracker, so the reordering does not wait for it before `t` (see [`ReorderBuffer`]).
    pub fn note_source(&mut self, source: &SourceId, t: f64) {
        self.buffer.note_source(source, t);
    }

    /// Offers a measurement. Invalid, late, duplicate and overflowing ones are rejected with the
    /// reason and counted; accepted ones wait in the reordering buffer.
    pub fn push(&mut self, m: Measurement) -> Result<(), TrackingError> {
        if let Err(e) = m.validate() {
            self.counters.invalid += 1;
            return Err(e);
        }
        match self.buffer.push(m) {
            Ok(()) => {
                self.counters.accepted += 1;
                Ok(())
            }
            Err(e) => {
                match e {
                    TrackingError::Late { .. } => self.counters.late += 1,
                    TrackingError::Duplicate { .. } => self.counters.duplicate += 1,
                    TrackingError::BufferFull { .. } => self.counters.buffer_full += 1,
                    _ => self.counters.invalid += 1,
                }
                Err(e)
            }
        }
    }

    /// Processes every scan captured at or before `t_now - reorder_window_s` in capture-time order,
    /// then applies the coasting limits at that horizon and predicts the tracks that have not been
    /// updated for a while to it (recently updated ones are predicted when next concerned).
    pub fn advance_to(&mut self, t_now: f64) -> Result<Vec<TrackEvent>, TrackingError> {
        check_time(t_now)?;
        let scans = self.buffer.release_until(t_now);
        Ok(self.process(scans))
    }

    /// Processes everything still buffered (end of a recording), then ages tracks to the newest
    /// capture time.
    pub fn flush(&mut self) -> Vec<TrackEvent> {
        let scans = self.buffer.flush();
        self.process(scans)
    }

    /// Capture times of the scans the latest [`Tracker::advance_to`] or [`Tracker::flush`]
    /// processed, in order (for latency figures).
    pub fn last_released(&self) -> &[f64] {
        &self.released
    }

    fn process(&mut self, scans: Vec<Scan>) -> Vec<TrackEvent> {
        let mut events = Vec::new();
        self.released.clear();
        self.released.extend(scans.iter().map(|s| s.t));
        for scan in scans {
            self.process_scan(scan, &mut events);
        }
        let h = self.buffer.horizon();
        if h.is_finite() {
            self.age_to(h, &mut events);
        }
        events
    }

    fn delete(&mut self, id: TrackId, t: f64, reason: DeleteReason, events: &mut Vec<TrackEvent>) {
        if let Some(s) = self.tracks.remove(&id) {
            if let Ok(i) = self.bounds.binary_search_by_key(&id, |b| b.id) {
                self.bounds.remove(i);
            }
            for src in s.windows.keys() {
                if let Some(set) = self.by_source.get_mut(src) {
                    set.remove(&id);
                    if set.is_empty() {
                        self.by_source.remove(src);
                    }
                }
            }
            self.rivals.retain(|k, _| k.0 != id && k.1 != id);
            self.counters.deletions += 1;
            events.push(TrackEvent::Deleted {
                id,
                t,
                reason,
                was_confirmed: s.snap.is_confirmed(),
            });
        }
    }

    /// Predicts the tracks `ids` to `t`; those whose prediction fails are deleted and left out of
    /// the returned list.
    fn predict(&mut self, ids: Vec<TrackId>, t: f64, events: &mut Vec<TrackEvent>) -> Vec<TrackId> {
        let q = self.cfg.process_noise_psd;
        let mut failed = Vec::new();
        for id in &ids {
            if let Some(s) = self.tracks.get_mut(id)
                && s.kf.time() < t
            {
                match s.kf.predict_to(t, q) {
                    Ok(()) => {
                        s.refresh_state();
                        sync_bound(&mut self.bounds, *id, s);
                    }
                    Err(_) => failed.push(*id),
                }
            }
        }
        if failed.is_empty() {
            return ids;
        }
        for &id in &failed {
            self.counters.numerical_failures += 1;
            self.delete(id, t, DeleteReason::Numerical, events);
        }
        ids.into_iter().filter(|id| !failed.contains(id)).collect()
    }

    fn age_to(&mut self, t: f64, events: &mut Vec<TrackEvent>) {
        let stale: Vec<TrackId> = self
            .bounds
            .iter()
            .filter(|b| b.last_seen < t - COAST_REFRESH_S && b.t < t)
            .map(|b| b.id)
            .collect();
        self.predict(stale, t, events);
        let coasted: Vec<TrackId> = self
            .tracks
            .iter()
            .filter(|(_, s)| {
                let limit = if s.snap.is_confirmed() {
                    self.cfg.max_coast_s
                } else {
                    self.cfg.tentative_max_coast_s
                };
                t - s.snap.last_seen > limit
            })
            .map(|(id, _)| *id)
            .collect();
        for id in coasted {
            self.delete(id, t, DeleteReason::Coasted, events);
        }
    }

    /// Tracks that may gate one of the scan's measurements, by id: a conservative per-axis test
    /// on the position predicted to the scan time (yᵀS⁻¹y ≥ y_x² / S_xx for any positive
    /// definite S, and likewise for y), with the scan's largest measurement variances. Cheap
    /// scalars per track, so only the few near tracks are predicted and gated in full.
    fn near(&self, scan: &Scan) -> Vec<TrackId> {
        let ms = &scan.measurements;
        if ms.is_empty() {
            return Vec::new();
        }
        let [x0, x1, y0, y1] = crate::reorder::bbox(ms);
        let (rxx, ryy) = ms.iter().fold((0.0f64, 0.0f64), |(a, b), m| {
            (a.max(m.covariance[(0, 0)]), b.max(m.covariance[(1, 1)]))
        });
        let q = self.cfg.process_noise_psd;
        // A hair of slack so rounding in this shortcut never drops a track the full test keeps.
        let g = self.gate * (1.0 + 1e-9);
        self.bounds
            .iter()
            .filter(|b| {
                let (px, py, pxx, pyy) = b.peek(scan.t, q);
                let dx = (x0 - px).max(px - x1).max(0.0);
                let dy = (y0 - py).max(py - y1).max(0.0);
                dx * dx <= g * (pxx + rxx) + 1e-12 && dy * dy <= g * (pyy + ryy) + 1e-12
            })
            .map(|b| b.id)
            .collect()
    }

    /// Gated pairs (track index, measurement index, squared Mahalanobis distance).
    fn gate_pairs(
        &self,
        ids: &[TrackId],
        ms: &[Measurement],
        subset: &[usize],
    ) -> Vec<(usize, usize, f64)> {
        let mut pairs = Vec::new();
        // Sweep on x: yᵀS⁻¹y ≥ y_x² / S_xx for any positive definite S, so a measurement further
        // than sqrt(γ · (P_xx + max R_xx)) from a track in x cannot be inside its gate. With many
        // tracks this replaces the all-pairs test by a binary search per track.
        let mut by_x: Vec<(f64, usize)> =
            subset.iter().map(|&mj| (ms[mj].position.x, mj)).collect();
        by_x.sort_by(|a, b| a.0.total_cmp(&b.0));
        let max_rxx = subset
            .iter()
            .map(|&mj| ms[mj].covariance[(0, 0)])
            .fold(0.0, f64::max);
        let cap = self.cfg.max_gate_distance_m;
        for (ti, id) in ids.iter().enumerate() {
            let Some(s) = self.tracks.get(id) else {
                continue;
            };
            let p = s.kf.position();
            let pc = s.kf.position_covariance();
            let reach = (self.gate * (pc[(0, 0)] + max_rxx)).sqrt();
            let start = by_x.partition_point(|e| e.0 < p.x - reach);
            for &(mx, mj) in &by_x[start..] {
                if mx > p.x + reach {
                    break;
                }
                let m = &ms[mj];
                let y = m.position - p;
                if cap > 0.0 && y.norm_squared() > cap * cap {
                    continue;
                }
                let (a, b, d) = (
                    pc[(0, 0)] + m.covariance[(0, 0)],
                    pc[(0, 1)] + m.covariance[(0, 1)],
                    pc[(1, 1)] + m.covariance[(1, 1)],
                );
                let det = a * d - b * b;
                if det.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                    continue;
                }
                // yᵀ S⁻¹ y for the symmetric 2×2 S = [[a, b], [b, d]], written out (hot path).
                let d2 = (d * y.x * y.x - 2.0 * b * y.x * y.y + a * y.y * y.y) / det;
                if d2 <= self.gate {
                    pairs.push((ti, mj, d2));
                }
            }
        }
        pairs
    }

    /// Global-nearest-neighbour assignment per connected cluster of gated pairs.
    /// Returns `assigned[mj] = Some(ti)`.
    fn assign(
        &self,
        n_tracks: usize,
        n_meas: usize,
        pairs: &[(usize, usize, f64)],
    ) -> Vec<Option<usize>> {
        let mut assigned = vec![None; n_meas];
        if pairs.is_empty() {
            return assigned;
        }
        // Union-find over tracks [0, n) and measurements [n, n + m): independent clusters are solved
        // separately, so well-separated targets cost O(1) each instead of one O(n³) problem.
        let mut parent: Vec<usize> = (0..n_tracks + n_meas).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        for &(ti, mj, _) in pairs {
            let (a, b) = (find(&mut parent, ti), find(&mut parent, n_tracks + mj));
            if a != b {
                parent[a] = b;
            }
        }
        let mut clusters: BTreeMap<usize, Vec<(usize, usize, f64)>> = BTreeMap::new();
        for &pr in pairs {
            let root = find(&mut parent, pr.0);
            clusters.entry(root).or_default().push(pr);
        }
        for cl in clusters.values() {
            if cl.len() == 1 {
                assigned[cl[0].1] = Some(cl[0].0);
                continue;
            }
            let mut rows: Vec<usize> = cl.iter().map(|p| p.0).collect();
            rows.sort_unstable();
            rows.dedup();
            let mut cols: Vec<usize> = cl.iter().map(|p| p.1).collect();
            cols.sort_unstable();
            cols.dedup();
            let (nr, nc) = (rows.len(), cols.len());
            // Columns: the cluster's measurements, then one "miss" column per track costing the gate,
            // so leaving a track unassigned is always allowed and rows <= columns.
            let width = nc + nr;
            let mut w = vec![FORBIDDEN; nr * width];
            let miss = (self.gate * COST_SCALE).round() as i64;
            for r in 0..nr {
                w[r * width + nc + r] = miss;
            }
            for &(ti, mj, d2) in cl {
                let (Ok(r), Ok(c)) = (rows.binary_search(&ti), cols.binary_search(&mj)) else {
                    continue;
                };
                w[r * width + c] = (d2 * COST_SCALE).round() as i64;
            }
            let Ok(matrix) = Matrix::from_vec(nr, width, w) else {
                continue;
            };
            let (_, sol) = kuhn_munkres_min(&matrix);
            for (r, &c) in sol.iter().enumerate() {
                if c < nc && matrix[(r, c)] < FORBIDDEN {
                    assigned[cols[c]] = Some(rows[r]);
                }
            }
        }
        assigned
    }

    fn process_scan(&mut self, scan: Scan, events: &mut Vec<TrackEvent>) {
        let t = scan.t;
        self.counters.scans += 1;
        self.counters.processed += scan.measurements.len() as u64;
        let near = self.near(&scan);
        let near = self.predict(near, t, events);

        // Confirmed tracks choose first; tentative tracks only compete for what is left. Otherwise
        // a tentative track born from an outlier next to a victim, with its larger covariance, can
        // win that victim's measurements and be confirmed as a duplicate.
        let is_confirmed = |tracks: &BTreeMap<TrackId, TrackState>, id: &TrackId| {
            tracks.get(id).is_some_and(|s| s.snap.is_confirmed())
        };
        let (confirmed, tentative): (Vec<TrackId>, Vec<TrackId>) =
            near.iter().partition(|id| is_confirmed(&self.tracks, id));
        let ms = &scan.measurements;
        let mut in_some_gate = vec![false; ms.len()];
        let mut assigned: Vec<Option<usize>> = vec![None; ms.len()];
        let all: Vec<usize> = (0..ms.len()).collect();
        let confirmed_pairs = self.gate_pairs(&confirmed, ms, &all);
        for &(_, mj, _) in &confirmed_pairs {
            in_some_gate[mj] = true;
        }
        for (mj, a) in self
            .assign(confirmed.len(), ms.len(), &confirmed_pairs)
            .into_iter()
            .enumerate()
        {
            assigned[mj] = a;
        }
        let rest: Vec<usize> = (0..ms.len()).filter(|&mj| assigned[mj].is_none()).collect();
        let pairs = self.gate_pairs(&tentative, ms, &rest);
        for &(_, mj, _) in &pairs {
            in_some_gate[mj] = true;
        }
        let off = confirmed.len();
        for (mj, a) in self
            .assign(tentative.len(), ms.len(), &pairs)
            .into_iter()
            .enumerate()
        {
            if let Some(ti) = a {
                assigned[mj] = Some(off + ti);
            }
        }
        let mut ids = confirmed.clone();
        ids.extend(tentative.iter().copied());

        let mut hits = BTreeSet::new();
        let history_len = self.cfg.history_len;
        for (mj, a) in assigned.iter().enumerate() {
            let Some(ti) = *a else { continue };
            let Some(s) = self.tracks.get_mut(&ids[ti]) else {
                continue;
            };
            let m = &ms[mj];
            if s.kf.time() > m.t {
                self.counters.out_of_sequence += 1;
            }
            match s.kf.update(&m.position, &m.covariance) {
                Ok(_) => {
                    s.record(m, history_len);
                    sync_bound(&mut self.bounds, ids[ti], s);
                    hits.insert(ids[ti]);
                    self.counters.associated += 1;
                }
                Err(_) => self.counters.numerical_failures += 1,
            }
        }

        let merges = self.note_rivals(&confirmed, &confirmed_pairs, &assigned, &hits, t);

        // The bookkeeping covers the near tracks and every track this source has seen before (a
        // miss each when far), in the order confirmed then tentative, each by id: the same order
        // as if every track had been considered, so events do not depend on which were near.
        let (mut book_c, mut book_t) = (confirmed, tentative);
        if let Some(seen) = self.by_source.get(&scan.source) {
            let near: BTreeSet<TrackId> = ids.iter().copied().collect();
            for id in seen.iter().filter(|id| !near.contains(id)) {
                if is_confirmed(&self.tracks, id) {
                    book_c.push(*id);
                } else {
                    book_t.push(*id);
                }
            }
            book_c.sort_unstable();
            book_t.sort_unstable();
        }
        let mut ids = book_c;
        ids.extend(book_t);
        let hit: Vec<bool> = ids.iter().map(|id| hits.contains(id)).collect();

        // Hit/miss bookkeeping only for sources that have seen the track: a camera that never looked
        // at a target says nothing about it.
        let mut confirmed_now = Vec::new();
        let mut dead = Vec::new();
        let cfg = &self.cfg;
        for (ti, id) in ids.iter().enumerate() {
            let Some(s) = self.tracks.get_mut(id) else {
                continue;
            };
            match s.windows.get_mut(&scan.source) {
                Some(w) => w.push(hit[ti]),
                None if hit[ti] => {
                    let mut w = Window::default();
                    w.push(true);
                    s.windows.insert(scan.source.clone(), w);
                    self.by_source
                        .entry(scan.source.clone())
                        .or_default()
                        .insert(*id);
                }
                None => continue,
            }
            match s.snap.status {
                TrackStatus::Tentative => {
                    let confirm = s
                        .windows
                        .values()
                        .any(|w| w.hits_in_last(cfg.confirm_window) >= cfg.confirm_hits);
                    if confirm {
                        s.snap.status = TrackStatus::Confirmed;
                        confirmed_now.push(*id);
                    } else if s.windows.values().all(|w| {
                        w.len >= cfg.confirm_window
                            && w.hits_in_last(cfg.confirm_window) < cfg.confirm_hits
                    }) {
                        dead.push(*id);
                    }
                }
                TrackStatus::Confirmed => {
                    if s.windows.values().all(|w| {
                        w.len >= cfg.delete_window
                            && w.hits_in_last(cfg.delete_window) < cfg.delete_min_hits
                    }) {
                        dead.push(*id);
                    }
                }
            }
        }
        for id in confirmed_now {
            self.counters.confirmations += 1;
            events.push(TrackEvent::Confirmed { id, t });
        }
        for (ti, id) in ids.iter().enumerate() {
            if !hit[ti] {
                continue;
            }
            if let Some(s) = self.tracks.get(id)
                && s.snap.is_confirmed()
            {
                events.push(TrackEvent::Updated {
                    id: *id,
                    t,
                    source: scan.source.clone(),
                    position: s.snap.position,
                    smoothed_position: s.snap.smoothed_position,
                    velocity: s.snap.velocity,
                });
            }
        }
        for id in dead {
            self.delete(id, t, DeleteReason::Misses, events);
        }

        // Births: only from measurements outside every gate. One inside a gate that lost the
        // assignment is most likely a second detection of the same target (or clutter next to it);
        // starting a track from it would spawn duplicate victims.
        for (mj, m) in ms.iter().enumerate() {
            if assigned[mj].is_some() {
                continue;
            }
            if in_some_gate[mj] {
                self.counters.suppressed_births += 1;
                continue;
            }
            self.counters.gated_out += 1;
            self.birth(m, events);
        }
        for (id, into) in merges {
            self.merge(id, into, t, events);
        }
    }

    /// Updates the evidence that confirmed tracks are one target (see `merge_after_scans`) from
    /// one scan's gating and assignment; returns the pairs `(gone, into)` to merge now.
    fn note_rivals(
        &mut self,
        confirmed: &[TrackId],
        pairs: &[(usize, usize, f64)],
        assigned: &[Option<usize>],
        hits: &BTreeSet<TrackId>,
        t: f64,
    ) -> Vec<(TrackId, TrackId)> {
        let need = self.cfg.merge_after_scans;
        if need == 0 {
            return Vec::new();
        }
        // Both updated by one scan: two targets, whatever happened before.
        self.rivals
            .retain(|(a, b), _| !(hits.contains(a) && hits.contains(b)));
        let mut shared = BTreeSet::new();
        for &(ti, mj, _) in pairs {
            let Some(ta) = assigned[mj].filter(|&ta| ta < confirmed.len() && ta != ti) else {
                continue;
            };
            let (a, b) = (confirmed[ta], confirmed[ti]);
            if hits.contains(&a) && !hits.contains(&b) {
                shared.insert((a.min(b), a.max(b)));
            }
        }
        let mut out = Vec::new();
        for key in shared {
            let e = self.rivals.entry(key).or_insert((0, t));
            // Evidence goes stale: turns taken a while ago say little about the tracks now.
            if t - e.1 > self.cfg.max_coast_s {
                e.0 = 0;
            }
            e.0 += 1;
            e.1 = t;
            if e.0 >= need {
                let first = |id: TrackId| {
                    self.tracks
                        .get(&id)
                        .map_or(f64::INFINITY, |s| s.snap.first_seen)
                };
                let (older, younger) = if (first(key.1), key.1) < (first(key.0), key.0) {
                    (key.1, key.0)
                } else {
                    (key.0, key.1)
                };
                if !out
                    .iter()
                    .any(|&(g, i)| [g, i].contains(&older) || [g, i].contains(&younger))
                {
                    out.push((younger, older));
                }
            }
        }
        out
    }

    /// Folds track `id` into `into`: the survivor keeps its filter state (the two estimated the
    /// same target, partly from the same measurements, so fusing their states would count those
    /// twice) and takes over the other's hit record, sources, class votes and scores.
    fn merge(&mut self, id: TrackId, into: TrackId, t: f64, events: &mut Vec<TrackEvent>) {
        if !self.tracks.contains_key(&into) {
            return;
        }
        let Some(gone) = self.tracks.remove(&id) else {
            return;
        };
        if let Ok(i) = self.bounds.binary_search_by_key(&id, |b| b.id) {
            self.bounds.remove(i);
        }
        for src in gone.windows.keys() {
            if let Some(set) = self.by_source.get_mut(src) {
                set.remove(&id);
                set.insert(into);
            }
        }
        self.rivals.retain(|k, _| k.0 != id && k.1 != id);
        let Some(s) = self.tracks.get_mut(&into) else {
            return;
        };
        for (src, w) in gone.windows {
            let mine = s.windows.entry(src).or_default();
            mine.bits |= w.bits;
            mine.len = mine.len.max(w.len);
        }
        for (src, n) in gone.snap.sources {
            *s.snap.sources.entry(src).or_default() += n;
        }
        for (c, n) in gone.class_votes {
            *s.class_votes.entry(c).or_default() += n;
        }
        s.snap.hits += gone.snap.hits;
        s.score_sum += gone.score_sum;
        s.snap.max_score = s.snap.max_score.max(gone.snap.max_score);
        s.snap.mean_score = (s.score_sum / s.snap.hits.max(1) as f64) as f32;
        s.snap.first_seen = s.snap.first_seen.min(gone.snap.first_seen);
        s.snap.last_seen = s.snap.last_seen.max(gone.snap.last_seen);
        self.counters.merges += 1;
        events.push(TrackEvent::Merged { id, into, t });
    }

    fn birth(&mut self, m: &Measurement, events: &mut Vec<TrackEvent>) {
        let kf = match CvKalman::new(
            m.t,
            m.position,
            &m.covariance,
            self.cfg.initial_velocity_std,
        ) {
            Ok(kf) => kf,
            Err(_) => {
                self.counters.numerical_failures += 1;
                return;
            }
        };
        let Ok(ema) = Ema::new(self.cfg.ema_alpha) else {
            return;
        };
        let id = TrackId(self.next_id);
        self.next_id += 1;
        let snap = Track {
            id,
            status: TrackStatus::Tentative,
            t: m.t,
            position: m.position,
            velocity: Vector2::zeros(),
            covariance: *kf.covariance(),
            smoothed_position: m.position,
            first_seen: m.t,
            last_seen: m.t,
            hits: 0,
            sources: BTreeMap::new(),
            class: m.class.clone(),
            max_score: f32::NEG_INFINITY,
            mean_score: 0.0,
            last_meta: None,
            history: imbl::Vector::new(),
        };
        let mut s = TrackState {
            kf,
            ema,
            windows: BTreeMap::new(),
            class_votes: BTreeMap::new(),
            score_sum: 0.0,
            snap,
        };
        s.record(m, self.cfg.history_len);
        s.windows.entry(m.source.clone()).or_default().push(true);
        self.by_source
            .entry(m.source.clone())
            .or_default()
            .insert(id);
        self.counters.births += 1;
        events.push(TrackEvent::Born {
            id,
            t: m.t,
            position: m.position,
        });
        if self.cfg.confirm_hits == 1 {
            s.snap.status = TrackStatus::Confirmed;
            self.counters.confirmations += 1;
            events.push(TrackEvent::Confirmed { id, t: m.t });
        }
        self.bounds.push(Bound::of(id, &s));
        self.tracks.insert(id, s);
    }
}

/// The index of the first element of `v` for which `pred` is false (`pred` true on a prefix):
/// [`slice::partition_point`] for a persistent vector.
pub fn partition_point<T: Clone>(v: &imbl::Vector<T>, pred: impl Fn(&T) -> bool) -> usize {
    match v.binary_search_by(|x| {
        if pred(x) {
            std::cmp::Ordering::Less
        } else {
            std::cmp::Ordering::Greater
        }
    }) {
        Ok(i) | Err(i) => i,
    }
}

fn sync_bound(bounds: &mut [Bound], id: TrackId, s: &TrackState) {
    if let Ok(i) = bounds.binary_search_by_key(&id, |b| b.id) {
        bounds[i] = Bound::of(id, s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn m(t: f64, x: f64, y: f64, var: f64, rho: f64) -> Measurement {
        let c = rho * var;
        Measurement {
            t,
            source: SourceId::from("s"),
            position: Vector2::new(x, y),
            covariance: Matrix2::new(var, c, c, var * 2.0),
            class: "person".into(),
            score: 0.5,
            meta: None,
        }
    }

    /// The x-sweep must find exactly the pairs the all-pairs chi-square test finds.
    #[test]
    fn near_keeps_every_track_that_gates_a_measurement() {
        let mut tr = Tracker::new(TrackerConfig {
            reorder_window_s: 0.0,
            ..TrackerConfig::default()
        })
        .unwrap();
        let mut seed = 777u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        // Moving targets, each last seen at a different time, so the tracks' covariances,
        // velocities and prediction intervals differ when probed.
        let targets: Vec<(f64, f64, f64, f64, u32, f64)> = (0..40)
            .map(|_| {
                let stop = 8 + (next() * 50.0) as u32;
                (
                    next() * 30.0,
                    next() * 30.0,
                    next() - 0.5,
                    next() - 0.5,
                    stop,
                    0.01 + next() * 0.2,
                )
            })
            .collect();
        for k in 0..60u32 {
            let t = f64::from(k) / 30.0;
            for &(x, y, vx, vy, stop, var) in &targets {
                if k < stop {
                    tr.push(m(t, x + vx * t, y + vy * t, var, 0.3)).unwrap();
                }
            }
            tr.advance_to(t).unwrap();
        }
        let mut kept_by_gate = 0;
        for probe in 0..40 {
            let t = 2.0 + f64::from(probe) * 0.05;
            // A scan sees one part of the site: five measurements within a few metres.
            let (cx, cy) = (next() * 30.0, next() * 30.0);
            let ms: Vec<Measurement> = (0..5)
                .map(|_| {
                    let (x, y) = (cx + next() * 4.0 - 2.0, cy + next() * 4.0 - 2.0);
                    m(t, x, y, 0.005 + next() * 0.4, 0.2)
                })
                .collect();
            let scan = Scan {
                t,
                source: SourceId("probe".into()),
                measurements: ms.clone(),
            };
            let near = tr.near(&scan);
            for (id, s) in &tr.tracks {
                let mut kf = s.kf.clone();
                kf.predict_to(t, tr.cfg.process_noise_psd).unwrap();
                let gates = ms
                    .iter()
                    .any(|mm| kf.innovation(&mm.position, &mm.covariance).mahalanobis2 <= tr.gate);
                if gates {
                    kept_by_gate += 1;
                    assert!(
                        near.contains(id),
                        "track {id:?} gates at t={t} but is not near"
                    );
                }
            }
            assert!(
                near.len() < tr.tracks.len(),
                "the shortcut rules some tracks out ({} of {})",
                near.len(),
                tr.tracks.len()
            );
        }
        assert!(
            kept_by_gate > 10,
            "the case exercises gating: {kept_by_gate}"
        );
    }

    #[test]
    fn sweep_gating_equals_all_pairs() {
        let cfg = TrackerConfig {
            reorder_window_s: 0.0,
            ..TrackerConfig::default()
        };
        let mut tr = Tracker::new(cfg).unwrap();
        // A deterministic scatter of tracks with different covariances (born at different times).
        let mut rng = ChaCha8Rng::seed_from_u64(12345);
        let mut next = || rng.random::<f64>();
        for k in 0..60 {
            let t = f64::from(k) * 0.01;
            tr.push(m(t, next() * 20.0, next() * 20.0, 0.01 + next() * 0.2, 0.5))
                .unwrap();
            tr.advance_to(t).unwrap();
        }
        tr.advance_to(1.0).unwrap();
        let ids: Vec<TrackId> = tr.tracks.keys().copied().collect();
        let ms: Vec<Measurement> = (0..200)
            .map(|_| {
                m(
                    1.0,
                    next() * 20.0,
                    next() * 20.0,
                    0.005 + next() * 0.5,
                    next() - 0.5,
                )
            })
            .collect();
        let all: Vec<usize> = (0..ms.len()).collect();
        // Without a distance bound, and with one tight enough to cut some gated pairs.
        let mut counts = Vec::new();
        for cap in [0.0, 1.0] {
            tr.cfg.max_gate_distance_m = cap;
            let mut fast = tr.gate_pairs(&ids, &ms, &all);
            let mut brute = Vec::new();
            for (ti, id) in ids.iter().enumerate() {
                for (mj, mm) in ms.iter().enumerate() {
                    let inn = tr.tracks[id].kf.innovation(&mm.position, &mm.covariance);
                    let far = (mm.position - tr.tracks[id].kf.position()).norm() > cap;
                    if inn.mahalanobis2 <= tr.gate && !(cap > 0.0 && far) {
                        brute.push((ti, mj, inn.mahalanobis2));
                    }
                }
            }
            fast.sort_by_key(|a| (a.0, a.1));
            assert!(
                brute.len() > if cap > 0.0 { 3 } else { 20 },
                "the case exercises gating: {}",
                brute.len()
            );
            assert_eq!(fast.len(), brute.len());
            for (f, b) in fast.iter().zip(&brute) {
                assert_eq!((f.0, f.1), (b.0, b.1));
                assert!((f.2 - b.2).abs() < 1e-9 * b.2.max(1.0));
            }
            counts.push(brute.len());
        }
        assert!(
            counts[1] < counts[0],
            "the 1 m bound cuts pairs: {counts:?}"
        );
    }

    #[test]
    fn a_coasting_track_does_not_take_a_measurement_beyond_the_distance_bound() {
        // A still target seen for 1 s, then unseen for 4 s: its gate has grown to metres. A
        // clutter point 2.5 m away is inside the chi-square gate; with the 2 m bound it must
        // give birth to a new track instead of pulling the old one.
        let run = |cap: f64| {
            let cfg = TrackerConfig {
                max_gate_distance_m: cap,
                ..TrackerConfig::default()
            };
            let mut tr = Tracker::new(cfg).unwrap();
            for k in 0..10 {
                let t = f64::from(k) * 0.1;
                tr.push(m(t, 5.0, 5.0, 0.1, 0.0)).unwrap();
                tr.advance_to(t).unwrap();
            }
            let id = *tr.tracks.keys().next().unwrap();
            let before = tr.tracks[&id].kf.position();
            tr.push(m(4.9, 7.5, 5.0, 0.1, 0.0)).unwrap();
            tr.advance_to(5.5).unwrap();
            (
                (tr.tracks[&id].kf.position() - before).norm(),
                tr.tracks.len(),
            )
        };
        let (moved_free, n_free) = run(0.0);
        let (moved_capped, n_capped) = run(2.0);
        assert!(
            moved_free > 1.0,
            "unbounded: the clutter pulled the track {moved_free} m"
        );
        assert_eq!(n_free, 1);
        assert!(moved_capped < 0.05, "bounded: moved {moved_capped} m");
        assert_eq!(n_capped, 2, "the far point starts its own track");
    }
}

//! The victim stage: the trackers' events turned into victims (born, updated, lost,
//! re-identified), their snapshots and history, crew actions, and the map's read API.

use super::*;
use sarmap_tracking::partition_point;

impl Fusion {
    /// Releases every measurement older than the reordering window before `now_ns` (capture-time
    /// clock: the newest stamp ingested, or the base-station clock in live use) to the trackers,
    /// and reports what happened to victims.
    pub fn advance(&mut self, now_ns: i64) -> Vec<FusionEvent> {
        let due = self.terrain_refreshed_ns.is_none_or(|last| {
            (now_ns.saturating_sub(last)) as f64 >= self.cfg.terrain_refresh_s * 1e9
        });
        if due && self.terrain_dirty {
            self.refresh_terrain();
            self.terrain_refreshed_ns = Some(now_ns);
        }
        let t = to_s(now_ns);
        let mut all = Vec::new();
        self.fold_departed(t, &mut all);
        let keys: Vec<String> = self.trackers.keys().cloned().collect();
        for k in keys {
            let events = match self.trackers.get_mut(&k).map(|tr| tr.advance_to(t)) {
                Some(Ok(ev)) => ev,
                _ => continue,
            };
            self.apply_events(&k, events, &mut all);
        }
        all
    }

    /// Capture stamps of the scans (one robot, one class, one capture time) that the last
    /// [`Fusion::advance`] or [`Fusion::flush`] applied to the tracks: from then on they show
    /// in the map.
    pub fn last_applied_stamps(&self) -> impl Iterator<Item = i64> + '_ {
        self.trackers
            .values()
            .flat_map(|tr| tr.last_released().iter().map(|&t| to_ns(t)))
    }

    /// Processes everything still buffered (end of a recording).
    pub fn flush(&mut self) -> Vec<FusionEvent> {
        self.refresh_terrain();
        let mut all = Vec::new();
        let keys: Vec<String> = self.trackers.keys().cloned().collect();
        for k in keys {
            let events = match self.trackers.get_mut(&k) {
                Some(tr) => tr.flush(),
                None => continue,
            };
            self.apply_events(&k, events, &mut all);
        }
        all
    }

    pub(crate) fn apply_events(
        &mut self,
        key: &str,
        events: Vec<TrackEvent>,
        out: &mut Vec<FusionEvent>,
    ) {
        let mut touched = BTreeSet::new();
        // One owned lookup key for the whole batch of events (was one String per event).
        let mut lookup = (key.to_owned(), TrackId(0));
        for ev in events {
            match ev {
                TrackEvent::Born { .. } => {}
                TrackEvent::Confirmed { id, t } => {
                    if let Some((vid, unseen_s)) = self.reacquire(key, id, t) {
                        touched.insert(vid);
                        out.push(FusionEvent::VictimReacquired {
                            id: vid,
                            stamp_ns: to_ns(t),
                            unseen_s,
                        });
                        continue;
                    }
                    let vid = self.next_id;
                    self.next_id += 1;
                    self.ids.insert((key.to_owned(), id), vid);
                    let history_len = self.cfg.tracker.history_len;
                    let mut history = imbl::Vector::new();
                    if let Some(tr) = self.trackers.get(key).and_then(|tr| tr.track(id)) {
                        for (ht, x, y) in tr.history.iter().rev().take(history_len).rev() {
                            history.push_back((to_ns(*ht), [*x, *y, self.height(*x, *y)]));
                        }
                    }
                    self.victims.insert(
                        vid,
                        VictimEntry {
                            class_key: key.to_owned(),
                            track: id,
                            live: true,
                            crew: Crew::default(),
                            snapshot: None,
                            earlier: None,
                            history,
                            last_meta: None,
                            posture: None,
                            skeleton: None,
                            absent: Default::default(),
                        },
                    );
                    touched.insert(vid);
                    out.push(FusionEvent::VictimBorn {
                        id: vid,
                        stamp_ns: to_ns(t),
                    });
                }
                TrackEvent::Updated {
                    id,
                    t,
                    source,
                    position,
                    ..
                } => {
                    lookup.1 = id;
                    if let Some(&vid) = self.ids.get(&lookup) {
                        let z = self.height(position.x, position.y);
                        let cap = self.cfg.tracker.history_len;
                        if let Some(v) = self.victims.get_mut(&vid) {
                            // In time order even for an out-of-sequence update.
                            let ns = to_ns(t);
                            let point = (ns, [position.x, position.y, z]);
                            if v.history.back().is_none_or(|h| h.0 <= ns) {
                                v.history.push_back(point);
                            } else {
                                let at = partition_point(&v.history, |h| h.0 <= ns);
                                v.history.insert(at, point);
                            }
                            while v.history.len() > cap {
                                v.history.pop_front();
                            }
                        }
                        touched.insert(vid);
                        out.push(FusionEvent::VictimUpdated {
                            id: vid,
                            stamp_ns: to_ns(t),
                            robot: source.0,
                        });
                    }
                }
                TrackEvent::Merged { id, into, t } => {
                    let folded = self.merge_victims(key, id, into);
                    note_fold(folded, t, &mut touched, out);
                }
                TrackEvent::Deleted { id, t, reason, .. } => {
                    lookup.1 = id;
                    if let Some(vid) = self.ids.remove(&lookup) {
                        if let Some(v) = self.victims.get_mut(&vid) {
                            v.live = false;
                            self.recently_lost.insert(vid);
                        }
                        touched.remove(&vid);
                        let reason = match reason {
                            sarmap_tracking::DeleteReason::Misses => "misses",
                            sarmap_tracking::DeleteReason::Coasted => "coasted",
                            sarmap_tracking::DeleteReason::Numerical => "numerical",
                        };
                        out.push(FusionEvent::VictimLost {
                            id: vid,
                            stamp_ns: to_ns(t),
                            reason: reason.to_owned(),
                        });
                        let folded = self.take_over(key, vid);
                        note_fold(folded, t, &mut touched, out);
                    }
                }
            }
        }
        for vid in touched {
            self.refresh_snapshot(vid);
        }
    }

    pub(crate) fn height(&self, x: f64, y: f64) -> f64 {
        self.grid
            .height_at(x, y)
            .map_or(self.grid.config().prior_z, |(z, _)| z)
    }

    pub(crate) fn find_log(&self, seq: u64) -> Option<&Localized> {
        let i = self.log.partition_point(|l| l.seq < seq);
        self.log.get(i).filter(|l| l.seq == seq)
    }

    /// Re-attaches a just-confirmed track to the nearest lost victim of its class within the
    /// re-identification radius; returns the victim's id and how long it was unseen (s).
    pub(crate) fn reacquire(&mut self, key: &str, id: TrackId, t: f64) -> Option<(u64, f64)> {
        if self.cfg.reacquire_radius_m <= 0.0 {
            return None;
        }
        let track = self.trackers.get(key)?.track(id)?;
        let (px, py) = (track.smoothed_position.x, track.smoothed_position.y);
        let now = to_ns(t);
        let (vid, _, unseen_s) = self
            .victims
            .iter()
            .filter(|(_, e)| !e.live && e.class_key == key)
            .filter_map(|(vid, e)| {
                let s = e.snapshot.as_ref()?;
                let unseen_s = (now - s.last_seen_ns).max(0) as f64 * 1e-9;
                self.reid_score(e, unseen_s, [px, py])
                    .map(|score| (*vid, score, unseen_s))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        let history: Vec<(i64, [f64; 3])> = track
            .history
            .iter()
            .map(|(ht, x, y)| (to_ns(*ht), [*x, *y, self.height(*x, *y)]))
            .collect();
        let cap = self.cfg.tracker.history_len;
        let e = self.victims.get_mut(&vid)?;
        e.earlier = e.snapshot.clone();
        e.track = id;
        e.live = true;
        let after = e.history.back().map_or(i64::MIN, |h| h.0);
        e.history
            .extend(history.into_iter().filter(|h| h.0 > after));
        while e.history.len() > cap {
            e.history.pop_front();
        }
        self.ids.insert((key.to_owned(), id), vid);
        Some((vid, unseen_s))
    }

    /// How well a position `p` seen `unseen_s` after victim `e`'s last sighting fits it, as
    /// distance over the re-identification radius (≤ 1 fits; lower is better); None beyond it.
    pub(crate) fn reid_score(&self, e: &VictimEntry, unseen_s: f64, p: [f64; 2]) -> Option<f64> {
        let s = e.snapshot.as_ref()?;
        // A victim seen walking may walk on unseen: its own pace sets the growth (and a wider
        // bound); one that robots looked for at its place and did not find has left it, at a
        // walking pace within the still bound; a still one grows at the slow default.
        let walked = observed_speed(&e.history);
        let (speed, cap) = if walked > self.cfg.reacquire_speed_mps {
            (
                walked.min(MAX_WALKING_SPEED_MPS),
                self.cfg.reacquire_moving_max_m,
            )
        } else if e.absent.has_left(s.last_seen_ns) {
            (absence::LEFT_SPEED_MPS, self.cfg.reacquire_max_m)
        } else {
            (self.cfg.reacquire_speed_mps, self.cfg.reacquire_max_m)
        };
        let r = (self.cfg.reacquire_radius_m + speed * unseen_s)
            .min(cap.max(self.cfg.reacquire_radius_m));
        // Measured from its last position or, if nearer, from where its track mostly was:
        // clutter or a biased robot may have dragged the last few updates away.
        let c = history_centre(&e.history).unwrap_or([s.position_enu[0], s.position_enu[1]]);
        let d = (s.position_enu[0] - p[0])
            .hypot(s.position_enu[1] - p[1])
            .min((c[0] - p[0]).hypot(c[1] - p[1]));
        // Relative to its radius: a walker's wide circle must not win a new track that sits
        // right on a still victim.
        (r > 0.0 && d <= r).then_some(d / r)
    }

    /// Victim `vid` was just lost. If a victim of its class was born while it coasted (after
    /// its last sighting) where it would have been re-identified, that newer track took over
    /// its person (a detection off its dragged prediction started it): the lost one is folded
    /// into the live one, which the crew has been seeing since. Returns `(gone victim, kept
    /// victim)`.
    pub(crate) fn take_over(&mut self, key: &str, vid: u64) -> Option<(u64, u64)> {
        if self.cfg.reacquire_radius_m <= 0.0 {
            return None;
        }
        let lost = self.victims.get(&vid)?;
        let last_seen = lost.snapshot.as_ref()?.last_seen_ns;
        let (heir, _) = self
            .victims
            .iter()
            .filter(|(id, e)| **id != vid && e.live && e.class_key == key)
            .filter_map(|(id, e)| {
                let s = e.snapshot.as_ref()?;
                if s.first_seen_ns <= last_seen {
                    return None;
                }
                let unseen_s = (s.first_seen_ns - last_seen) as f64 * 1e-9;
                self.reid_score(lost, unseen_s, [s.position_enu[0], s.position_enu[1]])
                    .map(|score| (*id, score))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        let track = self.victims.get(&heir)?.track;
        self.fold_victims(key, heir, vid, track, false)
    }

    /// The tracker folded track `gone` into `into`: one of their victims carries on (the one
    /// first on the map, whose id the crew has most likely used) on the surviving track, with
    /// both histories and both crews' decisions; the other leaves the map and its id becomes an
    /// alias. Returns `(gone victim, kept victim)`.
    pub(crate) fn merge_victims(
        &mut self,
        key: &str,
        gone: TrackId,
        into: TrackId,
    ) -> Option<(u64, u64)> {
        let vg = self.ids.remove(&(key.to_owned(), gone));
        let vi = self.ids.get(&(key.to_owned(), into)).copied();
        let (vg, vi) = match (vg, vi) {
            (Some(a), Some(b)) => (a, b),
            // Only one was a victim (cannot happen with confirmed tracks, kept for safety).
            (Some(a), None) => {
                self.ids.insert((key.to_owned(), into), a);
                if let Some(e) = self.victims.get_mut(&a) {
                    e.track = into;
                }
                return None;
            }
            _ => return None,
        };
        self.fold_victims(key, vg.min(vi), vg.max(vi), into, true)
    }

    /// Folds victim `lost` into `kept` (one person), on `track` (`tracks_merged`: the tracker
    /// already folded the other's track into it): `kept` carries on with both histories and
    /// both crews' decisions, `lost` leaves the map and its id becomes an alias. Returns
    /// `(gone, kept)`.
    pub(crate) fn fold_victims(
        &mut self,
        key: &str,
        kept: u64,
        lost: u64,
        track: TrackId,
        tracks_merged: bool,
    ) -> Option<(u64, u64)> {
        let other = self.victims.remove(&lost)?;
        let cap = self.cfg.tracker.history_len;
        let Some(e) = self.victims.get_mut(&kept) else {
            self.victims.insert(lost, other);
            return None;
        };
        e.live = true;
        e.crew = merge_crew(&e.crew, &other.crew, lost);
        // What each record adds beyond the surviving track's own counts: its earlier tracks'
        // (reacquisitions), and its own track's too where that track is gone without the
        // tracker having folded it into the survivor (a take-over).
        let contribution = |x: &VictimEntry| match (&x.earlier, &x.snapshot) {
            (earlier, Some(snap)) if !tracks_merged && x.track != track => {
                Some(snap.clone()).or_else(|| earlier.clone())
            }
            (earlier, _) => earlier.clone(),
        };
        e.earlier = match (contribution(e), contribution(&other)) {
            (Some(a), Some(b)) => Some(combine(&a, &b)),
            (a, b) => a.or(b),
        };
        e.track = track;
        let mut history: Vec<(i64, [f64; 3])> = std::mem::take(&mut e.history)
            .into_iter()
            .chain(other.history)
            .collect();
        history.sort_by_key(|h| h.0);
        let skip = history.len().saturating_sub(cap);
        e.history = history.into_iter().skip(skip).collect();
        if e.posture.is_none() {
            e.posture = other.posture;
            e.skeleton = other.skeleton;
        }
        self.ids.retain(|_, v| *v != lost && *v != kept);
        self.ids.insert((key.to_owned(), track), kept);
        self.merged_into.insert(lost, kept);
        for v in self.merged_into.values_mut() {
            if *v == lost {
                *v = kept;
            }
        }
        Some((lost, kept))
    }

    /// The id a victim id stands for now (itself, or the victim it was merged into).
    pub fn resolve_victim_id(&self, id: u64) -> u64 {
        self.merged_into.get(&id).copied().unwrap_or(id)
    }

    pub(crate) fn refresh_snapshot(&mut self, vid: u64) {
        let Some(entry) = self.victims.get(&vid) else {
            return;
        };
        let Some(track) = self
            .trackers
            .get(&entry.class_key)
            .and_then(|tr| tr.track(entry.track))
        else {
            return;
        };
        let (mut posture, mut skeleton) = (entry.posture.clone(), entry.skeleton.clone());
        let last_meta = track.last_meta;
        if last_meta != entry.last_meta
            && let Some(l) = last_meta.and_then(|s| self.find_log(s))
            && l.posture.is_some()
        {
            posture = l.posture.clone();
            skeleton = l.skeleton.clone();
        }
        let p = track.smoothed_position;
        let c = track.covariance;
        let geodetic = self.enu.as_ref().map(|e| {
            let g = e.to_geodetic(&nalgebra::Vector3::new(p.x, p.y, self.height(p.x, p.y)));
            GeoPoint {
                lat_deg: g.lat_deg,
                lon_deg: g.lon_deg,
                alt_m: g.alt_m,
            }
        });
        let v = Victim {
            id: vid,
            status: VictimStatus::Detected,
            priority: None,
            class: track.class.clone(),
            position_enu: [p.x, p.y, self.height(p.x, p.y)],
            velocity_enu: [track.velocity.x, track.velocity.y],
            covariance_xy: [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]],
            geodetic,
            first_seen_ns: to_ns(track.first_seen),
            last_seen_ns: to_ns(track.last_seen),
            seen_by: track.sources.keys().map(|s| s.0.clone()).collect(),
            observations: track.hits,
            score: f64::from(track.max_score),
            posture: None,
            skeleton: None,
            note: None,
            stations: Vec::new(),
        };
        let v = match &entry.earlier {
            // Reacquired or merged: the victim's record spans all its tracks.
            Some(old) => combine(&v, old),
            None => v,
        };
        if let Some(e) = self.victims.get_mut(&vid) {
            e.posture = posture;
            e.skeleton = skeleton;
            e.last_meta = last_meta;
            e.snapshot = Some(v);
        }
    }

    pub(crate) fn merged(&self, e: &VictimEntry) -> Option<Victim> {
        let mut v = e.snapshot.clone()?;
        v.status = e.crew.status;
        v.priority = e.crew.priority;
        v.note = e.crew.note.clone();
        v.posture = e.posture.clone();
        v.skeleton = e.skeleton.clone();
        Some(v)
    }

    /// Victims on the map, by id: confirmed live tracks, and (with `keep_lost_victims`) lost ones
    /// frozen at their last state unless marked false alarm. Crew status, priority and note merged.
    pub fn victims(&self) -> Vec<Victim> {
        self.victims
            .iter()
            .filter(|(_, e)| {
                e.live || (self.cfg.keep_lost_victims && e.crew.status != VictimStatus::FalseAlarm)
            })
            .filter_map(|(_, e)| self.merged(e))
            .collect()
    }

    /// One victim (live or lost) by id; an id merged into another gives that victim.
    pub fn victim(&self, id: u64) -> Option<Victim> {
        self.victims
            .get(&self.resolve_victim_id(id))
            .and_then(|e| self.merged(e))
    }

    /// Whether a victim's track is still live.
    pub fn is_live(&self, id: u64) -> Option<bool> {
        self.victims
            .get(&self.resolve_victim_id(id))
            .map(|e| e.live)
    }

    /// Filtered track positions `(stamp_ns, [x, y, z])`, oldest first (bounded by the tracker's
    /// `history_len`).
    pub fn victim_history(&self, id: u64) -> Option<Vec<(i64, [f64; 3])>> {
        self.victims
            .get(&self.resolve_victim_id(id))
            .map(|e| e.history.iter().copied().collect())
    }

    /// Applies a crew action. Status changes on any known victim (live or lost).
    pub fn apply_crew_action(&mut self, a: &CrewAction) -> Result<(), FusionError> {
        if a.author.trim().is_empty() {
            return Err(FusionError::BadAction {
                id: a.victim,
                reason: "empty author".into(),
            });
        }
        let e = self
            .victims
            .get_mut(&self.merged_into.get(&a.victim).copied().unwrap_or(a.victim))
            .ok_or(FusionError::UnknownVictim { id: a.victim })?;
        match &a.kind {
            CrewActionKind::Confirm => e.crew.status = VictimStatus::Confirmed,
            CrewActionKind::Rescued => e.crew.status = VictimStatus::Rescued,
            CrewActionKind::FalseAlarm => e.crew.status = VictimStatus::FalseAlarm,
            CrewActionKind::Reopen => e.crew.status = VictimStatus::Detected,
            CrewActionKind::SetPriority(p) => e.crew.priority = Some(*p),
            CrewActionKind::Note(n) => {
                if n.len() > MAX_NOTE_BYTES {
                    return Err(FusionError::BadAction {
                        id: a.victim,
                        reason: format!("note is {} bytes, limit {MAX_NOTE_BYTES}", n.len()),
                    });
                }
                e.crew.note = if n.is_empty() { None } else { Some(n.clone()) };
            }
        }
        Ok(())
    }
}

/// The crew's record of two victims found to be one person: a decision on either stands (the
/// kept victim's where both decided), the more urgent priority, both notes.
fn merge_crew(kept: &Crew, other: &Crew, other_id: u64) -> Crew {
    let status = if kept.status == VictimStatus::Detected {
        other.status
    } else {
        kept.status
    };
    let priority = match (kept.priority, other.priority) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    };
    let note = match (&kept.note, &other.note) {
        (Some(a), Some(b)) if a != b => {
            let joined = format!("{a}\n[victim {other_id}] {b}");
            // Over the limit the kept note stays whole; the other is still in the record.
            Some(if joined.len() <= MAX_NOTE_BYTES {
                joined
            } else {
                a.clone()
            })
        }
        (a, b) => a.clone().or_else(|| b.clone()),
    };
    Crew {
        status,
        priority,
        note,
    }
}

/// Fastest pace re-identification assumes for a victim seen walking (m/s): a brisk walk.
const MAX_WALKING_SPEED_MPS: f64 = 1.5;

/// Oldest track history a victim's pace is measured over, s.
const PACE_WINDOW_S: f64 = 30.0;

/// Shortest time over which a pace is measured, s (filter jitter dominates below).
const PACE_MIN_SPAN_S: f64 = 2.0;

/// Displacement that says nothing about walking, m: two robots' biases and filter jitter move a
/// still person's track by up to about this much.
const PACE_NOISE_M: f64 = 1.0;

/// Pace of a victim (m/s): the fastest net displacement beyond [`PACE_NOISE_M`] from any
/// point of its filtered history between [`PACE_MIN_SPAN_S`] and [`PACE_WINDOW_S`] before its
/// newest one, so a walker seen in two short glimpses still counts as walking and a still
/// person's jitter does not.
fn observed_speed(history: &imbl::Vector<(i64, [f64; 3])>) -> f64 {
    let Some(&(t1, p1)) = history.back() else {
        return 0.0;
    };
    let from = t1 - (PACE_WINDOW_S * 1e9) as i64;
    let until = t1 - (PACE_MIN_SPAN_S * 1e9) as i64;
    let i = partition_point(history, |h| h.0 < from);
    history
        .skip(i)
        .iter()
        .take_while(|h| h.0 <= until)
        .map(|&(t0, p0)| {
            let d = (p1[0] - p0[0]).hypot(p1[1] - p0[1]);
            (d - PACE_NOISE_M).max(0.0) / ((t1 - t0) as f64 * 1e-9)
        })
        .fold(0.0, f64::max)
}

/// Coordinate-wise median of a victim's filtered positions over the newest
/// [`PACE_WINDOW_S`] of its history: where its track mostly was, whatever dragged its last
/// updates. None without history.
fn history_centre(history: &imbl::Vector<(i64, [f64; 3])>) -> Option<[f64; 2]> {
    let &(t1, _) = history.back()?;
    let from = t1 - (PACE_WINDOW_S * 1e9) as i64;
    let i = partition_point(history, |h| h.0 < from);
    let median = |k: usize| {
        let mut v: Vec<f64> = history.skip(i).iter().map(|h| h.1[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Some([median(0), median(1)])
}

/// Reports a fold of victim `gone` into `kept` (a tracker merge or a take-over): only the kept
/// one's snapshot is refreshed.
pub(crate) fn note_fold(
    folded: Option<(u64, u64)>,
    t: f64,
    touched: &mut BTreeSet<u64>,
    out: &mut Vec<FusionEvent>,
) {
    if let Some((gone, kept)) = folded {
        touched.remove(&gone);
        touched.insert(kept);
        out.push(FusionEvent::VictimMerged {
            id: gone,
            into: kept,
            stamp_ns: to_ns(t),
        });
    }
}

/// Two records of one person: earliest first sighting, observations summed, robots united,
/// best score; the rest from `a`.
fn combine(a: &Victim, b: &Victim) -> Victim {
    Victim {
        first_seen_ns: a.first_seen_ns.min(b.first_seen_ns),
        observations: a.observations + b.observations,
        seen_by: a
            .seen_by
            .iter()
            .chain(&b.seen_by)
            .cloned()
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect(),
        score: a.score.max(b.score),
        ..a.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crew(status: VictimStatus, priority: Option<Priority>, note: Option<&str>) -> Crew {
        Crew {
            status,
            priority,
            note: note.map(str::to_owned),
        }
    }

    #[test]
    fn merged_crew_records_keep_every_decision() {
        // A decision on either victim stands; the kept victim's wins where both decided.
        let m = merge_crew(
            &crew(VictimStatus::Detected, None, None),
            &crew(
                VictimStatus::Confirmed,
                Some(Priority::Routine),
                Some("legs trapped"),
            ),
            7,
        );
        assert_eq!(m.status, VictimStatus::Confirmed);
        assert_eq!(m.priority, Some(Priority::Routine));
        assert_eq!(m.note.as_deref(), Some("legs trapped"));
        let m = merge_crew(
            &crew(VictimStatus::Rescued, Some(Priority::Routine), Some("out")),
            &crew(
                VictimStatus::Confirmed,
                Some(Priority::Urgent),
                Some("bleeding"),
            ),
            7,
        );
        assert_eq!(m.status, VictimStatus::Rescued);
        assert_eq!(m.priority, Some(Priority::Urgent), "the more urgent");
        assert_eq!(m.note.as_deref(), Some("out\n[victim 7] bleeding"));
        // Over the note limit the kept note stays whole.
        let long = "x".repeat(MAX_NOTE_BYTES - 5);
        let m = merge_crew(
            &crew(VictimStatus::Detected, None, Some(&long)),
            &crew(VictimStatus::Detected, None, Some("more")),
            7,
        );
        assert_eq!(m.note.as_deref(), Some(long.as_str()));
    }

    #[test]
    fn pace_counts_walking_and_ignores_jitter() {
        let s = 1_000_000_000i64;
        // Still, jittering 0.6 m between robots: no pace.
        let still: imbl::Vector<_> = (0..100)
            .map(|k| (k * s / 10, [if k % 2 == 0 { 0.3 } else { -0.3 }, 0.0, 0.0]))
            .collect();
        assert_eq!(observed_speed(&still), 0.0);
        // Two glimpses 10 s apart, 5 m apart: walking, (5 - 1) m / 10 s.
        let glimpses: imbl::Vector<_> = [
            (0, [0.0, 0.0, 0.0]),
            (s, [0.0, 0.1, 0.0]),
            (11 * s, [0.0, 5.1, 0.0]),
        ]
        .into_iter()
        .collect();
        assert!((observed_speed(&glimpses) - 0.4).abs() < 1e-9);
        // The centre ignores a dragged tail.
        let mut dragged = still.clone();
        dragged.push_back((11 * s, [0.0, -1.6, 0.0]));
        let c = history_centre(&dragged).unwrap();
        assert!(c[0].abs() <= 0.3 && c[1].abs() < 1e-9, "{c:?}");
    }
}

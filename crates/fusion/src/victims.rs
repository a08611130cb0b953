//! The victim stage: the trackers' events turned into victims (born, updated, lost,
//! re-identified), their snapshots and history, crew actions, and the map's read API.

use super::*;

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
                    let mut history = VecDeque::new();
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
                                let at = v.history.partition_point(|h| h.0 <= ns);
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
                TrackEvent::Deleted { id, t, reason, .. } => {
                    lookup.1 = id;
                    if let Some(vid) = self.ids.remove(&lookup) {
                        if let Some(v) = self.victims.get_mut(&vid) {
                            v.live = false;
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
                let r = (self.cfg.reacquire_radius_m + self.cfg.reacquire_speed_mps * unseen_s)
                    .min(self.cfg.reacquire_max_m.max(self.cfg.reacquire_radius_m));
                let d = (s.position_enu[0] - px).hypot(s.position_enu[1] - py);
                (d <= r).then_some((*vid, d, unseen_s))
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
        };
        let v = match &entry.earlier {
            // Reacquired: the victim's record spans all its tracks.
            Some(old) => {
                let mut seen_by: BTreeSet<String> = old.seen_by.iter().cloned().collect();
                seen_by.extend(v.seen_by.iter().cloned());
                Victim {
                    first_seen_ns: old.first_seen_ns.min(v.first_seen_ns),
                    seen_by: seen_by.into_iter().collect(),
                    observations: old.observations + v.observations,
                    score: old.score.max(v.score),
                    ..v
                }
            }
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

    /// One victim (live or lost) by id.
    pub fn victim(&self, id: u64) -> Option<Victim> {
        self.victims.get(&id).and_then(|e| self.merged(e))
    }

    /// Whether a victim's track is still live.
    pub fn is_live(&self, id: u64) -> Option<bool> {
        self.victims.get(&id).map(|e| e.live)
    }

    /// Filtered track positions `(stamp_ns, [x, y, z])`, oldest first (bounded by the tracker's
    /// `history_len`).
    pub fn victim_history(&self, id: u64) -> Option<Vec<(i64, [f64; 3])>> {
        self.victims
            .get(&id)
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
            .get_mut(&a.victim)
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

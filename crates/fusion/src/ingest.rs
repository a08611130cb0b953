//! The ingest stage: one robot message in, re-validated and checked against the robot's
//! stream (unknown robots, stamps, duplicates), camera models and poses kept, detection frames
//! passed to localization and the trackers.

use super::*;

impl Fusion {
    /// Ingests one robot message received at `recv_ns` (base-station clock; recordings carry it).
    /// Accepted detections are localized and queued in the tracker; call [`Fusion::advance`] to
    /// release them.
    pub fn ingest(&mut self, msg: &Message, recv_ns: i64) -> Result<IngestOutcome, Rejection> {
        let robot = msg.robot().to_owned();
        if let Err(e) = msg.validate() {
            return Err(self.reject(&robot, e.reason_label(), e.to_string()));
        }
        if !self.robots.contains_key(&robot) {
            if !self.cfg.accept_unknown_robots {
                return Err(self.reject(
                    &robot,
                    "unknown_robot",
                    format!("robot {robot:?} is not in the configuration"),
                ));
            }
            let unconfigured = self.robots.len().saturating_sub(self.cfg.robots.len());
            if unconfigured >= MAX_UNKNOWN_ROBOTS {
                return Err(self.reject(
                    &robot,
                    "too_many_robots",
                    format!(
                        "robot {robot:?} would be unconfigured robot number {} (limit \
                         {MAX_UNKNOWN_ROBOTS}); list it in [[robots]]",
                        unconfigured + 1
                    ),
                ));
            }
            self.robots.insert(
                robot.clone(),
                RobotEntry::new(self.cfg.unknown_robot_kind, self.cfg.default_noise()),
            );
        }
        let stamp = msg.stamp_ns();
        let ahead_s = (stamp as f64 - recv_ns as f64) * 1e-9;
        if ahead_s > self.cfg.max_future_s {
            return Err(self.reject(
                &robot,
                "future_stamp",
                format!("stamp {stamp} ns is {ahead_s:.3} s after receive time {recv_ns} ns (limit {} s)", self.cfg.max_future_s),
            ));
        }
        let out = match msg {
            Message::Camera(c) => self.ingest_camera(c),
            Message::Pose(p) => self.ingest_pose(p),
            Message::Detections(f) => self.ingest_detections(f, recv_ns),
            Message::MarkerDrop(d) => {
                self.markers.insert(d.marker.clone(), d.diameter_m);
                Ok(IngestOutcome {
                    kind: "marker_drop",
                    ..Default::default()
                })
            }
            Message::MarkerRange(r) => {
                self.ranges.insert(
                    (r.marker.clone(), r.target_robot.clone()),
                    (r.range_m, r.sigma_m),
                );
                Ok(IngestOutcome {
                    kind: "marker_range",
                    ..Default::default()
                })
            }
            Message::MarkerSighting(s) => self.ingest_sighting(s, recv_ns),
        };
        match out {
            Ok(o) => {
                let rc = self.counters.robots.entry(robot.clone()).or_default();
                *rc.accepted.entry(o.kind.to_owned()).or_insert(0) += 1;
                if let Some(r) = self.robots.get_mut(&robot) {
                    r.last_seen_ns = Some(r.last_seen_ns.map_or(stamp, |l| l.max(stamp)));
                }
                self.newest_ns = self.newest_ns.max(stamp);
                Ok(o)
            }
            Err((reason, detail)) => Err(self.reject(&robot, reason, detail)),
        }
    }

    pub(crate) fn ingest_camera(
        &mut self,
        c: &CameraInfo,
    ) -> Result<IngestOutcome, (&'static str, String)> {
        let entry = camera_entry(c).map_err(|e| ("bad_camera_model", e))?;
        let robot = self
            .robots
            .get_mut(&c.robot)
            .ok_or(("unknown_robot", c.robot.clone()))?;
        if let Some(old) = robot.cameras.get(&c.camera)
            && old.stamp_ns > c.stamp_ns
        {
            return Err((
                "stale_camera_model",
                format!(
                    "model stamped {} is older than the current {}",
                    c.stamp_ns, old.stamp_ns
                ),
            ));
        }
        robot.cameras.insert(c.camera.clone(), entry);
        Ok(IngestOutcome {
            kind: "camera",
            ..Default::default()
        })
    }

    pub(crate) fn ingest_pose(
        &mut self,
        p: &RobotPose,
    ) -> Result<IngestOutcome, (&'static str, String)> {
        let pos = match (p.position_enu, p.geodetic, &self.enu) {
            (Some(e), _, _) => e,
            (None, Some(g), Some(frame)) => {
                let v = frame.to_enu(&Geodetic {
                    lat_deg: g.lat_deg,
                    lon_deg: g.lon_deg,
                    alt_m: g.alt_m,
                });
                [v.x, v.y, v.z]
            }
            (None, Some(_), None) => {
                return Err((
                    "no_origin",
                    "geodetic-only pose but the mission has no WGS84 origin".into(),
                ));
            }
            (None, None, _) => {
                return Err((
                    "no_position",
                    "pose carries neither position_enu nor geodetic".into(),
                ));
            }
        };
        let iso = localize::isometry(pos, p.orientation)
            .ok_or(("bad_orientation", format!("{:?}", p.orientation)))?;
        let cov = match &p.covariance {
            Some(c) if c.len() == 36 => {
                let mut a = [0.0; 36];
                a.copy_from_slice(c);
                Some(a)
            }
            Some(c) => {
                return Err((
                    "bad_covariance",
                    format!("covariance has {} entries, expected 36", c.len()),
                ));
            }
            None => None,
        };
        let keep_ns = (self.cfg.pose_history_s * 1e9) as i64;
        let robot = self
            .robots
            .get_mut(&p.robot)
            .ok_or(("unknown_robot", p.robot.clone()))?;
        if let Some(last) = robot.poses.back()
            && p.stamp_ns < last.stamp_ns - keep_ns
        {
            return Err((
                "late_pose",
                format!(
                    "pose at {} older than the history window ending {}",
                    p.stamp_ns, last.stamp_ns
                ),
            ));
        }
        let idx = robot.poses.partition_point(|s| s.stamp_ns < p.stamp_ns);
        if robot
            .poses
            .get(idx)
            .is_some_and(|s| s.stamp_ns == p.stamp_ns)
        {
            return Err((
                "duplicate_pose",
                format!("a pose at {} was already received", p.stamp_ns),
            ));
        }
        robot.poses.insert(
            idx,
            PoseSample {
                stamp_ns: p.stamp_ns,
                pose: iso,
                cov,
                ground_below: p.height_agl_m.map(|h| iso.translation.z - h),
            },
        );
        let newest = robot.poses.back().map_or(p.stamp_ns, |s| s.stamp_ns);
        while robot
            .poses
            .front()
            .is_some_and(|s| s.stamp_ns < newest - keep_ns)
            && robot.poses.len() > 2
        {
            robot.poses.pop_front();
        }
        if robot
            .last_pose
            .as_ref()
            .is_none_or(|l| l.stamp_ns <= p.stamp_ns)
        {
            let mut lp = p.clone();
            lp.position_enu = Some(pos);
            robot.last_pose = Some(lp);
        }
        Ok(IngestOutcome {
            kind: "pose",
            ..Default::default()
        })
    }

    /// Duplicate, late and restart rules for one frame of `stream` (a message kind, or one
    /// marker's sightings) of a camera, received at `recv_ns`.
    pub(crate) fn check_frame(
        &mut self,
        robot: &str,
        camera: &str,
        stream: &str,
        frame: u64,
        stamp: i64,
        recv_ns: i64,
    ) -> Result<(), (&'static str, String)> {
        // The newest stamp that later frames are judged late against never runs ahead of the
        // receive time: one frame from a clock a few seconds fast (inside `max_future_s`) must
        // not make the camera's correct frames that follow look late.
        let reference = stamp.min(recv_ns);
        let late_ns = (self.cfg.late_horizon_s * 1e9) as i64;
        let Some(r) = self.robots.get_mut(robot) else {
            return Err(("unknown_robot", robot.to_owned()));
        };
        let w = r
            .frames
            .entry((camera.to_owned(), stream.to_owned()))
            .or_default();
        if w.seen.is_empty() {
            w.newest_stamp = reference;
            w.max_frame = frame;
            w.seen.insert(frame);
            return Ok(());
        }
        if frame <= w.max_frame && stamp > w.newest_stamp {
            // Frame numbers went back (or repeated) while time went forward: the camera or its
            // agent restarted and counts from 0 again. This must come before the duplicate
            // check, or every frame of a restarted agent (or of the built-in demo after a server
            // restart on the same record) is refused until its count passes the old one.
            w.seen.clear();
            w.max_frame = frame;
        }
        if w.seen.contains(&frame) {
            return Err((
                "duplicate_frame",
                format!("{stream} of frame {frame} of camera {camera} already received"),
            ));
        }
        if stamp < w.newest_stamp - late_ns {
            return Err((
                "late_frame",
                format!(
                    "frame {frame} stamped {stamp} is {:.3} s older than the newest",
                    (w.newest_stamp - stamp) as f64 * 1e-9
                ),
            ));
        }
        if frame > w.max_frame && stamp < w.newest_stamp - late_ns {
            return Err((
                "frame_out_of_order",
                format!(
                    "frame {frame} newer than {} but stamped earlier",
                    w.max_frame
                ),
            ));
        }
        w.seen.insert(frame);
        w.max_frame = w.max_frame.max(frame);
        w.newest_stamp = w.newest_stamp.max(reference);
        while w.seen.len() > 512 {
            w.seen.pop_first();
        }
        Ok(())
    }

    pub(crate) fn ingest_detections(
        &mut self,
        f: &DetectionFrame,
        recv_ns: i64,
    ) -> Result<IngestOutcome, (&'static str, String)> {
        let robot = self
            .robots
            .get(&f.robot)
            .ok_or(("unknown_robot", f.robot.clone()))?;
        let Some(cam) = robot.cameras.get(&f.camera).cloned() else {
            return Err((
                "no_camera_model",
                format!("no camera model yet for {}/{}", f.robot, f.camera),
            ));
        };
        if cam.width != f.image_width || cam.height != f.image_height {
            return Err((
                "image_size_mismatch",
                format!(
                    "frame is {}x{}, camera model {}x{}",
                    f.image_width, f.image_height, cam.width, cam.height
                ),
            ));
        }
        let kind = robot.kind;
        self.check_frame(
            &f.robot,
            &f.camera,
            "detections",
            f.frame,
            f.stamp_ns,
            recv_ns,
        )?;
        let body = self.pose_at(&f.robot, f.stamp_ns);
        // A camera placed by the robot's pose: its attitude between two samples is only known
        // if the robot turned little between them.
        let turn_deg = if cam.homography.is_none() {
            self.pose_turn_deg(&f.robot, f.stamp_ns)
        } else {
            0.0
        };
        let mut out = IngestOutcome {
            kind: "detections",
            ..Default::default()
        };
        // Where this frame placed each class, for the lost victims' places it looked at.
        let watching = !self.recently_lost.is_empty();
        let mut present: Vec<(String, [f64; 2])> = Vec::new();
        let mut unplaced = false;
        for d in &f.detections {
            let Some(class) = self.classes.get(&d.class).cloned() else {
                self.skip(&f.robot, "unknown_class", || {
                    format!("class {:?} is not in [[fusion.classes]]", d.class)
                });
                out.skipped += 1;
                continue;
            };
            if d.score < self.cfg.min_score {
                let min = self.cfg.min_score;
                self.skip(&f.robot, "low_score", || {
                    format!(
                        "score {} of {:?} is below min_score {min}",
                        d.score, d.class
                    )
                });
                out.skipped += 1;
                continue;
            }
            if turn_deg > MAX_POSE_TURN_DEG {
                unplaced = true;
                self.skip(&f.robot, "pose_turning", || {
                    format!(
                        "{} in frame {} of {}: the robot turned {turn_deg:.1}° between the pose \
                         samples around the frame (limit {MAX_POSE_TURN_DEG}°), so the camera's \
                         attitude then is unknown; publish poses faster than it turns",
                        d.class, f.frame, f.camera
                    )
                });
                out.skipped += 1;
                continue;
            }
            match self.localize(f, d, &class, &cam, kind, body.as_ref()) {
                Ok(loc) => {
                    if watching {
                        present.push((class.name.clone(), [loc.position[0], loc.position[1]]));
                    }
                    let m = sarmap_tracking::Measurement {
                        t: to_s(loc.stamp_ns),
                        source: f.robot.as_str().into(),
                        position: Vector2::new(loc.position[0], loc.position[1]),
                        covariance: Matrix2::from_row_slice(&loc.covariance_xy),
                        class: loc.class.clone(),
                        score: loc.score as f32,
                        meta: Some(loc.seq),
                    };
                    let tracker = match self.trackers.get_mut(&class.name) {
                        Some(t) => t,
                        None => {
                            let t = Tracker::new(self.cfg.tracker.clone())
                                .map_err(|e| ("tracker", e.to_string()))?;
                            self.trackers.entry(class.name.clone()).or_insert(t)
                        }
                    };
                    match tracker.push(m) {
                        Ok(()) => {
                            *self
                                .counters
                                .localized
                                .entry(loc.method.as_str().to_owned())
                                .or_insert(0) += 1;
                            self.log.push_back(loc);
                            while self.log.len() > self.cfg.localization_log.max(1) {
                                self.log.pop_front();
                            }
                            out.localized += 1;
                        }
                        Err(e) => {
                            let reason = match e {
                                TrackingError::Late { .. } => "tracker_late",
                                TrackingError::Duplicate { .. } => "tracker_duplicate",
                                TrackingError::BufferFull { .. } => "tracker_buffer_full",
                                _ => "tracker_invalid",
                            };
                            self.skip(&f.robot, reason, || e.to_string());
                            out.skipped += 1;
                        }
                    }
                }
                Err((reason, detail)) => {
                    unplaced = true;
                    self.skip(&f.robot, reason, || {
                        format!("{} in frame {} of {}: {detail}", d.class, f.frame, f.camera)
                    });
                    out.skipped += 1;
                }
            }
        }
        if watching {
            self.note_absences(f, &cam, body.as_ref(), &present, unplaced);
        }
        // The frame is complete, whatever it held: no tracker needs to wait for this robot
        // before its stamp any more (this is what lets the reordering release early).
        let source = sarmap_tracking::SourceId::from(f.robot.as_str());
        let t = to_s(f.stamp_ns);
        for tr in self.trackers.values_mut() {
            tr.note_source(&source, t);
        }
        Ok(out)
    }

    /// Robot body pose at `stamp_ns`: interpolated between samples (linear position, slerp
    /// rotation, nearest covariance), held up to `max_pose_extrapolation_s` beyond the ends.
    /// Ground height below the robot from its pose sample nearest to `stamp_ns` (within the
    /// extrapolation limit) that measured its height above ground (rangefinder, known-size
    /// altitude): a drone without a terrain map knows the ground under it better than the
    /// configured flat `ground_z` does.
    pub(crate) fn ground_below(&self, robot: &str, stamp_ns: i64) -> Option<f64> {
        let poses = &self.robots.get(robot)?.poses;
        let max_ns = (self.cfg.max_pose_extrapolation_s * 1e9) as i64;
        let i = poses.partition_point(|s| s.stamp_ns <= stamp_ns);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| poses.get(j))
            .filter(|s| (s.stamp_ns - stamp_ns).abs() <= max_ns)
            .min_by_key(|s| (s.stamp_ns - stamp_ns).abs())
            .and_then(|s| s.ground_below)
    }

    /// Rotation (degrees) of `robot` between its two pose samples around `stamp_ns`; 0 at or
    /// beyond the ends of its pose history (held poses are bounded by the extrapolation limit).
    pub(crate) fn pose_turn_deg(&self, robot: &str, stamp_ns: i64) -> f64 {
        let Some(poses) = self.robots.get(robot).map(|r| &r.poses) else {
            return 0.0;
        };
        let i = poses.partition_point(|s| s.stamp_ns <= stamp_ns);
        match (i.checked_sub(1).and_then(|j| poses.get(j)), poses.get(i)) {
            (Some(a), Some(b)) if a.stamp_ns < stamp_ns => {
                a.pose.rotation.angle_to(&b.pose.rotation).to_degrees()
            }
            _ => 0.0,
        }
    }

    pub(crate) fn pose_at(
        &self,
        robot: &str,
        stamp_ns: i64,
    ) -> Option<(Isometry3<f64>, Option<[f64; 36]>)> {
        let poses = &self.robots.get(robot)?.poses;
        let max_ns = (self.cfg.max_pose_extrapolation_s * 1e9) as i64;
        let first = poses.front()?;
        let last = poses.back()?;
        if stamp_ns <= first.stamp_ns {
            return (first.stamp_ns - stamp_ns <= max_ns).then_some((first.pose, first.cov));
        }
        if stamp_ns >= last.stamp_ns {
            return (stamp_ns - last.stamp_ns <= max_ns).then_some((last.pose, last.cov));
        }
        let i = poses.partition_point(|s| s.stamp_ns <= stamp_ns);
        let (a, b) = (&poses[i - 1], &poses[i]);
        let span = (b.stamp_ns - a.stamp_ns) as f64;
        let u = (stamp_ns - a.stamp_ns) as f64 / span;
        let t = a
            .pose
            .translation
            .vector
            .lerp(&b.pose.translation.vector, u);
        let r = a
            .pose
            .rotation
            .try_slerp(&b.pose.rotation, u, 1e-9)
            .unwrap_or(if u < 0.5 {
                a.pose.rotation
            } else {
                b.pose.rotation
            });
        let cov = if u < 0.5 { a.cov } else { b.cov };
        Some((Isometry3::from_parts(t.into(), r), cov))
    }
}

//! The odometry itself: tracking against the last frame (constant-velocity prediction,
//! windowed projection search), then against a small local map of recent keyframes, pose from
//! motion-only bundle adjustment, re-initialisation at the last good pose when tracking fails.
//!
//! No local bundle adjustment and no loop closing (ORB-SLAM2's mapping and loop threads): map
//! points keep the position they were created with, so drift grows with distance; the
//! reported covariance grows with it.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};

use nalgebra::{Isometry3, Matrix3, Matrix6, Point2, Point3, Vector3};

use crate::error::{VoError, positive};
use crate::image::GrayImage;
use crate::optim::{Obs, optimize_pose, renormalized};
use crate::orb::{Descriptor, KeyPoint, OrbConfig, extract, hamming};
use crate::stereo::{StereoConfig, StereoRig, match_stereo};

/// Settings of the odometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoConfig {
    /// ORB extractor.
    pub orb: OrbConfig,
    /// Stereo matcher.
    pub stereo: StereoConfig,
    /// Search radius around the predicted position, frame to frame (px at level 0; scaled by
    /// the level). ORB-SLAM2: 7 stereo, 15 monocular.
    pub search_radius_px: f64,
    /// Search radius against the local map, once the pose is known (px).
    pub local_search_radius_px: f64,
    /// Largest Hamming distance for a tracking match.
    pub max_hamming: u32,
    /// Fewer inliers than this and the frame counts as lost.
    pub min_inliers: usize,
    /// Keyframes in the local map.
    pub local_keyframes: usize,
    /// A keyframe at least every this many frames.
    pub keyframe_every: usize,
    /// A keyframe when fewer map points than this fraction of the last keyframe's are tracked.
    pub keyframe_ratio: f64,
    /// Stereo points closer than this many baselines are used with their right-image column
    /// (depth); farther ones only as bearings (ORB-SLAM2's ThDepth, 35–40).
    pub close_depth_baselines: f64,
    /// Stereo points beyond this many baselines make no map points (depth too uncertain).
    pub max_depth_baselines: f64,
    /// Position σ added per metre travelled (m/m): the drift the covariance admits.
    pub drift_per_metre: f64,
    /// Attitude σ added per metre travelled (rad/m).
    pub rot_drift_per_metre: f64,
    /// Position σ at the initial pose (m).
    pub initial_sigma_m: f64,
    /// Position σ added at each re-initialisation (m): the motion while lost is unknown.
    pub reinit_sigma_m: f64,
    /// σ of a height reading in the monocular mode (m).
    pub height_sigma_m: f64,
}

impl Default for VoConfig {
    fn default() -> Self {
        Self {
            orb: OrbConfig::default(),
            stereo: StereoConfig::default(),
            search_radius_px: 7.0,
            local_search_radius_px: 3.0,
            max_hamming: 100,
            min_inliers: 15,
            local_keyframes: 5,
            keyframe_every: 10,
            keyframe_ratio: 0.75,
            close_depth_baselines: 40.0,
            max_depth_baselines: 80.0,
            drift_per_metre: 0.02,
            rot_drift_per_metre: 0.005,
            initial_sigma_m: 0.01,
            reinit_sigma_m: 0.5,
            height_sigma_m: 0.05,
        }
    }
}

impl VoConfig {
    /// ORB-SLAM2's monocular search window (15 px): without stereo depth the prediction is
    /// looser, so the frame-to-frame search is wider. Everything else is kept.
    pub fn monocular(self) -> Self {
        Self {
            search_radius_px: 15.0,
            ..self
        }
    }
}

impl VoConfig {
    /// Refuses settings that cannot work.
    pub fn validate(&self) -> Result<(), VoError> {
        self.orb.validate()?;
        positive("search radius", self.search_radius_px)?;
        positive("local search radius", self.local_search_radius_px)?;
        positive("keyframe ratio", self.keyframe_ratio)?;
        positive("close depth (baselines)", self.close_depth_baselines)?;
        positive("max depth (baselines)", self.max_depth_baselines)?;
        positive("height reading sigma", self.height_sigma_m)?;
        for (what, v) in [
            ("drift per metre", self.drift_per_metre),
            ("attitude drift per metre", self.rot_drift_per_metre),
            ("initial sigma", self.initial_sigma_m),
            ("re-initialisation sigma", self.reinit_sigma_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(VoError::Param {
                    what,
                    value: v,
                    expected: "finite and ≥ 0",
                });
            }
        }
        if self.min_inliers < 6 || self.local_keyframes == 0 || self.keyframe_every == 0 {
            return Err(VoError::Param {
                what: "min inliers / local keyframes / keyframe interval",
                value: self.min_inliers as f64,
                expected: "min_inliers ≥ 6, local_keyframes ≥ 1, keyframe_every ≥ 1",
            });
        }
        Ok(())
    }
}

/// How far to trust a pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackingState {
    /// First frame after start or [`Vo::set_pose`]: the pose is the one given.
    Initialised,
    /// Tracked against the map.
    Tracking,
    /// Tracking failed on this frame: the pose is the last good one, and the map was rebuilt
    /// from this frame there (everything after inherits the unknown motion while lost).
    Lost,
}

/// One pose estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct VoEstimate {
    /// Frame time (s), as given.
    pub timestamp: f64,
    /// Camera → world (camera optical frame: x right, y down, z forward).
    pub pose: Isometry3<f64>,
    /// Tracking quality.
    pub state: TrackingState,
    /// Covariance of [x, y, z, roll, pitch, yaw]-like perturbations (world position m²,
    /// attitude rad²), growing with distance travelled and re-initialisations.
    pub covariance: Matrix6<f64>,
    /// Pose inliers of the final optimisation.
    pub inliers: usize,
    /// Whether this frame became a keyframe.
    pub keyframe: bool,
    /// Distance travelled while tracking (m).
    pub distance_m: f64,
}

/// The camera model the odometry runs with.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Rectified stereo: depth from disparity.
    Stereo,
    /// One camera over a plane z = `ground_z` (world): new points on the plane, metric scale
    /// from the plane and the height readings.
    MonoPlanar { ground_z: f64 },
}

#[derive(Debug, Clone)]
struct MapPoint {
    p: Vector3<f64>,
    desc: Descriptor,
    level: usize,
    /// Depth at creation: with `level`, predicts the level it is seen at from another depth.
    depth: f64,
    refs: usize,
}

#[derive(Debug, Clone)]
struct KeyFrame {
    points: Vec<u64>,
}

/// One processed image: keypoints with what is known about each.
#[derive(Debug, Clone)]
struct Frame {
    kps: Vec<KeyPoint>,
    desc: Vec<Descriptor>,
    ur: Vec<Option<f64>>,
    /// World point of each keypoint once known (map point or a tracked/new estimate).
    pts: Vec<Option<Vector3<f64>>>,
    map: Vec<Option<u64>>,
    scales: Vec<f64>,
    grid: Vec<Vec<usize>>,
    grid_cols: usize,
}

const GRID_PX: f64 = 24.0;

impl Frame {
    fn scale(&self, level: usize) -> f64 {
        self.scales[level.min(self.scales.len() - 1)]
    }

    /// Best unused keypoint near `p` at levels `lo..=hi` within `radius` and `max_h`.
    #[allow(clippy::too_many_arguments)]
    fn search(
        &self,
        p: Point2<f64>,
        radius: f64,
        lo: usize,
        hi: usize,
        d: &Descriptor,
        max_h: u32,
    ) -> Option<(usize, u32)> {
        let rows = self.grid.len() / self.grid_cols;
        let c0 = ((p.x - radius) / GRID_PX).floor().max(0.0) as usize;
        let c1 = (((p.x + radius) / GRID_PX).floor().max(0.0) as usize).min(self.grid_cols - 1);
        let r0 = ((p.y - radius) / GRID_PX).floor().max(0.0) as usize;
        let r1 = (((p.y + radius) / GRID_PX).floor().max(0.0) as usize).min(rows - 1);
        let mut best: Option<(usize, u32)> = None;
        for r in r0..=r1 {
            for c in c0..=c1 {
                for &i in &self.grid[r * self.grid_cols + c] {
                    let k = &self.kps[i];
                    if k.level < lo || k.level > hi {
                        continue;
                    }
                    if (k.x - p.x).abs() > radius || (k.y - p.y).abs() > radius {
                        continue;
                    }
                    let h = hamming(d, &self.desc[i]);
                    if h <= max_h && best.is_none_or(|b| h < b.1) {
                        best = Some((i, h));
                    }
                }
            }
        }
        best
    }
}

/// A candidate 3-D point to look for in the current frame.
struct Candidate {
    p: Vector3<f64>,
    desc: Descriptor,
    level: usize,
    depth: f64,
    map_id: Option<u64>,
}

/// Stereo (or planar monocular) visual odometry. Pure: frames in, poses out.
#[derive(Debug, Clone)]
pub struct Vo {
    rig: StereoRig,
    cfg: VoConfig,
    mode: Mode,
    /// Pose the next initialisation starts from (camera → world).
    start_pose: Isometry3<f64>,
    initialised: bool,
    last: Option<Frame>,
    /// World → camera of the last frame, and the frame-to-frame motion model.
    last_tcw: Isometry3<f64>,
    velocity: Option<Isometry3<f64>>,
    last_good_twc: Isometry3<f64>,
    /// Ordered so that runs are reproducible (ties in the search go to the older point).
    map: BTreeMap<u64, MapPoint>,
    keyframes: VecDeque<KeyFrame>,
    next_id: u64,
    frames_since_kf: usize,
    ref_kf_points: usize,
    distance_m: f64,
    reinits: usize,
}

impl Vo {
    /// Stereo odometry on a rectified rig, starting at `initial_pose` (left camera → world).
    pub fn stereo(
        rig: StereoRig,
        cfg: VoConfig,
        initial_pose: Isometry3<f64>,
    ) -> Result<Self, VoError> {
        if rig.baseline <= 0.0 {
            return Err(VoError::Param {
                what: "stereo baseline",
                value: rig.baseline,
                expected: "> 0 for stereo (use Vo::mono_planar for one camera)",
            });
        }
        Self::new(rig, cfg, Mode::Stereo, initial_pose)
    }

    /// Monocular odometry of a camera over the plane z = `ground_z` (world), e.g. a downward
    /// drone camera over flat ground. The initial pose fixes the metric scale; height readings
    /// (range finder, or the known-size altitude estimator) keep it.
    pub fn mono_planar(
        rig: StereoRig,
        cfg: VoConfig,
        initial_pose: Isometry3<f64>,
        ground_z: f64,
    ) -> Result<Self, VoError> {
        if !ground_z.is_finite() {
            return Err(VoError::Param {
                what: "ground height",
                value: ground_z,
                expected: "finite",
            });
        }
        let rig = StereoRig {
            baseline: 0.0,
            ..rig
        };
        Self::new(rig, cfg, Mode::MonoPlanar { ground_z }, initial_pose)
    }

    fn new(
        rig: StereoRig,
        cfg: VoConfig,
        mode: Mode,
        initial_pose: Isometry3<f64>,
    ) -> Result<Self, VoError> {
        rig.validate()?;
        cfg.validate()?;
        check_pose(&initial_pose)?;
        Ok(Self {
            rig,
            cfg,
            mode,
            start_pose: initial_pose,
            initialised: false,
            last: None,
            last_tcw: initial_pose.inverse(),
            velocity: None,
            last_good_twc: initial_pose,
            map: BTreeMap::new(),
            keyframes: VecDeque::new(),
            next_id: 0,
            frames_since_kf: 0,
            ref_kf_points: 0,
            distance_m: 0.0,
            reinits: 0,
        })
    }

    /// Restarts at a given pose (camera → world), e.g. from a GPS fix: the next frame
    /// initialises a fresh map there and the drift covariance starts again.
    pub fn set_pose(&mut self, pose: Isometry3<f64>) -> Result<(), VoError> {
        check_pose(&pose)?;
        self.start_pose = pose;
        self.last_good_twc = pose;
        self.initialised = false;
        self.distance_m = 0.0;
        self.reinits = 0;
        Ok(())
    }

    /// The rig the odometry runs on.
    pub fn rig(&self) -> StereoRig {
        self.rig
    }

    /// Tracks one rectified stereo pair.
    pub fn track_stereo(
        &mut self,
        left: &GrayImage,
        right: &GrayImage,
        timestamp: f64,
    ) -> Result<VoEstimate, VoError> {
        if self.mode != Mode::Stereo {
            return Err(VoError::Param {
                what: "stereo frame",
                value: 0.0,
                expected: "a stereo odometry",
            });
        }
        self.check_image(left)?;
        self.check_image(right)?;
        let fl = extract(left, &self.cfg.orb)?;
        let fr = extract(right, &self.cfg.orb)?;
        let ur = match_stereo(&fl, &fr, &self.rig, &self.cfg.stereo);
        let frame = self.frame(fl.keypoints, fl.descriptors, ur, fl.pyramid.scales.clone());
        self.track(frame, timestamp, None)
    }

    /// Tracks one monocular image; `height_m` is the camera's height above the ground plane
    /// when a reading exists for this frame.
    pub fn track_mono(
        &mut self,
        img: &GrayImage,
        height_m: Option<f64>,
        timestamp: f64,
    ) -> Result<VoEstimate, VoError> {
        let Mode::MonoPlanar { ground_z } = self.mode else {
            return Err(VoError::Param {
                what: "monocular frame",
                value: 0.0,
                expected: "a monocular odometry",
            });
        };
        if let Some(h) = height_m {
            positive("height reading", h)?;
        }
        self.check_image(img)?;
        let f = extract(img, &self.cfg.orb)?;
        let n = f.keypoints.len();
        let frame = self.frame(
            f.keypoints,
            f.descriptors,
            vec![None; n],
            f.pyramid.scales.clone(),
        );
        let prior = height_m.map(|h| (ground_z + h, 1.0 / self.cfg.height_sigma_m.powi(2)));
        self.track(frame, timestamp, prior)
    }

    fn check_image(&self, img: &GrayImage) -> Result<(), VoError> {
        if (img.width(), img.height()) != (self.rig.width, self.rig.height) {
            return Err(VoError::Image(format!(
                "frame is {}x{}, the rig is {}x{}",
                img.width(),
                img.height(),
                self.rig.width,
                self.rig.height
            )));
        }
        Ok(())
    }

    fn frame(
        &self,
        kps: Vec<KeyPoint>,
        desc: Vec<Descriptor>,
        ur: Vec<Option<f64>>,
        scales: Vec<f64>,
    ) -> Frame {
        let cols = (self.rig.width as f64 / GRID_PX).ceil() as usize;
        let rows = (self.rig.height as f64 / GRID_PX).ceil() as usize;
        let mut grid = vec![Vec::new(); cols * rows];
        for (i, k) in kps.iter().enumerate() {
            let c = ((k.x / GRID_PX).floor().max(0.0) as usize).min(cols - 1);
            let r = ((k.y / GRID_PX).floor().max(0.0) as usize).min(rows - 1);
            grid[r * cols + c].push(i);
        }
        let n = kps.len();
        Frame {
            kps,
            desc,
            ur,
            pts: vec![None; n],
            map: vec![None; n],
            scales,
            grid,
            grid_cols: cols,
        }
    }

    /// Depth of a keypoint's stereo match, when it is usable for map points.
    fn stereo_depth(&self, f: &Frame, i: usize) -> Option<f64> {
        let ur = f.ur[i]?;
        let z = self.rig.bf() / (f.kps[i].x - ur);
        (z.is_finite() && z > 0.0 && z < self.cfg.max_depth_baselines * self.rig.baseline)
            .then_some(z)
    }

    /// New world point for keypoint `i` seen from `twc`: stereo depth, or the ground plane.
    fn new_point(&self, f: &Frame, i: usize, twc: &Isometry3<f64>) -> Option<(Vector3<f64>, f64)> {
        let k = &f.kps[i];
        match self.mode {
            Mode::Stereo => {
                let z = self.stereo_depth(f, i)?;
                let pc = self.rig.unproject(k.x, k.y, z);
                Some(((twc * Point3::from(pc)).coords, z))
            }
            Mode::MonoPlanar { ground_z } => {
                let ray = twc.rotation * self.rig.unproject(k.x, k.y, 1.0);
                let origin = twc.translation.vector;
                // Rays near the horizon give far, badly conditioned plane points.
                if ray.z > -0.2 * ray.norm() {
                    return None;
                }
                let s = (ground_z - origin.z) / ray.z;
                (s > 0.0).then(|| (origin + ray * s, s))
            }
        }
    }

    fn track(
        &mut self,
        mut cur: Frame,
        timestamp: f64,
        prior: Option<(f64, f64)>,
    ) -> Result<VoEstimate, VoError> {
        if !self.initialised {
            let twc = self.start_pose;
            return self.initialise(cur, twc, timestamp, TrackingState::Initialised);
        }
        let last = self
            .last
            .take()
            .ok_or_else(|| VoError::Degenerate("no last frame".into()))?;
        let pred = match self.velocity {
            Some(v) => renormalized(v * self.last_tcw),
            None => self.last_tcw,
        };
        // 1. Against the last frame, in a window around the constant-velocity prediction.
        let cands: Vec<Candidate> = (0..last.kps.len())
            .filter_map(|i| {
                let p = last.pts[i]?;
                let (level, depth, desc) = match last.map[i].and_then(|id| self.map.get(&id)) {
                    Some(mp) => (mp.level, mp.depth, mp.desc),
                    None => {
                        let depth = (last_tcw_point(&self.last_tcw, &p)).z;
                        (last.kps[i].level, depth, last.desc[i])
                    }
                };
                Some(Candidate {
                    p,
                    desc,
                    level,
                    depth,
                    map_id: last.map[i],
                })
            })
            .collect();
        let mut tcw = pred;
        let mut matches = self.project_search(
            &cur,
            &cands,
            &tcw,
            self.cfg.search_radius_px,
            &mut vec![false; cur.kps.len()],
        );
        if matches.len() < 2 * self.cfg.min_inliers {
            matches = self.project_search(
                &cur,
                &cands,
                &tcw,
                2.0 * self.cfg.search_radius_px,
                &mut vec![false; cur.kps.len()],
            );
        }
        let mut ok = matches.len() >= self.cfg.min_inliers;
        let mut fit = None;
        if ok {
            let obs = self.observations(&cur, &cands, &matches);
            let f = optimize_pose(&mut tcw, &obs, &self.rig, prior);
            ok = f.n_inliers >= self.cfg.min_inliers;
            matches = matches
                .into_iter()
                .zip(&f.inliers)
                .filter(|(_, inl)| **inl)
                .map(|(m, _)| m)
                .collect();
            fit = Some(f);
        }
        // 2. Against the local map, with the pose now known to a few pixels.
        if ok {
            let mut taken = vec![false; cur.kps.len()];
            let mut seen: BTreeSet<u64> = BTreeSet::new();
            for &(ki, ci) in &matches {
                taken[ki] = true;
                if let Some(id) = cands[ci].map_id {
                    seen.insert(id);
                }
            }
            let mut all: Vec<Candidate> = cands;
            let mut all_matches = matches.clone();
            let local: Vec<Candidate> = self
                .map
                .iter()
                .filter(|(id, _)| !seen.contains(id))
                .map(|(&id, mp)| Candidate {
                    p: mp.p,
                    desc: mp.desc,
                    level: mp.level,
                    depth: mp.depth,
                    map_id: Some(id),
                })
                .collect();
            let offset = all.len();
            let lm = self.project_search(
                &cur,
                &local,
                &tcw,
                self.cfg.local_search_radius_px,
                &mut taken,
            );
            all.extend(local);
            all_matches.extend(lm.into_iter().map(|(k, c)| (k, c + offset)));
            let obs = self.observations(&cur, &all, &all_matches);
            let mut t2 = tcw;
            let f = optimize_pose(&mut t2, &obs, &self.rig, prior);
            if f.n_inliers >= self.cfg.min_inliers {
                tcw = t2;
                for ((k, c), inl) in all_matches.iter().zip(&f.inliers) {
                    if *inl {
                        cur.pts[*k] = Some(all[*c].p);
                        cur.map[*k] = all[*c].map_id;
                    }
                }
                fit = Some(f);
            } else {
                ok = false;
            }
        }
        if !ok {
            let twc = self.last_good_twc;
            self.reinits += 1;
            return self.initialise(cur, twc, timestamp, TrackingState::Lost);
        }
        let fit = fit.ok_or_else(|| VoError::Degenerate("no pose fit".into()))?;
        let twc = tcw.inverse();
        check_pose(&twc)?;
        self.distance_m +=
            (twc.translation.vector - self.last_tcw.inverse().translation.vector).norm();
        self.velocity = Some(renormalized(tcw * self.last_tcw.inverse()));
        // Keypoints not tracked get a fresh estimate (stereo depth or plane) for the next frame.
        for i in 0..cur.kps.len() {
            if cur.pts[i].is_none() {
                cur.pts[i] = self.new_point(&cur, i, &twc).map(|p| p.0);
            }
        }
        let tracked_map = cur.map.iter().filter(|m| m.is_some()).count();
        self.frames_since_kf += 1;
        let keyframe = self.frames_since_kf >= self.cfg.keyframe_every
            || (tracked_map as f64) < self.cfg.keyframe_ratio * self.ref_kf_points as f64;
        if keyframe {
            self.insert_keyframe(&mut cur, &twc);
        }
        self.last_tcw = tcw;
        self.last_good_twc = twc;
        self.last = Some(cur);
        Ok(VoEstimate {
            timestamp,
            pose: twc,
            state: TrackingState::Tracking,
            covariance: self.covariance(&twc, Some(&fit.information)),
            inliers: fit.n_inliers,
            keyframe,
            distance_m: self.distance_m,
        })
    }

    fn initialise(
        &mut self,
        mut cur: Frame,
        twc: Isometry3<f64>,
        timestamp: f64,
        state: TrackingState,
    ) -> Result<VoEstimate, VoError> {
        self.map.clear();
        self.keyframes.clear();
        for i in 0..cur.kps.len() {
            cur.pts[i] = self.new_point(&cur, i, &twc).map(|p| p.0);
        }
        self.insert_keyframe(&mut cur, &twc);
        self.initialised = true;
        self.velocity = None;
        self.last_tcw = twc.inverse();
        self.last_good_twc = twc;
        let n = self.ref_kf_points;
        self.last = Some(cur);
        Ok(VoEstimate {
            timestamp,
            pose: twc,
            state,
            covariance: self.covariance(&twc, None),
            inliers: n,
            keyframe: true,
            distance_m: self.distance_m,
        })
    }

    fn insert_keyframe(&mut self, cur: &mut Frame, twc: &Isometry3<f64>) {
        let mut ids = Vec::new();
        for i in 0..cur.kps.len() {
            if let Some(id) = cur.map[i]
                && let Some(mp) = self.map.get_mut(&id)
            {
                // The newest view is the one the next frames resemble: its descriptor,
                // level and depth predict the next matches best.
                let depth = last_tcw_point(&twc.inverse(), &mp.p).z;
                if depth > 0.0 {
                    mp.desc = cur.desc[i];
                    mp.level = cur.kps[i].level;
                    mp.depth = depth;
                }
                mp.refs += 1;
                ids.push(id);
                continue;
            }
            // Fresh depth where stereo has it; else the tracked estimate.
            let fresh = self.new_point(cur, i, twc);
            let Some((p, depth)) =
                fresh.or_else(|| cur.pts[i].map(|p| (p, last_tcw_point(&twc.inverse(), &p).z)))
            else {
                continue;
            };
            if depth <= 0.0 {
                continue;
            }
            let id = self.next_id;
            self.next_id += 1;
            self.map.insert(
                id,
                MapPoint {
                    p,
                    desc: cur.desc[i],
                    level: cur.kps[i].level,
                    depth,
                    refs: 1,
                },
            );
            cur.map[i] = Some(id);
            cur.pts[i] = Some(p);
            ids.push(id);
        }
        self.ref_kf_points = ids.len();
        self.keyframes.push_back(KeyFrame { points: ids });
        while self.keyframes.len() > self.cfg.local_keyframes {
            if let Some(old) = self.keyframes.pop_front() {
                for id in old.points {
                    if let Some(mp) = self.map.get_mut(&id) {
                        mp.refs -= 1;
                        if mp.refs == 0 {
                            self.map.remove(&id);
                        }
                    }
                }
            }
        }
        self.frames_since_kf = 0;
    }

    /// Projection search: (current keypoint, candidate) pairs, one per keypoint (best wins).
    fn project_search(
        &self,
        cur: &Frame,
        cands: &[Candidate],
        tcw: &Isometry3<f64>,
        radius: f64,
        taken: &mut [bool],
    ) -> Vec<(usize, usize)> {
        let ln_s = self.cfg.orb.scale_factor.ln();
        let max_level = cur.scales.len() - 1;
        let mut best: HashMap<usize, (u32, usize)> = HashMap::new();
        for (ci, c) in cands.iter().enumerate() {
            let pc = tcw * Point3::from(c.p);
            if pc.z <= 0.05 {
                continue;
            }
            let Some(uv) = self.rig.project(&pc.coords) else {
                continue;
            };
            if uv.x < 0.0
                || uv.y < 0.0
                || uv.x > (self.rig.width - 1) as f64
                || uv.y > (self.rig.height - 1) as f64
            {
                continue;
            }
            // Closer than at creation: seen larger, at a coarser level.
            let pred = c.level as f64 + (c.depth / pc.z).ln() / ln_s;
            // Outside the pyramid's range the point cannot be seen at its scale (ORB-SLAM2's
            // min/max distance): a match there would be another point that looks alike.
            if pred < -0.5 || pred > max_level as f64 + 0.5 {
                continue;
            }
            let pred = pred.round().clamp(0.0, max_level as f64) as usize;
            let r = radius * cur.scale(pred);
            let Some((ki, h)) = cur.search(
                uv,
                r,
                pred.saturating_sub(1),
                (pred + 1).min(max_level),
                &c.desc,
                self.cfg.max_hamming,
            ) else {
                continue;
            };
            if taken[ki] {
                continue;
            }
            if best.get(&ki).is_none_or(|b| h < b.0) {
                best.insert(ki, (h, ci));
            }
        }
        let mut out: Vec<(usize, usize)> = best.into_iter().map(|(k, (_, c))| (k, c)).collect();
        out.sort_unstable();
        for &(k, _) in &out {
            taken[k] = true;
        }
        out
    }

    fn observations(
        &self,
        cur: &Frame,
        cands: &[Candidate],
        matches: &[(usize, usize)],
    ) -> Vec<Obs> {
        let close = self.cfg.close_depth_baselines * self.rig.baseline;
        matches
            .iter()
            .map(|&(k, c)| {
                let kp = &cur.kps[k];
                let s = cur.scale(kp.level);
                let ur = cur.ur[k].filter(|ur| self.rig.bf() / (kp.x - ur) < close);
                Obs {
                    p_w: cands[c].p,
                    u: kp.x,
                    v: kp.y,
                    ur,
                    inv_sigma2: 1.0 / (s * s),
                }
            })
            .collect()
    }

    /// Drift model plus this frame's own estimation uncertainty.
    fn covariance(&self, twc: &Isometry3<f64>, information: Option<&Matrix6<f64>>) -> Matrix6<f64> {
        let c = &self.cfg;
        let pos = c.initial_sigma_m.powi(2)
            + (c.drift_per_metre * self.distance_m).powi(2)
            + self.reinits as f64 * c.reinit_sigma_m.powi(2);
        let rot = (1e-3f64).powi(2)
            + (c.rot_drift_per_metre * self.distance_m).powi(2)
            + self.reinits as f64 * 0.1f64.powi(2);
        let mut cov = Matrix6::zeros();
        for k in 0..3 {
            cov[(k, k)] = pos;
            cov[(k + 3, k + 3)] = rot;
        }
        if let Some(inv) = information.and_then(|info| info.try_inverse()) {
            // δC = −Rᵀ δv (camera centre), δθ_world = Rᵀ δω.
            let r: Matrix3<f64> = twc.rotation.to_rotation_matrix().into_inner();
            let sv = inv.fixed_view::<3, 3>(3, 3).into_owned();
            let sw = inv.fixed_view::<3, 3>(0, 0).into_owned();
            let p = r * sv * r.transpose();
            let a = r * sw * r.transpose();
            if p.iter().chain(a.iter()).all(|v| v.is_finite()) {
                cov.fixed_view_mut::<3, 3>(0, 0).add_assign(&p);
                cov.fixed_view_mut::<3, 3>(3, 3).add_assign(&a);
            }
        }
        cov
    }
}

fn last_tcw_point(tcw: &Isometry3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    (tcw * Point3::from(*p)).coords
}

fn check_pose(p: &Isometry3<f64>) -> Result<(), VoError> {
    let ok = p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite());
    if ok {
        Ok(())
    } else {
        Err(VoError::Param {
            what: "pose",
            value: f64::NAN,
            expected: "finite translation and rotation",
        })
    }
}

use std::ops::AddAssign;

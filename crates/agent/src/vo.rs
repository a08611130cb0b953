//! The `vo` pose source: camera frames in, `RobotPose` out at the camera rate, from
//! `sarmap_vo` (planar monocular or side-by-side stereo), optionally anchored to an NMEA GPS
//! through `GpsAnchor` (fixes correct drift, the odometry bridges dropouts).
//!
//! Frames: the odometry's poses are camera (optical: x right, y down, z forward) → world (ENU);
//! `RobotPose` carries body (FLU) → ENU. With `T_bc` = `camera_model.camera_to_body`,
//! `T_wb = T_wc · T_bc⁻¹` and the odometry starts at `T_wc = T_wb,initial · T_bc`.

// `!(x > t)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Matrix6, Quaternion, Translation3, UnitQuaternion, Vector3};
use sarmap_geometry::{EnuFrame, Geodetic, PinholeCamera};
use sarmap_navigation::{AltitudeEstimate, AltitudeFilter, AltitudeFilterConfig};
use sarmap_protocol::{GeoPoint, PROTOCOL_VERSION, PoseQuality, PoseSource, RobotPose, Transform};
use sarmap_vo::{GpsAnchor, GrayImage, StereoRig, TrackingState, Vo, VoConfig, VoEstimate};

use crate::pose::{NmeaPoseConfig, PoseError};
use crate::source::Frame;

/// Which odometry runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VoMode {
    /// One downward camera over flat ground (plane z = `ground_z_m`); metric scale from the
    /// initial pose and the height readings.
    MonoPlanar,
    /// Rectified stereo, frames side by side: left image in the left half, right in the right.
    Stereo,
}

/// The `[pose]` table for `kind = "vo"` (docs/localization.md, "The vo pose source").
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoPoseConfig {
    /// `mono_planar` or `stereo`.
    pub mode: VoMode,
    /// Initial body origin, mission ENU metres (with `gps`: only until the first fix).
    #[serde(default)]
    pub position_enu: [f64; 3],
    /// Initial body (FLU) → ENU rotation, Hamilton `[x, y, z, w]` (yaw must be true: GPS
    /// anchoring corrects position only).
    #[serde(default = "identity")]
    pub orientation: [f64; 4],
    /// `mono_planar`: ENU z of the flat ground, metres.
    #[serde(default)]
    pub ground_z_m: f64,
    /// `mono_planar`: a fixed camera height above the ground, metres, used as the height
    /// reading on frames without a fresh known-size altitude (altitude hold, a ground robot).
    #[serde(default)]
    pub height_m: Option<f64>,
    /// `mono_planar`: use the known-size altitude (`[altitude]`) as the height reading when fresh.
    #[serde(default = "yes")]
    pub known_size_height: bool,
    /// 1σ of a fixed height reading, metres.
    #[serde(default = "d_height_sigma")]
    pub height_sigma_m: f64,
    /// `stereo`: baseline of the rectified pair, metres (required).
    #[serde(default)]
    pub baseline_m: Option<f64>,
    /// ORB features per frame.
    #[serde(default = "d_features")]
    pub features: usize,
    /// ORB pyramid levels (scale step 1.2): fewer cost less CPU and follow less scale change
    /// (docs/localization.md, "CPU budget").
    #[serde(default = "d_levels")]
    pub pyramid_levels: usize,
    /// Position σ added per metre travelled, m/m: the drift the covariance admits.
    #[serde(default = "d_drift")]
    pub drift_per_metre: f64,
    /// Position σ added at each re-initialisation after a loss, metres.
    #[serde(default = "d_reinit")]
    pub reinit_sigma_m: f64,
    /// Fewer pose inliers than this and the frame counts as lost.
    #[serde(default = "d_min_inliers")]
    pub min_inliers: usize,
    /// NMEA receiver whose fixes anchor the odometry (same keys as `kind = "nmea"`).
    #[serde(default)]
    pub gps: Option<NmeaPoseConfig>,
}

fn identity() -> [f64; 4] {
    [0.0, 0.0, 0.0, 1.0]
}
fn yes() -> bool {
    true
}
fn d_height_sigma() -> f64 {
    VoConfig::default().height_sigma_m
}
fn d_features() -> usize {
    VoConfig::default().orb.n_features
}
fn d_levels() -> usize {
    VoConfig::default().orb.n_levels
}
fn d_drift() -> f64 {
    VoConfig::default().drift_per_metre
}
fn d_reinit() -> f64 {
    VoConfig::default().reinit_sigma_m
}
fn d_min_inliers() -> usize {
    VoConfig::default().min_inliers
}

impl VoPoseConfig {
    /// Defaults for a mode, starting at the ENU origin with identity attitude.
    pub fn new(mode: VoMode) -> Self {
        VoPoseConfig {
            mode,
            position_enu: [0.0; 3],
            orientation: identity(),
            ground_z_m: 0.0,
            height_m: None,
            known_size_height: true,
            height_sigma_m: d_height_sigma(),
            baseline_m: None,
            features: d_features(),
            pyramid_levels: d_levels(),
            drift_per_metre: d_drift(),
            reinit_sigma_m: d_reinit(),
            min_inliers: d_min_inliers(),
            gps: None,
        }
    }

    /// Checks every value (with the key and the value in the error).
    pub fn validate(&self) -> Result<(), PoseError> {
        let bad = |what: &str, v: String, want: &str| {
            Err(PoseError::Config(format!(
                "pose.{what} = {v}: must be {want}"
            )))
        };
        if !self.position_enu.iter().all(|v| v.is_finite()) {
            return bad("position_enu", format!("{:?}", self.position_enu), "finite");
        }
        unit_quaternion("pose.orientation", &self.orientation)?;
        if !self.ground_z_m.is_finite() {
            return bad("ground_z_m", self.ground_z_m.to_string(), "finite");
        }
        for (what, v, ok, want) in [
            (
                "height_sigma_m",
                self.height_sigma_m,
                self.height_sigma_m > 0.0,
                "> 0",
            ),
            (
                "drift_per_metre",
                self.drift_per_metre,
                self.drift_per_metre >= 0.0,
                ">= 0",
            ),
            (
                "reinit_sigma_m",
                self.reinit_sigma_m,
                self.reinit_sigma_m >= 0.0,
                ">= 0",
            ),
        ] {
            if !(ok && v.is_finite()) {
                return bad(what, v.to_string(), want);
            }
        }
        if !(50..=10_000).contains(&self.features) {
            return bad("features", self.features.to_string(), "in 50..=10000");
        }
        if !(1..=16).contains(&self.pyramid_levels) {
            return bad(
                "pyramid_levels",
                self.pyramid_levels.to_string(),
                "in 1..=16",
            );
        }
        if self.min_inliers < 6 {
            return bad("min_inliers", self.min_inliers.to_string(), ">= 6");
        }
        match self.mode {
            VoMode::MonoPlanar => {
                if self.baseline_m.is_some() {
                    return Err(PoseError::Config(
                        "pose.baseline_m is for mode = \"stereo\"; mono_planar has one camera"
                            .into(),
                    ));
                }
                if let Some(h) = self.height_m
                    && !(h > 0.0 && h.is_finite())
                {
                    return bad("height_m", h.to_string(), "> 0 (camera above the ground)");
                }
            }
            VoMode::Stereo => {
                match self.baseline_m {
                    None => {
                        return Err(PoseError::Config(
                            "pose.mode = \"stereo\" needs pose.baseline_m (metres between the rectified cameras)".into(),
                        ));
                    }
                    Some(b) if !(b > 0.0 && b.is_finite()) => {
                        return bad("baseline_m", b.to_string(), "> 0");
                    }
                    Some(_) => {}
                }
                if self.height_m.is_some() {
                    return Err(PoseError::Config(
                        "pose.height_m is for mode = \"mono_planar\"; stereo has its own depth"
                            .into(),
                    ));
                }
            }
        }
        if let Some(g) = &self.gps {
            g.validate()
                .map_err(|e| PoseError::Config(format!("pose.gps: {e}")))?;
        }
        Ok(())
    }

    fn vo_config(&self) -> VoConfig {
        let d = match self.mode {
            VoMode::MonoPlanar => VoConfig::default().monocular(),
            VoMode::Stereo => VoConfig::default(),
        };
        VoConfig {
            orb: sarmap_vo::OrbConfig {
                n_features: self.features,
                n_levels: self.pyramid_levels,
                ..d.orb
            },
            min_inliers: self.min_inliers,
            drift_per_metre: self.drift_per_metre,
            reinit_sigma_m: self.reinit_sigma_m,
            height_sigma_m: self.height_sigma_m,
            ..d
        }
    }
}

fn unit_quaternion(what: &str, q: &[f64; 4]) -> Result<UnitQuaternion<f64>, PoseError> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !((n - 1.0).abs() < 1e-6) {
        return Err(PoseError::Config(format!(
            "{what} {q:?} is not a unit quaternion"
        )));
    }
    Ok(UnitQuaternion::from_quaternion(Quaternion::new(
        q[3], q[0], q[1], q[2],
    )))
}

/// `camera_model.camera_to_body` as an isometry (camera optical → body FLU).
pub fn camera_to_body_iso(t: &Transform) -> Result<Isometry3<f64>, PoseError> {
    let r = unit_quaternion("camera_model.camera_to_body.rotation", &t.rotation)?;
    if !t.translation.iter().all(|v| v.is_finite()) {
        return Err(PoseError::Config(format!(
            "camera_model.camera_to_body.translation {:?} must be finite",
            t.translation
        )));
    }
    let [x, y, z] = t.translation;
    Ok(Isometry3::from_parts(Translation3::new(x, y, z), r))
}

/// Body (FLU) → world from the camera's camera → world and the mount: `T_wb = T_wc · T_bc⁻¹`.
pub fn body_from_camera(
    camera_to_world: &Isometry3<f64>,
    camera_to_body: &Isometry3<f64>,
) -> Isometry3<f64> {
    camera_to_world * camera_to_body.inverse()
}

/// Camera → world from the body pose and the mount: `T_wc = T_wb · T_bc`.
pub fn camera_from_body(
    body_to_world: &Isometry3<f64>,
    camera_to_body: &Isometry3<f64>,
) -> Isometry3<f64> {
    body_to_world * camera_to_body
}

fn quat_array(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = q.quaternion();
    [q.i, q.j, q.k, q.w]
}

/// Grey levels of an RGB8 frame (integer BT.601 luma), the whole frame or one half of it.
pub fn to_gray(frame: &Frame, half: Option<Half>) -> Result<GrayImage, sarmap_vo::VoError> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if frame.rgb.len() != w * h * 3 {
        return Err(sarmap_vo::VoError::Image(format!(
            "frame {} is {w}x{h} but carries {} bytes",
            frame.index,
            frame.rgb.len()
        )));
    }
    let (x0, x1) = match half {
        None => (0, w),
        Some(Half::Left) => (0, w / 2),
        Some(Half::Right) => (w / 2, 2 * (w / 2)),
    };
    let mut data = Vec::with_capacity((x1 - x0) * h);
    for row in frame.rgb.chunks_exact(w * 3) {
        for px in row[x0 * 3..x1 * 3].chunks_exact(3) {
            let y = (77 * px[0] as u32 + 150 * px[1] as u32 + 29 * px[2] as u32 + 128) >> 8;
            data.push(y.min(255) as u8);
        }
    }
    GrayImage::new(x1 - x0, h, data)
}

/// One half of a side-by-side stereo frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Half {
    /// Columns `0..w/2`: the left camera.
    Left,
    /// Columns `w/2..w`: the right camera.
    Right,
}

/// The left half of a side-by-side stereo frame, as the frame detection runs on.
pub fn left_half(frame: &Frame) -> Frame {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let half = w / 2;
    let mut rgb = Vec::with_capacity(half * h * 3);
    for row in frame.rgb.chunks_exact(w * 3) {
        rgb.extend_from_slice(&row[..half * 3]);
    }
    Frame {
        width: half as u32,
        rgb,
        ..frame.clone()
    }
}

/// The odometry's rig from the agent's camera model (an ideal pinhole: frames are taken as
/// undistorted and, for stereo, rectified; sarmap pixels have their corner on integers, the
/// odometry's their centre).
pub fn rig_from_camera(cam: &PinholeCamera, baseline_m: f64) -> Result<StereoRig, String> {
    let d = cam.distortion;
    if [d.k1, d.k2, d.p1, d.p2, d.k3].iter().any(|v| *v != 0.0) {
        return Err(format!(
            "the camera model has lens distortion ({d:?}): pose.kind = \"vo\" needs undistorted (rectified) frames and a zero-distortion model"
        ));
    }
    if cam.intrinsics.skew.abs() > 1e-9 {
        return Err(format!(
            "the camera model has skew {}: the odometry's pinhole has none",
            cam.intrinsics.skew
        ));
    }
    let off = sarmap_geometry::OPENCV_TO_SARMAP_PX;
    let rig = StereoRig {
        width: cam.width as usize,
        height: cam.height as usize,
        fx: cam.intrinsics.fx,
        fy: cam.intrinsics.fy,
        cx: cam.intrinsics.cx - off,
        cy: cam.intrinsics.cy - off,
        baseline: baseline_m,
    };
    rig.validate().map_err(|e| e.to_string())?;
    Ok(rig)
}

/// Counters of the `vo` pose source.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VoStats {
    /// Frames given to the odometry.
    pub frames: u64,
    /// Frames tracked normally (including the initial one).
    pub tracked: u64,
    /// Frames on which tracking failed (published flagged `lost`, at the last good pose).
    pub lost: u64,
    /// Re-initialisations after a loss (each starts a run of `reinitialised` poses).
    pub reinitialised: u64,
    /// Frames the odometry refused (wrong size, undecodable, no camera model): no pose.
    pub errors: u64,
    /// Frames dropped before the odometry because it was busy (live sources only).
    pub dropped: u64,
    /// Frames that had a height reading (mono_planar).
    pub with_height: u64,
    /// Poses handed to the publisher (one per tracked or lost frame).
    pub published: u64,
    /// GPS fixes that corrected the trajectory.
    pub gps_applied: u64,
    /// GPS fixes refused (gated jump while tracking, or unusable).
    pub gps_refused: u64,
}

/// The known-size altitude shared between the detection loop (which estimates it) and the
/// odometry thread (which uses it as the height reading).
#[derive(Debug)]
pub struct SharedHeight {
    filter: AltitudeFilter,
    max_age_s: f64,
    last_accept_s: Option<f64>,
}

impl SharedHeight {
    /// A filter with these settings; heights older than `max_age_s` are not used.
    pub fn new(cfg: AltitudeFilterConfig, max_age_s: f64) -> Self {
        SharedHeight {
            filter: AltitudeFilter::new(cfg),
            max_age_s,
            last_accept_s: None,
        }
    }

    /// Feeds one frame's estimate made at `now_s`.
    pub fn push(&mut self, now_s: f64, est: &AltitudeEstimate) {
        if let Ok(f) = self.filter.update(now_s, est)
            && f.accepted
        {
            self.last_accept_s = Some(now_s);
        }
    }

    /// The camera height above ground at `now_s`, if fresh.
    pub fn height(&self, now_s: f64) -> Option<f64> {
        let t = self.last_accept_s?;
        if !(now_s - t <= self.max_age_s) {
            return None;
        }
        self.filter.predict(now_s).map(|f| f.height_m)
    }
}

/// A GPS fix for the odometry: WGS84 position of the body with its σ per axis (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsSample {
    /// Body origin, WGS84.
    pub geodetic: GeoPoint,
    /// 1σ east, north, up (m).
    pub sigma_m: [f64; 3],
}

impl GpsSample {
    /// From a fresh-fix pose of the NMEA state (geodetic with a covariance); None otherwise.
    pub fn from_pose(p: &RobotPose) -> Option<Self> {
        let g = p.geodetic?;
        let c = p.covariance.as_ref()?;
        let s = [c.first()?, c.get(7)?, c.get(14)?].map(|v| v.max(0.0).sqrt());
        s.iter()
            .all(|v| *v > 0.0 && v.is_finite())
            .then_some(GpsSample {
                geodetic: g,
                sigma_m: s,
            })
    }
}

/// Per-frame state of the `vo` pose source: the odometry, the GPS anchor, the frame
/// conversions and the quality flag. Pure apart from logging: frames and fixes in, poses out.
#[derive(Debug)]
pub struct VoPoseState {
    robot: String,
    cfg: VoPoseConfig,
    camera_to_body: Isometry3<f64>,
    vo: Option<Vo>,
    anchor: GpsAnchor,
    /// Local ENU frame at the first accepted fix: the world of the anchored trajectory.
    origin: Option<EnuFrame>,
    /// A loss happened since the last accepted fix: poses are `reinitialised`.
    reinit_pending: bool,
    last_stamp_ns: Option<i64>,
    last_estimate: Option<VoEstimate>,
    logged: BTreeSet<&'static str>,
    stats: VoStats,
}

impl VoPoseState {
    /// A state for `robot` with this config and camera mount (checked).
    pub fn new(
        cfg: &VoPoseConfig,
        robot: &str,
        camera_to_body: &Transform,
    ) -> Result<Self, PoseError> {
        cfg.validate()?;
        Ok(VoPoseState {
            robot: robot.to_string(),
            cfg: cfg.clone(),
            camera_to_body: camera_to_body_iso(camera_to_body)?,
            vo: None,
            anchor: GpsAnchor::new(),
            origin: None,
            reinit_pending: false,
            last_stamp_ns: None,
            last_estimate: None,
            logged: BTreeSet::new(),
            stats: VoStats::default(),
        })
    }

    /// Counters.
    pub fn stats(&self) -> VoStats {
        self.stats
    }

    /// Counts frames dropped before the odometry.
    pub fn note_dropped(&mut self, n: u64) {
        self.stats.dropped = n;
    }

    fn note_once(&mut self, reason: &'static str, detail: &str) {
        if self.logged.insert(reason) {
            tracing::warn!(
                reason,
                detail,
                "vo pose: first occurrence (later ones are counted in RunStats::vo)"
            );
        }
    }

    fn initial_camera_pose(&self) -> Result<Isometry3<f64>, PoseError> {
        let q = unit_quaternion("pose.orientation", &self.cfg.orientation)?;
        let [x, y, z] = self.cfg.position_enu;
        let body = Isometry3::from_parts(Translation3::new(x, y, z), q);
        Ok(camera_from_body(&body, &self.camera_to_body))
    }

    fn start(&mut self, cam: &PinholeCamera) -> Result<(), String> {
        let init = self.initial_camera_pose().map_err(|e| e.to_string())?;
        let vcfg = self.cfg.vo_config();
        let vo = match self.cfg.mode {
            VoMode::MonoPlanar => {
                let rig = rig_from_camera(cam, 0.0)?;
                Vo::mono_planar(rig, vcfg, init, self.cfg.ground_z_m)
            }
            VoMode::Stereo => {
                let rig = rig_from_camera(cam, self.cfg.baseline_m.unwrap_or(0.0))?;
                Vo::stereo(rig, vcfg, init)
            }
        }
        .map_err(|e| format!("visual odometry setup: {e}"))?;
        tracing::info!(mode = ?self.cfg.mode, rig = ?vo.rig(), "visual odometry started");
        self.vo = Some(vo);
        Ok(())
    }

    /// Tracks one frame. `cam` is the camera model for the (left) image; `height_m` the camera
    /// height above ground when a reading exists. None: the frame was refused (counted, the
    /// first of each kind logged) and no pose is due.
    pub fn on_frame(
        &mut self,
        frame: &Frame,
        cam: Option<&PinholeCamera>,
        height_m: Option<f64>,
    ) -> Option<RobotPose> {
        self.stats.frames += 1;
        if self.vo.is_none() {
            let Some(cam) = cam else {
                self.stats.errors += 1;
                self.note_once(
                    "no_camera_model",
                    "pose.kind = \"vo\" needs [camera_model] calibration or hfov_deg",
                );
                return None;
            };
            if let Err(e) = self.start(cam) {
                self.stats.errors += 1;
                self.note_once("setup", &e);
                return None;
            }
        }
        let vo = self.vo.as_mut()?;
        let t = frame.stamp_ns as f64 * 1e-9;
        let est = match self.cfg.mode {
            VoMode::MonoPlanar => to_gray(frame, None).and_then(|g| {
                if height_m.is_some() {
                    self.stats.with_height += 1;
                }
                vo.track_mono(&g, height_m, t)
            }),
            VoMode::Stereo => to_gray(frame, Some(Half::Left)).and_then(|l| {
                let r = to_gray(frame, Some(Half::Right))?;
                vo.track_stereo(&l, &r, t)
            }),
        };
        let est = match est {
            Ok(e) => e,
            Err(e) => {
                self.stats.errors += 1;
                self.note_once("frame_refused", &e.to_string());
                return None;
            }
        };
        match est.state {
            TrackingState::Lost => {
                self.stats.lost += 1;
                self.stats.reinitialised += 1;
                self.reinit_pending = true;
                self.note_once(
                    "tracking_lost",
                    "too few inliers: pose held at the last good one and flagged lost; the map restarts there",
                );
            }
            TrackingState::Initialised | TrackingState::Tracking => self.stats.tracked += 1,
        }
        let anchored = self.anchor.on_vo(&est);
        self.last_estimate = Some(est);
        let quality = match anchored.state {
            TrackingState::Lost => PoseQuality::Lost,
            _ if self.reinit_pending => PoseQuality::Reinitialised,
            _ => PoseQuality::Good,
        };
        let p = self.pose(
            frame.stamp_ns,
            &anchored.pose,
            &anchored.covariance,
            quality,
        );
        if p.is_some() {
            self.stats.published += 1;
        }
        p
    }

    /// Applies a GPS fix of the body (at the time of the last frame). Refused fixes are
    /// counted and the first of each kind logged.
    pub fn on_gps(&mut self, fix: &GpsSample) {
        let Some(est) = self.last_estimate.clone() else {
            self.stats.gps_refused += 1;
            self.note_once(
                "gps_before_vo",
                "a GPS fix before the first frame is ignored",
            );
            return;
        };
        let g = fix.geodetic;
        let Ok(geo) = Geodetic::new(g.lat_deg, g.lon_deg, g.alt_m) else {
            self.stats.gps_refused += 1;
            self.note_once("gps_invalid", &format!("fix {g:?} out of range"));
            return;
        };
        let origin = *self.origin.get_or_insert_with(|| EnuFrame::new(geo));
        let body = origin.to_enu(&geo);
        // The fix is the body's (antenna at the body origin); the anchor works on the camera.
        let body_rot = est.pose.rotation * self.camera_to_body.rotation.inverse();
        let camera = body + body_rot * self.camera_to_body.translation.vector;
        match self.anchor.on_gps_axes(camera, fix.sigma_m) {
            Ok(true) => {
                self.stats.gps_applied += 1;
                self.reinit_pending = false;
            }
            Ok(false) => {
                self.stats.gps_refused += 1;
                self.note_once(
                    "gps_gated",
                    "a GPS fix more than 5σ from the tracked position was refused",
                );
            }
            Err(e) => {
                self.stats.gps_refused += 1;
                self.note_once("gps_refused", &e.to_string());
            }
        }
    }

    fn pose(
        &mut self,
        stamp_ns: i64,
        camera_to_world: &Isometry3<f64>,
        cov: &Matrix6<f64>,
        quality: PoseQuality,
    ) -> Option<RobotPose> {
        let body = body_from_camera(camera_to_world, &self.camera_to_body);
        let p = body.translation.vector;
        if !p.iter().all(|v| v.is_finite()) {
            self.stats.errors += 1;
            self.note_once("non_finite", "the odometry gave a non-finite pose");
            return None;
        }
        // The covariance is the camera's; the lever arm to the body origin adds attitude σ ×
        // arm, negligible for a mount within centimetres (not propagated).
        let covariance: Vec<f64> = (0..36).map(|i| cov[(i / 6, i % 6)]).collect();
        let (position_enu, geodetic, source) = match &self.origin {
            Some(o) => {
                let g = o.to_geodetic(&Vector3::new(p.x, p.y, p.z));
                let geo = GeoPoint {
                    lat_deg: g.lat_deg,
                    lon_deg: g.lon_deg,
                    alt_m: g.alt_m,
                };
                (None, Some(geo), PoseSource::VoGps)
            }
            None => (Some([p.x, p.y, p.z]), None, PoseSource::Vo),
        };
        let height_agl_m = (self.cfg.mode == VoMode::MonoPlanar && self.origin.is_none())
            .then(|| p.z - self.cfg.ground_z_m);
        let mut stamp = stamp_ns;
        // Stamps strictly increase: the server refuses a second pose at the same instant.
        if let Some(last) = self.last_stamp_ns
            && stamp <= last
        {
            stamp = last + 1;
        }
        self.last_stamp_ns = Some(stamp);
        Some(RobotPose {
            v: PROTOCOL_VERSION,
            robot: self.robot.clone(),
            stamp_ns: stamp,
            position_enu,
            geodetic,
            height_agl_m,
            orientation: quat_array(&body.rotation),
            covariance: Some(covariance),
            source,
            fix: None,
            quality: Some(quality),
        })
    }
}

/// Everything the odometry thread needs.
pub struct VoThread {
    /// The per-frame state.
    pub state: VoPoseState,
    /// Camera model settings (the model is built at the first frame's size).
    pub camera: crate::config::CameraConfig,
    /// The known-size altitude, when `known_size_height` and `[altitude]` are on.
    pub height: Option<Arc<Mutex<SharedHeight>>>,
    /// GPS fixes from the NMEA thread.
    pub gps: Option<std::sync::mpsc::Receiver<GpsSample>>,
    /// Agent clock (seconds), the same as the altitude's.
    pub clock: std::time::Instant,
}

impl VoThread {
    /// Runs until `frames` is closed and empty or `out` is gone; returns the counters.
    pub fn run(
        mut self,
        frames: &crate::source::Mailbox,
        out: tokio::sync::mpsc::Sender<RobotPose>,
    ) -> VoStats {
        /// Closes the mailbox however the thread ends (a panic included), so an inference
        /// thread waiting to hand over a frame is released.
        struct Close<'a>(&'a crate::source::Mailbox);
        impl Drop for Close<'_> {
            fn drop(&mut self) {
                self.0.close();
            }
        }
        let _close = Close(frames);
        let mut cam: Option<(u32, u32, Option<PinholeCamera>)> = None;
        while let Some(frame) = frames.take() {
            let (w, h) = match self.state.cfg.mode {
                VoMode::MonoPlanar => (frame.width, frame.height),
                VoMode::Stereo => (frame.width / 2, frame.height),
            };
            if cam.as_ref().is_none_or(|c| (c.0, c.1) != (w, h)) {
                let model = match crate::config::camera_model(&self.camera, w, h) {
                    Ok(m) => m,
                    Err(e) => {
                        self.state.note_once("camera_model", &e.to_string());
                        None
                    }
                };
                cam = Some((w, h, model));
            }
            let now_s = self.clock.elapsed().as_secs_f64();
            let height = match self.state.cfg.mode {
                VoMode::MonoPlanar => self
                    .height
                    .as_ref()
                    .and_then(|s| s.lock().ok().and_then(|s| s.height(now_s)))
                    .or(self.state.cfg.height_m),
                VoMode::Stereo => None,
            };
            let model = cam.as_ref().and_then(|c| c.2.as_ref());
            let pose = self.state.on_frame(&frame, model, height);
            // Fixes apply at the frame just tracked: one that came before the first frame
            // (a receiver that started first) anchors it instead of being refused.
            if let Some(rx) = &self.gps {
                while let Ok(fix) = rx.try_recv() {
                    self.state.on_gps(&fix);
                }
            }
            if let Some(p) = pose
                && out.blocking_send(p).is_err()
            {
                break;
            }
        }
        self.state.note_dropped(frames.dropped());
        self.state.stats()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn down_mount() -> Transform {
        // Downward camera, image top towards the nose: optical x = body right (−y),
        // optical y = body back (−x), optical z = body down (−z); 10 cm ahead, 5 cm below.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        Transform {
            translation: [0.1, 0.0, -0.05],
            rotation: [s, -s, 0.0, 0.0],
        }
    }

    #[test]
    fn camera_to_body_follows_the_mount() {
        let bc = camera_to_body_iso(&down_mount()).unwrap();
        // The optical axis points down the body's −z; image right is the body's right (−y).
        let z = bc.rotation * Vector3::z();
        let x = bc.rotation * Vector3::x();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{z}");
        assert!((x - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12, "{x}");
        // A body at (5, 2, 10) yawed 90° (nose north): the camera is 10 cm north, 5 cm lower.
        let body = Isometry3::from_parts(
            Translation3::new(5.0, 2.0, 10.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let cam = camera_from_body(&body, &bc);
        let c = cam.translation.vector;
        assert!((c - Vector3::new(5.0, 2.1, 9.95)).norm() < 1e-12, "{c}");
        // Looking straight down, image right = body right = east for a north-facing nose.
        assert!((cam.rotation * Vector3::z() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!((cam.rotation * Vector3::x() - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        let back = body_from_camera(&cam, &bc);
        assert!((back.translation.vector - body.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&body.rotation) < 1e-12);
    }

    #[test]
    fn config_validation_names_the_key_and_value() {
        let mut c = VoPoseConfig::new(VoMode::Stereo);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("baseline_m"), "{e}");
        c.baseline_m = Some(-0.1);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("baseline_m") && e.contains("-0.1"), "{e}");
        c.baseline_m = Some(0.11);
        c.validate().unwrap();
        c.height_m = Some(3.0);
        assert!(c.validate().unwrap_err().to_string().contains("height_m"));

        let mut m = VoPoseConfig::new(VoMode::MonoPlanar);
        m.validate().unwrap();
        m.height_m = Some(0.0);
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("height_m") && e.contains('0'), "{e}");
        m.height_m = None;
        m.orientation = [0.0, 0.0, 0.5, 0.5];
        assert!(
            m.validate()
                .unwrap_err()
                .to_string()
                .contains("unit quaternion")
        );
        m.orientation = identity();
        m.drift_per_metre = f64::NAN;
        assert!(
            m.validate()
                .unwrap_err()
                .to_string()
                .contains("drift_per_metre")
        );
        m.drift_per_metre = 0.02;
        m.baseline_m = Some(0.1);
        assert!(m.validate().unwrap_err().to_string().contains("stereo"));
        m.baseline_m = None;
        let mut g = NmeaPoseConfig::new("gps.nmea");
        g.uere_m = 0.0;
        m.gps = Some(g);
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("pose.gps") && e.contains("uere_m"), "{e}");
    }

    #[test]
    fn rig_takes_the_camera_model_and_refuses_distortion() {
        let cam = PinholeCamera::from_hfov(640, 480, 90f64.to_radians()).unwrap();
        let rig = rig_from_camera(&cam, 0.0).unwrap();
        assert!((rig.fx - 320.0).abs() < 1e-9 && (rig.cx - 319.5).abs() < 1e-12);
        let mut d = cam;
        d.distortion.k1 = -0.2;
        assert!(rig_from_camera(&d, 0.0).unwrap_err().contains("distortion"));
    }

    fn frame(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> Frame {
        let mut rgb = Vec::new();
        for y in 0..h {
            for x in 0..w {
                rgb.extend_from_slice(&f(x, y));
            }
        }
        Frame {
            index: 0,
            stamp_ns: 0,
            width: w,
            height: h,
            rgb,
            decode_ns: 0,
        }
    }

    #[test]
    fn gray_and_side_by_side_halves() {
        let f = frame(4, 2, |x, _| if x < 2 { [255, 255, 255] } else { [0, 0, 0] });
        let l = to_gray(&f, Some(Half::Left)).unwrap();
        let r = to_gray(&f, Some(Half::Right)).unwrap();
        assert_eq!((l.width(), l.height()), (2, 2));
        assert!(l.data().iter().all(|v| *v == 255));
        assert!(r.data().iter().all(|v| *v == 0));
        let left = left_half(&f);
        assert_eq!(left.width, 2);
        assert!(left.rgb.iter().all(|v| *v == 255));
        let mut bad = f.clone();
        bad.rgb.pop();
        assert!(to_gray(&bad, None).is_err());
    }

    #[test]
    fn known_size_height_is_used_only_while_fresh() {
        let mut h = SharedHeight::new(AltitudeFilterConfig::default(), 3.0);
        assert_eq!(h.height(0.0), None);
        let est = AltitudeEstimate {
            height_m: 30.0,
            sigma_m: 0.5,
            used: 3,
            rejected: 0,
            filtered: 0,
            tilt_from_nadir_deg: None,
            tilt_sigma_deg: None,
        };
        h.push(1.0, &est);
        let now = h.height(2.0).unwrap();
        assert!((now - 30.0).abs() < 1e-6, "{now}");
        assert_eq!(h.height(4.5), None, "older than max_age_s");
    }

    #[test]
    fn a_frame_without_camera_model_is_counted_not_published() {
        let cfg = VoPoseConfig::new(VoMode::MonoPlanar);
        let mut st = VoPoseState::new(&cfg, "d1", &down_mount()).unwrap();
        let f = frame(64, 48, |_, _| [90, 90, 90]);
        assert!(st.on_frame(&f, None, None).is_none());
        assert_eq!(st.stats().errors, 1);
    }
}

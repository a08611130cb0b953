//! Importer for the CyberZoo "foreign streams" folders (another team's re-simulation of the
//! CyberZoo experiment, `shared/data/cyberzoo-foreign/README.md`): calibration, detection and
//! truth files turned into the protocol messages a robot integrator would publish.
//!
//! Per robot (`<robot>.calib.json` + `<robot>.jsonl`): one [`CameraInfo`] (intrinsics as given,
//! `homography_image_to_ground` passed on exactly as the file has it, neither re-normalised nor
//! sign-fixed: interpreting it is the server's job), a [`RobotPose`] at the nominal position, and
//! one [`DetectionFrame`] per jsonl line with the file's stamp offset to a mission epoch. The
//! conversion functions are pure; [`load_clip`] and [`list_clips`] read the folder.
//!
//! Frames: the file's world is x right, y forward, z up about the lab centre; it is used as the
//! ENU mission frame unchanged. `R_wc` (camera → world) is split into a level body heading (FLU,
//! yaw only, facing where the camera looks) and the camera → body rotation, so the camera → world
//! rotation the server composes is `R_wc` exactly. Pixels share the protocol's corner convention.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use sarmap_fusion::{FusionConfig, RobotConfig, RobotKind};
use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, Intrinsics, Message, PROTOCOL_VERSION,
    PoseSource, RobotPose, Transform,
};
use serde::{Deserialize, Serialize};

/// Camera id given to every robot's one camera (the files do not name cameras).
pub const CAMERA_ID: &str = "cam0";

/// Why a foreign folder could not be imported.
#[derive(Debug, thiserror::Error)]
pub enum ForeignError {
    /// A file could not be read (the cause is the error's source).
    #[error("reading {path}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// A file's content is not what the README documents.
    #[error("{what}: {reason}")]
    Format {
        /// File and, where known, line.
        what: String,
        /// What is wrong.
        reason: String,
    },
}

fn format_err(what: impl Into<String>, reason: impl Into<String>) -> ForeignError {
    ForeignError::Format {
        what: what.into(),
        reason: reason.into(),
    }
}

/// `<robot>.calib.json` as documented in the folder's README.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calib {
    /// Robot id.
    pub robot: String,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Frame rate.
    pub fps: f64,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px (corner convention, as the protocol).
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Nominal camera position in the world, m.
    pub position: [f64; 3],
    /// Rotation camera → world, row-major; columns are the camera's right, down, forward axes.
    #[serde(rename = "R_wc")]
    pub r_wc: [[f64; 3]; 3],
    /// Pixel → floor `(x, y)` homography, row-major, H₃₃ = 1 (DLT on four clicked points).
    pub homography_image_to_ground: [[f64; 3]; 3],
}

/// One detection of a jsonl line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineDetection {
    /// Class name.
    pub class: String,
    /// Score (not calibrated).
    pub score: f64,
    /// `[x1, y1, x2, y2]`, px.
    pub bbox: [f64; 4],
}

/// One line of `<robot>.jsonl`: one camera frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameLine {
    /// Robot id.
    pub robot: String,
    /// Seconds from the clip start.
    pub stamp: f64,
    /// Frame number.
    pub frame: u64,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Detections (may be empty).
    pub detections: Vec<LineDetection>,
}

/// One robot of a clip.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipRobot {
    /// Calibration.
    pub calib: Calib,
    /// Frames in file order.
    pub frames: Vec<FrameLine>,
    /// Drone when its camera is more than 1 m up, else ground robot.
    pub kind: RobotKind,
}

/// One clip: `<scenario>/seed<k>/`.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// Scenario folder name (`r1.00`, `r1.25-obstacles`, ...).
    pub scenario: String,
    /// Seed from the folder name `seed<k>`, when it has one.
    pub seed: Option<u64>,
    /// Circle radius from the scenario name (`r<radius>`), m.
    pub radius_m: Option<f64>,
    /// Robots by id (sorted).
    pub robots: Vec<ClipRobot>,
    /// Truth `[t_s, x, y]` of the ball centre (gt.csv, 100 Hz).
    pub truth: Vec<[f64; 3]>,
}

impl Clip {
    /// The robot with this id.
    pub fn robot(&self, id: &str) -> Option<&ClipRobot> {
        self.robots.iter().find(|r| r.calib.robot == id)
    }

    /// Ids of the robots of one kind.
    pub fn ids_of(&self, kind: RobotKind) -> Vec<String> {
        self.robots
            .iter()
            .filter(|r| r.kind == kind)
            .map(|r| r.calib.robot.clone())
            .collect()
    }

    /// `scenario/seed<k>` for tables and errors.
    pub fn label(&self) -> String {
        match self.seed {
            Some(s) => format!("{}/seed{s}", self.scenario),
            None => self.scenario.clone(),
        }
    }
}

/// Parses `<robot>.calib.json`.
pub fn parse_calib(text: &str, what: &str) -> Result<Calib, ForeignError> {
    let c: Calib = serde_json::from_str(text).map_err(|e| format_err(what, e.to_string()))?;
    for (name, v) in [
        ("fx", c.fx),
        ("fy", c.fy),
        ("cx", c.cx),
        ("cy", c.cy),
        ("fps", c.fps),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(format_err(
                what,
                format!("{name} = {v} must be finite and > 0"),
            ));
        }
    }
    let flat = c
        .position
        .iter()
        .chain(c.r_wc.iter().flatten())
        .chain(c.homography_image_to_ground.iter().flatten());
    if flat.clone().any(|v| !v.is_finite()) {
        return Err(format_err(
            what,
            "position, R_wc or homography holds a non-finite value",
        ));
    }
    // A rotation or nothing: an Euler-angle or transposed-by-mistake matrix would silently tilt
    // every localization.
    let r = Matrix3::from_row_slice(&c.r_wc.concat());
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > 1e-6 || r.determinant() < 0.0 {
        return Err(format_err(
            what,
            format!(
                "R_wc is not a rotation (|RᵀR − I| = {err:.2e}, det = {:.4})",
                r.determinant()
            ),
        ));
    }
    Ok(c)
}

/// Parses `<robot>.jsonl`; errors name the line.
pub fn parse_frames(text: &str, what: &str) -> Result<Vec<FrameLine>, ForeignError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let f: FrameLine = serde_json::from_str(l)
                .map_err(|e| format_err(format!("{what} line {}", i + 1), e.to_string()))?;
            if !(f.stamp.is_finite() && f.stamp >= 0.0) {
                return Err(format_err(
                    format!("{what} line {}", i + 1),
                    format!("stamp {} must be finite and >= 0", f.stamp),
                ));
            }
            Ok(f)
        })
        .collect()
}

/// Parses `gt.csv` (`stamp,x,y` with a header line) into `[t_s, x, y]`.
pub fn parse_truth(text: &str, what: &str) -> Result<Vec<[f64; 3]>, ForeignError> {
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() || (i == 0 && l.starts_with("stamp")) {
            continue;
        }
        let v: Vec<f64> = l
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format_err(format!("{what} line {}", i + 1), e.to_string()))?;
        let [t, x, y] = v[..] else {
            return Err(format_err(
                format!("{what} line {}", i + 1),
                format!("expected 3 columns, got {}", v.len()),
            ));
        };
        if let Some(prev) = out.last().map(|p: &[f64; 3]| p[0])
            && t <= prev
        {
            return Err(format_err(
                format!("{what} line {}", i + 1),
                format!("stamp {t} not after {prev}"),
            ));
        }
        out.push([t, x, y]);
    }
    if out.is_empty() {
        return Err(format_err(what, "no truth samples"));
    }
    Ok(out)
}

/// Radius from a scenario name `r<radius>[-variant]` (`r1.25-obstacles` → 1.25).
pub fn radius_from_name(name: &str) -> Option<f64> {
    let rest = name.strip_prefix('r')?;
    let num = rest.split('-').next()?;
    num.parse::<f64>()
        .ok()
        .filter(|r| r.is_finite() && *r > 0.0)
}

/// Level body heading and camera → body rotation of `R_wc`: the body (FLU) faces the camera's
/// forward axis projected on the floor, or, for a camera looking (nearly) straight down, the
/// image's up direction; `body · cam_to_body = R_wc`.
pub fn split_rotation(r_wc: &[[f64; 3]; 3]) -> (UnitQuaternion<f64>, UnitQuaternion<f64>) {
    let r = Matrix3::from_row_slice(&r_wc.concat());
    let (down, fwd) = (r.column(1), r.column(2));
    let (hx, hy) = if fwd.x.hypot(fwd.y) > 0.2 {
        (fwd.x, fwd.y)
    } else {
        (-down.x, -down.y)
    };
    let body = UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), hy.atan2(hx));
    let cam = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    (body, body.inverse() * cam)
}

fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

/// The camera model message of a robot: intrinsics, no distortion (none is documented), the
/// camera → body rotation of [`split_rotation`], and the file's homography as it is.
pub fn camera_info(c: &Calib, stamp_ns: i64) -> CameraInfo {
    let (_, cam_to_body) = split_rotation(&c.r_wc);
    CameraInfo {
        v: PROTOCOL_VERSION,
        robot: c.robot.clone(),
        camera: CAMERA_ID.into(),
        stamp_ns,
        width: c.width,
        height: c.height,
        intrinsics: Intrinsics {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            skew: 0.0,
        },
        distortion: Distortion::default(),
        camera_to_body: Transform {
            translation: [0.0; 3],
            rotation: xyzw(&cam_to_body),
        },
        ground_homography: Some(c.homography_image_to_ground),
        // The README: fitted to points clicked on the floor.
        ground_z_m: 0.0,
    }
}

/// The robot's nominal pose (body origin at the camera, level, heading of [`split_rotation`]).
/// `static`: nobody measured the real pose (the drone's wobble is not in the files).
pub fn robot_pose(c: &Calib, stamp_ns: i64) -> RobotPose {
    let (body, _) = split_rotation(&c.r_wc);
    RobotPose {
        v: PROTOCOL_VERSION,
        robot: c.robot.clone(),
        stamp_ns,
        position_enu: Some(c.position),
        geodetic: None,
        height_agl_m: None,
        orientation: xyzw(&body),
        covariance: None,
        source: PoseSource::Static,
        fix: None,
        quality: None,
    }
}

/// Nanoseconds of a clip stamp (s) after `epoch_ns`.
pub fn stamp_ns(epoch_ns: i64, stamp_s: f64) -> i64 {
    epoch_ns + (stamp_s * 1e9).round() as i64
}

/// One jsonl line as a detection frame, stamped `epoch_ns` + the file's stamp.
pub fn detection_frame(f: &FrameLine, epoch_ns: i64) -> DetectionFrame {
    DetectionFrame {
        v: PROTOCOL_VERSION,
        robot: f.robot.clone(),
        camera: CAMERA_ID.into(),
        stamp_ns: stamp_ns(epoch_ns, f.stamp),
        frame: f.frame,
        image_width: f.width,
        image_height: f.height,
        detections: f
            .detections
            .iter()
            .map(|d| Detection {
                class: d.class.clone(),
                class_id: None,
                score: d.score,
                bbox: BBox {
                    x_min: d.bbox[0],
                    y_min: d.bbox[1],
                    x_max: d.bbox[2],
                    y_max: d.bbox[3],
                },
                obb: None,
                keypoints: None,
            })
            .collect(),
    }
}

/// How a clip becomes a message stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImportOptions {
    /// Mission time of the clip's stamp 0, ns since the Unix epoch.
    pub epoch_ns: i64,
    /// Pose messages per second per robot (a static pose source's rate).
    pub pose_hz: f64,
    /// The camera model is published at the start and again this often, s (a late-joining
    /// server learns it without a restart of the robot).
    pub camera_every_s: f64,
    /// Only frames with stamp below this, s (the whole clip when `None`).
    pub duration_s: Option<f64>,
}

/// 2026-01-01T00:00:00Z: the offline mission epoch (any fixed value in the 2020s would do).
pub const OFFLINE_EPOCH_NS: i64 = 1_767_225_600_000_000_000;

impl Default for ImportOptions {
    fn default() -> Self {
        Self {
            epoch_ns: OFFLINE_EPOCH_NS,
            pose_hz: 10.0,
            camera_every_s: 2.0,
            duration_s: None,
        }
    }
}

/// The clip's messages from the robots in `robots` (all when empty), as `(capture_ns, message)`
/// in publishing order: by time; at one instant camera model, then pose, then detections.
/// Errors when a requested robot is not in the clip or a frame names another robot.
pub fn messages(
    clip: &Clip,
    robots: &[String],
    opts: &ImportOptions,
) -> Result<Vec<(i64, Message)>, ForeignError> {
    for r in robots {
        if clip.robot(r).is_none() {
            return Err(format_err(
                clip.label(),
                format!(
                    "no robot {r:?} (robots: {})",
                    clip.robots
                        .iter()
                        .map(|r| r.calib.robot.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
    }
    let mut out: Vec<(i64, u8, Message)> = Vec::new();
    for r in &clip.robots {
        let id = &r.calib.robot;
        if !robots.is_empty() && !robots.contains(id) {
            continue;
        }
        let frames: Vec<&FrameLine> = r
            .frames
            .iter()
            .filter(|f| opts.duration_s.is_none_or(|d| f.stamp < d))
            .collect();
        for f in &frames {
            if f.robot != *id {
                return Err(format_err(
                    format!("{} {id}.jsonl frame {}", clip.label(), f.frame),
                    format!("frame claims robot {:?}", f.robot),
                ));
            }
        }
        let end_s = frames.last().map_or(0.0, |f| f.stamp);
        let every = |period: f64| -> Vec<f64> {
            if !(period.is_finite() && period > 0.0) {
                return vec![0.0];
            }
            let n = (end_s / period).floor() as usize;
            (0..=n).map(|k| k as f64 * period).collect()
        };
        for t in every(opts.camera_every_s) {
            let ns = stamp_ns(opts.epoch_ns, t);
            out.push((ns, 0, Message::Camera(camera_info(&r.calib, ns))));
        }
        let pose_period = if opts.pose_hz > 0.0 {
            1.0 / opts.pose_hz
        } else {
            f64::INFINITY
        };
        for t in every(pose_period) {
            let ns = stamp_ns(opts.epoch_ns, t);
            out.push((ns, 1, Message::Pose(robot_pose(&r.calib, ns))));
        }
        for f in frames {
            let d = detection_frame(f, opts.epoch_ns);
            out.push((d.stamp_ns, 2, Message::Detections(d)));
        }
    }
    out.sort_by_key(|(t, k, _)| (*t, *k));
    Ok(out.into_iter().map(|(t, _, m)| (t, m)).collect())
}

/// Detector noise of each robot of a calibration clip, measured against its truth as a
/// tracker's measurement noise is measured (the folder's `calibration/` clip exists for this):
/// each box is compared with the box of the true ball (0.21 m sphere at 0.105 m, projected with
/// the robot's nominal camera); boxes whose centre is more than three radii from it are clutter
/// and left out. The size noise gives `box_sigma_rel` (per edge: the width's relative spread
/// / √2); what the centre scatters beyond the edges' share is `pixel_sigma` (a drone's wobble,
/// seen in the image: it moves the whole box). Robots with fewer than 20 matched boxes are left
/// out (the fleet default applies).
pub fn estimate_noise(calibration: &Clip) -> BTreeMap<String, sarmap_fusion::DetectionNoise> {
    let mut out = BTreeMap::new();
    for r in &calibration.robots {
        let c = &r.calib;
        let rwc = nalgebra::Matrix3::from_fn(|i, j| c.r_wc[i][j]);
        let centre = nalgebra::Vector3::from(c.position);
        let (mut dc2, mut ds2, mut size_sum, mut n) = (0.0, 0.0, 0.0, 0usize);
        for f in &r.frames {
            let i = calibration
                .truth
                .partition_point(|p| p[0] < f.stamp)
                .min(calibration.truth.len() - 1);
            let p = nalgebra::Vector3::new(calibration.truth[i][1], calibration.truth[i][2], 0.105);
            let pc = rwc.transpose() * (p - centre);
            if pc.z <= 0.1 {
                continue;
            }
            let (u, v) = (c.fx * pc.x / pc.z + c.cx, c.fy * pc.y / pc.z + c.cy);
            let rad = c.fx * 0.105 / pc.z;
            let Some(b) = f.detections.iter().map(|d| d.bbox).min_by(|a, b| {
                let da = ((a[0] + a[2]) / 2.0 - u).hypot((a[1] + a[3]) / 2.0 - v);
                let db = ((b[0] + b[2]) / 2.0 - u).hypot((b[1] + b[3]) / 2.0 - v);
                da.total_cmp(&db)
            }) else {
                continue;
            };
            let (du, dv) = ((b[0] + b[2]) / 2.0 - u, (b[1] + b[3]) / 2.0 - v);
            if du.hypot(dv) > 3.0 * rad {
                continue;
            }
            let size = 2.0 * rad;
            dc2 += 0.5 * (du * du + dv * dv);
            let (dw, dh) = ((b[2] - b[0]) / size - 1.0, (b[3] - b[1]) / size - 1.0);
            ds2 += 0.5 * (dw * dw + dh * dh);
            size_sum += size;
            n += 1;
        }
        if n < 20 {
            continue;
        }
        let nf = n as f64;
        let box_sigma_rel = (ds2 / nf).sqrt() / std::f64::consts::SQRT_2;
        let edge_px = box_sigma_rel * size_sum / nf;
        // The centre averages two edges: their share of its variance is edge²/2.
        let pixel_sigma = (dc2 / nf - 0.5 * edge_px * edge_px).max(0.0).sqrt();
        out.insert(
            c.robot.clone(),
            sarmap_fusion::DetectionNoise {
                pixel_sigma,
                box_sigma_rel,
            },
        );
    }
    out
}

/// The calibration clip that belongs to a data, scenario or clip folder: `calibration/` in it
/// or in one of its two parents.
pub fn find_calibration(data: &Path) -> Option<PathBuf> {
    data.ancestors()
        .take(3)
        .map(|p| p.join("calibration"))
        .find(|p| p.join("gt.csv").is_file())
}

/// Fusion configuration for a clip: its robots with their kinds (drone / ground), unbounded
/// track history; everything else the server's defaults.
pub fn fusion_config(clip: &Clip, mission: &str) -> FusionConfig {
    let mut cfg = FusionConfig {
        mission: mission.to_string(),
        ..FusionConfig::default()
    };
    cfg.tracker.history_len = 1_000_000;
    cfg.robots = clip
        .robots
        .iter()
        .map(|r| RobotConfig {
            id: r.calib.robot.clone(),
            kind: r.kind,
            cameras: Vec::new(),
            noise: None,
        })
        .collect();
    cfg
}

fn read(path: &Path) -> Result<String, ForeignError> {
    std::fs::read_to_string(path).map_err(|source| ForeignError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads one clip folder (`<robot>.calib.json` + `<robot>.jsonl` per robot, `gt.csv`).
pub fn load_clip(dir: &Path) -> Result<Clip, ForeignError> {
    let entries = std::fs::read_dir(dir).map_err(|source| ForeignError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut ids: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_suffix(".calib.json"))
                .map(str::to_owned)
        })
        .collect();
    ids.sort();
    if ids.is_empty() {
        return Err(format_err(dir.display().to_string(), "no *.calib.json"));
    }
    let mut robots = Vec::new();
    for id in ids {
        let cp = dir.join(format!("{id}.calib.json"));
        let calib = parse_calib(&read(&cp)?, &cp.display().to_string())?;
        if calib.robot != id {
            return Err(format_err(
                cp.display().to_string(),
                format!("robot {:?} in a file named for {id:?}", calib.robot),
            ));
        }
        let fp = dir.join(format!("{id}.jsonl"));
        let frames = parse_frames(&read(&fp)?, &fp.display().to_string())?;
        let kind = if calib.position[2] > 1.0 {
            RobotKind::Drone
        } else {
            RobotKind::Ground
        };
        robots.push(ClipRobot {
            calib,
            frames,
            kind,
        });
    }
    let gp = dir.join("gt.csv");
    let truth = parse_truth(&read(&gp)?, &gp.display().to_string())?;
    let name = |p: &Path| p.file_name().and_then(|n| n.to_str()).map(str::to_owned);
    let here = name(dir).unwrap_or_default();
    let (scenario, seed) = match here.strip_prefix("seed").and_then(|s| s.parse().ok()) {
        Some(seed) => (dir.parent().and_then(name).unwrap_or_default(), Some(seed)),
        None => (here, None),
    };
    Ok(Clip {
        radius_m: radius_from_name(&scenario),
        scenario,
        seed,
        robots,
        truth,
    })
}

/// The clip folders under a data folder: `<scenario>/seed<k>/` for scenarios named
/// `r<radius>...` (the calibration clip is not for evaluation), sorted by scenario then seed,
/// keeping `seeds` only when given. Also accepts a scenario folder or a clip folder itself.
pub fn list_clips(
    data: &Path,
    seeds: Option<&[u64]>,
) -> Result<Vec<(String, u64, PathBuf)>, ForeignError> {
    let subdirs = |p: &Path| -> Result<Vec<PathBuf>, ForeignError> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(p)
            .map_err(|source| ForeignError::Io {
                path: p.to_path_buf(),
                source,
            })?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        v.sort();
        Ok(v)
    };
    let seed_of =
        |p: &Path| -> Option<u64> { p.file_name()?.to_str()?.strip_prefix("seed")?.parse().ok() };
    let name = |p: &Path| {
        p.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_owned()
    };
    let keep = |s: u64| seeds.is_none_or(|l| l.contains(&s));
    let mut out = Vec::new();
    if let Some(s) = seed_of(data) {
        let scen = data.parent().map(name).unwrap_or_default();
        if keep(s) {
            out.push((scen, s, data.to_path_buf()));
        }
        return Ok(out);
    }
    let mut scenario_dirs = Vec::new();
    if radius_from_name(&name(data)).is_some() {
        scenario_dirs.push(data.to_path_buf());
    } else {
        for d in subdirs(data)? {
            if radius_from_name(&name(&d)).is_some() {
                scenario_dirs.push(d);
            }
        }
    }
    for sd in scenario_dirs {
        for c in subdirs(&sd)? {
            if let Some(s) = seed_of(&c)
                && keep(s)
            {
                out.push((name(&sd), s, c));
            }
        }
    }
    if out.is_empty() {
        return Err(format_err(
            data.display().to_string(),
            "no <scenario>/seed<k>/ clip folders (scenarios are named r<radius>...)",
        ));
    }
    Ok(out)
}

/// One row of the README's reference table (mean ± sample sd over its seeds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceRow {
    /// Scenario folder name.
    pub scenario: String,
    /// `raw`, `paper` or `stonesoup`.
    pub tracker: String,
    /// RMSE / radius, %: (mean, sd).
    pub rmse_r_pct: (f64, f64),
    /// Largest error, m.
    pub max_err_m: (f64, f64),
    /// Mean error, m.
    pub mean_err_m: (f64, f64),
    /// Area covered, %.
    pub area_pct: (f64, f64),
}

/// The reference figures of the README's table `| scenario | tracker | RMSE/r % | max err m |
/// mean err m | area % |` (cells `mean ± sd`); other lines are ignored.
pub fn parse_reference_table(readme: &str) -> Vec<ReferenceRow> {
    let pm = |s: &str| -> Option<(f64, f64)> {
        let (a, b) = s.split_once('±')?;
        Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
    };
    readme
        .lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l
                .trim()
                .strip_prefix('|')?
                .strip_suffix('|')?
                .split('|')
                .collect();
            let [scen, tracker, a, b, c, d] = cells[..] else {
                return None;
            };
            radius_from_name(scen.trim())?;
            Some(ReferenceRow {
                scenario: scen.trim().to_owned(),
                tracker: tracker.trim().to_owned(),
                rmse_r_pct: pm(a)?,
                max_err_m: pm(b)?,
                mean_err_m: pm(c)?,
                area_pct: pm(d)?,
            })
        })
        .collect()
}

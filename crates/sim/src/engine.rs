//! The scenario engine: motion, visibility, projection and noise, producing protocol messages.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use sarmap_body::{
    Articulation, BodyJoints, BodyModel, Posture, body_joints, body_to_world, to_world,
};
use sarmap_body::{Joint, SplitMix64};
use sarmap_geometry::{Distortion, GeometryError, Homography, PinholeCamera};
use sarmap_protocol as proto;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::scenario::{
    Activity, CameraSpec, Motion, Occluder, RobotSpec, Scenario, TargetKind, TargetSpec, World,
};

/// How often camera models are re-published, seconds (late joiners pick them up).
pub const CAMERA_INFO_PERIOD_S: f64 = 5.0;
/// Rate of the stored ground-truth samples, Hz.
pub const TRUTH_RATE_HZ: f64 = 50.0;
/// Latency of pose messages from capture to delivery, ms.
pub const POSE_LATENCY_MS: f64 = 10.0;

/// One generated run: time-ordered messages and the ground truth behind them.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRun {
    /// Scenario name.
    pub scenario: String,
    /// Mission id for key expressions.
    pub mission: String,
    /// Seed used.
    pub seed: u64,
    /// Start of the run, ns since the Unix epoch.
    pub start_ns: i64,
    /// End of the run, ns.
    pub end_ns: i64,
    /// `(delivery_ns, message)` sorted by delivery time: delivery = capture (`stamp_ns` inside the
    /// message) + the camera's latency, i.e. the time a base station would receive it.
    pub messages: Vec<(i64, proto::Message)>,
    /// Ground truth.
    pub truth: Truth,
}

/// Ground truth of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Per target id.
    pub targets: BTreeMap<String, TargetTruth>,
    /// Per robot id: true body poses.
    pub robots: BTreeMap<String, Vec<RobotTruthSample>>,
    /// Terrain markers: id -> true centre.
    pub markers: BTreeMap<String, [f64; 3]>,
}

/// Ground truth of one target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetTruth {
    /// `ball` or `person`.
    pub kind: String,
    /// Person activity, when a person.
    pub activity: Option<Activity>,
    /// Samples at [`TRUTH_RATE_HZ`].
    pub samples: Vec<TruthSample>,
}

/// One truth sample of a target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthSample {
    /// Time, ns since the Unix epoch.
    pub t_ns: i64,
    /// Ground position under the target centre (x, y) and the ground height z, ENU metres.
    pub position: [f64; 3],
    /// Heading, radians from +x.
    pub yaw: f64,
}

/// One true robot pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotTruthSample {
    /// Time, ns.
    pub t_ns: i64,
    /// Body origin, ENU metres.
    pub position: [f64; 3],
    /// Body -> ENU rotation, `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

impl TargetTruth {
    /// Linearly interpolated position at `t_ns` (clamped to the sampled span).
    pub fn position_at(&self, t_ns: i64) -> Option<[f64; 3]> {
        let s = &self.samples;
        let first = s.first()?;
        if t_ns <= first.t_ns {
            return Some(first.position);
        }
        let i = s.partition_point(|x| x.t_ns <= t_ns);
        if i >= s.len() {
            return s.last().map(|x| x.position);
        }
        let (a, b) = (&s[i - 1], &s[i]);
        let w = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns).max(1) as f64;
        Some(std::array::from_fn(|k| {
            a.position[k] + w * (b.position[k] - a.position[k])
        }))
    }
}

impl Truth {
    /// Position of a target at a time.
    pub fn position_at(&self, target: &str, t_ns: i64) -> Option<[f64; 3]> {
        self.targets.get(target)?.position_at(t_ns)
    }
}

impl SimRun {
    /// Only the messages of the given robots (truth unchanged): single-robot evaluation.
    pub fn filter_robots(&self, robots: &[&str]) -> SimRun {
        let mut r = self.clone();
        r.messages.retain(|(_, m)| robots.contains(&m.robot()));
        r
    }

    /// The same run shifted in time by `dt_ns`, with frame numbers advanced by `frame_offset`
    /// (for looping a run into an endless mission).
    pub fn shifted(&self, dt_ns: i64, frame_offset: u64) -> SimRun {
        let mut r = self.clone();
        r.start_ns += dt_ns;
        r.end_ns += dt_ns;
        for (t, m) in r.messages.iter_mut() {
            *t += dt_ns;
            restamp(m, dt_ns, frame_offset);
        }
        for t in r.truth.targets.values_mut() {
            for s in t.samples.iter_mut() {
                s.t_ns += dt_ns;
            }
        }
        for v in r.truth.robots.values_mut() {
            for s in v.iter_mut() {
                s.t_ns += dt_ns;
            }
        }
        r
    }

    /// Largest frame number in the run (+1): the offset for the next loop.
    pub fn frame_span(&self) -> u64 {
        self.messages
            .iter()
            .filter_map(|(_, m)| match m {
                proto::Message::Detections(d) => Some(d.frame),
                proto::Message::MarkerSighting(s) => Some(s.frame),
                _ => None,
            })
            .max()
            .map_or(0, |f| f + 1)
    }
}

/// Shifts a message's capture time and frame number.
pub fn restamp(m: &mut proto::Message, dt_ns: i64, frame_offset: u64) {
    match m {
        proto::Message::Camera(c) => c.stamp_ns += dt_ns,
        proto::Message::Pose(p) => p.stamp_ns += dt_ns,
        proto::Message::Detections(d) => {
            d.stamp_ns += dt_ns;
            d.frame += frame_offset;
        }
        proto::Message::MarkerDrop(d) => d.stamp_ns += dt_ns,
        proto::Message::MarkerSighting(s) => {
            s.stamp_ns += dt_ns;
            s.frame += frame_offset;
        }
        proto::Message::MarkerRange(r) => r.stamp_ns += dt_ns,
    }
}

/// The camera model of a camera spec.
pub fn camera_model(c: &CameraSpec) -> Result<PinholeCamera, GeometryError> {
    let d = c.distortion;
    let dist = Distortion {
        k1: d[0],
        k2: d[1],
        p1: d[2],
        p2: d[3],
        k3: d[4],
    };
    let base = match (&c.intrinsics, c.hfov_deg) {
        (Some(k), _) => PinholeCamera::ideal(c.width, c.height, k.fx, k.fy, k.cx, k.cy)?,
        (None, Some(h)) => PinholeCamera::from_hfov(c.width, c.height, h.to_radians())?,
        (None, None) => PinholeCamera::from_hfov(c.width, c.height, 60f64.to_radians())?,
    };
    PinholeCamera::new(c.width, c.height, base.intrinsics, dist)
}

/// Camera optical frame -> body (FLU) transform of a mount.
pub fn camera_to_body(c: &CameraSpec) -> Isometry3<f64> {
    // Optical z (forward) = body x, optical x (right) = body -y, optical y (down) = body -z.
    let base =
        nalgebra::Rotation3::from_basis_unchecked(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), c.mount.yaw_deg.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), c.mount.pitch_down_deg.to_radians())
        * UnitQuaternion::from_rotation_matrix(&base);
    Isometry3::from_parts(Translation3::from(Vector3::from(c.mount.translation)), r)
}

/// Stable 64-bit FNV-1a hash: independent random streams per robot/camera/target.
fn hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn rng_for(seed: u64, what: &str) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ hash(what))
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Smooth pseudo-random signal in about [-1, 1]: three sinusoids of random low frequencies.
#[derive(Debug, Clone)]
struct Smooth([(f64, f64); 3]);

impl Smooth {
    fn new(rng: &mut ChaCha8Rng, f_lo: f64, f_hi: f64) -> Self {
        Smooth(std::array::from_fn(|_| {
            (
                rng.random_range(f_lo..f_hi),
                rng.random_range(0.0..std::f64::consts::TAU),
            )
        }))
    }
    fn at(&self, t: f64) -> f64 {
        self.0
            .iter()
            .map(|(f, p)| (std::f64::consts::TAU * f * t + p).sin())
            .sum::<f64>()
            / 2.0
    }
}

/// Position and heading of a motion at `t` seconds from the start.
pub fn motion_at(m: &Motion, t: f64) -> (Point3<f64>, f64) {
    match m {
        Motion::Static { position, yaw_deg } => (Point3::from(*position), yaw_deg.to_radians()),
        Motion::Circle {
            center,
            radius_m,
            rpm,
            ccw,
            phase_deg,
            z,
        } => {
            let sign = if *ccw { 1.0 } else { -1.0 };
            let a = phase_deg.to_radians() + sign * rpm / 60.0 * std::f64::consts::TAU * t;
            let p = Point3::new(
                center[0] + radius_m * a.cos(),
                center[1] + radius_m * a.sin(),
                *z,
            );
            (p, a + sign * std::f64::consts::FRAC_PI_2)
        }
        Motion::Waypoints {
            points,
            speed_mps,
            looped,
            dwell_s,
        } => path_at(points, *speed_mps, *looped, *dwell_s, t),
        Motion::Lawnmower {
            min,
            max,
            spacing_m,
            z,
            speed_mps,
        } => {
            let pts = lawnmower(*min, *max, *spacing_m, *z);
            path_at(&pts, *speed_mps, true, 0.0, t)
        }
    }
}

/// Waypoints of a lawnmower sweep (lines along x, stepping in y).
pub fn lawnmower(min: [f64; 2], max: [f64; 2], spacing: f64, z: f64) -> Vec<[f64; 3]> {
    let mut pts = Vec::new();
    let n = ((max[1] - min[1]) / spacing).floor() as usize + 1;
    for i in 0..n.min(10_000) {
        let y = min[1] + i as f64 * spacing;
        let (a, b) = if i % 2 == 0 {
            (min[0], max[0])
        } else {
            (max[0], min[0])
        };
        pts.push([a, y, z]);
        pts.push([b, y, z]);
    }
    pts
}

fn path_at(
    points: &[[f64; 3]],
    speed: f64,
    looped: bool,
    dwell: f64,
    t: f64,
) -> (Point3<f64>, f64) {
    let p = |i: usize| Point3::from(points[i]);
    if points.len() < 2 {
        return (p(0), 0.0);
    }
    let n = points.len();
    let segs: Vec<(usize, usize)> = if looped {
        (0..n).map(|i| (i, (i + 1) % n)).collect()
    } else {
        (0..n - 1).map(|i| (i, i + 1)).collect()
    };
    let total: f64 = segs
        .iter()
        .map(|(a, b)| (p(*b) - p(*a)).norm() / speed + dwell)
        .sum();
    let mut tt = if looped && total > 0.0 {
        t.rem_euclid(total)
    } else {
        t
    };
    let heading = |a: usize, b: usize| {
        let d = p(b) - p(a);
        d.y.atan2(d.x)
    };
    for (a, b) in &segs {
        let len = (p(*b) - p(*a)).norm();
        let dur = len / speed;
        if tt <= dur {
            let w = if dur > 0.0 { tt / dur } else { 1.0 };
            return (p(*a) + (p(*b) - p(*a)) * w, heading(*a, *b));
        }
        tt -= dur;
        if tt <= dwell {
            return (p(*b), heading(*a, *b));
        }
        tt -= dwell;
    }
    let (a, b) = segs[segs.len() - 1];
    (p(b), heading(a, b))
}

fn segment_blocked(occ: &[Occluder], a: &Point3<f64>, b: &Point3<f64>) -> bool {
    occ.iter().any(|o| match o {
        Occluder::Box { min, max } => {
            let d = b - a;
            let (mut t0, mut t1) = (0.0f64, 0.98f64);
            for k in 0..3 {
                if d[k].abs() < 1e-12 {
                    if a[k] < min[k] || a[k] > max[k] {
                        return false;
                    }
                } else {
                    let (u, v) = ((min[k] - a[k]) / d[k], (max[k] - a[k]) / d[k]);
                    t0 = t0.max(u.min(v));
                    t1 = t1.min(u.max(v));
                }
            }
            t0 <= t1
        }
        Occluder::Cylinder {
            center,
            radius_m,
            z_min,
            z_max,
        } => {
            let d = b - a;
            let (ox, oy) = (a.x - center[0], a.y - center[1]);
            let qa = d.x * d.x + d.y * d.y;
            let qb = 2.0 * (ox * d.x + oy * d.y);
            let qc = ox * ox + oy * oy - radius_m * radius_m;
            let (t0, t1) = if qa < 1e-12 {
                if qc > 0.0 {
                    return false;
                }
                (0.0, 0.98)
            } else {
                let disc = qb * qb - 4.0 * qa * qc;
                if disc < 0.0 {
                    return false;
                }
                let s = disc.sqrt();
                (
                    ((-qb - s) / (2.0 * qa)).max(0.0),
                    ((-qb + s) / (2.0 * qa)).min(0.98),
                )
            };
            if t0 > t1 {
                return false;
            }
            let (za, zb) = (a.z + d.z * t0, a.z + d.z * t1);
            za.max(zb) >= *z_min && za.min(zb) <= *z_max
        }
    })
}

struct RobotState {
    nominal: Isometry3<f64>,
    truth: Isometry3<f64>,
}

struct RobotSim<'a> {
    spec: &'a RobotSpec,
    wobble: [Smooth; 3],
    jitter: [Smooth; 3],
    bias: [Smooth; 3],
}

impl<'a> RobotSim<'a> {
    fn new(spec: &'a RobotSpec, seed: u64) -> Self {
        let mut rng = rng_for(seed, &format!("robot/{}/motion", spec.id));
        let mut s3 =
            |lo, hi| -> [Smooth; 3] { std::array::from_fn(|_| Smooth::new(&mut rng, lo, hi)) };
        let wobble = s3(0.05, 0.4);
        let jitter = s3(0.2, 1.5);
        let bias = s3(0.005, 0.03);
        RobotSim {
            spec,
            wobble,
            jitter,
            bias,
        }
    }

    fn state(&self, t: f64) -> RobotState {
        let (p, yaw) = motion_at(&self.spec.motion, t);
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        let nominal = Isometry3::from_parts(Translation3::from(p.coords), rot);
        let truth = match &self.spec.hover {
            None => nominal,
            Some(h) => {
                let dp = Vector3::new(
                    self.wobble[0].at(t),
                    self.wobble[1].at(t),
                    0.5 * self.wobble[2].at(t),
                ) * h.wobble_m;
                let j = h.jitter_deg.to_radians();
                let dr = UnitQuaternion::from_euler_angles(
                    self.jitter[0].at(t) * j,
                    self.jitter[1].at(t) * j,
                    self.jitter[2].at(t) * h.yaw_jitter_deg.to_radians(),
                );
                Isometry3::from_parts(Translation3::from(p.coords + dp), rot * dr)
            }
        };
        RobotState { nominal, truth }
    }
}

fn pose_source(s: &str) -> Result<proto::PoseSource, SimError> {
    use proto::PoseSource as P;
    Ok(match s {
        "gps" => P::Gps,
        "vo" => P::Vo,
        "mocap" => P::Mocap,
        "static" => P::Static,
        "known_size" => P::KnownSize,
        "fused" => P::Fused,
        "sim" => P::Sim,
        "vo_gps" => P::VoGps,
        other => {
            return Err(SimError::Invalid {
                field: "pose.source".into(),
                reason: format!(
                    "unknown source {other:?} (gps, vo, vo_gps, mocap, static, known_size, fused, sim)"
                ),
            });
        }
    })
}

fn quat(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

fn transform(iso: &Isometry3<f64>) -> proto::Transform {
    proto::Transform {
        translation: iso.translation.vector.into(),
        rotation: quat(&iso.rotation),
    }
}

/// Ground homography of a camera at a pose, fitted like an on-site calibration: a grid of floor
/// points projected through the (possibly distorted) camera, then a least-squares homography.
pub fn calibrate_homography(
    cam: &PinholeCamera,
    cam_to_world: &Isometry3<f64>,
    world: &World,
) -> Result<Homography, SimError> {
    let inv = cam_to_world.inverse();
    let (hx, hy) = (world.size_m[0] / 2.0, world.size_m[1] / 2.0);
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    let n = 41;
    for i in 0..n {
        for j in 0..n {
            let x = -hx + 2.0 * hx * i as f64 / (n - 1) as f64;
            let y = -hy + 2.0 * hy * j as f64 / (n - 1) as f64;
            let pc = inv * Point3::new(x, y, world.ground_z_m);
            if pc.z < 0.2 {
                continue;
            }
            if let Some(px) = cam.project(&pc)
                && cam.contains(&px)
            {
                src.push(px);
                dst.push(Point2::new(x, y));
            }
        }
    }
    Homography::from_correspondences(&src, &dst).map_err(|e| SimError::Calibration {
        reason: format!("{} floor points visible: {e}", src.len()),
    })
}

struct Observation {
    det: proto::Detection,
}

/// A person's world joints at time t.
fn person_joints(
    model: &BodyModel,
    base: &Articulation,
    activity: Activity,
    pos: &Point3<f64>,
    yaw: f64,
    t: f64,
) -> BodyJoints {
    let mut art = base.clone();
    if activity == Activity::Walking {
        let s = (std::f64::consts::TAU * 0.9 * t).sin();
        let a = 25f64.to_radians();
        art.hip_flexion = [a * s, -a * s];
        art.knee_flexion = [a * 0.8 * (1.0 - s).max(0.0), a * 0.8 * (1.0 + s).max(0.0)];
        art.arm_flexion = [-a * 0.8 * s, a * 0.8 * s];
    }
    let local = body_joints(model, &art);
    to_world(&local, &body_to_world(pos.x, pos.y, pos.z, yaw))
}

fn clip_box(b: [f64; 4], w: f64, h: f64) -> Option<(proto::BBox, f64)> {
    let area = (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0);
    let c = [
        b[0].clamp(0.0, w),
        b[1].clamp(0.0, h),
        b[2].clamp(0.0, w),
        b[3].clamp(0.0, h),
    ];
    let carea = (c[2] - c[0]) * (c[3] - c[1]);
    (c[2] > c[0] && c[3] > c[1] && area > 0.0).then(|| {
        (
            proto::BBox {
                x_min: c[0],
                y_min: c[1],
                x_max: c[2],
                y_max: c[3],
            },
            carea / area,
        )
    })
}

struct CamCtx<'a> {
    spec: &'a CameraSpec,
    cam: PinholeCamera,
    cam_to_world: Isometry3<f64>,
    occluders: &'a [Occluder],
}

impl CamCtx<'_> {
    fn visible_point(&self, p: &Point3<f64>, target_xy: (f64, f64)) -> bool {
        let c = Point3::from(self.cam_to_world.translation.vector);
        !segment_blocked(self.occluders, &c, p)
            && !self
                .spec
                .blocked_sectors
                .iter()
                .any(|s| s.contains(target_xy.0, target_xy.1))
    }

    fn ball(
        &self,
        rng: &mut ChaCha8Rng,
        center: &Point3<f64>,
        radius: f64,
        class: &str,
    ) -> Option<Observation> {
        let inv = self.cam_to_world.inverse();
        let pc = inv * center;
        if pc.z < 0.1 || !self.visible_point(center, (center.x, center.y)) {
            return None;
        }
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        // Silhouette extremes: the sphere's rim seen along the camera's x and y axes.
        for d in [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y()] {
            let px = self.cam.project(&(pc + d * radius))?;
            b = [
                b[0].min(px.x),
                b[1].min(px.y),
                b[2].max(px.x),
                b[3].max(px.y),
            ];
        }
        let (w, h) = (self.cam.width as f64, self.cam.height as f64);
        let sp = self.spec;
        let (cx, cy) = (
            (b[0] + b[2]) / 2.0 + sp.pixel_sigma_px * normal(rng),
            (b[1] + b[3]) / 2.0 + sp.pixel_sigma_px * normal(rng),
        );
        let bw = (b[2] - b[0]) * (1.0 + sp.box_jitter * normal(rng)).max(0.3);
        let bh = (b[3] - b[1]) * (1.0 + sp.box_jitter * normal(rng)).max(0.3);
        let (bbox, frac) = clip_box(
            [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0],
            w,
            h,
        )?;
        if frac < 0.5 || bbox.width().min(bbox.height()) < sp.min_box_px {
            return None;
        }
        let score = (0.9 - 0.4 * (1.0 - frac) + 0.05 * normal(rng)).clamp(0.3, 0.99);
        Some(Observation {
            det: proto::Detection {
                class: class.to_string(),
                class_id: Some(32),
                score,
                bbox,
                obb: None,
                keypoints: None,
            },
        })
    }

    fn person(
        &self,
        rng: &mut ChaCha8Rng,
        joints: &BodyJoints,
        yaw: f64,
        lying: bool,
    ) -> Option<Observation> {
        let inv = self.cam_to_world.inverse();
        let cam_c = Point3::from(self.cam_to_world.translation.vector);
        let (w, h) = (self.cam.width as f64, self.cam.height as f64);
        let sp = self.spec;
        let hip = (joints.joints[Joint::LeftHip.index()].coords
            + joints.joints[Joint::RightHip.index()].coords)
            / 2.0;
        let facing = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
        let left = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        let mut kps: Vec<Option<proto::Keypoint>> = vec![None; proto::COCO_KEYPOINTS];
        let mut visible = 0usize;
        let mut any_unblocked = false;
        for (i, p) in joints
            .joints
            .iter()
            .chain(std::iter::once(&joints.head_top))
            .enumerate()
        {
            let pc = inv * p;
            if pc.z < 0.1 {
                continue;
            }
            let Some(px) = self.cam.project(&pc) else {
                continue;
            };
            b = [
                b[0].min(px.x),
                b[1].min(px.y),
                b[2].max(px.x),
                b[3].max(px.y),
            ];
            if i >= proto::COCO_KEYPOINTS {
                continue;
            }
            let unblocked = self.visible_point(p, (hip.x, hip.y));
            any_unblocked |= unblocked;
            let to_cam = cam_c - p;
            let horiz = Vector3::new(to_cam.x, to_cam.y, 0.0);
            let hn = horiz.norm() / to_cam.norm().max(1e-9);
            let dir = horiz.try_normalize(1e-9).unwrap_or(Vector3::zeros());
            // Self-occlusion only matters for oblique views; from overhead every joint shows
            // (except the face of a person lying face down, not modelled).
            let hidden_self = !lying && hn > 0.3 && {
                let joint = Joint::from_index(i).unwrap_or(Joint::Nose);
                let side = if i % 2 == 1 && i <= 16 { left } else { -left };
                match joint {
                    Joint::Nose | Joint::LeftEye | Joint::RightEye => facing.dot(&dir) < -0.3,
                    Joint::LeftEar | Joint::RightEar => side.dot(&dir) < -0.6,
                    _ => side.dot(&dir) < -0.7 && rng.random::<f64>() < 0.5,
                }
            };
            let jx = px.x + sp.pixel_sigma_px * normal(rng);
            let jy = px.y + sp.pixel_sigma_px * normal(rng);
            if unblocked && !hidden_self && (0.0..=w).contains(&jx) && (0.0..=h).contains(&jy) {
                kps[i] = Some(proto::Keypoint(jx, jy, rng.random_range(0.55..0.98)));
                visible += 1;
            }
        }
        if !any_unblocked || visible < 4 {
            return None;
        }
        let pad = 0.05 * (b[2] - b[0]).max(b[3] - b[1]);
        let bw = (b[2] - b[0] + 2.0 * pad) * (1.0 + sp.box_jitter * normal(rng)).max(0.3);
        let bh = (b[3] - b[1] + 2.0 * pad) * (1.0 + sp.box_jitter * normal(rng)).max(0.3);
        let (cx, cy) = (
            (b[0] + b[2]) / 2.0 + sp.pixel_sigma_px * normal(rng),
            (b[1] + b[3]) / 2.0 + sp.pixel_sigma_px * normal(rng),
        );
        let (bbox, frac) = clip_box(
            [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0],
            w,
            h,
        )?;
        if frac < 0.3 || bbox.width().min(bbox.height()) < sp.min_box_px {
            return None;
        }
        let score = (0.5 + 0.4 * visible as f64 / 17.0 + 0.05 * normal(rng)).clamp(0.3, 0.99);
        Some(Observation {
            det: proto::Detection {
                class: "person".into(),
                class_id: Some(0),
                score,
                bbox,
                obb: None,
                keypoints: Some(kps),
            },
        })
    }
}

enum TargetModel {
    Ball {
        radius: f64,
        class: String,
    },
    Person {
        model: BodyModel,
        articulation: Articulation,
        activity: Activity,
    },
}

fn target_model(t: &TargetSpec, seed: u64) -> TargetModel {
    match &t.kind {
        TargetKind::Ball { diameter_m, class } => TargetModel::Ball {
            radius: diameter_m / 2.0,
            class: class.clone(),
        },
        TargetKind::Person { height_m, posture } => {
            let p = match posture {
                Activity::Standing | Activity::Walking => Posture::Standing,
                Activity::Sitting => Posture::Sitting,
                Activity::Lying => Posture::Lying,
            };
            let mut r = SplitMix64::new(seed ^ hash(&t.id));
            let articulation = if *posture == Activity::Walking {
                Articulation::neutral(p)
            } else {
                Articulation::random(p, &mut r)
            };
            TargetModel::Person {
                model: BodyModel::standard(*height_m),
                articulation,
                activity: *posture,
            }
        }
    }
}

fn ns(start_ns: i64, t: f64) -> i64 {
    start_ns + (t * 1e9).round() as i64
}

impl Scenario {
    /// Generates the full run for a seed: every message the robots would publish and the truth.
    pub fn generate(&self, seed: u64) -> Result<SimRun, SimError> {
        self.check()?;
        let world = &self.world;
        let mut out: Vec<(i64, u64, proto::Message)> = Vec::new();
        let mut seq = 0u64;
        let mut push = |out: &mut Vec<(i64, u64, proto::Message)>, t: i64, m: proto::Message| {
            out.push((t, seq, m));
            seq += 1;
        };
        let start = self.start_ns;
        let targets: Vec<(&TargetSpec, TargetModel)> = self
            .targets
            .iter()
            .map(|t| (t, target_model(t, seed)))
            .collect();
        let target_at = |t: &TargetSpec, tm: &TargetModel, ts: f64| {
            let (p, yaw) = motion_at(&t.motion, ts);
            let gz = world.ground_z(p.x, p.y);
            let center = match tm {
                TargetModel::Ball { radius, .. } => Point3::new(p.x, p.y, gz + radius),
                TargetModel::Person { .. } => Point3::new(p.x, p.y, gz),
            };
            (center, yaw, gz)
        };
        let mut truth = Truth::default();
        let n_truth = (self.duration_s * TRUTH_RATE_HZ).floor() as usize + 1;
        for (t, tm) in &targets {
            let samples = (0..n_truth)
                .map(|k| {
                    let ts = k as f64 / TRUTH_RATE_HZ;
                    let (c, yaw, gz) = target_at(t, tm, ts);
                    TruthSample {
                        t_ns: ns(start, ts),
                        position: [c.x, c.y, gz],
                        yaw,
                    }
                })
                .collect();
            let (kind, activity) = match &t.kind {
                TargetKind::Ball { .. } => ("ball", None),
                TargetKind::Person { posture, .. } => ("person", Some(*posture)),
            };
            truth.targets.insert(
                t.id.clone(),
                TargetTruth {
                    kind: kind.into(),
                    activity,
                    samples,
                },
            );
        }
        for m in &self.markers {
            let z = world.ground_z(m.position[0], m.position[1]) + m.diameter_m / 2.0;
            truth
                .markers
                .insert(m.id.clone(), [m.position[0], m.position[1], z]);
        }
        let sims: Vec<RobotSim> = self.robots.iter().map(|r| RobotSim::new(r, seed)).collect();
        for rs in &sims {
            let r = rs.spec;
            let samples = (0..n_truth)
                .map(|k| {
                    let ts = k as f64 / TRUTH_RATE_HZ;
                    let s = rs.state(ts);
                    RobotTruthSample {
                        t_ns: ns(start, ts),
                        position: s.truth.translation.vector.into(),
                        orientation: quat(&s.truth.rotation),
                    }
                })
                .collect();
            truth.robots.insert(r.id.clone(), samples);
            // Pose reports.
            if r.pose.rate_hz > 0.0 {
                let source = pose_source(&r.pose.source)?;
                let mut rng = rng_for(seed, &format!("robot/{}/pose", r.id));
                let n = (self.duration_s * r.pose.rate_hz).floor() as usize + 1;
                let pr = &r.pose;
                for k in 0..n {
                    let ts = k as f64 / r.pose.rate_hz;
                    let st = rs.state(ts);
                    let base = if pr.nominal { st.nominal } else { st.truth };
                    let bias = Vector3::new(
                        rs.bias[0].at(ts),
                        rs.bias[1].at(ts),
                        0.5 * rs.bias[2].at(ts),
                    ) * pr.position_bias_m;
                    let white = Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng))
                        * pr.position_sigma_m;
                    let pos = base.translation.vector + bias + white;
                    let a = pr.attitude_sigma_deg.to_radians();
                    let dq = UnitQuaternion::from_euler_angles(
                        a * normal(&mut rng),
                        a * normal(&mut rng),
                        a * normal(&mut rng),
                    );
                    let q = base.rotation * dq;
                    let pv = (pr.position_sigma_m.powi(2) + pr.position_bias_m.powi(2)).max(1e-6);
                    let av = (a * a).max(1e-8);
                    let mut cov = vec![0.0; 36];
                    for i in 0..6 {
                        cov[i * 7] = if i < 3 { pv } else { av };
                    }
                    let stamp = ns(start, ts);
                    let height_agl_m = pr.height_agl.then(|| pos.z - world.ground_z(pos.x, pos.y));
                    let msg = proto::Message::Pose(proto::RobotPose {
                        v: proto::PROTOCOL_VERSION,
                        robot: r.id.clone(),
                        stamp_ns: stamp,
                        position_enu: Some(pos.into()),
                        geodetic: None,
                        height_agl_m,
                        orientation: quat(&q),
                        covariance: Some(cov),
                        source,
                        fix: (source == proto::PoseSource::Gps).then_some(proto::GpsFix {
                            quality: 1,
                            satellites: 12,
                            hdop: 0.9,
                        }),
                        quality: None,
                    });
                    push(&mut out, stamp + (POSE_LATENCY_MS * 1e6) as i64, msg);
                }
            }
            for c in &r.cameras {
                let cam = camera_model(c).map_err(|e| SimError::Invalid {
                    field: format!("{}.{}", r.id, c.id),
                    reason: e.to_string(),
                })?;
                let c2b = camera_to_body(c);
                let homography = if c.homography {
                    let nominal = rs.state(0.0).nominal * c2b;
                    Some(calibrate_homography(&cam, &nominal, world)?)
                } else {
                    None
                };
                let info = |ts: f64| {
                    proto::Message::Camera(proto::CameraInfo {
                        v: proto::PROTOCOL_VERSION,
                        robot: r.id.clone(),
                        camera: c.id.clone(),
                        stamp_ns: ns(start, ts),
                        width: c.width,
                        height: c.height,
                        intrinsics: proto::Intrinsics {
                            fx: cam.intrinsics.fx,
                            fy: cam.intrinsics.fy,
                            cx: cam.intrinsics.cx,
                            cy: cam.intrinsics.cy,
                            skew: cam.intrinsics.skew,
                        },
                        distortion: proto::Distortion {
                            k1: cam.distortion.k1,
                            k2: cam.distortion.k2,
                            p1: cam.distortion.p1,
                            p2: cam.distortion.p2,
                            k3: cam.distortion.k3,
                        },
                        camera_to_body: transform(&c2b),
                        ground_homography: homography
                            .as_ref()
                            .map(|h| std::array::from_fn(|i| std::array::from_fn(|j| h.m[(i, j)]))),
                        ground_z_m: world.ground_z_m,
                    })
                };
                let mut ti = 0.0;
                while ti < self.duration_s {
                    push(&mut out, ns(start, ti), info(ti));
                    ti += CAMERA_INFO_PERIOD_S;
                }
                let mut rng = rng_for(seed, &format!("robot/{}/camera/{}", r.id, c.id));
                let latency = (c.latency_ms * 1e6) as i64;
                let n = (self.duration_s * c.rate_hz).floor() as u64;
                // Start after the first camera info so consumers know the model.
                let phase = 0.001 + rng.random_range(0.0..1.0 / c.rate_hz);
                let fp_dist = (c.false_positives_per_frame > 0.0)
                    .then(|| Poisson::new(c.false_positives_per_frame).ok())
                    .flatten();
                let fp_class = targets
                    .first()
                    .map(|(_, tm)| match tm {
                        TargetModel::Ball { class, .. } => class.clone(),
                        TargetModel::Person { .. } => "person".to_string(),
                    })
                    .unwrap_or_else(|| "person".to_string());
                for k in 0..n {
                    let ts = phase + k as f64 / c.rate_hz;
                    if ts >= self.duration_s {
                        break;
                    }
                    let st = rs.state(ts);
                    let ctx = CamCtx {
                        spec: c,
                        cam,
                        cam_to_world: st.truth * c2b,
                        occluders: &self.occluders,
                    };
                    let mut dets = Vec::new();
                    for (t, tm) in &targets {
                        let (center, yaw, _) = target_at(t, tm, ts);
                        let obs = match tm {
                            TargetModel::Ball { radius, class } => {
                                ctx.ball(&mut rng, &center, *radius, class)
                            }
                            TargetModel::Person {
                                model,
                                articulation,
                                activity,
                            } => {
                                let j =
                                    person_joints(model, articulation, *activity, &center, yaw, ts);
                                ctx.person(&mut rng, &j, yaw, *activity == Activity::Lying)
                            }
                        };
                        // Draw the miss even when not visible so the stream stays aligned.
                        let miss = rng.random::<f64>() < c.miss_rate;
                        if let Some(o) = obs
                            && !miss
                        {
                            dets.push(o.det);
                        }
                    }
                    if let Some(d) = &fp_dist {
                        let k = d.sample(&mut rng) as usize;
                        for _ in 0..k.min(20) {
                            let (w, h) = (c.width as f64, c.height as f64);
                            let s = rng.random_range(8.0..60.0f64).min(w / 2.0).min(h / 2.0);
                            let x = rng.random_range(0.0..(w - s));
                            let y = rng.random_range(0.0..(h - s));
                            dets.push(proto::Detection {
                                class: fp_class.clone(),
                                class_id: None,
                                score: rng.random_range(0.25..0.55),
                                bbox: proto::BBox {
                                    x_min: x,
                                    y_min: y,
                                    x_max: x + s,
                                    y_max: y + s,
                                },
                                obb: None,
                                keypoints: None,
                            });
                        }
                    }
                    let stamp = ns(start, ts);
                    // Terrain markers in view.
                    for m in &self.markers {
                        if ts < m.drop_s {
                            continue;
                        }
                        let mc = Point3::from(truth.markers[&m.id]);
                        if let Some(o) = ctx.ball(&mut rng, &mc, m.diameter_m / 2.0, "marker") {
                            push(
                                &mut out,
                                stamp + latency,
                                proto::Message::MarkerSighting(proto::MarkerSighting {
                                    v: proto::PROTOCOL_VERSION,
                                    robot: r.id.clone(),
                                    camera: c.id.clone(),
                                    stamp_ns: stamp,
                                    frame: k,
                                    image_width: c.width,
                                    image_height: c.height,
                                    marker: Some(m.id.clone()),
                                    score: o.det.score,
                                    bbox: o.det.bbox,
                                    occlusion: proto::Occlusion::default(),
                                }),
                            );
                        }
                    }
                    push(
                        &mut out,
                        stamp + latency,
                        proto::Message::Detections(proto::DetectionFrame {
                            v: proto::PROTOCOL_VERSION,
                            robot: r.id.clone(),
                            camera: c.id.clone(),
                            stamp_ns: stamp,
                            frame: k,
                            image_width: c.width,
                            image_height: c.height,
                            detections: dets,
                        }),
                    );
                }
            }
        }
        // Marker drops and drone-measured ranges.
        for m in &self.markers {
            let mut rng = rng_for(seed, &format!("marker/{}", m.id));
            let tp = truth.markers[&m.id];
            let stamp = ns(start, m.drop_s);
            push(
                &mut out,
                stamp + (POSE_LATENCY_MS * 1e6) as i64,
                proto::Message::MarkerDrop(proto::MarkerDrop {
                    v: proto::PROTOCOL_VERSION,
                    robot: m.robot.clone(),
                    marker: m.id.clone(),
                    stamp_ns: stamp,
                    diameter_m: m.diameter_m,
                    position_enu: Some([
                        tp[0] + m.drop_sigma_m * normal(&mut rng),
                        tp[1] + m.drop_sigma_m * normal(&mut rng),
                        tp[2],
                    ]),
                    geodetic: None,
                }),
            );
            let mut ts = m.drop_s + 1.0;
            while ts < self.duration_s {
                for rs in sims.iter().filter(|s| s.spec.id != m.robot) {
                    let Some(c) = rs.spec.cameras.first() else {
                        continue;
                    };
                    let cp = (rs.state(ts).truth * camera_to_body(c)).translation.vector;
                    let range = ((cp.x - tp[0]).powi(2) + (cp.y - tp[1]).powi(2)).sqrt();
                    let stamp = ns(start, ts);
                    push(
                        &mut out,
                        stamp + (POSE_LATENCY_MS * 1e6) as i64,
                        proto::Message::MarkerRange(proto::MarkerRange {
                            v: proto::PROTOCOL_VERSION,
                            robot: m.robot.clone(),
                            stamp_ns: stamp,
                            marker: m.id.clone(),
                            target_robot: rs.spec.id.clone(),
                            range_m: (range + m.range_sigma_m * normal(&mut rng)).max(0.0),
                            sigma_m: m.range_sigma_m,
                        }),
                    );
                }
                ts += 1.0;
            }
        }
        out.sort_by_key(|(t, s, _)| (*t, *s));
        Ok(SimRun {
            scenario: self.name.clone(),
            mission: self.mission.clone(),
            seed,
            start_ns: start,
            end_ns: ns(start, self.duration_s),
            messages: out.into_iter().map(|(t, _, m)| (t, m)).collect(),
            truth,
        })
    }
}

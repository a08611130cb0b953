//! Renders textured scenes with exact ground truth: a floor under a drone's downward camera
//! taking off, and a room with boxes for a ground robot's forward camera. Ray casting against
//! textured rectangles, no lighting: the images are exactly what the pinhole model predicts,
//! so the only errors left are the odometry's (and pixel quantisation).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::error::{VoError, positive};
use crate::image::GrayImage;
use crate::stereo::StereoRig;

/// A textured rectangle: `origin + a·u + b·v` for a in [0, size.0], b in [0, size.1].
#[derive(Debug, Clone, Copy, PartialEq)]
struct Quad {
    origin: Vector3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
    size: (f64, f64),
    seed: u64,
}

/// A set of textured rectangles.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    quads: Vec<Quad>,
}

fn hash(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51_afd7_ed55_8ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    x ^ (x >> 33)
}

fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Grey level of a texture at surface coordinates (a, b) metres: random blocks at five scales,
/// each scale's grid turned by its own angle so that corners are not all aligned.
fn texture(seed: u64, a: f64, b: f64) -> f64 {
    let mut v = 0.0;
    for (o, &(cell, _, w)) in OCTAVES.iter().enumerate() {
        let (s, c) = turn(seed, o);
        let x = (c * a - s * b) / cell;
        let y = (s * a + c * b) / cell;
        let (i, j) = (x.floor() as i64, y.floor() as i64);
        let h = hash(
            seed.wrapping_mul(0x9E37_79B9)
                ^ ((o as u64) << 56)
                ^ (i as u64).wrapping_mul(0x1_0000_01B3)
                ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F),
        );
        v += w * unit(h);
    }
    25.0 + 205.0 * v
}

/// (cell size m, grid angle rad, weight) of each texture octave.
const OCTAVES: [(f64, f64, f64); 5] = [
    (1.6, 0.0, 0.30),
    (0.55, 0.5, 0.25),
    (0.19, 1.1, 0.2),
    (0.07, 0.3, 0.15),
    (0.025, 0.8, 0.1),
];

/// sin and cos of an octave's grid angle for a surface seed (cached: sin_cos per pixel and
/// octave was half the render time).
fn turn(seed: u64, octave: usize) -> (f64, f64) {
    use std::sync::OnceLock;
    static T: OnceLock<Vec<[(f64, f64); 5]>> = OnceLock::new();
    let t = T.get_or_init(|| {
        (0..64u64)
            .map(|sd| std::array::from_fn(|o| (OCTAVES[o].1 + sd as f64 * 0.37).sin_cos()))
            .collect()
    });
    match t.get(seed as usize) {
        Some(row) => row[octave],
        None => (OCTAVES[octave].1 + seed as f64 * 0.37).sin_cos(),
    }
}

impl Scene {
    /// A flat textured floor (z = 0), `half` metres each way from the origin.
    pub fn floor(half: f64) -> Self {
        Self {
            quads: vec![Quad {
                origin: Vector3::new(-half, -half, 0.0),
                u: Vector3::x(),
                v: Vector3::y(),
                size: (2.0 * half, 2.0 * half),
                seed: 1,
            }],
        }
    }

    /// A 12 × 9 m room, 3 m high, with textured floor and walls and five boxes.
    pub fn room() -> Self {
        let mut quads = Vec::new();
        let (hx, hy, h) = (6.0, 4.5, 3.0);
        quads.push(Quad {
            origin: Vector3::new(-hx, -hy, 0.0),
            u: Vector3::x(),
            v: Vector3::y(),
            size: (2.0 * hx, 2.0 * hy),
            seed: 2,
        });
        let walls = [
            (Vector3::new(-hx, -hy, 0.0), Vector3::x(), 2.0 * hx),
            (Vector3::new(hx, -hy, 0.0), Vector3::y(), 2.0 * hy),
            (Vector3::new(hx, hy, 0.0), -Vector3::x(), 2.0 * hx),
            (Vector3::new(-hx, hy, 0.0), -Vector3::y(), 2.0 * hy),
        ];
        for (k, (o, u, len)) in walls.into_iter().enumerate() {
            quads.push(Quad {
                origin: o,
                u,
                v: Vector3::z(),
                size: (len, h),
                seed: 3 + k as u64,
            });
        }
        let boxes = [
            (-2.5, 0.0, 0.6, 0.5, 1.0),
            (2.0, 0.3, 0.5, 0.7, 0.8),
            (0.0, -1.0, 0.4, 0.4, 1.4),
            (-4.0, -3.0, 0.8, 0.6, 1.2),
            (4.2, 3.0, 0.7, 0.7, 1.6),
        ];
        for (k, &(cx, cy, sx, sy, sz)) in boxes.iter().enumerate() {
            let seed = 10 + 6 * k as u64;
            let (x0, x1, y0, y1) = (cx - sx, cx + sx, cy - sy, cy + sy);
            let sides = [
                (Vector3::new(x0, y0, 0.0), Vector3::x(), 2.0 * sx),
                (Vector3::new(x1, y0, 0.0), Vector3::y(), 2.0 * sy),
                (Vector3::new(x1, y1, 0.0), -Vector3::x(), 2.0 * sx),
                (Vector3::new(x0, y1, 0.0), -Vector3::y(), 2.0 * sy),
            ];
            for (s, (o, u, len)) in sides.into_iter().enumerate() {
                quads.push(Quad {
                    origin: o,
                    u,
                    v: Vector3::z(),
                    size: (len, sz),
                    seed: seed + s as u64,
                });
            }
            quads.push(Quad {
                origin: Vector3::new(x0, y0, sz),
                u: Vector3::x(),
                v: Vector3::y(),
                size: (2.0 * sx, 2.0 * sy),
                seed: seed + 4,
            });
        }
        Self { quads }
    }
}

/// Renders the view of a camera at `pose` (camera → world); `noise_seed` adds ±2 grey levels
/// of deterministic pixel noise (0: none).
pub fn render_frame(
    scene: &Scene,
    rig: &StereoRig,
    pose: &Isometry3<f64>,
    noise_seed: u64,
) -> Result<GrayImage, VoError> {
    rig.validate()?;
    let r = pose.rotation.to_rotation_matrix();
    let o = pose.translation.vector;
    if !o.iter().all(|v| v.is_finite()) {
        return Err(VoError::Param {
            what: "render pose",
            value: f64::NAN,
            expected: "finite",
        });
    }
    let normals: Vec<Vector3<f64>> = scene.quads.iter().map(|q| q.u.cross(&q.v)).collect();
    let mut data = Vec::with_capacity(rig.width * rig.height);
    for y in 0..rig.height {
        for x in 0..rig.width {
            let d = r * Vector3::new(
                (x as f64 - rig.cx) / rig.fx,
                (y as f64 - rig.cy) / rig.fy,
                1.0,
            );
            let mut best = f64::INFINITY;
            let mut val = 128.0;
            for (q, n) in scene.quads.iter().zip(&normals) {
                let den = n.dot(&d);
                if den.abs() < 1e-12 {
                    continue;
                }
                let t = n.dot(&(q.origin - o)) / den;
                if t <= 1e-6 || t >= best {
                    continue;
                }
                let rel = o + d * t - q.origin;
                let (a, b) = (rel.dot(&q.u), rel.dot(&q.v));
                if a >= 0.0 && a <= q.size.0 && b >= 0.0 && b <= q.size.1 {
                    best = t;
                    val = texture(q.seed, a, b);
                }
            }
            if noise_seed != 0 {
                let h = hash(
                    noise_seed ^ ((y * rig.width + x) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                );
                val += 4.0 * unit(h) - 2.0;
            }
            data.push(val.round().clamp(0.0, 255.0) as u8);
        }
    }
    GrayImage::new(rig.width, rig.height, data)
}

/// The rendered evaluation sequences.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceKind {
    /// Downward camera over a textured floor: take-off from 0.6 m to 4 m in 3 s, then
    /// swinging flight with roll, pitch and yaw.
    DroneTakeoff,
    /// Forward camera 0.5 m up on a ground robot driving a loop through a room with boxes.
    GroundRobot,
}

/// A sequence: scene, rig, ground-truth poses; frames are rendered on demand.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// Name for reports and file names.
    pub name: String,
    /// Which trajectory and scene.
    pub kind: SequenceKind,
    /// The (rectified) rig; baseline 0 for monocular sequences.
    pub rig: StereoRig,
    /// The scene.
    pub scene: Scene,
    /// (time s, left camera → world) per frame.
    pub poses: Vec<(f64, Isometry3<f64>)>,
}

/// A EuRoC-like rig (752 × 480, f = 458 px, baseline 0.11 m) scaled to `width`.
fn euroc_like(width: usize, stereo: bool) -> StereoRig {
    let s = width as f64 / 752.0;
    StereoRig {
        width,
        height: (480.0 * s).round() as usize,
        fx: 458.0 * s,
        fy: 458.0 * s,
        cx: 367.0 * s,
        cy: 248.0 * s,
        baseline: if stereo { 0.11 } else { 0.0 },
    }
}

/// A ground-truth trajectory: time (s) → camera → world.
type Trajectory = fn(f64) -> Isometry3<f64>;

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

fn drone_pose(t: f64) -> Isometry3<f64> {
    let climb = smoothstep((t - 0.5) / 3.0);
    let z = 0.6 + 3.4 * climb;
    let tf = (t - 3.0).max(0.0);
    let x = 2.5 * (0.35 * tf).sin() * climb;
    let y = 1.5 * (1.0 - (0.5 * tf).cos()) * climb;
    let yaw = 0.5 * (0.25 * tf).sin();
    let roll = 0.07 * (1.3 * t).sin() * climb;
    let pitch = 0.06 * (0.9 * t + 0.4).sin() * climb;
    let down = Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
    ));
    let att = Rotation3::from_euler_angles(roll, pitch, yaw) * down;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&att),
    )
}

fn ground_pose(t: f64) -> Isometry3<f64> {
    // An ellipse 3.5 × 2.2 m driven at ~0.7 m/s, with a little bounce and roll from the floor.
    let w = 0.22;
    let (a, b) = (3.5, 2.2);
    let x = a * (w * t).sin();
    let y = -b * (w * t).cos();
    let yaw = (b * (w * t).sin()).atan2(a * (w * t).cos());
    let pitch = 0.17 + 0.01 * (7.0 * t).sin();
    let roll = 0.01 * (5.3 * t).sin();
    let f = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let zc = f * pitch.cos() - Vector3::z() * pitch.sin();
    let xc0 = Vector3::new(yaw.sin(), -yaw.cos(), 0.0);
    let yc0 = zc.cross(&xc0);
    let (sr, cr) = roll.sin_cos();
    let xc = xc0 * cr + yc0 * sr;
    let yc = zc.cross(&xc);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[xc, yc, zc]));
    Isometry3::from_parts(
        Translation3::new(x, y, 0.5 + 0.005 * (9.0 * t).sin()),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Builds a sequence: `frames` at `rate_hz`, images `width` wide (752 = EuRoC size).
pub fn sequence(
    kind: SequenceKind,
    stereo: bool,
    width: usize,
    frames: usize,
    rate_hz: f64,
) -> Result<Sequence, VoError> {
    positive("frame rate", rate_hz)?;
    if frames == 0 {
        return Err(VoError::Param {
            what: "frame count",
            value: 0.0,
            expected: "≥ 1",
        });
    }
    let rig = euroc_like(width, stereo);
    rig.validate()?;
    let (scene, f, base): (Scene, Trajectory, &str) = match kind {
        SequenceKind::DroneTakeoff => (Scene::floor(40.0), drone_pose, "drone-takeoff"),
        SequenceKind::GroundRobot => (Scene::room(), ground_pose, "ground-robot"),
    };
    let poses = (0..frames).map(|i| {
        let t = i as f64 / rate_hz;
        (t, f(t))
    });
    Ok(Sequence {
        name: format!("{base}-{}", if stereo { "stereo" } else { "mono" }),
        kind,
        rig,
        scene,
        poses: poses.collect(),
    })
}

impl Sequence {
    /// Renders frame `i`: left image, and the right one for stereo.
    pub fn render(&self, i: usize) -> Result<(GrayImage, Option<GrayImage>), VoError> {
        let (_, pose) = self.poses.get(i).ok_or(VoError::Param {
            what: "frame index",
            value: i as f64,
            expected: "< frame count",
        })?;
        let left = render_frame(&self.scene, &self.rig, pose, 2 * i as u64 + 1)?;
        let right = if self.rig.baseline > 0.0 {
            let rp = pose * Translation3::new(self.rig.baseline, 0.0, 0.0);
            Some(render_frame(&self.scene, &self.rig, &rp, 2 * i as u64 + 2)?)
        } else {
            None
        };
        Ok((left, right))
    }

    /// The height reading for frame `i`: the camera's true height above the floor plus ±2 cm
    /// of deterministic noise (a range finder, or the known-size altitude estimator).
    pub fn height_reading(&self, i: usize) -> Option<f64> {
        let (_, pose) = self.poses.get(i)?;
        let n = 0.04 * unit(hash(0xA17 ^ i as u64)) - 0.02;
        Some(pose.translation.vector.z + n)
    }
}

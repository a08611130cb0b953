//! A small deterministic 3D body model (COCO-17 joints) with standing, sitting and lying
//! postures, and a pinhole projection to keypoints. The simulator renders victims with it and
//! the posture classifier is evaluated on it.
//!
//! Frames: body frame FLU (x forward = facing direction, y left, z up), origin on the ground under
//! the pelvis, metres. World: ENU metres. Camera: optical (x right, y down, z forward);
//! poses are `Isometry3` child -> parent (body -> world, camera -> world).

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::rng::SplitMix64;
use crate::skeleton::{Joint, Keypoint, NUM_JOINTS, Skeleton};

/// Segment sizes of a body in metres (defaults scale with stature; shoulder width and upper arm
/// match the distance reference sizes at 1.70 m).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyModel {
    /// Stature (floor to head top).
    pub height_m: f64,
    /// Distance between the shoulder keypoints.
    pub shoulder_width_m: f64,
    /// Distance between the hip keypoints.
    pub hip_width_m: f64,
    /// Shoulder to elbow.
    pub upper_arm_m: f64,
    /// Elbow to wrist.
    pub forearm_m: f64,
    /// Hip to knee.
    pub thigh_m: f64,
    /// Knee to ankle.
    pub shank_m: f64,
    /// Hip keypoint height when standing.
    pub hip_height_m: f64,
    /// Shoulder keypoint height when standing.
    pub shoulder_height_m: f64,
}

impl BodyModel {
    /// Average proportions (Drillis-Contini fractions of stature, COCO keypoint placement).
    pub fn standard(height_m: f64) -> Self {
        let h = height_m;
        BodyModel {
            height_m: h,
            shoulder_width_m: 0.2235 * h,
            hip_width_m: 0.12 * h,
            upper_arm_m: 0.1765 * h,
            forearm_m: 0.146 * h,
            thigh_m: 0.245 * h,
            shank_m: 0.246 * h,
            hip_height_m: 0.53 * h,
            shoulder_height_m: 0.818 * h,
        }
    }
}

/// Body posture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Posture {
    /// Upright on the feet.
    Standing,
    /// Seated on the ground or on a seat.
    Sitting,
    /// Lying on the back, front or side.
    Lying,
}

impl Posture {
    /// All postures.
    pub const ALL: [Posture; 3] = [Posture::Standing, Posture::Sitting, Posture::Lying];
}

/// Joint angles of one body posture (radians). Arms and legs are `[left, right]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Articulation {
    /// Posture.
    pub posture: Posture,
    /// Forward raise of the upper arm from hanging.
    pub arm_flexion: [f64; 2],
    /// Sideways raise of the upper arm.
    pub arm_abduction: [f64; 2],
    /// Elbow bend.
    pub elbow_flexion: [f64; 2],
    /// Forward swing of the thigh from vertical.
    pub hip_flexion: [f64; 2],
    /// Knee bend (shank back relative to thigh).
    pub knee_flexion: [f64; 2],
    /// Forward lean of the upper body about the hips.
    pub torso_lean: f64,
    /// Lying only: roll about the long axis (0 on the back, pi on the front, +-pi/2 on a side).
    pub lying_roll: f64,
}

impl Articulation {
    /// A neutral articulation of a posture (arms hanging; sitting on a seat; lying on the back).
    pub fn neutral(posture: Posture) -> Self {
        let (h, k) = match posture {
            Posture::Sitting => (std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2),
            _ => (0.0, 0.0),
        };
        Articulation {
            posture,
            arm_flexion: [0.0; 2],
            arm_abduction: [0.1; 2],
            elbow_flexion: [0.1; 2],
            hip_flexion: [h; 2],
            knee_flexion: [k; 2],
            torso_lean: 0.0,
            lying_roll: 0.0,
        }
    }

    /// A random plausible articulation of a posture.
    pub fn random(posture: Posture, rng: &mut SplitMix64) -> Self {
        let d = |deg: f64| deg.to_radians();
        let mut p = Articulation::neutral(posture);
        for s in 0..2 {
            p.arm_flexion[s] = rng.range(d(-20.0), d(60.0));
            p.arm_abduction[s] = rng.range(d(0.0), d(40.0));
            p.elbow_flexion[s] = rng.range(d(0.0), d(100.0));
        }
        match posture {
            Posture::Standing => {
                for s in 0..2 {
                    p.hip_flexion[s] = rng.range(d(-10.0), d(15.0));
                    p.knee_flexion[s] = rng.range(d(0.0), d(15.0));
                }
                p.torso_lean = rng.range(d(-5.0), d(15.0));
            }
            Posture::Sitting => {
                // On a seat (shank down) or on the ground (legs forward, knees straight or up).
                let on_ground = rng.uniform() < 0.5;
                for s in 0..2 {
                    p.hip_flexion[s] = rng.range(d(75.0), d(105.0));
                    p.knee_flexion[s] = if on_ground {
                        rng.range(d(0.0), d(110.0))
                    } else {
                        rng.range(d(70.0), d(110.0))
                    };
                }
                p.torso_lean = rng.range(d(-15.0), d(20.0));
            }
            Posture::Lying => {
                for s in 0..2 {
                    p.hip_flexion[s] = rng.range(d(-5.0), d(40.0));
                    p.knee_flexion[s] = rng.range(d(0.0), d(70.0));
                    p.arm_abduction[s] = rng.range(d(0.0), d(90.0));
                }
                p.lying_roll = [
                    0.0,
                    std::f64::consts::PI,
                    std::f64::consts::FRAC_PI_2,
                    -std::f64::consts::FRAC_PI_2,
                ][rng.index(4)];
            }
        }
        p
    }
}

/// Joints of a body in its body frame (FLU, metres, ground at z = 0), plus the head top.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyJoints {
    /// COCO-17 joints in COCO order.
    pub joints: [Point3<f64>; NUM_JOINTS],
    /// Top of the head (for the bounding box).
    pub head_top: Point3<f64>,
}

fn unit(v: Vector3<f64>, fallback: Vector3<f64>) -> Vector3<f64> {
    v.try_normalize(1e-12).unwrap_or(fallback)
}

/// Joint positions of an articulated body, in the body frame.
pub fn body_joints(m: &BodyModel, art: &Articulation) -> BodyJoints {
    let h = m.height_m;
    let mut j = [Point3::origin(); NUM_JOINTS];
    let hip_z = m.hip_height_m;
    let sh_z = m.shoulder_height_m;
    // Upper body around the hip midpoint, upright, then leaned.
    let mut upper: Vec<(usize, Vector3<f64>)> = vec![
        (
            Joint::Nose.index(),
            Vector3::new(0.06 * h, 0.0, 0.915 * h - hip_z),
        ),
        (
            Joint::LeftEye.index(),
            Vector3::new(0.05 * h, 0.019 * h, 0.93 * h - hip_z),
        ),
        (
            Joint::RightEye.index(),
            Vector3::new(0.05 * h, -0.019 * h, 0.93 * h - hip_z),
        ),
        (
            Joint::LeftEar.index(),
            Vector3::new(0.0, 0.045 * h, 0.925 * h - hip_z),
        ),
        (
            Joint::RightEar.index(),
            Vector3::new(0.0, -0.045 * h, 0.925 * h - hip_z),
        ),
    ];
    let head_top = Vector3::new(0.0, 0.0, h - hip_z);
    for (s, sign) in [(0usize, 1.0), (1, -1.0)] {
        let sh = Vector3::new(0.0, sign * m.shoulder_width_m / 2.0, sh_z - hip_z);
        let (f, a) = (art.arm_flexion[s], art.arm_abduction[s]);
        let d1 = unit(
            Vector3::new(f.sin() * a.cos(), sign * a.sin(), -f.cos() * a.cos()),
            -Vector3::z(),
        );
        let fwd = Vector3::x() - d1 * d1.x;
        let fwd = unit(fwd, Vector3::z());
        let e = art.elbow_flexion[s];
        let d2 = unit(d1 * e.cos() + fwd * e.sin(), d1);
        let elbow = sh + d1 * m.upper_arm_m;
        let wrist = elbow + d2 * m.forearm_m;
        upper.push((Joint::LeftShoulder.index() + s, sh));
        upper.push((Joint::LeftElbow.index() + s, elbow));
        upper.push((Joint::LeftWrist.index() + s, wrist));
    }
    let lean = Rotation3::from_axis_angle(&Vector3::y_axis(), art.torso_lean);
    let pelvis = Vector3::new(0.0, 0.0, hip_z);
    for (i, v) in &upper {
        j[*i] = Point3::from(pelvis + lean * v);
    }
    let head_top = Point3::from(pelvis + lean * head_top);
    for (s, sign) in [(0usize, 1.0), (1, -1.0)] {
        let hip = pelvis + Vector3::new(0.0, sign * m.hip_width_m / 2.0, 0.0);
        let (hf, kf) = (art.hip_flexion[s], art.knee_flexion[s]);
        let knee = hip + Vector3::new(hf.sin(), 0.0, -hf.cos()) * m.thigh_m;
        let ankle = knee + Vector3::new((hf - kf).sin(), 0.0, -(hf - kf).cos()) * m.shank_m;
        j[Joint::LeftHip.index() + s] = Point3::from(hip);
        j[Joint::LeftKnee.index() + s] = Point3::from(knee);
        j[Joint::LeftAnkle.index() + s] = Point3::from(ankle);
    }
    let mut out = BodyJoints {
        joints: j,
        head_top,
    };
    if art.posture == Posture::Lying {
        // Head toward -x, face up; then roll about the long axis.
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), art.lying_roll)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2);
        for p in out.joints.iter_mut() {
            *p = r * *p;
        }
        out.head_top = r * out.head_top;
    }
    // Rest the lowest joint just above the ground (the body has thickness).
    let min_z = out.joints.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    let lift = 0.04 * h - min_z;
    let mid = (out.joints[Joint::LeftHip.index()].coords
        + out.joints[Joint::RightHip.index()].coords)
        / 2.0;
    let shift = Vector3::new(-mid.x, -mid.y, lift);
    for p in out.joints.iter_mut() {
        *p += shift;
    }
    out.head_top += shift;
    out
}

/// Body frame -> world transform of a body standing at `(x, y, ground_z)` facing `yaw` (radians
/// from world +x toward +y).
pub fn body_to_world(x: f64, y: f64, ground_z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, ground_z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// Camera -> world pose of an optical-frame camera at `eye` looking at `target` with world +z up
/// (no roll). `None` when looking straight up or down or `eye == target`.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>) -> Option<Isometry3<f64>> {
    let z = (target - eye).try_normalize(1e-12)?;
    let x = z.cross(&Vector3::z()).try_normalize(1e-9)?;
    let y = z.cross(&x);
    let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
    Some(Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// An ideal pinhole camera (no distortion), pixels as in the crate docs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pinhole {
    /// Focal length x (px).
    pub fx: f64,
    /// Focal length y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
}

impl Pinhole {
    /// Projects a camera-frame point; `None` behind (or within 1 cm of) the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.01).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// Projects world joints into a skeleton (observed, confidence 1; points behind the camera are
/// missing) and returns the box `[x, y, w, h]` of the joints and head top. Points outside the
/// image are kept (a detector would clip them; callers may drop them).
pub fn project_joints(
    joints_world: &BodyJoints,
    cam_to_world: &Isometry3<f64>,
    cam: &Pinhole,
) -> (Skeleton, Option<[f64; 4]>) {
    let inv = cam_to_world.inverse();
    let mut s = Skeleton::empty();
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    let mut grow = |u: f64, v: f64| {
        x0 = x0.min(u);
        y0 = y0.min(v);
        x1 = x1.max(u);
        y1 = y1.max(v);
    };
    for (j, p) in Joint::ALL.iter().zip(&joints_world.joints) {
        if let Some((u, v)) = cam.project(&(inv * p)) {
            // Finite by construction (z > 0.01); an error would only leave the point missing.
            let _ = s.set_observed(*j, Keypoint::new(u, v, 1.0));
            grow(u, v);
        }
    }
    if let Some((u, v)) = cam.project(&(inv * joints_world.head_top)) {
        grow(u, v);
    }
    let bbox = (x1 > x0 && y1 > y0).then(|| {
        // Pad for the body's volume beyond the joint centres.
        let pad = 0.05 * (x1 - x0).max(y1 - y0);
        [x0 - pad, y0 - pad, x1 - x0 + 2.0 * pad, y1 - y0 + 2.0 * pad]
    });
    (s, bbox)
}

/// Transforms body-frame joints into the world.
pub fn to_world(b: &BodyJoints, body_to_world: &Isometry3<f64>) -> BodyJoints {
    BodyJoints {
        joints: b.joints.map(|p| body_to_world * p),
        head_top: body_to_world * b.head_top,
    }
}

/// One synthetic camera view of a random body.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticView {
    /// True posture.
    pub posture: Posture,
    /// True view: the shoulder line is within 45 degrees of the view ray.
    pub profile: bool,
    /// Projected keypoints (with pixel noise).
    pub skeleton: Skeleton,
    /// Box `[x, y, w, h]`.
    pub bbox: [f64; 4],
    /// Depth of the pelvis along the optical axis (m).
    pub depth_m: f64,
    /// Camera elevation above the horizontal (rad).
    pub elevation_rad: f64,
    /// Body used.
    pub body: BodyModel,
    /// Camera used.
    pub camera: Pinhole,
}

/// A random view: stature N(1.70, 0.07) m, random articulation, yaw, range 4-25 m and camera elevation
/// uniform in `elevation_deg`, 1280x720 camera with 900 px focal length, 1 px keypoint noise.
pub fn synthetic_view(
    rng: &mut SplitMix64,
    posture: Posture,
    elevation_deg: (f64, f64),
) -> Option<SyntheticView> {
    let body = BodyModel::standard((1.70 + 0.07 * rng.normal()).clamp(1.45, 2.0));
    let art = Articulation::random(posture, rng);
    let yaw = rng.range(0.0, std::f64::consts::TAU);
    let joints = to_world(
        &body_joints(&body, &art),
        &body_to_world(0.0, 0.0, 0.0, yaw),
    );
    let elev = rng.range(elevation_deg.0, elevation_deg.1).to_radians();
    let range = rng.range(4.0, 25.0);
    let az = rng.range(0.0, std::f64::consts::TAU);
    let centre = Point3::from(
        (joints.joints[Joint::LeftHip.index()].coords
            + joints.joints[Joint::RightHip.index()].coords)
            / 2.0,
    );
    let eye =
        centre + Vector3::new(az.cos() * elev.cos(), az.sin() * elev.cos(), elev.sin()) * range;
    let cam_pose = look_at(&eye, &centre)?;
    let cam = Pinhole {
        fx: 900.0,
        fy: 900.0,
        cx: 640.0,
        cy: 360.0,
        width: 1280,
        height: 720,
    };
    let (mut skeleton, bbox) = project_joints(&joints, &cam_pose, &cam);
    for j in Joint::ALL {
        if let Some(p) = skeleton.get(j).copied() {
            let _ = skeleton.set_observed(
                j,
                Keypoint::new(p.x + rng.normal(), p.y + rng.normal(), 1.0),
            );
        }
    }
    // Profile: the shoulder line within 45 degrees of the view ray (the same rule for every posture).
    let shoulders =
        joints.joints[Joint::LeftShoulder.index()] - joints.joints[Joint::RightShoulder.index()];
    let ray = (centre - eye).normalize();
    let profile = shoulders.normalize().dot(&ray).abs() > std::f64::consts::FRAC_1_SQRT_2;
    Some(SyntheticView {
        posture,
        profile,
        skeleton,
        bbox: bbox?,
        depth_m: (cam_pose.inverse() * centre).z,
        elevation_rad: elev,
        body,
        camera: cam,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standing_neutral_matches_proportions() {
        let m = BodyModel::standard(1.70);
        let b = body_joints(&m, &Articulation::neutral(Posture::Standing));
        let j = |x: Joint| b.joints[x.index()];
        assert!(((j(Joint::LeftShoulder) - j(Joint::RightShoulder)).norm() - 0.38).abs() < 1e-3);
        assert!(((j(Joint::LeftShoulder) - j(Joint::LeftElbow)).norm() - 0.30).abs() < 1e-3);
        // Feet on the ground, head top at about stature, left on +y (FLU).
        assert!(j(Joint::LeftAnkle).z < 0.1 && (b.head_top.z - 1.70).abs() < 0.05);
        assert!(j(Joint::LeftHip).y > 0.0 && j(Joint::Nose).x > 0.0);
    }

    #[test]
    fn lying_body_is_low_and_long() {
        let m = BodyModel::standard(1.70);
        let b = body_joints(&m, &Articulation::neutral(Posture::Lying));
        assert!(b.joints.iter().all(|p| p.z < 0.5));
        let head = b.joints[Joint::Nose.index()];
        let ankle = b.joints[Joint::LeftAnkle.index()];
        assert!((head.xy() - ankle.xy()).norm() > 1.3);
        // On the back: nose above the shoulders.
        assert!(head.z > b.joints[Joint::LeftShoulder.index()].z);
    }

    #[test]
    fn look_at_projects_target_to_principal_point_and_up_is_up() {
        let cam = Pinhole {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            width: 640,
            height: 480,
        };
        let pose = look_at(&Point3::new(-10.0, 0.0, 1.0), &Point3::new(0.0, 0.0, 1.0)).unwrap();
        let (u, v) = cam
            .project(&(pose.inverse() * Point3::new(0.0, 0.0, 1.0)))
            .unwrap();
        assert!((u - 320.0).abs() < 1e-9 && (v - 240.0).abs() < 1e-9);
        // A higher world point appears higher in the image (smaller v); world +y (left) at smaller u.
        let (_, v2) = cam
            .project(&(pose.inverse() * Point3::new(0.0, 0.0, 2.0)))
            .unwrap();
        let (u3, _) = cam
            .project(&(pose.inverse() * Point3::new(0.0, 1.0, 1.0)))
            .unwrap();
        assert!(v2 < 240.0 && u3 < 320.0);
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }
}

//! Posture class (standing / sitting / lying) and view (facing / profile) from a completed skeleton
//! and its box, with an evaluation on synthetic skeletons from [`crate::body3d`].
//!
//! Features, all ratios to the image torso length (shoulder midpoint to hip midpoint), so they do
//! not depend on distance: torso tilt from image vertical, thigh drop along the torso axis and thigh
//! reach across it, the figure's width/height, and shoulder width for the view. The image "up"
//! is assumed to be roughly world up (level camera, small roll).

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::body3d::{Posture, synthetic_view};
use crate::rng::SplitMix64;
use crate::skeleton::{Joint, Skeleton};

/// Posture class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PostureClass {
    /// Upright on the feet.
    Standing,
    /// Seated.
    Sitting,
    /// Lying.
    Lying,
    /// Too few points to decide.
    Unknown,
}

impl From<Posture> for PostureClass {
    fn from(p: Posture) -> Self {
        match p {
            Posture::Standing => PostureClass::Standing,
            Posture::Sitting => PostureClass::Sitting,
            Posture::Lying => PostureClass::Lying,
        }
    }
}

/// Which way the body is seen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum View {
    /// Front or back toward the camera (shoulder line across the view).
    Facing,
    /// Side toward the camera (shoulder line within 45 degrees of the view ray).
    Profile,
    /// Not decidable.
    Unknown,
}

/// Result of [`classify`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PostureEstimate {
    /// Posture class.
    pub class: PostureClass,
    /// View.
    pub view: View,
    /// Confidence of the class in [0, 1].
    pub confidence: f64,
}

/// Thresholds of the classifier (chosen on synthetic views with a seed not used for the report).
const LYING_MAX_UPRIGHTNESS: f64 = 0.6; // cos of the torso tilt from image vertical
const WIDE_FIGURE: f64 = 1.25; // width / height of the keypoint extent
const STANDING_MIN_THIGH_DROP: f64 = 0.5; // thigh drop along the torso axis / torso length
const STANDING_MAX_THIGH_REACH: f64 = 0.5; // thigh reach across the torso axis / torso length
const PROFILE_MAX_SHOULDER_RATIO: f64 = 0.55; // shoulder width / reference length
const LYING_MIN_SHOULDER_RATIO: f64 = 1.5; // shoulder width / torso length of a body lying along the view

fn squash(margin: f64, scale: f64) -> f64 {
    0.5 + 0.45 * (margin / scale).tanh().abs()
}

fn mid(s: &Skeleton, a: Joint, b: Joint) -> Option<(f64, f64)> {
    s.midpoint(a, b)
        .or_else(|| s.get(a).or(s.get(b)).map(|p| (p.x, p.y)))
}

/// Classifies a (completed) skeleton; `bbox` is `[x, y, w, h]` in pixels when known.
/// Never fails: without a torso it falls back on the box shape, else `Unknown`.
pub fn classify(s: &Skeleton, bbox: Option<[f64; 4]>) -> PostureEstimate {
    let unknown = PostureEstimate {
        class: PostureClass::Unknown,
        view: View::Unknown,
        confidence: 0.0,
    };
    let bbox = bbox.filter(|b| b.iter().all(|v| v.is_finite()) && b[2] > 0.0 && b[3] > 0.0);
    let torso = match (
        s.midpoint(Joint::LeftShoulder, Joint::RightShoulder),
        s.midpoint(Joint::LeftHip, Joint::RightHip),
    ) {
        (Some(sh), Some(hp)) => Some((sh, hp)),
        _ => None,
    };
    let Some((sh, hp)) = torso.filter(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1) > 1e-6) else {
        // Box shape alone.
        return match bbox {
            Some(b) if b[3] > 1.8 * b[2] => PostureEstimate {
                class: PostureClass::Standing,
                view: View::Unknown,
                confidence: 0.4,
            },
            Some(b) if b[2] > 1.5 * b[3] => PostureEstimate {
                class: PostureClass::Lying,
                view: View::Unknown,
                confidence: 0.4,
            },
            _ => unknown,
        };
    };
    let (tx, ty) = (sh.0 - hp.0, sh.1 - hp.1);
    let lt = tx.hypot(ty);
    let (ux, uy) = (tx / lt, ty / lt);
    let upright = -uy; // image up is -y
    let (x0, x1, y0, y1) = s.located().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |a, (_, p)| (a.0.min(p.x), a.1.max(p.x), a.2.min(p.y), a.3.max(p.y)),
    );
    let aspect = match bbox {
        Some(b) => b[2] / b[3],
        None => (x1 - x0) / (y1 - y0).max(1e-6),
    };
    let knee = mid(s, Joint::LeftKnee, Joint::RightKnee);
    let (drop, reach) = match knee {
        Some(k) => {
            let (kx, ky) = (k.0 - hp.0, k.1 - hp.1);
            ((-(kx * ux + ky * uy)) / lt, (kx * uy - ky * ux).abs() / lt)
        }
        None => (f64::NAN, f64::NAN),
    };
    let shoulder_ratio = s
        .dist(Joint::LeftShoulder, Joint::RightShoulder)
        .map_or(0.0, |w| w / lt);
    let (class, confidence) = if upright < LYING_MAX_UPRIGHTNESS {
        (
            PostureClass::Lying,
            squash(LYING_MAX_UPRIGHTNESS - upright, 0.3),
        )
    } else if aspect > WIDE_FIGURE {
        (PostureClass::Lying, squash(aspect - WIDE_FIGURE, 0.5) * 0.9)
    } else if shoulder_ratio > LYING_MIN_SHOULDER_RATIO {
        // A torso far shorter than the shoulders are wide: lying along the view ray.
        (
            PostureClass::Lying,
            squash(shoulder_ratio - LYING_MIN_SHOULDER_RATIO, 0.5) * 0.8,
        )
    } else if drop.is_nan() {
        // No legs located: an upright torso in a tall box is most likely standing.
        (PostureClass::Standing, 0.4)
    } else {
        let m_drop = drop - STANDING_MIN_THIGH_DROP;
        let m_reach = STANDING_MAX_THIGH_REACH - reach;
        if m_drop > 0.0 && m_reach > 0.0 {
            (PostureClass::Standing, squash(m_drop.min(m_reach), 0.2))
        } else {
            (PostureClass::Sitting, squash(m_drop.min(m_reach), 0.2))
        }
    };
    // View: shoulder width against a length that does not shrink when the body turns.
    let view = match s.dist(Joint::LeftShoulder, Joint::RightShoulder) {
        Some(w) => {
            let thigh = [
                (Joint::LeftHip, Joint::LeftKnee),
                (Joint::RightHip, Joint::RightKnee),
            ]
            .iter()
            .filter_map(|(a, b)| s.dist(*a, *b))
            .fold(0.0, f64::max);
            let reference = if class == PostureClass::Lying {
                lt.max(thigh * 0.288 / 0.245)
            } else {
                lt
            };
            if w / reference < PROFILE_MAX_SHOULDER_RATIO {
                View::Profile
            } else {
                View::Facing
            }
        }
        None => View::Unknown,
    };
    PostureEstimate {
        class,
        view,
        confidence,
    }
}

/// Confusion matrices of the classifier on synthetic views.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SyntheticReport {
    /// Camera elevation range (degrees).
    pub elevation_deg: (f64, f64),
    /// Views per posture.
    pub per_posture: usize,
    /// `class[true][predicted]`, order standing, sitting, lying, unknown.
    pub class: [[usize; 4]; 3],
    /// `view[true][predicted]`, order facing, profile, unknown.
    pub view: [[usize; 3]; 2],
    /// Share of views whose class is right.
    pub class_accuracy: f64,
    /// Share of views whose view is right.
    pub view_accuracy: f64,
    /// Median |relative error| of [`crate::distance`] (standard body sizes) per true posture.
    pub distance_median_rel_err: [f64; 3],
    /// Share of distance estimates within 2 sigma of the truth, per true posture.
    pub distance_within_2sigma: [f64; 3],
}

fn class_idx(c: PostureClass) -> usize {
    match c {
        PostureClass::Standing => 0,
        PostureClass::Sitting => 1,
        PostureClass::Lying => 2,
        PostureClass::Unknown => 3,
    }
}

/// Classifies `per_posture` random views of each posture (camera elevation uniform in the range)
/// and estimates their distance.
pub fn evaluate_synthetic(
    per_posture: usize,
    seed: u64,
    elevation_deg: (f64, f64),
) -> SyntheticReport {
    let mut rng = SplitMix64::new(seed);
    let mut class = [[0usize; 4]; 3];
    let mut view = [[0usize; 3]; 2];
    let mut rel: [Vec<f64>; 3] = Default::default();
    let mut within = [0usize; 3];
    let mut n = 0usize;
    let sizes = crate::distance::BodySizes::default();
    for (pi, posture) in Posture::ALL.iter().enumerate() {
        let mut made = 0;
        while made < per_posture {
            let Some(v) = synthetic_view(&mut rng, *posture, elevation_deg) else {
                continue;
            };
            made += 1;
            n += 1;
            let est = classify(&v.skeleton, Some(v.bbox));
            class[pi][class_idx(est.class)] += 1;
            let vi = match est.view {
                View::Facing => 0,
                View::Profile => 1,
                View::Unknown => 2,
            };
            view[usize::from(v.profile)][vi] += 1;
            if let Ok(d) = crate::distance::distance(&v.skeleton, &est, v.camera.fx, &sizes) {
                let e = (d.distance_m - v.depth_m) / v.depth_m;
                rel[pi].push(e.abs());
                if (d.distance_m - v.depth_m).abs() <= 2.0 * d.sigma_m {
                    within[pi] += 1;
                }
            }
        }
    }
    let diag: usize = (0..3).map(|i| class[i][i]).sum();
    let vdiag = view[0][0] + view[1][1];
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    SyntheticReport {
        elevation_deg,
        per_posture,
        class,
        view,
        class_accuracy: diag as f64 / n.max(1) as f64,
        view_accuracy: vdiag as f64 / n.max(1) as f64,
        distance_median_rel_err: [med(&mut rel[0]), med(&mut rel[1]), med(&mut rel[2])],
        distance_within_2sigma: [0, 1, 2].map(|i| within[i] as f64 / per_posture.max(1) as f64),
    }
}

impl fmt::Display for SyntheticReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "synthetic views: {} per posture, camera elevation {:.0}-{:.0} deg; class accuracy {:.1}%, view accuracy {:.1}%",
            self.per_posture,
            self.elevation_deg.0,
            self.elevation_deg.1,
            100.0 * self.class_accuracy,
            100.0 * self.view_accuracy
        )?;
        writeln!(
            f,
            "| true \\ predicted | standing | sitting | lying | unknown | distance median rel. err | within 2 sigma |"
        )?;
        writeln!(f, "|---|---|---|---|---|---|---|")?;
        for (i, name) in ["standing", "sitting", "lying"].iter().enumerate() {
            let r = self.class[i];
            writeln!(
                f,
                "| {name} | {} | {} | {} | {} | {:.1}% | {:.0}% |",
                r[0],
                r[1],
                r[2],
                r[3],
                100.0 * self.distance_median_rel_err[i],
                100.0 * self.distance_within_2sigma[i]
            )?;
        }
        writeln!(
            f,
            "| view: true \\ predicted | facing | profile | unknown |"
        )?;
        writeln!(f, "|---|---|---|---|")?;
        for (i, name) in ["facing", "profile"].iter().enumerate() {
            let r = self.view[i];
            writeln!(f, "| {name} | {} | {} | {} |", r[0], r[1], r[2])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body3d::{
        Articulation, BodyModel, Pinhole, body_joints, body_to_world, look_at, project_joints,
        to_world,
    };
    use nalgebra::Point3;

    /// A body seen from a camera 8 m away at a given elevation, body yaw relative to the camera.
    fn view(
        posture: Posture,
        articulation: Option<Articulation>,
        yaw_deg: f64,
        elev_deg: f64,
    ) -> (Skeleton, [f64; 4]) {
        let m = BodyModel::standard(1.70);
        let art = articulation.unwrap_or_else(|| Articulation::neutral(posture));
        // Camera on the world -x side looking at the pelvis; body yaw 180 faces the camera.
        let j = to_world(
            &body_joints(&m, &art),
            &body_to_world(0.0, 0.0, 0.0, yaw_deg.to_radians()),
        );
        let c = Point3::from((j.joints[11].coords + j.joints[12].coords) / 2.0);
        let e = elev_deg.to_radians();
        let eye = c + nalgebra::Vector3::new(-8.0 * e.cos(), 0.0, 8.0 * e.sin());
        let cam = Pinhole {
            fx: 900.0,
            fy: 900.0,
            cx: 640.0,
            cy: 360.0,
            width: 1280,
            height: 720,
        };
        let (s, b) = project_joints(&j, &look_at(&eye, &c).unwrap(), &cam);
        (s, b.unwrap())
    }

    #[test]
    fn standing_facing_and_profile() {
        let (s, b) = view(Posture::Standing, None, 180.0, 5.0);
        let e = classify(&s, Some(b));
        assert_eq!((e.class, e.view), (PostureClass::Standing, View::Facing));
        assert!(e.confidence > 0.5);
        let (s, b) = view(Posture::Standing, None, 90.0, 5.0);
        assert_eq!(classify(&s, Some(b)).view, View::Profile);
    }

    #[test]
    fn sitting_on_a_seat_in_profile_and_facing() {
        for yaw in [90.0, 180.0] {
            let (s, b) = view(Posture::Sitting, None, yaw, 10.0);
            assert_eq!(
                classify(&s, Some(b)).class,
                PostureClass::Sitting,
                "yaw {yaw}"
            );
        }
    }

    #[test]
    fn lying_across_and_along_the_view() {
        for yaw in [0.0, 90.0] {
            let (s, b) = view(Posture::Lying, None, yaw, 15.0);
            assert_eq!(
                classify(&s, Some(b)).class,
                PostureClass::Lying,
                "yaw {yaw}"
            );
        }
    }

    #[test]
    fn without_torso_falls_back_on_the_box_or_unknown() {
        let s = Skeleton::empty();
        assert_eq!(classify(&s, None).class, PostureClass::Unknown);
        assert_eq!(
            classify(&s, Some([0.0, 0.0, 50.0, 200.0])).class,
            PostureClass::Standing
        );
        assert_eq!(
            classify(&s, Some([0.0, 0.0, 200.0, 50.0])).class,
            PostureClass::Lying
        );
        assert_eq!(
            classify(&s, Some([0.0, 0.0, f64::NAN, 50.0])).class,
            PostureClass::Unknown
        );
    }

    #[test]
    fn synthetic_evaluation_separates_postures_at_low_elevation() {
        let r = evaluate_synthetic(60, 11, (0.0, 35.0));
        assert!(r.class_accuracy > 0.85, "{r}");
        for i in 0..3 {
            assert!(r.class[i][i] as f64 > 0.75 * 60.0, "{r}");
            assert!(r.distance_median_rel_err[i] < 0.2, "{r}");
        }
    }
}

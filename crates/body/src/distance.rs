//! Distance to a person from body proportions (pinhole: distance = focal * size / image size).
//!
//! Measure per posture: stature for standing and lying (from the shoulder-hip-knee-ankle chain, which
//! does not depend on the body's orientation in the image), shoulder width for sitting facing the
//! camera, shoulder-elbow length for sitting in profile. The keypoints must be undistorted pixels
//! (apply the camera's undistortion first). The distance is the depth along the optical axis.

use serde::{Deserialize, Serialize};

use crate::BodyError;
use crate::classify::{PostureClass, PostureEstimate, View};
use crate::skeleton::{Joint, PointStatus, Skeleton};

/// Share of stature covered by the shoulder-hip-knee-ankle chain of the standard body
/// ((0.818 - 0.53) + 0.245 + 0.246; see [`crate::body3d::BodyModel::standard`]).
pub const CHAIN_FRACTION_OF_STATURE: f64 = 0.779;

/// Reference body sizes and their relative spread.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodySizes {
    /// Stature (m).
    pub height_m: f64,
    /// Distance between the shoulder keypoints (m).
    pub shoulder_width_m: f64,
    /// Shoulder to elbow (m).
    pub upper_arm_m: f64,
    /// Relative sigma of stature across people.
    pub height_rel_sigma: f64,
    /// Relative sigma of shoulder width.
    pub shoulder_width_rel_sigma: f64,
    /// Relative sigma of the upper arm.
    pub upper_arm_rel_sigma: f64,
    /// Extra relative sigma for lying persons (bent limbs shorten the chain).
    pub lying_extra_rel_sigma: f64,
    /// Keypoint position sigma (px).
    pub keypoint_sigma_px: f64,
    /// Extra relative sigma per completed (not observed) keypoint the measure uses.
    pub completed_rel_sigma: f64,
}

impl Default for BodySizes {
    fn default() -> Self {
        // Spreads within the 4-10 % the research measured for adult body dimensions.
        BodySizes {
            height_m: 1.70,
            shoulder_width_m: 0.38,
            upper_arm_m: 0.30,
            height_rel_sigma: 0.05,
            shoulder_width_rel_sigma: 0.07,
            upper_arm_rel_sigma: 0.08,
            lying_extra_rel_sigma: 0.10,
            keypoint_sigma_px: 2.0,
            completed_rel_sigma: 0.05,
        }
    }
}

/// Body measure used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Measure {
    /// Stature from the shoulder-hip-knee-ankle chain.
    Height,
    /// Shoulder width.
    ShoulderWidth,
    /// Shoulder-elbow length.
    UpperArm,
}

impl Measure {
    fn name(self) -> &'static str {
        match self {
            Measure::Height => "height",
            Measure::ShoulderWidth => "shoulder width",
            Measure::UpperArm => "upper arm",
        }
    }
}

/// Result of [`distance`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistanceEstimate {
    /// Depth along the optical axis (m).
    pub distance_m: f64,
    /// One sigma (m).
    pub sigma_m: f64,
    /// Measure used.
    pub measure: Measure,
    /// Image size of the measure (px; for height, the stature-equivalent size).
    pub image_size_px: f64,
}

/// Smallest image size accepted (px): below it keypoint noise dominates.
pub const MIN_SIZE_PX: f64 = 4.0;

fn need(s: &Skeleton, m: Measure, joints: &[Joint]) -> Result<(), BodyError> {
    let missing: Vec<&'static str> = joints
        .iter()
        .filter(|j| s.get(**j).is_none())
        .map(|j| j.name())
        .collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(BodyError::MeasureUnavailable {
            measure: m.name(),
            missing,
        })
    }
}

/// Distance from a (completed, undistorted) skeleton and its posture.
///
/// The measure follows the posture (see the module docs). Foreshortening only ever shortens a body
/// segment in the image, so when the stature chain gives a distance more than two combined sigmas
/// beyond the shoulder width's (a body lying along the view ray, or a standing person seen from
/// steeply above), the shoulder width is used instead.
pub fn distance(
    s: &Skeleton,
    posture: &PostureEstimate,
    focal_px: f64,
    sizes: &BodySizes,
) -> Result<DistanceEstimate, BodyError> {
    let primary = distance_by(s, posture, focal_px, sizes, None)?;
    if primary.measure == Measure::Height
        && let Ok(alt) = distance_by(s, posture, focal_px, sizes, Some(Measure::ShoulderWidth))
    {
        let rel = ((primary.sigma_m / primary.distance_m).powi(2)
            + (alt.sigma_m / alt.distance_m).powi(2))
        .sqrt();
        if alt.distance_m < primary.distance_m * (1.0 - 2.0 * rel) {
            return Ok(alt);
        }
    }
    Ok(primary)
}

fn distance_by(
    s: &Skeleton,
    posture: &PostureEstimate,
    focal_px: f64,
    sizes: &BodySizes,
    forced: Option<Measure>,
) -> Result<DistanceEstimate, BodyError> {
    if !(focal_px.is_finite() && focal_px > 0.0) {
        return Err(BodyError::InvalidParameter {
            name: "focal_px",
            value: focal_px,
            reason: "must be positive and finite",
        });
    }
    for (name, v) in [
        ("height_m", sizes.height_m),
        ("shoulder_width_m", sizes.shoulder_width_m),
        ("upper_arm_m", sizes.upper_arm_m),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(BodyError::InvalidParameter {
                name,
                value: v,
                reason: "body size must be positive and finite",
            });
        }
    }
    use Joint::*;
    let measure = forced.unwrap_or(match (posture.class, posture.view) {
        (PostureClass::Sitting, View::Facing) => Measure::ShoulderWidth,
        (PostureClass::Sitting, View::Profile) => Measure::UpperArm,
        (PostureClass::Sitting, View::Unknown) => Measure::ShoulderWidth,
        _ => Measure::Height,
    });
    let (size_px, real_m, rel_sigma, used): (f64, f64, f64, Vec<Joint>) = match measure {
        Measure::Height => {
            let used = vec![
                LeftShoulder,
                RightShoulder,
                LeftHip,
                RightHip,
                LeftKnee,
                RightKnee,
                LeftAnkle,
                RightAnkle,
            ];
            need(s, measure, &used)?;
            let d = |a: Joint, b: Joint, c: Joint, e: Joint| -> f64 {
                // Both midpoints exist: checked above.
                match (s.midpoint(a, b), s.midpoint(c, e)) {
                    (Some(p), Some(q)) => (p.0 - q.0).hypot(p.1 - q.1),
                    _ => 0.0,
                }
            };
            let chain = d(LeftShoulder, RightShoulder, LeftHip, RightHip)
                + d(LeftHip, RightHip, LeftKnee, RightKnee)
                + d(LeftKnee, RightKnee, LeftAnkle, RightAnkle);
            let extra = if posture.class == PostureClass::Lying {
                sizes.lying_extra_rel_sigma
            } else {
                0.0
            };
            (
                chain / CHAIN_FRACTION_OF_STATURE,
                sizes.height_m,
                sizes.height_rel_sigma.hypot(extra),
                used,
            )
        }
        Measure::ShoulderWidth => {
            let used = vec![LeftShoulder, RightShoulder];
            need(s, measure, &used)?;
            (
                s.dist(LeftShoulder, RightShoulder).unwrap_or(0.0),
                sizes.shoulder_width_m,
                sizes.shoulder_width_rel_sigma,
                used,
            )
        }
        Measure::UpperArm => {
            // Foreshortening only shortens a segment: take the longer arm, observed ones first.
            let arms = [(LeftShoulder, LeftElbow), (RightShoulder, RightElbow)];
            let best = arms
                .iter()
                .filter_map(|(a, b)| s.dist(*a, *b).map(|d| (d, *a, *b)))
                .max_by(|x, y| x.0.total_cmp(&y.0));
            let Some((d, a, b)) = best else {
                return Err(BodyError::MeasureUnavailable {
                    measure: measure.name(),
                    missing: vec!["left or right shoulder-elbow"],
                });
            };
            (d, sizes.upper_arm_m, sizes.upper_arm_rel_sigma, vec![a, b])
        }
    };
    if !(size_px.is_finite() && size_px >= MIN_SIZE_PX) {
        return Err(BodyError::MeasureTooSmall {
            measure: measure.name(),
            size_px,
            min_px: MIN_SIZE_PX,
        });
    }
    let completed = used
        .iter()
        .filter(|j| matches!(s.status(**j), PointStatus::Completed { .. }))
        .count() as f64;
    let px_rel = sizes.keypoint_sigma_px * (used.len() as f64).sqrt() / size_px;
    let rel =
        (rel_sigma.powi(2) + px_rel.powi(2) + (completed * sizes.completed_rel_sigma).powi(2))
            .sqrt();
    let distance_m = focal_px * real_m / size_px;
    Ok(DistanceEstimate {
        distance_m,
        sigma_m: distance_m * rel,
        measure,
        image_size_px: size_px,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Keypoint;

    fn posture(class: PostureClass, view: View) -> PostureEstimate {
        PostureEstimate {
            class,
            view,
            confidence: 0.9,
        }
    }

    /// Upright body with shoulders 38 px apart, a 132.43 px (= 0.779 * 170 px) chain and 30 px
    /// upper arms: at focal 1000 px the standard sizes all say 10 m.
    fn body(completed_knees: bool) -> Skeleton {
        let mut s = Skeleton::empty();
        let mut put = |j, x, y| s.set_observed(j, Keypoint::new(x, y, 1.0)).unwrap();
        put(Joint::LeftShoulder, 119.0, 100.0);
        put(Joint::RightShoulder, 81.0, 100.0);
        put(Joint::LeftElbow, 119.0, 130.0);
        put(Joint::RightElbow, 81.0, 125.0);
        put(Joint::LeftHip, 110.0, 148.96);
        put(Joint::RightHip, 90.0, 148.96);
        put(Joint::LeftAnkle, 110.0, 232.43);
        put(Joint::RightAnkle, 90.0, 232.43);
        if completed_knees {
            s.set_completed(Joint::LeftKnee, 110.0, 190.61, 0.5)
                .unwrap();
            s.set_completed(Joint::RightKnee, 90.0, 190.61, 0.5)
                .unwrap();
        } else {
            put(Joint::LeftKnee, 110.0, 190.61);
            put(Joint::RightKnee, 90.0, 190.61);
        }
        s
    }

    #[test]
    fn measure_follows_pose_and_gives_pinhole_distance() {
        let s = body(false);
        let sizes = BodySizes::default();
        let cases = [
            (PostureClass::Standing, View::Facing, Measure::Height, 170.0),
            (PostureClass::Lying, View::Profile, Measure::Height, 170.0),
            (
                PostureClass::Sitting,
                View::Facing,
                Measure::ShoulderWidth,
                38.0,
            ),
            (
                PostureClass::Sitting,
                View::Profile,
                Measure::UpperArm,
                30.0,
            ),
        ];
        for (c, v, m, px) in cases {
            let d = distance(&s, &posture(c, v), 1000.0, &sizes).unwrap();
            assert_eq!(d.measure, m);
            assert!((d.image_size_px - px).abs() < 0.05, "{d:?}");
            assert!((d.distance_m - 10.0).abs() < 0.02, "{d:?}");
            assert!(d.sigma_m > 0.04 * 10.0 && d.sigma_m < 0.2 * 10.0, "{d:?}");
        }
        let lying = distance(
            &s,
            &posture(PostureClass::Lying, View::Profile),
            1000.0,
            &sizes,
        )
        .unwrap();
        let standing = distance(
            &s,
            &posture(PostureClass::Standing, View::Facing),
            1000.0,
            &sizes,
        )
        .unwrap();
        assert!(lying.sigma_m > standing.sigma_m);
    }

    #[test]
    fn completed_points_widen_sigma_and_sizes_are_configurable() {
        let p = posture(PostureClass::Standing, View::Facing);
        let a = distance(&body(false), &p, 1000.0, &BodySizes::default()).unwrap();
        let b = distance(&body(true), &p, 1000.0, &BodySizes::default()).unwrap();
        assert!(b.sigma_m > a.sigma_m);
        let child = BodySizes {
            height_m: 1.20,
            ..BodySizes::default()
        };
        let c = distance(&body(false), &p, 1000.0, &child).unwrap();
        assert!((c.distance_m - 10.0 * 1.20 / 1.70).abs() < 0.02);
    }

    #[test]
    fn foreshortened_chain_switches_to_shoulder_width() {
        // Halve all vertical offsets (shoulder line is horizontal, so its width is kept):
        // the chain says 20 m, the shoulders still say 10 m.
        let s0 = body(false);
        let mut s = Skeleton::empty();
        for (j, p) in s0.located() {
            s.set_observed(j, Keypoint::new(p.x, 100.0 + (p.y - 100.0) / 2.0, 1.0))
                .unwrap();
        }
        let d = distance(
            &s,
            &posture(PostureClass::Lying, View::Facing),
            1000.0,
            &BodySizes::default(),
        )
        .unwrap();
        assert_eq!(d.measure, Measure::ShoulderWidth);
        assert!((d.distance_m - 10.0).abs() < 0.05);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let s = body(false);
        let p = posture(PostureClass::Standing, View::Facing);
        for f in [0.0, -1.0, f64::NAN] {
            assert!(matches!(
                distance(&s, &p, f, &BodySizes::default()),
                Err(BodyError::InvalidParameter { .. })
            ));
        }
        let bad = BodySizes {
            height_m: 0.0,
            ..BodySizes::default()
        };
        assert!(distance(&s, &p, 1000.0, &bad).is_err());
        let mut no_legs = s.clone();
        no_legs.set_missing(Joint::LeftAnkle);
        no_legs.set_missing(Joint::RightAnkle);
        match distance(&no_legs, &p, 1000.0, &BodySizes::default()) {
            Err(BodyError::MeasureUnavailable { missing, .. }) => {
                assert_eq!(missing, vec!["left_ankle", "right_ankle"])
            }
            other => panic!("{other:?}"),
        }
        let mut tiny = Skeleton::empty();
        tiny.set_observed(Joint::LeftShoulder, Keypoint::new(0.0, 0.0, 1.0))
            .unwrap();
        tiny.set_observed(Joint::RightShoulder, Keypoint::new(1.0, 0.0, 1.0))
            .unwrap();
        assert!(matches!(
            distance(
                &tiny,
                &posture(PostureClass::Sitting, View::Facing),
                1000.0,
                &BodySizes::default()
            ),
            Err(BodyError::MeasureTooSmall { .. })
        ));
    }
}

//! COCO-17 skeleton: keypoints in pixels with a per-point status.
//!
//! Pixels: origin at the top-left corner of the top-left pixel, x right, y down.
//! A point that cannot be located is `Missing` and has no coordinates (never (0, 0)).

use serde::{Deserialize, Serialize};

use crate::BodyError;

/// Number of COCO keypoints.
pub const NUM_JOINTS: usize = 17;

/// The 17 COCO keypoints, in COCO order ("left" is the person's left).
#[allow(missing_docs)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Joint {
    Nose = 0,
    LeftEye,
    RightEye,
    LeftEar,
    RightEar,
    LeftShoulder,
    RightShoulder,
    LeftElbow,
    RightElbow,
    LeftWrist,
    RightWrist,
    LeftHip,
    RightHip,
    LeftKnee,
    RightKnee,
    LeftAnkle,
    RightAnkle,
}

/// COCO keypoint names in COCO order.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
];

impl Joint {
    /// All joints in COCO order.
    pub const ALL: [Joint; NUM_JOINTS] = [
        Joint::Nose,
        Joint::LeftEye,
        Joint::RightEye,
        Joint::LeftEar,
        Joint::RightEar,
        Joint::LeftShoulder,
        Joint::RightShoulder,
        Joint::LeftElbow,
        Joint::RightElbow,
        Joint::LeftWrist,
        Joint::RightWrist,
        Joint::LeftHip,
        Joint::RightHip,
        Joint::LeftKnee,
        Joint::RightKnee,
        Joint::LeftAnkle,
        Joint::RightAnkle,
    ];

    /// COCO index (0..17).
    pub fn index(self) -> usize {
        self as usize
    }

    /// Joint with a COCO index, if in range.
    pub fn from_index(i: usize) -> Option<Joint> {
        Self::ALL.get(i).copied()
    }

    /// COCO name, e.g. `left_elbow`.
    pub fn name(self) -> &'static str {
        JOINT_NAMES[self.index()]
    }

    /// Joint from its COCO name.
    pub fn from_name(name: &str) -> Option<Joint> {
        JOINT_NAMES
            .iter()
            .position(|n| *n == name)
            .and_then(Joint::from_index)
    }

    /// The same joint on the other side of the body (the nose maps to itself).
    pub fn mirror(self) -> Joint {
        let i = self.index();
        if i == 0 {
            self
        } else if i % 2 == 1 {
            Self::ALL[i + 1]
        } else {
            Self::ALL[i - 1]
        }
    }
}

/// A located keypoint in pixels with a confidence in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// Column in pixels.
    pub x: f64,
    /// Row in pixels.
    pub y: f64,
    /// Confidence in [0, 1] (detector score when observed, completer confidence when completed).
    pub conf: f64,
}

impl Keypoint {
    /// A keypoint; no validation (see [`Skeleton::set_observed`]).
    pub fn new(x: f64, y: f64, conf: f64) -> Self {
        Keypoint { x, y, conf }
    }
}

/// Where a skeleton point comes from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum PointStatus {
    /// Measured by the detector (or labelled).
    Observed,
    /// Filled in by a completer.
    Completed {
        /// Completer confidence in [0, 1].
        confidence: f64,
    },
    /// Not located.
    Missing,
}

/// A COCO-17 skeleton. Invariant: a point has coordinates iff its status is not `Missing`,
/// and every stored value is finite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(into = "SkeletonWire", try_from = "SkeletonWire")]
pub struct Skeleton {
    points: [Option<Keypoint>; NUM_JOINTS],
    status: [PointStatus; NUM_JOINTS],
}

impl Default for Skeleton {
    fn default() -> Self {
        Self::empty()
    }
}

impl Skeleton {
    /// A skeleton with every point missing.
    pub fn empty() -> Self {
        Skeleton {
            points: [None; NUM_JOINTS],
            status: [PointStatus::Missing; NUM_JOINTS],
        }
    }

    /// Builds a skeleton from detector output `[x, y, score]` per joint in COCO order:
    /// points with a score below `min_conf` or any non-finite value are `Missing`.
    pub fn from_detections(kps: &[[f64; 3]; NUM_JOINTS], min_conf: f64) -> Self {
        let mut s = Self::empty();
        for (j, k) in Joint::ALL.iter().zip(kps) {
            if k[2] >= min_conf && s.set_observed(*j, Keypoint::new(k[0], k[1], k[2])).is_err() {
                s.set_missing(*j);
            }
        }
        s
    }

    /// Builds a skeleton from a COCO `[x, y, v]` × 17 array: v > 0 is observed (conf 1), v = 0 missing.
    pub fn from_coco(id: u64, kps: &[f64]) -> Result<Self, BodyError> {
        if kps.len() != 3 * NUM_JOINTS {
            return Err(BodyError::KeypointArrayLength { id, len: kps.len() });
        }
        let mut s = Self::empty();
        for j in Joint::ALL {
            let i = j.index();
            if kps[3 * i + 2] > 0.0 {
                s.set_observed(j, Keypoint::new(kps[3 * i], kps[3 * i + 1], 1.0))?;
            }
        }
        Ok(s)
    }

    /// Point of a joint, if located (observed or completed).
    pub fn get(&self, j: Joint) -> Option<&Keypoint> {
        self.points[j.index()].as_ref()
    }

    /// Status of a joint.
    pub fn status(&self, j: Joint) -> PointStatus {
        self.status[j.index()]
    }

    /// True when the joint was observed (not completed).
    pub fn is_observed(&self, j: Joint) -> bool {
        matches!(self.status[j.index()], PointStatus::Observed)
    }

    /// Sets an observed point; rejects non-finite values. Confidence is clamped to [0, 1].
    pub fn set_observed(&mut self, j: Joint, kp: Keypoint) -> Result<(), BodyError> {
        check_finite(j, &kp)?;
        self.points[j.index()] = Some(Keypoint {
            conf: kp.conf.clamp(0.0, 1.0),
            ..kp
        });
        self.status[j.index()] = PointStatus::Observed;
        Ok(())
    }

    /// Sets a completed point with a confidence; rejects non-finite values.
    pub fn set_completed(
        &mut self,
        j: Joint,
        x: f64,
        y: f64,
        confidence: f64,
    ) -> Result<(), BodyError> {
        let c = confidence.clamp(0.0, 1.0);
        let kp = Keypoint::new(x, y, c);
        check_finite(j, &kp)?;
        self.points[j.index()] = Some(kp);
        self.status[j.index()] = PointStatus::Completed { confidence: c };
        Ok(())
    }

    /// Marks a joint as not located.
    pub fn set_missing(&mut self, j: Joint) {
        self.points[j.index()] = None;
        self.status[j.index()] = PointStatus::Missing;
    }

    /// Number of located points.
    pub fn located_count(&self) -> usize {
        self.points.iter().filter(|p| p.is_some()).count()
    }

    /// Number of observed points.
    pub fn observed_count(&self) -> usize {
        self.status
            .iter()
            .filter(|s| matches!(s, PointStatus::Observed))
            .count()
    }

    /// Iterator over (joint, point) of located points.
    pub fn located(&self) -> impl Iterator<Item = (Joint, &Keypoint)> {
        Joint::ALL
            .iter()
            .zip(self.points.iter())
            .filter_map(|(j, p)| p.as_ref().map(|p| (*j, p)))
    }

    /// Midpoint of two joints if both are located.
    pub fn midpoint(&self, a: Joint, b: Joint) -> Option<(f64, f64)> {
        let (pa, pb) = (self.get(a)?, self.get(b)?);
        Some(((pa.x + pb.x) / 2.0, (pa.y + pb.y) / 2.0))
    }

    /// Distance in pixels between two located joints.
    pub fn dist(&self, a: Joint, b: Joint) -> Option<f64> {
        let (pa, pb) = (self.get(a)?, self.get(b)?);
        Some((pa.x - pb.x).hypot(pa.y - pb.y))
    }

    /// The skeleton mirrored horizontally about x = `axis_x` with left and right swapped
    /// (a valid skeleton of the mirrored image).
    pub fn flipped(&self, axis_x: f64) -> Skeleton {
        let mut out = Skeleton::empty();
        for j in Joint::ALL {
            let m = j.mirror().index();
            out.points[m] = self.points[j.index()].map(|p| Keypoint {
                x: 2.0 * axis_x - p.x,
                ..p
            });
            out.status[m] = self.status[j.index()];
        }
        out
    }
}

fn check_finite(j: Joint, kp: &Keypoint) -> Result<(), BodyError> {
    if kp.x.is_finite() && kp.y.is_finite() && kp.conf.is_finite() {
        Ok(())
    } else {
        Err(BodyError::NonFinite {
            joint: j.name(),
            x: kp.x,
            y: kp.y,
            conf: kp.conf,
        })
    }
}

/// One point on the wire: `{"joint": "nose", "status": "observed", "x": .., "y": .., "conf": ..}`;
/// missing points carry no coordinates.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WirePoint {
    /// COCO joint.
    pub joint: Joint,
    /// Status (with the completion confidence).
    #[serde(flatten)]
    pub status: PointStatus,
    /// Column in pixels, absent when missing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x: Option<f64>,
    /// Row in pixels, absent when missing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y: Option<f64>,
    /// Confidence, absent when missing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conf: Option<f64>,
}

/// Serialised form of a [`Skeleton`]: 17 points in COCO order.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SkeletonWire {
    /// Points in COCO order.
    pub points: Vec<WirePoint>,
}

impl From<Skeleton> for SkeletonWire {
    fn from(s: Skeleton) -> Self {
        SkeletonWire {
            points: Joint::ALL
                .iter()
                .map(|&j| {
                    let p = s.get(j);
                    WirePoint {
                        joint: j,
                        status: s.status(j),
                        x: p.map(|p| p.x),
                        y: p.map(|p| p.y),
                        conf: p.map(|p| p.conf),
                    }
                })
                .collect(),
        }
    }
}

impl TryFrom<SkeletonWire> for Skeleton {
    type Error = BodyError;
    fn try_from(w: SkeletonWire) -> Result<Self, BodyError> {
        let mut s = Skeleton::empty();
        for p in w.points {
            match (p.status, p.x, p.y) {
                (PointStatus::Missing, _, _) => s.set_missing(p.joint),
                (PointStatus::Observed, Some(x), Some(y)) => {
                    s.set_observed(p.joint, Keypoint::new(x, y, p.conf.unwrap_or(1.0)))?
                }
                (PointStatus::Completed { confidence }, Some(x), Some(y)) => {
                    s.set_completed(p.joint, x, y, confidence)?
                }
                (_, x, y) => {
                    return Err(BodyError::NonFinite {
                        joint: p.joint.name(),
                        x: x.unwrap_or(f64::NAN),
                        y: y.unwrap_or(f64::NAN),
                        conf: p.conf.unwrap_or(f64::NAN),
                    });
                }
            }
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_swaps_sides_and_keeps_nose() {
        assert_eq!(Joint::Nose.mirror(), Joint::Nose);
        assert_eq!(Joint::LeftEye.mirror(), Joint::RightEye);
        assert_eq!(Joint::RightAnkle.mirror(), Joint::LeftAnkle);
        for j in Joint::ALL {
            assert_eq!(j.mirror().mirror(), j);
            assert_eq!(Joint::from_name(j.name()), Some(j));
        }
    }

    #[test]
    fn coco_zero_visibility_is_missing_not_origin() {
        let mut kps = vec![0.0; 51];
        kps[0] = 10.0;
        kps[1] = 20.0;
        kps[2] = 2.0;
        let s = Skeleton::from_coco(1, &kps).unwrap();
        assert_eq!(s.get(Joint::Nose).map(|p| (p.x, p.y)), Some((10.0, 20.0)));
        assert!(s.get(Joint::LeftEye).is_none());
        assert_eq!(s.status(Joint::LeftEye), PointStatus::Missing);
        assert!(Skeleton::from_coco(1, &kps[..50]).is_err());
    }

    #[test]
    fn non_finite_points_are_rejected() {
        let mut s = Skeleton::empty();
        assert!(
            s.set_observed(Joint::Nose, Keypoint::new(f64::NAN, 1.0, 1.0))
                .is_err()
        );
        assert!(s.get(Joint::Nose).is_none());
        let mut det = [[1.0, 2.0, 0.9]; NUM_JOINTS];
        det[3] = [f64::INFINITY, 2.0, 0.9];
        det[4] = [1.0, 2.0, 0.1];
        let s = Skeleton::from_detections(&det, 0.3);
        assert_eq!(s.located_count(), 15);
    }

    #[test]
    fn json_round_trip_keeps_status_and_omits_missing_coordinates() {
        let mut s = Skeleton::empty();
        s.set_observed(Joint::Nose, Keypoint::new(1.5, 2.5, 0.8))
            .unwrap();
        s.set_completed(Joint::LeftKnee, 3.0, 4.0, 0.4).unwrap();
        let js = serde_json::to_string(&s).unwrap();
        assert!(
            js.contains(r#"{"joint":"left_eye","status":"missing"}"#),
            "{js}"
        );
        let back: Skeleton = serde_json::from_str(&js).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn flip_swaps_left_right_and_mirrors_x() {
        let mut s = Skeleton::empty();
        s.set_observed(Joint::LeftWrist, Keypoint::new(10.0, 5.0, 1.0))
            .unwrap();
        let f = s.flipped(0.0);
        assert!(f.get(Joint::LeftWrist).is_none());
        assert_eq!(f.get(Joint::RightWrist).map(|p| p.x), Some(-10.0));
    }
}

//! Decoding of Ultralytics YOLO v8/11 export outputs, NMS, and mapping back to original pixels.
//!
//! Layouts of `output0` ([1, C, N], N anchors, row c holds one quantity for every anchor):
//! - detect: C = 4 + nc: `cx, cy, w, h`, then nc class scores;
//! - pose:   C = 4 + nc + nk * kd: box, nc class scores (1 for person), then nk keypoints of
//!   `x, y[, conf]` (kd = 3 or 2);
//! - obb:    C = 4 + nc + 1: box, nc class scores, then the angle in radians.
//!
//! All coordinates are in network-input (letterboxed) pixels until [`to_detection`] maps them.

// `!(x > t)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::Point2;
use sarmap_geometry::PinholeCamera;
use sarmap_protocol::{BBox, Detection, Keypoint, OrientedBox};
use thiserror::Error;

use crate::preprocess::Letterbox;

/// What the model predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Axis-aligned boxes.
    Detect,
    /// Boxes plus keypoints.
    Pose,
    /// Oriented boxes.
    Obb,
}

impl std::str::FromStr for Task {
    type Err = DecodeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "detect" => Ok(Task::Detect),
            "pose" => Ok(Task::Pose),
            "obb" => Ok(Task::Obb),
            other => Err(DecodeError::UnsupportedTask(other.to_string())),
        }
    }
}

/// Decoding failures.
#[derive(Debug, Error, PartialEq)]
pub enum DecodeError {
    /// A task this agent does not decode (segment, classify).
    #[error("unsupported model task {0:?}: sarmap-agent decodes detect, pose and obb")]
    UnsupportedTask(String),
    /// The output shape does not fit the task and class count.
    #[error(
        "output shape [1, {channels}, {anchors}] does not fit task {task:?} with {nc} classes and keypoints {kpt:?}"
    )]
    Shape {
        /// Rows.
        channels: usize,
        /// Anchors.
        anchors: usize,
        /// Task.
        task: Task,
        /// Class count.
        nc: usize,
        /// Keypoint shape.
        kpt: Option<(usize, usize)>,
    },
    /// The flat buffer length is not channels * anchors.
    #[error("output buffer has {got} values, expected {channels} x {anchors}")]
    BufferSize {
        /// Values.
        got: usize,
        /// Rows.
        channels: usize,
        /// Anchors.
        anchors: usize,
    },
}

/// Decoding settings.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeConfig {
    /// Minimum class score (the research used 0.5).
    pub conf: f32,
    /// IoU above which the lower-scoring box of the same class is suppressed.
    pub iou: f32,
    /// Most detections kept per frame.
    pub max_det: usize,
    /// Only these class ids (None: all).
    pub classes: Option<Vec<usize>>,
    /// Suppress across classes too.
    pub agnostic: bool,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            conf: 0.5,
            iou: 0.7,
            max_det: 300,
            classes: None,
            agnostic: false,
        }
    }
}

/// The output layout of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Task.
    pub task: Task,
    /// Class count.
    pub nc: usize,
    /// Keypoints per detection and values per keypoint (pose).
    pub kpt: Option<(usize, usize)>,
    /// Rows of `output0`.
    pub channels: usize,
    /// Anchors of `output0`.
    pub anchors: usize,
}

impl Layout {
    /// Checks that `[1, channels, anchors]` fits the task; `nc` is the class count from the
    /// metadata (pose and obb may pass None to infer it from the shape).
    pub fn new(
        task: Task,
        nc: Option<usize>,
        kpt: Option<(usize, usize)>,
        channels: usize,
        anchors: usize,
    ) -> Result<Self, DecodeError> {
        let extra = match task {
            Task::Detect => 0,
            Task::Obb => 1,
            Task::Pose => kpt.map(|(n, d)| n * d).unwrap_or(17 * 3),
        };
        let kpt = match task {
            Task::Pose => Some(kpt.unwrap_or((17, 3))),
            _ => None,
        };
        let bad = |nc| DecodeError::Shape {
            channels,
            anchors,
            task,
            nc,
            kpt,
        };
        let inferred = channels
            .checked_sub(4 + extra)
            .ok_or(bad(nc.unwrap_or(0)))?;
        let nc = nc.unwrap_or(inferred);
        if nc == 0 || nc != inferred || kpt.is_some_and(|(_, d)| d != 2 && d != 3) {
            return Err(bad(nc));
        }
        Ok(Layout {
            task,
            nc,
            kpt,
            channels,
            anchors,
        })
    }
}

/// One candidate in network pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct RawDetection {
    /// Class id.
    pub class_id: usize,
    /// Class score.
    pub score: f32,
    /// Centre x.
    pub cx: f32,
    /// Centre y.
    pub cy: f32,
    /// Width.
    pub w: f32,
    /// Height.
    pub h: f32,
    /// OBB angle, radians, regularised so that `w >= h` and angle in [0, pi).
    pub angle: Option<f32>,
    /// Keypoints `x, y, conf` (conf 1 when the model has none).
    pub keypoints: Vec<[f32; 3]>,
}

impl RawDetection {
    fn xyxy(&self) -> [f32; 4] {
        let (hw, hh) = (self.w / 2.0, self.h / 2.0);
        [self.cx - hw, self.cy - hh, self.cx + hw, self.cy + hh]
    }
}

/// Decodes `output0` (flat [1, C, N], row-major), applies the score threshold, class filter,
/// NMS and `max_det`. Returned detections are sorted by score, highest first.
pub fn decode(
    out: &[f32],
    layout: &Layout,
    cfg: &DecodeConfig,
) -> Result<Vec<RawDetection>, DecodeError> {
    let (c, n) = (layout.channels, layout.anchors);
    if out.len() != c * n {
        return Err(DecodeError::BufferSize {
            got: out.len(),
            channels: c,
            anchors: n,
        });
    }
    let row = |r: usize| &out[r * n..(r + 1) * n];
    // Best class per anchor, walking rows so every read is contiguous.
    let mut best = vec![f32::NEG_INFINITY; n];
    let mut arg = vec![0u32; n];
    for k in 0..layout.nc {
        if cfg.classes.as_ref().is_some_and(|cl| !cl.contains(&k)) {
            continue;
        }
        for (i, &v) in row(4 + k).iter().enumerate() {
            if v > best[i] {
                best[i] = v;
                arg[i] = k as u32;
            }
        }
    }
    let mut cands: Vec<RawDetection> = Vec::new();
    let kbase = 4 + layout.nc;
    for i in 0..n {
        let s = best[i];
        // NaN scores fail this comparison and are dropped.
        if !(s > cfg.conf) {
            continue;
        }
        let (mut w, mut h) = (row(2)[i], row(3)[i]);
        if !(w > 0.0 && h > 0.0 && row(0)[i].is_finite() && row(1)[i].is_finite()) {
            continue;
        }
        let angle = if layout.task == Task::Obb {
            let mut a = row(kbase)[i];
            if !a.is_finite() {
                continue;
            }
            if w < h {
                std::mem::swap(&mut w, &mut h);
                a += std::f32::consts::FRAC_PI_2;
            }
            Some(a.rem_euclid(std::f32::consts::PI))
        } else {
            None
        };
        let keypoints = match layout.kpt {
            Some((nk, kd)) if layout.task == Task::Pose => (0..nk)
                .map(|k| {
                    let b = kbase + k * kd;
                    let conf = if kd == 3 { row(b + 2)[i] } else { 1.0 };
                    [row(b)[i], row(b + 1)[i], conf]
                })
                .collect(),
            _ => Vec::new(),
        };
        cands.push(RawDetection {
            class_id: arg[i] as usize,
            score: s,
            cx: row(0)[i],
            cy: row(1)[i],
            w,
            h,
            angle,
            keypoints,
        });
    }
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(nms(cands, cfg))
}

fn nms(cands: Vec<RawDetection>, cfg: &DecodeConfig) -> Vec<RawDetection> {
    let mut kept: Vec<RawDetection> = Vec::new();
    let mut kept_boxes: Vec<[f32; 4]> = Vec::new();
    for d in cands {
        if kept.len() >= cfg.max_det {
            break;
        }
        let b = d.xyxy();
        let suppressed = kept.iter().zip(&kept_boxes).any(|(k, kb)| {
            if !cfg.agnostic && k.class_id != d.class_id {
                return false;
            }
            let iou = match (k.angle, d.angle) {
                (Some(a1), Some(a2)) => rotated_iou(
                    (k.cx as f64, k.cy as f64, k.w as f64, k.h as f64, a1 as f64),
                    (d.cx as f64, d.cy as f64, d.w as f64, d.h as f64, a2 as f64),
                ) as f32,
                _ => iou(kb, &b),
            };
            iou > cfg.iou
        });
        if !suppressed {
            kept_boxes.push(b);
            kept.push(d);
        }
    }
    kept
}

/// IoU of two `[x1, y1, x2, y2]` boxes (0 when either is empty).
pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Corners of a rotated rectangle `(cx, cy, w, h, angle)` (angle clockwise on screen, y down),
/// in counter-clockwise order in a y-up sense (consistent winding for clipping).
pub fn obb_corners(b: (f64, f64, f64, f64, f64)) -> [(f64, f64); 4] {
    let (cx, cy, w, h, a) = b;
    let (s, c) = a.sin_cos();
    let (ux, uy) = (c * w / 2.0, s * w / 2.0);
    let (vx, vy) = (-s * h / 2.0, c * h / 2.0);
    [
        (cx - ux - vx, cy - uy - vy),
        (cx + ux - vx, cy + uy - vy),
        (cx + ux + vx, cy + uy + vy),
        (cx - ux + vx, cy - uy + vy),
    ]
}

fn signed_area(p: &[(f64, f64)]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum::<f64>()
        / 2.0
}

/// Exact IoU of two rotated rectangles `(cx, cy, w, h, angle_rad)`: Sutherland–Hodgman
/// clipping of one convex quadrilateral by the other, then the shoelace area.
pub fn rotated_iou(a: (f64, f64, f64, f64, f64), b: (f64, f64, f64, f64, f64)) -> f64 {
    let area_a = a.2 * a.3;
    let area_b = b.2 * b.3;
    if !(area_a > 0.0 && area_b > 0.0) {
        return 0.0;
    }
    let pa = obb_corners(a);
    let mut pb: Vec<(f64, f64)> = obb_corners(b).to_vec();
    let orient = signed_area(&pa).signum();
    for i in 0..4 {
        let (e0, e1) = (pa[i], pa[(i + 1) % 4]);
        // Positive side = inside, for either winding.
        let side =
            |p: (f64, f64)| orient * ((e1.0 - e0.0) * (p.1 - e0.1) - (e1.1 - e0.1) * (p.0 - e0.0));
        let input = std::mem::take(&mut pb);
        if input.is_empty() {
            break;
        }
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            let (sp, sq) = (side(p), side(q));
            if sp >= 0.0 {
                pb.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                pb.push((p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1)));
            }
        }
    }
    let inter = if pb.len() >= 3 {
        signed_area(&pb).abs()
    } else {
        0.0
    };
    let union = area_a + area_b - inter;
    if union > 0.0 {
        (inter / union).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// Maps a network-pixel detection to the original image: undoes the letterbox, clips to the
/// image, and (when `undistort` carries a camera with distortion) replaces keypoints and box
/// corners by their ideal (undistorted) pixels. Keypoints below `kpt_min_conf` become `None`.
/// Returns None for a box that is empty after clipping.
pub fn to_detection(
    d: &RawDetection,
    lb: &Letterbox,
    names: &[String],
    kpt_min_conf: f32,
    undistort: Option<&PinholeCamera>,
) -> Option<Detection> {
    let (w, h) = (lb.src_w as f64, lb.src_h as f64);
    let clip = |x: f64, y: f64| (x.clamp(0.0, w), y.clamp(0.0, h));
    let und = |x: f64, y: f64| -> (f64, f64) {
        match undistort {
            Some(cam) => match cam.undistort_pixel(&Point2::new(x, y)) {
                Ok(p) => (p.x, p.y),
                Err(_) => (x, y),
            },
            None => (x, y),
        }
    };
    let [x1, y1, x2, y2] = d.xyxy();
    let (ox1, oy1) = lb.to_original(x1 as f64, y1 as f64);
    let (ox2, oy2) = lb.to_original(x2 as f64, y2 as f64);
    let obb = d.angle.map(|a| {
        let (cx, cy) = lb.to_original(d.cx as f64, d.cy as f64);
        OrientedBox {
            cx,
            cy,
            width: d.w as f64 / lb.gain,
            height: d.h as f64 / lb.gain,
            angle_rad: a as f64,
        }
    });
    // For OBB the axis-aligned box is the hull of the rotated corners.
    let (mut bx1, mut by1, mut bx2, mut by2) = match &obb {
        Some(o) => {
            let c = obb_corners((o.cx, o.cy, o.width, o.height, o.angle_rad));
            let xs = c.iter().map(|p| p.0);
            let ys = c.iter().map(|p| p.1);
            (
                xs.clone().fold(f64::INFINITY, f64::min),
                ys.clone().fold(f64::INFINITY, f64::min),
                xs.fold(f64::NEG_INFINITY, f64::max),
                ys.fold(f64::NEG_INFINITY, f64::max),
            )
        }
        None => (ox1, oy1, ox2, oy2),
    };
    if undistort.is_some() {
        // Undistort all four corners and keep their hull, so the contact point (bottom centre)
        // lies on the ideal image.
        let pts = [und(bx1, by1), und(bx2, by1), und(bx1, by2), und(bx2, by2)];
        bx1 = pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        by1 = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        bx2 = pts.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
        by2 = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    }
    let (bx1, by1) = clip(bx1, by1);
    let (bx2, by2) = clip(bx2, by2);
    if !(bx2 > bx1 && by2 > by1) {
        return None;
    }
    let keypoints = if d.keypoints.len() == sarmap_protocol::COCO_KEYPOINTS {
        Some(
            d.keypoints
                .iter()
                .map(|k| {
                    let conf = k[2];
                    if !(conf >= kpt_min_conf) || !k[0].is_finite() || !k[1].is_finite() {
                        return None;
                    }
                    let (x, y) = lb.to_original(k[0] as f64, k[1] as f64);
                    let (x, y) = und(x, y);
                    let (x, y) = clip(x, y);
                    Some(Keypoint(x, y, (conf as f64).clamp(0.0, 1.0)))
                })
                .collect(),
        )
    } else {
        None
    };
    Some(Detection {
        class: names
            .get(d.class_id)
            .cloned()
            .unwrap_or_else(|| d.class_id.to_string()),
        class_id: Some(d.class_id as u32),
        score: (d.score as f64).clamp(0.0, 1.0),
        bbox: BBox {
            x_min: bx1,
            y_min: by1,
            x_max: bx2,
            y_max: by2,
        },
        obb,
        keypoints,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn rotated_iou_of_axis_aligned_boxes_equals_plain_iou() {
        let a = (10.0, 10.0, 8.0, 4.0, 0.0);
        let b = (12.0, 11.0, 8.0, 4.0, 0.0);
        let plain = iou(&[6.0, 8.0, 14.0, 12.0], &[8.0, 9.0, 16.0, 13.0]) as f64;
        assert!((rotated_iou(a, b) - plain).abs() < 1e-6);
    }

    #[test]
    fn rotated_iou_square_and_its_45_degree_turn() {
        // Unit square vs same square turned 45°: intersection is a regular octagon of area
        // 2(sqrt2 - 1) (side 1): IoU = A / (2 - A).
        let a = (0.0, 0.0, 1.0, 1.0, 0.0);
        let b = (0.0, 0.0, 1.0, 1.0, std::f64::consts::FRAC_PI_4);
        let oct = 2.0 * (2f64.sqrt() - 1.0);
        assert!((rotated_iou(a, b) - oct / (2.0 - oct)).abs() < 1e-12);
        assert!((rotated_iou(a, a) - 1.0).abs() < 1e-12);
        assert_eq!(rotated_iou(a, (5.0, 5.0, 1.0, 1.0, 0.3)), 0.0);
        // A 90° turn of a w x h box is the h x w box.
        let c = (3.0, 4.0, 6.0, 2.0, 0.0);
        let d = (3.0, 4.0, 2.0, 6.0, std::f64::consts::FRAC_PI_2);
        assert!((rotated_iou(c, d) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn layout_rejects_wrong_channel_counts() {
        assert!(Layout::new(Task::Detect, Some(80), None, 84, 8400).is_ok());
        assert!(Layout::new(Task::Detect, Some(80), None, 85, 8400).is_err());
        assert_eq!(
            Layout::new(Task::Pose, None, Some((17, 3)), 56, 8400)
                .unwrap()
                .nc,
            1
        );
        assert_eq!(
            Layout::new(Task::Obb, Some(15), None, 20, 21504)
                .unwrap()
                .nc,
            15
        );
        assert!(Layout::new(Task::Pose, None, Some((17, 3)), 40, 8400).is_err());
    }

    #[test]
    fn nan_scores_and_empty_boxes_are_dropped() {
        let layout = Layout::new(Task::Detect, Some(1), None, 5, 3).unwrap();
        #[rustfmt::skip]
        let out = [
            10.0, 10.0, 10.0,
            10.0, 10.0, 10.0,
            4.0, 0.0, 4.0,
            4.0, 4.0, f32::NAN,
            f32::NAN, 0.9, 0.9,
        ];
        assert!(
            decode(&out, &layout, &DecodeConfig::default())
                .unwrap()
                .is_empty()
        );
    }
}

//! Semantic validation of decoded messages: units, ranges, finiteness, structure.

use crate::error::ProtocolError;
use crate::messages::*;
use crate::{COCO_KEYPOINTS, MAX_DETECTIONS, PROTOCOL_VERSION};

/// Largest image edge accepted, px (16K sensors are the practical ceiling).
pub const MAX_IMAGE_EDGE: u32 = 16_384;

/// Boxes may overhang the image by this many pixels (detectors round and pad at the border).
pub const BOX_TOLERANCE_PX: f64 = 2.0;

/// Narrowest and widest field of view, degrees, that a pinhole model may claim along either image
/// axis: beyond them the focal length is in another unit (mm, metres) or for another image size.
pub const FOV_RANGE_DEG: (f64, f64) = (0.5, 175.0);

/// Largest distance of a camera from its robot's body origin, m (a telescopic mast on a fixed
/// camera; a drone's or ground robot's mount is well under a metre).
pub const MAX_MOUNT_OFFSET_M: f64 = 20.0;

/// Largest tangential distortion coefficient accepted (real lenses stay below 0.01); radial
/// coefficients are bounded at 10, 100 and 1000 (k1, k2, k3).
pub const MAX_TANGENTIAL: f64 = 0.1;

/// A message that can check itself after decoding.
pub trait Validate {
    /// Ok when every field is in range; otherwise the first problem found.
    fn validate(&self) -> Result<(), ProtocolError>;
}

/// True when `s` is a valid sarmap identifier (1-64 of `[A-Za-z0-9_-]`), safe inside a key expression.
pub fn is_valid_id(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

pub(crate) fn check_id(field: &str, value: &str) -> Result<(), ProtocolError> {
    if is_valid_id(value) {
        Ok(())
    } else {
        Err(ProtocolError::BadId {
            field: field.to_string(),
            value: value.to_string(),
        })
    }
}

fn check_version(v: u32) -> Result<(), ProtocolError> {
    if v == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(ProtocolError::UnsupportedVersion {
            found: v,
            supported: PROTOCOL_VERSION,
        })
    }
}

fn finite(field: &str, value: f64) -> Result<(), ProtocolError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ProtocolError::NotFinite {
            field: field.to_string(),
            value,
        })
    }
}

fn in_range(
    field: &str,
    value: f64,
    lo: f64,
    hi: f64,
    range: &'static str,
) -> Result<(), ProtocolError> {
    finite(field, value)?;
    if value < lo || value > hi {
        return Err(ProtocolError::OutOfRange {
            field: field.to_string(),
            value,
            range,
        });
    }
    Ok(())
}

fn all_finite(field: &str, values: &[f64]) -> Result<(), ProtocolError> {
    // The field name is only built for the error: this runs for every box of every frame.
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => finite(&format!("{field}[{i}]"), values[i]),
        None => Ok(()),
    }
}

/// The detailed checks of one detection, naming the field at fault.
fn check_detection(
    i: usize,
    d: &crate::Detection,
    width: u32,
    height: u32,
) -> Result<(), ProtocolError> {
    let f = |s: &str| format!("detections[{i}].{s}");
    if d.class.is_empty() || d.class.len() > 64 {
        return Err(ProtocolError::Invalid {
            field: f("class"),
            reason: "class name must be 1-64 bytes".into(),
        });
    }
    check_score(&f("score"), d.score)?;
    check_bbox(&f("bbox"), &d.bbox, width, height)?;
    if let Some(o) = &d.obb {
        all_finite(&f("obb"), &[o.cx, o.cy, o.width, o.height, o.angle_rad])?;
        if o.width <= 0.0 || o.height <= 0.0 {
            return Err(ProtocolError::Invalid {
                field: f("obb"),
                reason: format!("sides must be positive, got {} × {}", o.width, o.height),
            });
        }
    }
    if let Some(kps) = &d.keypoints {
        if kps.len() != COCO_KEYPOINTS {
            return Err(ProtocolError::Invalid {
                field: f("keypoints"),
                reason: format!(
                    "needs exactly {COCO_KEYPOINTS} entries (COCO order), got {}",
                    kps.len()
                ),
            });
        }
        let (w, h) = (f64::from(width), f64::from(height));
        for (j, kp) in kps.iter().enumerate() {
            let Some(kp) = kp else { continue };
            let kf = format!("detections[{i}].keypoints[{j}]");
            all_finite(&kf, &[kp.0, kp.1, kp.2])?;
            check_score(&format!("{kf}.confidence"), kp.2)?;
            let t = BOX_TOLERANCE_PX;
            if kp.0 < -t || kp.1 < -t || kp.0 > w + t || kp.1 > h + t {
                return Err(ProtocolError::Invalid {
                    field: kf,
                    reason: format!("point ({}, {}) lies outside the image", kp.0, kp.1),
                });
            }
        }
    }
    Ok(())
}

/// Whether a detection passes every check below, without building any field name: the common
/// case at tens of thousands of detections per second. When it does not, the detailed checks
/// run to say exactly what is wrong; the two must agree (a proptest checks they do).
fn detection_ok(d: &crate::Detection, width: u32, height: u32) -> bool {
    let (w, h) = (f64::from(width), f64::from(height));
    let t = BOX_TOLERANCE_PX;
    let unit = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
    let b = &d.bbox;
    let inside = |x: f64, y: f64| x >= -t && y >= -t && x <= w + t && y <= h + t;
    !d.class.is_empty()
        && d.class.len() <= 64
        && unit(d.score)
        && [b.x_min, b.y_min, b.x_max, b.y_max]
            .iter()
            .all(|v| v.is_finite())
        && b.x_min < b.x_max
        && b.y_min < b.y_max
        && inside(b.x_min, b.y_min)
        && inside(b.x_max, b.y_max)
        && d.obb.as_ref().is_none_or(|o| {
            [o.cx, o.cy, o.width, o.height, o.angle_rad]
                .iter()
                .all(|v| v.is_finite())
                && o.width > 0.0
                && o.height > 0.0
        })
        && d.keypoints.as_ref().is_none_or(|kps| {
            kps.len() == COCO_KEYPOINTS
                && kps.iter().flatten().all(|kp| {
                    kp.0.is_finite() && kp.1.is_finite() && unit(kp.2) && inside(kp.0, kp.1)
                })
        })
}

fn check_stamp(stamp_ns: i64) -> Result<(), ProtocolError> {
    if stamp_ns < 0 {
        return Err(ProtocolError::OutOfRange {
            field: "stamp_ns".into(),
            value: stamp_ns as f64,
            range: "[0, ∞) nanoseconds since the Unix epoch",
        });
    }
    Ok(())
}

fn check_image(width: u32, height: u32) -> Result<(), ProtocolError> {
    for (field, v) in [("image width", width), ("image height", height)] {
        if v == 0 || v > MAX_IMAGE_EDGE {
            return Err(ProtocolError::OutOfRange {
                field: field.into(),
                value: f64::from(v),
                range: "[1, 16384] px",
            });
        }
    }
    Ok(())
}

fn check_quaternion(field: &str, q: &[f64; 4]) -> Result<(), ProtocolError> {
    all_finite(field, q)?;
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    // Senders normalise in f32 at worst; anything further off is a unit or ordering mistake.
    if (norm - 1.0).abs() > 1e-3 {
        return Err(ProtocolError::Invalid {
            field: field.to_string(),
            reason: format!("quaternion norm {norm:.6} is not 1 (expected unit [x, y, z, w])"),
        });
    }
    Ok(())
}

fn check_geo(field: &str, g: &GeoPoint) -> Result<(), ProtocolError> {
    in_range(
        &format!("{field}.lat_deg"),
        g.lat_deg,
        -90.0,
        90.0,
        "[-90, 90] degrees",
    )?;
    in_range(
        &format!("{field}.lon_deg"),
        g.lon_deg,
        -180.0,
        180.0,
        "[-180, 180] degrees",
    )?;
    in_range(
        &format!("{field}.alt_m"),
        g.alt_m,
        -11_000.0,
        100_000.0,
        "[-11 km, 100 km]",
    )
}

/// Checks a box: finite, ordered, inside `width × height` up to [`BOX_TOLERANCE_PX`].
pub fn check_bbox(field: &str, b: &BBox, width: u32, height: u32) -> Result<(), ProtocolError> {
    all_finite(field, &[b.x_min, b.y_min, b.x_max, b.y_max])?;
    if b.x_min >= b.x_max || b.y_min >= b.y_max {
        return Err(ProtocolError::Invalid {
            field: field.to_string(),
            reason: format!(
                "box [{}, {}, {}, {}] is empty or inverted (need x_min < x_max, y_min < y_max)",
                b.x_min, b.y_min, b.x_max, b.y_max
            ),
        });
    }
    let (w, h) = (f64::from(width), f64::from(height));
    let t = BOX_TOLERANCE_PX;
    if b.x_min < -t || b.y_min < -t || b.x_max > w + t || b.y_max > h + t {
        return Err(ProtocolError::Invalid {
            field: field.to_string(),
            reason: format!(
                "box [{}, {}, {}, {}] lies outside the {width}×{height} image",
                b.x_min, b.y_min, b.x_max, b.y_max
            ),
        });
    }
    Ok(())
}

fn check_score(field: &str, s: f64) -> Result<(), ProtocolError> {
    in_range(field, s, 0.0, 1.0, "[0, 1]")
}

fn implausible(field: &str, reason: String) -> Result<(), ProtocolError> {
    Err(ProtocolError::Implausible {
        field: field.to_string(),
        reason,
    })
}

/// Physical plausibility of a camera model: focal lengths give a field of view in
/// [`FOV_RANGE_DEG`], pixels are not more than 2:1, the principal point lies in the image, the
/// skew is small, the lens does not fold the image back on itself, and the mount is within
/// [`MAX_MOUNT_OFFSET_M`] of the body.
fn check_camera_plausible(c: &CameraInfo) -> Result<(), ProtocolError> {
    let k = &c.intrinsics;
    let (w, h) = (f64::from(c.width), f64::from(c.height));
    let (lo, hi) = FOV_RANGE_DEG;
    for (field, f, edge) in [("intrinsics.fx", k.fx, w), ("intrinsics.fy", k.fy, h)] {
        let fov = 2.0 * (edge / (2.0 * f)).atan().to_degrees();
        if !(lo..=hi).contains(&fov) {
            return implausible(
                field,
                format!(
                    "{f} px over {edge} px is a {fov:.3}° field of view, outside [{lo}, {hi}]° \
                     (focal length in pixels of this image size?)"
                ),
            );
        }
    }
    let aspect = k.fx / k.fy;
    if !(0.5..=2.0).contains(&aspect) {
        return implausible(
            "intrinsics.fy",
            format!("fx / fy = {aspect:.3}: pixels more than 2:1 from square"),
        );
    }
    for (field, v, edge) in [("intrinsics.cx", k.cx, w), ("intrinsics.cy", k.cy, h)] {
        if !(0.0..=edge).contains(&v) {
            return implausible(
                field,
                format!("principal point {v} px lies outside the image [0, {edge}] px"),
            );
        }
    }
    if k.skew.abs() > 0.1 * k.fx {
        return implausible(
            "intrinsics.skew",
            format!("{} px is more than 10 % of fx", k.skew),
        );
    }
    let d = &c.distortion;
    for (field, v) in [("distortion.p1", d.p1), ("distortion.p2", d.p2)] {
        if v.abs() > MAX_TANGENTIAL {
            return implausible(field, format!("|{v}| > {MAX_TANGENTIAL}"));
        }
    }
    // Brown-Conrady coefficients of real lenses, even wide ones, stay orders of magnitude below
    // these; beyond, the model describes no lens (or the units are wrong).
    for (field, v, limit) in [
        ("distortion.k1", d.k1, 10.0),
        ("distortion.k2", d.k2, 100.0),
        ("distortion.k3", d.k3, 1000.0),
    ] {
        if v.abs() > limit {
            return implausible(field, format!("|{v}| > {limit}"));
        }
    }
    // The radial model r_d = r (1 + k1 r² + k2 r⁴ + k3 r⁶) must grow with r until it reaches the
    // image's farthest corner, or two directions map to one pixel and undistortion has no answer.
    let corner = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .iter()
        .map(|(u, v)| ((u - k.cx) / k.fx).hypot((v - k.cy) / k.fy))
        .fold(0.0, f64::max);
    let radial = |r: f64| {
        let r2 = r * r;
        r * (1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3)))
    };
    let slope = |r: f64| {
        let r2 = r * r;
        1.0 + r2 * (3.0 * d.k1 + r2 * (5.0 * d.k2 + r2 * 7.0 * d.k3))
    };
    // Undistorted radius 12 is 85° off axis: a pinhole model ends well before.
    let (steps, r_end) = (4096, 12.0);
    let mut reached = false;
    for i in 1..=steps {
        let r = r_end * f64::from(i) / f64::from(steps);
        if slope(r) <= 0.0 {
            return implausible(
                "distortion",
                format!(
                    "radial distortion (k1 {}, k2 {}, k3 {}) folds back at normalised radius \
                     {r:.3}, inside the image (corner at {corner:.3})",
                    d.k1, d.k2, d.k3
                ),
            );
        }
        if radial(r) >= corner {
            reached = true;
            break;
        }
    }
    if !reached {
        return implausible(
            "distortion",
            format!(
                "radial distortion (k1 {}, k2 {}, k3 {}) never reaches the image corner \
                 (normalised radius {corner:.3}): the corners would be more than 85° off axis",
                d.k1, d.k2, d.k3
            ),
        );
    }
    let t = &c.camera_to_body.translation;
    let offset = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    if offset > MAX_MOUNT_OFFSET_M {
        return implausible(
            "camera_to_body.translation",
            format!("camera {offset:.3} m from the body origin (limit {MAX_MOUNT_OFFSET_M} m)"),
        );
    }
    in_range(
        "ground_z_m",
        c.ground_z_m,
        -11_000.0,
        10_000.0,
        "[-11 km, 10 km]",
    )
}

impl Validate for CameraInfo {
    fn validate(&self) -> Result<(), ProtocolError> {
        check_version(self.v)?;
        check_id("robot", &self.robot)?;
        check_id("camera", &self.camera)?;
        check_stamp(self.stamp_ns)?;
        check_image(self.width, self.height)?;
        let k = &self.intrinsics;
        all_finite("intrinsics", &[k.fx, k.fy, k.cx, k.cy, k.skew])?;
        for (f, v) in [("intrinsics.fx", k.fx), ("intrinsics.fy", k.fy)] {
            in_range(f, v, 1.0, 1e6, "[1, 1e6] px")?;
        }
        let d = &self.distortion;
        all_finite("distortion", &[d.k1, d.k2, d.p1, d.p2, d.k3])?;
        all_finite(
            "camera_to_body.translation",
            &self.camera_to_body.translation,
        )?;
        check_quaternion("camera_to_body.rotation", &self.camera_to_body.rotation)?;
        finite("ground_z_m", self.ground_z_m)?;
        if let Some(h) = &self.ground_homography {
            all_finite("ground_homography", &h.concat())?;
            let det = h[0][0] * (h[1][1] * h[2][2] - h[1][2] * h[2][1])
                - h[0][1] * (h[1][0] * h[2][2] - h[1][2] * h[2][0])
                + h[0][2] * (h[1][0] * h[2][1] - h[1][1] * h[2][0]);
            // Only exact singularity is refused here: pixel→metre homographies legitimately mix
            // entries of 1e-3 (scale) and 1e3 (offsets), so any scale-relative threshold would
            // refuse valid calibrations far from the mission origin. Conditioning is checked
            // where the matrix is used (sarmap-geometry), and counted there.
            if det == 0.0 || !det.is_finite() {
                return Err(ProtocolError::Invalid {
                    field: "ground_homography".into(),
                    reason: format!("matrix is singular (det = {det:e})"),
                });
            }
        }
        check_camera_plausible(self)
    }
}

impl Validate for RobotPose {
    fn validate(&self) -> Result<(), ProtocolError> {
        check_version(self.v)?;
        check_id("robot", &self.robot)?;
        check_stamp(self.stamp_ns)?;
        if self.position_enu.is_none() && self.geodetic.is_none() {
            return Err(ProtocolError::Invalid {
                field: "position_enu/geodetic".into(),
                reason: "a pose needs position_enu, geodetic, or both".into(),
            });
        }
        if let Some(p) = &self.position_enu {
            all_finite("position_enu", p)?;
            for (i, v) in p.iter().enumerate() {
                // 1000 km from the mission origin means the sender confused units or frames.
                in_range(&format!("position_enu[{i}]"), *v, -1e6, 1e6, "±1000 km")?;
            }
        }
        if let Some(g) = &self.geodetic {
            check_geo("geodetic", g)?;
        }
        if let Some(h) = self.height_agl_m {
            in_range("height_agl_m", h, -100.0, 10_000.0, "[-100, 10000] m")?;
        }
        check_quaternion("orientation", &self.orientation)?;
        if let Some(c) = &self.covariance {
            if c.len() != 36 {
                return Err(ProtocolError::Invalid {
                    field: "covariance".into(),
                    reason: format!("needs 36 values (row-major 6×6), got {}", c.len()),
                });
            }
            all_finite("covariance", c)?;
            for i in 0..6 {
                if c[i * 6 + i] < 0.0 {
                    return Err(ProtocolError::Invalid {
                        field: format!("covariance[{}]", i * 6 + i),
                        reason: format!("negative variance {}", c[i * 6 + i]),
                    });
                }
            }
        }
        if let Some(f) = &self.fix {
            in_range("fix.hdop", f.hdop, 0.0, 100.0, "[0, 100]")?;
        }
        Ok(())
    }
}

impl Validate for DetectionFrame {
    fn validate(&self) -> Result<(), ProtocolError> {
        check_version(self.v)?;
        check_id("robot", &self.robot)?;
        check_id("camera", &self.camera)?;
        check_stamp(self.stamp_ns)?;
        check_image(self.image_width, self.image_height)?;
        if self.detections.len() > MAX_DETECTIONS {
            return Err(ProtocolError::Invalid {
                field: "detections".into(),
                reason: format!(
                    "{} detections exceed the limit of {MAX_DETECTIONS}",
                    self.detections.len()
                ),
            });
        }
        for (i, d) in self.detections.iter().enumerate() {
            if !detection_ok(d, self.image_width, self.image_height) {
                check_detection(i, d, self.image_width, self.image_height)?;
            }
        }
        Ok(())
    }
}

impl Validate for MarkerDrop {
    fn validate(&self) -> Result<(), ProtocolError> {
        check_version(self.v)?;
        check_id("robot", &self.robot)?;
        check_id("marker", &self.marker)?;
        check_stamp(self.stamp_ns)?;
        // A diameter of 67 means centimetres or millimetres were sent where metres are due.
        in_range("diameter_m", self.diameter_m, 0.005, 2.0, "[0.005, 2] m")?;
        if let Some(p) = &self.position_enu {
            all_finite("position_enu", p)?;
        }
        if let Some(g) = &self.geodetic {
            check_geo("geodetic", g)?;
        }
        Ok(())
    }
}

impl Validate for MarkerSighting {
    fn validate(&self) -> Result<(), ProtocolError> {
        check_version(self.v)?;
        check_id("robot", &self.robot)?;
        check_id("camera", &self.camera)?;
        if let Some(m) = &self.marker {
            check_id("marker", m)?;
        }
        check_stamp(self.stamp_ns)?;
        check_image(self.image_width, self.image_height)?;
        check_score("score", self.score)?;
        check_bbox("bbox", &self.bbox, self.image_width, self.image_height)
    }
}

impl Validate for MarkerRange {
    fn validate(&self) -> Result<(), ProtocolError> {
        check_version(self.v)?;
        check_id("robot", &self.robot)?;
        check_id("marker", &self.marker)?;
        check_id("target_robot", &self.target_robot)?;
        check_stamp(self.stamp_ns)?;
        in_range("range_m", self.range_m, 0.0, 10_000.0, "[0, 10000] m")?;
        in_range("sigma_m", self.sigma_m, 0.0, 1_000.0, "[0, 1000] m")
    }
}

impl Validate for Message {
    fn validate(&self) -> Result<(), ProtocolError> {
        match self {
            Message::Camera(m) => m.validate(),
            Message::Pose(m) => m.validate(),
            Message::Detections(m) => m.validate(),
            Message::MarkerDrop(m) => m.validate(),
            Message::MarkerSighting(m) => m.validate(),
            Message::MarkerRange(m) => m.validate(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BBox, Detection, DetectionFrame, Keypoint, OrientedBox, PROTOCOL_VERSION};
    use proptest::prelude::*;

    /// Values around every boundary the checks use (image 640×480, tolerance, [0, 1]).
    fn edgy() -> impl Strategy<Value = f64> {
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(-BOX_TOLERANCE_PX - 0.01),
            Just(-BOX_TOLERANCE_PX),
            Just(0.0),
            Just(1.0),
            Just(1.0001),
            Just(480.0 + BOX_TOLERANCE_PX),
            Just(640.0 + BOX_TOLERANCE_PX + 0.01),
            -20.0..700.0f64,
        ]
    }

    fn detection() -> impl Strategy<Value = Detection> {
        let kp =
            proptest::option::of((edgy(), edgy(), edgy()).prop_map(|(x, y, c)| Keypoint(x, y, c)));
        (
            prop_oneof![
                Just(String::new()),
                Just("person".to_string()),
                Just("x".repeat(65))
            ],
            edgy(),
            (edgy(), edgy(), edgy(), edgy()),
            proptest::option::of((edgy(), edgy(), edgy(), edgy(), edgy())),
            proptest::option::of(proptest::collection::vec(kp, 16..=17)),
        )
            .prop_map(|(class, score, (a, b, c, d), obb, keypoints)| Detection {
                class,
                class_id: None,
                score,
                bbox: BBox {
                    x_min: a,
                    y_min: b,
                    x_max: c,
                    y_max: d,
                },
                obb: obb.map(|(cx, cy, width, height, angle_rad)| OrientedBox {
                    cx,
                    cy,
                    width,
                    height,
                    angle_rad,
                }),
                keypoints,
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4000))]
        #[test]
        fn fast_path_agrees_with_the_detailed_checks(d in detection()) {
            let fast = detection_ok(&d, 640, 480);
            let frame = DetectionFrame {
                v: PROTOCOL_VERSION,
                robot: "r1".into(),
                camera: "c".into(),
                stamp_ns: 1,
                frame: 1,
                image_width: 640,
                image_height: 480,
                detections: vec![d],
            };
            let detailed = check_detection(0, &frame.detections[0], 640, 480).is_ok();
            prop_assert_eq!(fast, detailed);
            prop_assert_eq!(frame.validate().is_ok(), detailed);
        }
    }
}

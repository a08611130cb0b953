//! Drone height above ground from the agent's own OBB detections of vehicles of known width
//! (the `[altitude]` table), through `sarmap_navigation::altitude` and its `AltitudeFilter`.
//!
//! Per processed frame: the oriented boxes of the configured vehicle classes, the camera model,
//! and the camera's tilt from `camera_model.camera_to_body` and the current body attitude give
//! one per-frame estimate; [`crate::pose::NmeaPoseState`] folds it into its filter and
//! publishes it in the drone's `RobotPose` (`height_agl_m`, z variance, source `known_size` /
//! `fused`). See docs/localization.md ("Altitude in the drone's pose").

// `!(x > t)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{UnitQuaternion, Vector3};
use sarmap_geometry::PinholeCamera;
use sarmap_navigation::AltitudeFilterConfig;
use sarmap_navigation::{
    AltitudeConfig, AltitudeError, AltitudeEstimate, CameraAttitude, Tilt, VehicleBox,
    VehicleClass, estimate_altitude, estimate_altitude_tilt,
};

/// Where the agent takes the camera's tilt from for the known-size altitude.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TiltSource {
    /// The mount and the body attitude (gimbal, autopilot).
    #[default]
    Pose,
    /// Not known: searched from the boxes, and refused when they cannot tell it.
    Unknown,
}
use sarmap_protocol::{DetectionFrame, Transform};

use crate::config::ConfigError;

/// One vehicle class of known width (`[[altitude.classes]]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleClassConfig {
    /// Detector class label, as the model names it.
    pub name: String,
    /// Nominal width of the outline seen from above, metres (car: 1.85, the research's value).
    pub width_m: f64,
    /// Spread of real widths around the nominal, 1 sigma, metres.
    #[serde(default = "d_width_sigma")]
    pub width_sigma_m: f64,
    /// Height of the widest outline above the road, metres (mirrors / shoulder line).
    #[serde(default = "d_plane_height")]
    pub plane_height_m: f64,
    /// Spread of that height, 1 sigma, metres.
    #[serde(default = "d_plane_height_sigma")]
    pub plane_height_sigma_m: f64,
    /// Smallest accepted ground length/width ratio (boxes that are not car-shaped are dropped).
    #[serde(default = "d_aspect_min")]
    pub aspect_min: f64,
    /// Largest accepted ground length/width ratio.
    #[serde(default = "d_aspect_max")]
    pub aspect_max: f64,
    /// Nominal outline length, metres (axis-aligned boxes mix length and width by the yaw).
    #[serde(default = "d_length")]
    pub length_m: f64,
    /// Spread of real lengths, 1 sigma, metres.
    #[serde(default = "d_length_sigma")]
    pub length_sigma_m: f64,
    /// Roof height above the road, metres (an axis-aligned box bounds the whole body).
    #[serde(default = "d_body_height")]
    pub body_height_m: f64,
}

fn d_length() -> f64 {
    VehicleClass::car().length_m
}
fn d_length_sigma() -> f64 {
    VehicleClass::car().length_sigma_m
}
fn d_body_height() -> f64 {
    VehicleClass::car().body_height_m
}

fn d_width_sigma() -> f64 {
    VehicleClass::car().width_sigma_m
}
fn d_plane_height() -> f64 {
    VehicleClass::car().plane_height_m
}
fn d_plane_height_sigma() -> f64 {
    VehicleClass::car().plane_height_sigma_m
}
fn d_aspect_min() -> f64 {
    VehicleClass::car().aspect_range.0
}
fn d_aspect_max() -> f64 {
    VehicleClass::car().aspect_range.1
}

impl From<&VehicleClass> for VehicleClassConfig {
    fn from(c: &VehicleClass) -> Self {
        VehicleClassConfig {
            name: c.name.clone(),
            width_m: c.width_m,
            width_sigma_m: c.width_sigma_m,
            plane_height_m: c.plane_height_m,
            plane_height_sigma_m: c.plane_height_sigma_m,
            aspect_min: c.aspect_range.0,
            aspect_max: c.aspect_range.1,
            length_m: c.length_m,
            length_sigma_m: c.length_sigma_m,
            body_height_m: c.body_height_m,
        }
    }
}

/// The known-size altitude estimator (the `[altitude]` table). Defaults are
/// `sarmap_navigation`'s: car 1.85 m and van 2.0 m wide, aspect 1.7–3.4.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AltitudeSection {
    /// `true`: run it (an OBB model gives oriented boxes, a detect model axis-aligned ones);
    /// `false`: never; absent: run it when the model is an OBB model that has at least one of
    /// the configured vehicle classes.
    pub enabled: Option<bool>,
    /// Where the camera's tilt comes from: `pose` (the mount `camera_model.camera_to_body` and
    /// the body attitude: a gimbal or autopilot attitude) or `unknown` (searched from the boxes;
    /// frames whose boxes cannot tell it are refused).
    pub tilt: TiltSource,
    /// Vehicle classes of known width.
    pub classes: Vec<VehicleClassConfig>,
    /// Boxes below this detector score are skipped (on top of `detect.conf`).
    pub min_score: f64,
    /// Fewest boxes that must survive filtering and outlier rejection for a frame's estimate
    /// (1 accepts a single, unverifiable car).
    pub min_boxes: usize,
    /// Boxes whose short side is below this many pixels are skipped.
    pub min_short_side_px: f64,
    /// 1-sigma noise of a box's measured short side, pixels.
    pub width_sigma_px: f64,
    /// Relative error of the nominal widths against the local fleet, common to all boxes.
    pub fleet_width_sigma_rel: f64,
    /// Median/MAD outlier gate, robust sigmas.
    pub mad_gate: f64,
    /// Huber M-estimator tuning constant, standardised residuals.
    pub huber_c: f64,
    /// Boxes reaching within this many pixels of the image border are cut and skipped.
    pub border_margin_px: f64,
    /// Box side noise in proportion to the side, 1-sigma fraction (both box kinds).
    pub box_sigma_rel: f64,
    /// Refuse a frame whose boxes scatter more than this many times the variance their sizes
    /// predict.
    pub max_scatter_ratio: f64,
    /// Refuse a frame's estimate whose 1-sigma exceeds this fraction of the height.
    pub max_sigma_rel: f64,
    /// Filter: white vertical-acceleration spectral density, m²/s³.
    pub accel_psd: f64,
    /// Filter: innovation gate, sigmas.
    pub gate_sigma: f64,
    /// Filter: restart from the measurement after this many consecutive gate rejections.
    pub reset_after_rejects: usize,
    /// An altitude with no accepted frame estimate for longer than this is not used, seconds.
    pub max_age_s: f64,
    /// WGS84 ellipsoidal height of the ground under the drone, metres, to turn the height
    /// above ground into the pose's altitude. Absent: learned while the GPS fix is valid
    /// (GPS altitude minus the known-size height, averaged).
    pub ground_alt_m: Option<f64>,
}

impl Default for AltitudeSection {
    fn default() -> Self {
        let a = AltitudeConfig::default();
        let f = AltitudeFilterConfig::default();
        AltitudeSection {
            enabled: None,
            tilt: TiltSource::Pose,
            classes: a.classes.iter().map(VehicleClassConfig::from).collect(),
            min_score: a.min_score,
            min_boxes: a.min_used,
            min_short_side_px: a.min_short_side_px,
            width_sigma_px: a.width_sigma_px,
            fleet_width_sigma_rel: a.fleet_width_sigma_rel,
            mad_gate: a.mad_gate,
            huber_c: a.huber_c,
            border_margin_px: a.border_margin_px,
            box_sigma_rel: a.box_sigma_rel,
            max_scatter_ratio: a.max_scatter_ratio,
            max_sigma_rel: a.max_sigma_rel,
            accel_psd: f.accel_psd,
            gate_sigma: f.gate_sigma,
            reset_after_rejects: f.reset_after_rejects,
            max_age_s: 3.0,
            ground_alt_m: None,
        }
    }
}

impl AltitudeSection {
    /// Checks every value (with the value in the error).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |what: &str, v: f64, want: &str| {
            Err(ConfigError::Invalid(format!(
                "altitude.{what} = {v}: must be {want}"
            )))
        };
        for c in &self.classes {
            if !(c.width_m > 0.0 && c.width_m < 10.0) {
                return bad(
                    &format!("classes[{}].width_m", c.name),
                    c.width_m,
                    "in (0, 10) m",
                );
            }
            if !(c.width_sigma_m >= 0.0 && c.plane_height_sigma_m >= 0.0) {
                return bad(
                    &format!("classes[{}].width_sigma_m/plane_height_sigma_m", c.name),
                    c.width_sigma_m.min(c.plane_height_sigma_m),
                    ">= 0",
                );
            }
            if !(c.plane_height_m.abs() < 10.0) {
                return bad(
                    &format!("classes[{}].plane_height_m", c.name),
                    c.plane_height_m,
                    "finite, within ±10 m",
                );
            }
            if !(c.aspect_min >= 1.0 && c.aspect_max >= c.aspect_min) {
                return bad(
                    &format!("classes[{}].aspect_min", c.name),
                    c.aspect_min,
                    ">= 1 and <= aspect_max",
                );
            }
        }
        if self.min_boxes == 0 {
            return bad("min_boxes", 0.0, ">= 1");
        }
        if !(self.max_age_s > 0.0) {
            return bad("max_age_s", self.max_age_s, "> 0");
        }
        if !(self.accel_psd > 0.0) || !(self.gate_sigma > 0.0) {
            return bad(
                "accel_psd/gate_sigma",
                self.accel_psd.min(self.gate_sigma),
                "> 0",
            );
        }
        if let Some(g) = self.ground_alt_m
            && !(g.abs() < 10_000.0)
        {
            return bad("ground_alt_m", g, "within ±10 000 m");
        }
        // The estimator checks the rest (sigmas, gates) with its own messages.
        estimate_altitude::<VehicleBox>(
            &[],
            &PinholeCamera::ideal(2, 2, 1.0, 1.0, 1.0, 1.0)
                .map_err(|e| ConfigError::Invalid(e.to_string()))?,
            &CameraAttitude::NADIR,
            &self.estimator_config(),
        )
        .map(|_| ())
        .or_else(|e| match e {
            AltitudeError::InvalidConfig { .. } => {
                Err(ConfigError::Invalid(format!("altitude: {e}")))
            }
            _ => Ok(()),
        })
    }

    /// The estimator settings.
    pub fn estimator_config(&self) -> AltitudeConfig {
        AltitudeConfig {
            classes: self
                .classes
                .iter()
                .map(|c| VehicleClass {
                    name: c.name.clone(),
                    width_m: c.width_m,
                    width_sigma_m: c.width_sigma_m,
                    plane_height_m: c.plane_height_m,
                    plane_height_sigma_m: c.plane_height_sigma_m,
                    aspect_range: (c.aspect_min, c.aspect_max),
                    length_m: c.length_m,
                    length_sigma_m: c.length_sigma_m,
                    body_height_m: c.body_height_m,
                })
                .collect(),
            min_score: self.min_score,
            min_short_side_px: self.min_short_side_px,
            width_sigma_px: self.width_sigma_px,
            fleet_width_sigma_rel: self.fleet_width_sigma_rel,
            mad_gate: self.mad_gate,
            huber_c: self.huber_c,
            min_used: self.min_boxes,
            border_margin_px: self.border_margin_px,
            box_sigma_rel: self.box_sigma_rel,
            max_scatter_ratio: self.max_scatter_ratio,
            max_sigma_rel: self.max_sigma_rel,
            ..AltitudeConfig::default()
        }
    }

    /// The temporal filter settings.
    pub fn filter_config(&self) -> AltitudeFilterConfig {
        AltitudeFilterConfig {
            accel_psd: self.accel_psd,
            gate_sigma: self.gate_sigma,
            reset_after_rejects: self.reset_after_rejects,
            ..AltitudeFilterConfig::default()
        }
    }

    /// Whether to run for a model: `is_obb` and its class `names`. Errors when `enabled = true`
    /// cannot be honoured.
    pub fn active_for(&self, is_obb: bool, names: &[String]) -> Result<bool, ConfigError> {
        let has_class = self.classes.iter().any(|c| names.contains(&c.name));
        match self.enabled {
            Some(false) => Ok(false),
            Some(true) if !has_class => Err(ConfigError::Invalid(format!(
                "altitude.enabled = true but the model has none of the classes {:?} (it has {names:?})",
                self.classes.iter().map(|c| &c.name).collect::<Vec<_>>()
            ))),
            Some(true) => Ok(true),
            None => Ok(is_obb && has_class),
        }
    }
}

/// The camera's attitude relative to gravity from the camera→body extrinsic and the body→ENU
/// orientation (Hamilton `[x, y, z, w]`); None for a non-unit quaternion.
pub fn camera_attitude(
    camera_to_body: &Transform,
    body_to_enu: [f64; 4],
) -> Option<CameraAttitude> {
    let q = |r: [f64; 4]| {
        let n = nalgebra::Quaternion::new(r[3], r[0], r[1], r[2]);
        (n.norm().is_finite() && (n.norm() - 1.0).abs() < 1e-3)
            .then(|| UnitQuaternion::from_quaternion(n))
    };
    let c2w = q(body_to_enu)? * q(camera_to_body.rotation)?;
    let down = nalgebra::Unit::new_normalize(c2w.inverse() * -Vector3::z());
    Some(CameraAttitude::from_down_in_camera(&down))
}

/// Counters of the known-size estimator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AltitudeStats {
    /// Frames given to the estimator.
    pub frames: u64,
    /// Frames that gave an estimate.
    pub estimates: u64,
    /// Frames without enough usable vehicle boxes (the usual case over empty terrain).
    pub no_vehicles: u64,
    /// Frames refused for a bad attitude (camera at or above the horizon) or camera model.
    pub errors: u64,
    /// Frames whose estimate was refused as untrustworthy: boxes that disagree, a sigma over
    /// `max_sigma_rel`, or an unknown tilt the boxes cannot tell. What the CLI refuses never
    /// reaches the pose.
    pub refused: u64,
}

/// Runs the estimator on processed frames.
#[derive(Debug, Clone)]
pub struct KnownSizeAltitude {
    cfg: AltitudeConfig,
    camera_to_body: Transform,
    stats: AltitudeStats,
    tilt: TiltSource,
    last_error: Option<String>,
}

impl KnownSizeAltitude {
    /// An estimator with `section`'s settings for a camera mounted by `camera_to_body`.
    pub fn new(section: &AltitudeSection, camera_to_body: Transform) -> Self {
        KnownSizeAltitude {
            cfg: section.estimator_config(),
            tilt: section.tilt,
            camera_to_body,
            stats: AltitudeStats::default(),
            last_error: None,
        }
    }

    /// One frame's estimate, with the body→ENU orientation at the frame; None when the frame
    /// has too few usable vehicles or the geometry is refused (counted; a refusal different
    /// from the previous one is logged once).
    pub fn estimate(
        &mut self,
        df: &DetectionFrame,
        cam: &PinholeCamera,
        body_to_enu: [f64; 4],
    ) -> Option<AltitudeEstimate> {
        self.stats.frames += 1;
        let Some(att) = camera_attitude(&self.camera_to_body, body_to_enu) else {
            self.stats.errors += 1;
            self.note_error(
                "body_orientation",
                format!("body orientation {body_to_enu:?} is not a unit quaternion"),
            );
            return None;
        };
        let boxes = VehicleBox::all_in(df);
        let tilt = match self.tilt {
            TiltSource::Pose => Tilt::Known(att),
            TiltSource::Unknown => Tilt::UNKNOWN,
        };
        match estimate_altitude_tilt(&boxes, cam, &tilt, &self.cfg) {
            Ok(e) => {
                self.stats.estimates += 1;
                self.last_error = None;
                Some(e)
            }
            Err(AltitudeError::NoUsableBoxes { .. } | AltitudeError::TooFewBoxes { .. }) => {
                self.stats.no_vehicles += 1;
                None
            }
            Err(
                e @ (AltitudeError::Inconsistent { .. }
                | AltitudeError::TooUncertain { .. }
                | AltitudeError::TiltUnidentified { .. }),
            ) => {
                self.stats.refused += 1;
                self.note_error(e.reason(), e.to_string());
                None
            }
            Err(e) => {
                self.stats.errors += 1;
                self.note_error(e.reason(), e.to_string());
                None
            }
        }
    }

    /// Logs a refusal when its kind differs from the last one's (the text carries numbers that
    /// change every frame; the kind does not).
    fn note_error(&mut self, kind: &str, e: String) {
        if self.last_error.as_deref() != Some(kind) {
            tracing::warn!(error = %e, "known-size altitude refused a frame");
            self.last_error = Some(kind.to_string());
        }
    }

    /// Counters.
    pub fn stats(&self) -> AltitudeStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use sarmap_protocol::{BBox, Detection, OrientedBox, PROTOCOL_VERSION};

    /// Optical (x right, y down, z forward) -> FLU for a camera looking straight down with the
    /// image top towards the nose: a half turn about (1, -1, 0)/√2.
    fn nadir() -> Transform {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        Transform {
            translation: [0.0; 3],
            rotation: [s, -s, 0.0, 0.0],
        }
    }

    fn car(cx: f64, cy: f64, w: f64, h: f64) -> Detection {
        Detection {
            class: "car".into(),
            class_id: Some(0),
            score: 0.9,
            bbox: BBox {
                x_min: cx - w / 2.0,
                y_min: cy - h / 2.0,
                x_max: cx + w / 2.0,
                y_max: cy + h / 2.0,
            },
            obb: Some(OrientedBox {
                cx,
                cy,
                width: w,
                height: h,
                angle_rad: 0.0,
            }),
            keypoints: None,
        }
    }

    fn frame(dets: Vec<Detection>) -> DetectionFrame {
        DetectionFrame {
            v: PROTOCOL_VERSION,
            robot: "d".into(),
            camera: "c".into(),
            stamp_ns: 1,
            frame: 0,
            image_width: 640,
            image_height: 640,
            detections: dets,
        }
    }

    #[test]
    fn attitude_from_extrinsic_and_body_pitch() {
        let a = camera_attitude(&nadir(), [0.0, 0.0, 0.0, 1.0]).unwrap();
        assert!(a.pitch_from_nadir_rad.abs() < 1e-12 && a.roll_rad.abs() < 1e-12);
        // Nose down by 10° (FLU: positive pitch about y tips the nose down): a nadir camera
        // then looks 10° backward, i.e. pitch_from_nadir = -10°.
        let p = 10f64.to_radians();
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), p);
        let a = camera_attitude(&nadir(), [q.i, q.j, q.k, q.w]).unwrap();
        assert!((a.pitch_from_nadir_rad + p).abs() < 1e-9, "{a:?}");
        // Yaw does not change the tilt.
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.0);
        let a = camera_attitude(&nadir(), [q.i, q.j, q.k, q.w]).unwrap();
        assert!(a.pitch_from_nadir_rad.abs() < 1e-9 && a.roll_rad.abs() < 1e-9);
        assert!(camera_attitude(&nadir(), [0.0, 0.0, 0.0, 2.0]).is_none());
    }

    #[test]
    fn nadir_cars_give_f_w_over_wpx_plus_plane_height() {
        let section = AltitudeSection::default();
        let mut k = KnownSizeAltitude::new(&section, nadir());
        let cam = PinholeCamera::ideal(640, 640, 500.0, 500.0, 320.0, 320.0).unwrap();
        let df = frame(vec![
            car(320.0, 320.0, 50.0, 20.0),
            car(200.0, 400.0, 20.0, 48.0),
        ]);
        let e = k.estimate(&df, &cam, [0.0, 0.0, 0.0, 1.0]).unwrap();
        let want = 500.0 * 1.85 / 20.0 + 0.8;
        assert!((e.height_m - want).abs() < 0.02 * want, "{e:?} vs {want}");
        assert_eq!(e.used, 2);
        // A square box is not car-shaped: filtered, no estimate.
        let df = frame(vec![car(320.0, 320.0, 30.0, 30.0)]);
        assert!(k.estimate(&df, &cam, [0.0, 0.0, 0.0, 1.0]).is_none());
        assert_eq!(k.stats().no_vehicles, 1);
        // Camera pitched above the horizon: refused as an error, not as "no vehicles".
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -0.6 * std::f64::consts::PI);
        let df = frame(vec![car(320.0, 320.0, 50.0, 20.0)]);
        assert!(k.estimate(&df, &cam, [q.i, q.j, q.k, q.w]).is_none());
        assert_eq!(k.stats().errors, 1);
    }

    #[test]
    fn axis_aligned_cars_and_the_same_refusals_as_the_cli() {
        let section = AltitudeSection::default();
        let mut k = KnownSizeAltitude::new(&section, nadir());
        let cam = PinholeCamera::ideal(640, 640, 500.0, 500.0, 320.0, 320.0).unwrap();
        let att = CameraAttitude::NADIR;
        let h = 25.0;
        let axis = |forward: f64, left: f64, yaw: f64| {
            let v = sarmap_navigation::GroundVehicle {
                forward_m: forward,
                left_m: left,
                length_m: 4.5,
                width_m: 1.85,
                plane_height_m: 0.8,
                yaw_rad: yaw,
            };
            let b =
                sarmap_navigation::axis_box_of_vehicle(&cam, &att, h, &v, 1.5, "car", 0.9).unwrap();
            let mut d = car(0.0, 0.0, 1.0, 1.0);
            d.obb = None;
            d.bbox = BBox {
                x_min: b.x_min,
                y_min: b.y_min,
                x_max: b.x_max,
                y_max: b.y_max,
            };
            d
        };
        let df = frame(vec![
            axis(3.0, 2.0, 0.8),
            axis(-4.0, -3.0, 0.1),
            axis(0.0, 5.0, 1.4),
        ]);
        let e = k.estimate(&df, &cam, [0.0, 0.0, 0.0, 1.0]).unwrap();
        assert!((e.height_m - h).abs() < 0.06 * h, "{e:?}");
        // Two cars whose sizes disagree by a factor two: refused, counted, never published.
        let mut big = axis(3.0, -5.0, 0.8);
        let (cx, cy) = (
            0.5 * (big.bbox.x_min + big.bbox.x_max),
            0.5 * (big.bbox.y_min + big.bbox.y_max),
        );
        big.bbox = BBox {
            x_min: cx - (cx - big.bbox.x_min) * 2.0,
            y_min: cy - (cy - big.bbox.y_min) * 2.0,
            x_max: cx + (big.bbox.x_max - cx) * 2.0,
            y_max: cy + (big.bbox.y_max - cy) * 2.0,
        };
        let df = frame(vec![axis(-4.0, 3.0, 0.1), big]);
        assert!(k.estimate(&df, &cam, [0.0, 0.0, 0.0, 1.0]).is_none());
        assert_eq!(k.stats().refused, 1, "{:?}", k.stats());
        // Tilt unknown: one car cannot tell it.
        let unknown = AltitudeSection {
            tilt: TiltSource::Unknown,
            ..AltitudeSection::default()
        };
        let mut k = KnownSizeAltitude::new(&unknown, nadir());
        let df = frame(vec![axis(1.0, 1.0, 0.3)]);
        let r = k.estimate(&df, &cam, [0.0, 0.0, 0.0, 1.0]);
        assert!(r.is_none() || (r.unwrap().height_m - h).abs() < 0.1 * h);
    }

    #[test]
    fn activation_and_validation() {
        let mut s = AltitudeSection::default();
        let names = vec!["car".to_string(), "truck".to_string()];
        assert!(s.active_for(true, &names).unwrap());
        assert!(!s.active_for(false, &names).unwrap());
        assert!(!s.active_for(true, &["plane".to_string()]).unwrap());
        s.enabled = Some(true);
        // A detect model's axis-aligned boxes serve too, when asked for.
        assert!(s.active_for(false, &names).unwrap());
        assert!(s.active_for(false, &["plane".to_string()]).is_err());
        assert!(s.validate().is_ok());
        s.classes[0].width_m = -1.0;
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("-1") && e.contains("width_m"), "{e}");
        let s = AltitudeSection {
            huber_c: 0.0,
            ..AltitudeSection::default()
        };
        assert!(s.validate().unwrap_err().to_string().contains("huber_c"));
    }
}

//! Drone height above ground from vehicles of known width seen as oriented boxes (YOLO OBB).
//!
//! Model: every vehicle outline lies on a horizontal plane `plane_height_m` above flat ground
//! (the height of its widest outline: mirrors / shoulder line). Each box corner is cast along
//! its true camera ray onto the plane one metre below the camera (along gravity); distances on
//! that plane scale linearly with the real height, so the back-projected short side `w1`
//! gives `H_plane = W / w1` exactly for any tilt and any off-axis position (for a nadir camera
//! and a box on the optical axis this is the research's `H = f·W/w_pix`). The height above
//! ground is `H_plane + plane_height`.
//!
//! Per frame: filter (class, score, pixel size, ground-plane aspect ratio), per-box height and
//! sigma, a median/MAD gate, then a Huber M-estimator (IRLS) with score × inverse-variance
//! weights. See `docs/localization.md`.

use nalgebra::{Point2, Rotation3, Unit, Vector3};

pub use crate::axis::AxisBox;
use sarmap_geometry::PinholeCamera;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why no altitude could be produced.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AltitudeError {
    /// No box survived filtering.
    #[error("no usable vehicle boxes: {total} boxes, {filtered} filtered ({reasons})")]
    NoUsableBoxes {
        /// Boxes given.
        total: usize,
        /// Boxes filtered out.
        filtered: usize,
        /// Count per filter reason, e.g. `aspect=2 class=1`.
        reasons: String,
    },
    /// The surviving boxes disagree by more than their sizes explain: no number rather than a
    /// wrong one (a false or truncated box, a mislabelled class, or a tilt the caller got wrong).
    #[error(
        "the {used} vehicle boxes disagree: they scatter {ratio:.1}x the variance their sizes predict (limit {limit:.1}); a false or truncated box, a mislabelled vehicle or a wrong camera tilt"
    )]
    Inconsistent {
        /// Boxes that survived the gate.
        used: usize,
        /// Observed over predicted scatter (reduced chi-square).
        ratio: f64,
        /// [`AltitudeConfig::max_scatter_ratio`].
        limit: f64,
    },
    /// The estimate's 1-sigma exceeds [`AltitudeConfig::max_sigma_rel`] of the height.
    #[error(
        "estimate {height_m:.1} m ± {sigma_m:.1} m is too uncertain to use (1σ {rel_pct:.0} % of the height, limit {limit_pct:.0} %)"
    )]
    TooUncertain {
        /// The estimate.
        height_m: f64,
        /// Its 1-sigma.
        sigma_m: f64,
        /// Sigma over height, per cent.
        rel_pct: f64,
        /// The limit, per cent.
        limit_pct: f64,
    },
    /// The tilt was not given and these boxes cannot tell it: the candidate tilts give heights
    /// too far apart for the estimate to be trusted.
    #[error(
        "camera tilt unknown and not identifiable from these boxes: tilt {tilt_deg:.0}° ± {tilt_sigma_deg:.0}° from nadir gives {height_m:.1} m ± {sigma_m:.1} m (limit {limit_pct:.0} %); give the tilt (pose, gimbal, --pitch-from-nadir-deg) or frames with more cars spread over the image"
    )]
    TiltUnidentified {
        /// Posterior mean height.
        height_m: f64,
        /// Its 1-sigma, tilt spread included.
        sigma_m: f64,
        /// Posterior mean tilt from nadir (degrees).
        tilt_deg: f64,
        /// Its 1-sigma (degrees).
        tilt_sigma_deg: f64,
        /// [`AltitudeConfig::max_sigma_rel`], per cent.
        limit_pct: f64,
    },
    /// Fewer boxes survived than [`AltitudeConfig::min_used`] requires.
    #[error("only {used} vehicle boxes survived filtering and outlier rejection, {need} required")]
    TooFewBoxes {
        /// Boxes that survived.
        used: usize,
        /// Required.
        need: usize,
    },
    /// The camera attitude is not finite or points the camera at or above the horizon.
    #[error(
        "invalid camera attitude: pitch {pitch_from_nadir_rad} rad, roll {roll_rad} rad ({why})"
    )]
    InvalidAttitude {
        /// Pitch from nadir.
        pitch_from_nadir_rad: f64,
        /// Roll.
        roll_rad: f64,
        /// What is wrong.
        why: &'static str,
    },
    /// A configuration value is out of range.
    #[error("invalid altitude config: {what} = {value} ({expected})")]
    InvalidConfig {
        /// The field.
        what: &'static str,
        /// Its value.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
    /// The camera model is invalid or a corner could not be undistorted.
    #[error("camera: {0}")]
    Camera(#[from] sarmap_geometry::GeometryError),
}

impl AltitudeError {
    /// Short, stable name of the reason (counters, evaluation tables, JSON).
    pub fn reason(&self) -> &'static str {
        match self {
            AltitudeError::NoUsableBoxes { .. } => "no_usable_boxes",
            AltitudeError::Inconsistent { .. } => "inconsistent",
            AltitudeError::TooUncertain { .. } => "too_uncertain",
            AltitudeError::TiltUnidentified { .. } => "tilt_unidentified",
            AltitudeError::TooFewBoxes { .. } => "too_few_boxes",
            AltitudeError::InvalidAttitude { .. } => "invalid_attitude",
            AltitudeError::InvalidConfig { .. } => "invalid_config",
            AltitudeError::Camera(_) => "camera",
        }
    }
}

/// An oriented box as YOLO-OBB emits it (`xywhr`), in pixels of the raw (distorted) image.
///
/// Corners are `c ± (w/2)(cos a, sin a) ± (h/2)(−sin a, cos a)`; with y down, a positive
/// angle turns the w side clockwise on screen. Which side is the short one does not matter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObbBox {
    /// Class label (looked up in [`AltitudeConfig::classes`]).
    pub class: String,
    /// Detector confidence in [0, 1].
    pub score: f64,
    /// Centre x (px).
    pub cx: f64,
    /// Centre y (px).
    pub cy: f64,
    /// Side along the angle direction (px).
    pub w: f64,
    /// Side across the angle direction (px).
    pub h: f64,
    /// Rotation (radians).
    pub angle_rad: f64,
}

impl ObbBox {
    /// The oriented box of a detection from an OBB model; None for axis-aligned detections.
    pub fn from_detection(d: &sarmap_protocol::Detection) -> Option<Self> {
        d.obb.map(|o| ObbBox {
            class: d.class.clone(),
            score: d.score,
            cx: o.cx,
            cy: o.cy,
            w: o.width,
            h: o.height,
            angle_rad: o.angle_rad,
        })
    }

    /// The oriented boxes of a detection frame (detections without one are skipped).
    pub fn all_in(df: &sarmap_protocol::DetectionFrame) -> Vec<Self> {
        df.detections
            .iter()
            .filter_map(Self::from_detection)
            .collect()
    }

    /// The four corners in order (−w−h, +w−h, +w+h, −w+h): sides 0-1 and 2-3 are `w` sides.
    pub fn corners(&self) -> [Point2<f64>; 4] {
        let (s, c) = self.angle_rad.sin_cos();
        let u = Vector3::new(c, s, 0.0) * (self.w / 2.0);
        let v = Vector3::new(-s, c, 0.0) * (self.h / 2.0);
        let p =
            |a: f64, b: f64| Point2::new(self.cx + a * u.x + b * v.x, self.cy + a * u.y + b * v.y);
        [p(-1.0, -1.0), p(1.0, -1.0), p(1.0, 1.0), p(-1.0, 1.0)]
    }
}

/// Orientation of the camera relative to gravity (yaw does not matter for height).
///
/// Start from a nadir camera whose image top points forward; pitch it forward by
/// `pitch_from_nadir_rad` (0 = straight down, π/2 = horizon), then roll the vehicle
/// right-side-down by `roll_rad`. Gravity in the optical frame is then
/// `(sin φ, cos φ·sin θ, cos φ·cos θ)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraAttitude {
    /// Pitch forward from nadir (radians).
    pub pitch_from_nadir_rad: f64,
    /// Roll, right side down positive (radians).
    pub roll_rad: f64,
}

impl CameraAttitude {
    /// Camera straight down.
    pub const NADIR: Self = Self {
        pitch_from_nadir_rad: 0.0,
        roll_rad: 0.0,
    };

    /// From the depression of the optical axis below the horizon (π/2 = nadir).
    pub fn from_depression(depression_rad: f64, roll_rad: f64) -> Self {
        Self {
            pitch_from_nadir_rad: std::f64::consts::FRAC_PI_2 - depression_rad,
            roll_rad,
        }
    }

    /// From the gravity (down) direction expressed in the camera optical frame.
    pub fn from_down_in_camera(down: &Unit<Vector3<f64>>) -> Self {
        Self {
            roll_rad: down.x.clamp(-1.0, 1.0).asin(),
            pitch_from_nadir_rad: down.y.atan2(down.z),
        }
    }

    /// Depression of the optical axis below the horizon (radians).
    pub fn depression_rad(&self) -> f64 {
        self.down_in_camera().z.clamp(-1.0, 1.0).asin()
    }

    /// Gravity direction in the camera optical frame.
    pub fn down_in_camera(&self) -> Unit<Vector3<f64>> {
        let (st, ct) = self.pitch_from_nadir_rad.sin_cos();
        let (sp, cp) = self.roll_rad.sin_cos();
        Unit::new_normalize(Vector3::new(sp, cp * st, cp * ct))
    }

    /// Rotation camera optical frame -> level body frame (FLU: x forward, y left, z up,
    /// yaw-free).
    pub fn camera_to_level(&self) -> Rotation3<f64> {
        // Nadir camera: optical x = right = −y_L, optical y = image down = backward = −x_L,
        // optical z = down = −z_L.
        let r0 = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, -1.0, 0.0, //
            -1.0, 0.0, 0.0, //
            0.0, 0.0, -1.0,
        ));
        let pitch = Rotation3::from_axis_angle(&Vector3::y_axis(), -self.pitch_from_nadir_rad);
        let roll = Rotation3::from_axis_angle(&Vector3::x_axis(), self.roll_rad);
        roll * pitch * r0
    }

    fn validate(&self) -> Result<Unit<Vector3<f64>>, AltitudeError> {
        let bad = |why| AltitudeError::InvalidAttitude {
            pitch_from_nadir_rad: self.pitch_from_nadir_rad,
            roll_rad: self.roll_rad,
            why,
        };
        if !(self.pitch_from_nadir_rad.is_finite() && self.roll_rad.is_finite()) {
            return Err(bad("not finite"));
        }
        let d = self.down_in_camera();
        if d.z <= 0.0 {
            return Err(bad("optical axis at or above the horizon"));
        }
        Ok(d)
    }
}

/// Known size of one vehicle class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleClass {
    /// Detector class label.
    pub name: String,
    /// Nominal width of the outline seen from above (m).
    pub width_m: f64,
    /// Spread of real widths around the nominal (1 sigma, m).
    pub width_sigma_m: f64,
    /// Height of the widest outline above the road (m); 0 reproduces the research formula.
    pub plane_height_m: f64,
    /// Spread of that height (1 sigma, m).
    pub plane_height_sigma_m: f64,
    /// Accepted length/width ratio on the ground, inclusive range.
    pub aspect_range: (f64, f64),
    /// Nominal outline length (m): an axis-aligned box mixes length and width by the unknown yaw.
    #[serde(default = "car_length")]
    pub length_m: f64,
    /// Spread of real lengths (1 sigma, m).
    #[serde(default = "car_length_sigma")]
    pub length_sigma_m: f64,
    /// Roof height above the road (m): an axis-aligned box bounds the whole body, whose sides
    /// show off-axis and under tilt.
    #[serde(default = "car_body_height")]
    pub body_height_m: f64,
}

fn car_length() -> f64 {
    VehicleClass::car().length_m
}
fn car_length_sigma() -> f64 {
    VehicleClass::car().length_sigma_m
}
fn car_body_height() -> f64 {
    VehicleClass::car().body_height_m
}

impl VehicleClass {
    /// A passenger car: 1.85 m wide (the research's value), outline ~0.8 m above the road.
    pub fn car() -> Self {
        Self {
            name: "car".into(),
            width_m: 1.85,
            width_sigma_m: 0.07,
            plane_height_m: 0.8,
            plane_height_sigma_m: 0.1,
            aspect_range: (1.7, 3.4),
            length_m: 4.5,
            length_sigma_m: 0.35,
            body_height_m: 1.5,
        }
    }

    /// A van / SUV: 2.0 m wide, 5.1 m long, outline ~1.0 m up, roof ~1.95 m.
    pub fn van() -> Self {
        Self {
            name: "van".into(),
            width_m: 2.0,
            width_sigma_m: 0.08,
            plane_height_m: 1.0,
            plane_height_sigma_m: 0.15,
            aspect_range: (1.7, 3.4),
            length_m: 5.1,
            length_sigma_m: 0.4,
            body_height_m: 1.95,
        }
    }
}

/// Estimator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AltitudeConfig {
    /// Known vehicle classes; boxes of other classes are skipped.
    pub classes: Vec<VehicleClass>,
    /// Boxes below this score are skipped.
    pub min_score: f64,
    /// Boxes whose short side is below this many pixels are skipped.
    pub min_short_side_px: f64,
    /// 1-sigma noise of the measured short side (px).
    pub width_sigma_px: f64,
    /// Relative uncertainty of the nominal widths against the local fleet (common to all boxes).
    pub fleet_width_sigma_rel: f64,
    /// Median/MAD gate in robust sigmas.
    pub mad_gate: f64,
    /// Huber tuning constant in standardised residuals (1.345 = 95 % Gaussian efficiency).
    pub huber_c: f64,
    /// Fewest boxes that must survive for an estimate (1 accepts a single, unverifiable box).
    pub min_used: usize,
    /// A box reaching within this many pixels of the image border is cut by it: its size is
    /// not the car's, so it is skipped (`truncated`).
    pub border_margin_px: f64,
    /// Axis-aligned boxes: 1-sigma noise of each edge, pixels (oriented boxes: `width_sigma_px`).
    pub axis_edge_sigma_px: f64,
    /// Either kind: added noise in proportion to the side (detectors err in proportion to the
    /// object, not by a fixed pixel count), 1-sigma fraction.
    pub box_sigma_rel: f64,
    /// Axis-aligned boxes: how far real bodies depart from the body model, relative 1-sigma.
    pub shape_sigma_rel: f64,
    /// Refuse a frame whose surviving boxes scatter more than this many times the variance
    /// their sizes predict (reduced chi-square; 9 = a 3-sigma disagreement).
    pub max_scatter_ratio: f64,
    /// Refuse an estimate whose 1-sigma exceeds this fraction of the height.
    pub max_sigma_rel: f64,
}

impl Default for AltitudeConfig {
    fn default() -> Self {
        Self {
            classes: vec![VehicleClass::car(), VehicleClass::van()],
            min_score: 0.25,
            min_short_side_px: 4.0,
            width_sigma_px: 1.0,
            fleet_width_sigma_rel: 0.01,
            mad_gate: 3.5,
            huber_c: 1.345,
            min_used: 1,
            border_margin_px: 2.0,
            axis_edge_sigma_px: 1.5,
            box_sigma_rel: 0.02,
            shape_sigma_rel: 0.03,
            max_scatter_ratio: 9.0,
            max_sigma_rel: 0.25,
        }
    }
}

impl AltitudeConfig {
    pub(crate) fn validate(&self) -> Result<(), AltitudeError> {
        let check = |what, value: f64, ok: bool, expected| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(AltitudeError::InvalidConfig {
                    what,
                    value,
                    expected,
                })
            }
        };
        check("min_score", self.min_score, true, "finite")?;
        check(
            "min_short_side_px",
            self.min_short_side_px,
            self.min_short_side_px >= 0.0,
            ">= 0",
        )?;
        check(
            "width_sigma_px",
            self.width_sigma_px,
            self.width_sigma_px > 0.0,
            "> 0",
        )?;
        check(
            "fleet_width_sigma_rel",
            self.fleet_width_sigma_rel,
            self.fleet_width_sigma_rel >= 0.0,
            ">= 0",
        )?;
        check("mad_gate", self.mad_gate, self.mad_gate > 0.0, "> 0")?;
        check("huber_c", self.huber_c, self.huber_c > 0.0, "> 0")?;
        check(
            "border_margin_px",
            self.border_margin_px,
            self.border_margin_px >= 0.0,
            ">= 0",
        )?;
        check(
            "axis_edge_sigma_px",
            self.axis_edge_sigma_px,
            self.axis_edge_sigma_px > 0.0,
            "> 0",
        )?;
        for (what, v) in [
            ("box_sigma_rel", self.box_sigma_rel),
            ("shape_sigma_rel", self.shape_sigma_rel),
        ] {
            check(what, v, v >= 0.0, ">= 0")?;
        }
        check(
            "max_scatter_ratio",
            self.max_scatter_ratio,
            self.max_scatter_ratio >= 1.0,
            ">= 1",
        )?;
        check(
            "max_sigma_rel",
            self.max_sigma_rel,
            self.max_sigma_rel > 0.0,
            "> 0",
        )?;
        for c in &self.classes {
            check("class width_m", c.width_m, c.width_m > 0.0, "> 0")?;
            check(
                "class width_sigma_m",
                c.width_sigma_m,
                c.width_sigma_m >= 0.0,
                ">= 0",
            )?;
            check("class plane_height_m", c.plane_height_m, true, "finite")?;
            check(
                "class plane_height_sigma_m",
                c.plane_height_sigma_m,
                c.plane_height_sigma_m >= 0.0,
                ">= 0",
            )?;
            check(
                "class length_m",
                c.length_m,
                c.length_m >= c.width_m,
                ">= width_m",
            )?;
            check(
                "class length_sigma_m",
                c.length_sigma_m,
                c.length_sigma_m >= 0.0,
                ">= 0",
            )?;
            check(
                "class body_height_m",
                c.body_height_m,
                c.body_height_m >= c.plane_height_m && c.body_height_m < 10.0,
                ">= plane_height_m and < 10",
            )?;
            check(
                "class aspect_range.0",
                c.aspect_range.0,
                c.aspect_range.0 >= 1.0 && c.aspect_range.0 <= c.aspect_range.1,
                ">= 1 and <= aspect_range.1",
            )?;
        }
        Ok(())
    }
}

/// Height estimate for one frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AltitudeEstimate {
    /// Camera height above the (flat) ground (m).
    pub height_m: f64,
    /// 1-sigma uncertainty (m).
    pub sigma_m: f64,
    /// Boxes that contributed.
    pub used: usize,
    /// Boxes rejected as outliers by the robust stage.
    pub rejected: usize,
    /// Boxes skipped before estimation (class, score, size, shape, truncation).
    pub filtered: usize,
    /// Tilt from nadir the boxes imply (degrees), when the tilt was not given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tilt_from_nadir_deg: Option<f64>,
    /// Its 1-sigma (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tilt_sigma_deg: Option<f64>,
}

/// Why a box did not contribute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoxStatus {
    /// Contributed to the estimate.
    Used,
    /// Rejected by the median/MAD gate.
    Outlier,
    /// Class not in the table.
    UnknownClass,
    /// Score below the minimum or not in [0, 1].
    LowScore,
    /// Non-finite or non-positive geometry.
    Invalid,
    /// Short side below the minimum pixel size.
    TooSmall,
    /// A corner ray does not reach the ground (at or above the horizon).
    AboveHorizon,
    /// Ground-plane length/width ratio outside the class range (oriented boxes), or no yaw of
    /// the class's body explains the box's shape (axis-aligned boxes).
    Aspect,
    /// The box touches the image border: the car is cut and its size is not the car's.
    Truncated,
}

/// Per-box diagnostics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxOutcome {
    /// Index into the input boxes.
    pub index: usize,
    /// What happened to it.
    pub status: BoxStatus,
    /// Its own height estimate (m), when it got that far.
    pub height_m: Option<f64>,
    /// Its own sigma (m).
    pub sigma_m: Option<f64>,
    /// Final robust weight relative to its prior weight (0..1).
    pub huber_weight: Option<f64>,
}

/// A vehicle detection the estimator takes: oriented or axis-aligned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum VehicleBox {
    /// From an OBB model: the better input, the car's yaw is measured.
    Oriented(ObbBox),
    /// From a plain detector or a COCO/VOC annotation: the yaw is unknown.
    Axis(AxisBox),
}

impl VehicleBox {
    /// The vehicle boxes of a detection frame: its oriented box where the model gave one, else
    /// the axis-aligned one.
    pub fn all_in(df: &sarmap_protocol::DetectionFrame) -> Vec<Self> {
        df.detections
            .iter()
            .map(|d| match ObbBox::from_detection(d) {
                Some(o) => VehicleBox::Oriented(o),
                None => VehicleBox::Axis(AxisBox::from_detection(d)),
            })
            .collect()
    }
}

impl From<ObbBox> for VehicleBox {
    fn from(b: ObbBox) -> Self {
        VehicleBox::Oriented(b)
    }
}

impl From<AxisBox> for VehicleBox {
    fn from(b: AxisBox) -> Self {
        VehicleBox::Axis(b)
    }
}

/// A borrowed vehicle box, whichever kind.
#[derive(Debug, Clone, Copy)]
pub enum BoxRef<'a> {
    /// Oriented.
    Oriented(&'a ObbBox),
    /// Axis-aligned.
    Axis(&'a AxisBox),
}

/// Anything the estimator can read as a vehicle box.
pub trait VehicleDetection {
    /// This box, borrowed.
    fn as_box(&self) -> BoxRef<'_>;
}

impl VehicleDetection for ObbBox {
    fn as_box(&self) -> BoxRef<'_> {
        BoxRef::Oriented(self)
    }
}

impl VehicleDetection for AxisBox {
    fn as_box(&self) -> BoxRef<'_> {
        BoxRef::Axis(self)
    }
}

impl VehicleDetection for VehicleBox {
    fn as_box(&self) -> BoxRef<'_> {
        match self {
            VehicleBox::Oriented(b) => BoxRef::Oriented(b),
            VehicleBox::Axis(b) => BoxRef::Axis(b),
        }
    }
}

/// What is known of the camera's tilt for a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "tilt", rename_all = "snake_case")]
pub enum Tilt {
    /// From the pose, the gimbal or the mount.
    Known(CameraAttitude),
    /// Not known: searched over forward pitch 0..=max (roll taken as 0) and the spread of the
    /// heights the plausible tilts give is carried into the sigma, or the frame is refused.
    Unknown {
        /// Largest pitch from nadir searched (radians).
        max_pitch_from_nadir_rad: f64,
    },
}

impl Tilt {
    /// Unknown tilt, searched up to 60° from nadir.
    pub const UNKNOWN: Self = Self::Unknown {
        max_pitch_from_nadir_rad: std::f64::consts::FRAC_PI_3,
    };
}

pub(crate) struct Candidate {
    pub(crate) index: usize,
    pub(crate) height: f64,
    pub(crate) sigma: f64,
    prior_weight: f64,
    pub(crate) m: BoxMeasure,
}

/// What one box measured, enough to recompute its sigma at another height.
#[derive(Clone, Copy)]
pub(crate) struct BoxMeasure {
    pub(crate) h_plane: f64,
    pub(crate) short_px: f64,
    pub(crate) plane_height: f64,
    pub(crate) plane_height_sigma: f64,
    pub(crate) rel_w: f64,
    pub(crate) width_sigma_px: f64,
    /// Log of how well this box's shape fits the vehicle model under the attitude it was
    /// measured with.
    pub(crate) log_lik: f64,
}

impl BoxMeasure {
    pub(crate) fn height(&self) -> f64 {
        self.h_plane + self.plane_height
    }

    /// Sigma of this box's height if the true height were `h`: the pixel width it would show
    /// scales with its own measured range, so its own noise does not set its weight.
    pub(crate) fn sigma_at(&self, h: f64) -> f64 {
        let hp = (h - self.plane_height).max(1e-3);
        let expected_px = self.short_px * self.h_plane / hp;
        ((hp * self.width_sigma_px / expected_px).powi(2)
            + (hp * self.rel_w).powi(2)
            + self.plane_height_sigma.powi(2))
        .sqrt()
    }
}

/// Estimate the height from one frame's boxes, the camera attitude known.
pub fn estimate_altitude<B: VehicleDetection>(
    boxes: &[B],
    cam: &PinholeCamera,
    attitude: &CameraAttitude,
    cfg: &AltitudeConfig,
) -> Result<AltitudeEstimate, AltitudeError> {
    estimate_altitude_detailed(boxes, cam, attitude, cfg).map(|(e, _)| e)
}

/// Estimate the height from one frame's boxes, the tilt known or not.
pub fn estimate_altitude_tilt<B: VehicleDetection>(
    boxes: &[B],
    cam: &PinholeCamera,
    tilt: &Tilt,
    cfg: &AltitudeConfig,
) -> Result<AltitudeEstimate, AltitudeError> {
    match tilt {
        Tilt::Known(att) => estimate_altitude(boxes, cam, att, cfg),
        Tilt::Unknown {
            max_pitch_from_nadir_rad,
        } => crate::tilt::estimate_unknown_tilt(boxes, cam, *max_pitch_from_nadir_rad, cfg)
            .map(|(e, _)| e),
    }
}

/// Like [`estimate_altitude`], also returning what happened to every box.
pub fn estimate_altitude_detailed<B: VehicleDetection>(
    boxes: &[B],
    cam: &PinholeCamera,
    attitude: &CameraAttitude,
    cfg: &AltitudeConfig,
) -> Result<(AltitudeEstimate, Vec<BoxOutcome>), AltitudeError> {
    cfg.validate()?;
    cam.validate()?;
    let down = attitude.validate()?;
    let (cands, outcomes) = measure_boxes(boxes, cam, &down, cfg);
    let fit = combine(cands, outcomes, boxes.len(), cfg)?;
    fit.refuse(cfg)?;
    Ok((fit.estimate, fit.outcomes))
}

/// Every box measured under one attitude.
pub(crate) fn measure_boxes<B: VehicleDetection>(
    boxes: &[B],
    cam: &PinholeCamera,
    down: &Unit<Vector3<f64>>,
    cfg: &AltitudeConfig,
) -> (Vec<Candidate>, Vec<BoxOutcome>) {
    let mut outcomes: Vec<BoxOutcome> = Vec::with_capacity(boxes.len());
    let mut cands: Vec<Candidate> = Vec::with_capacity(boxes.len());
    for (index, b) in boxes.iter().enumerate() {
        let measured = match b.as_box() {
            BoxRef::Oriented(o) => box_height(o, cam, down, cfg),
            BoxRef::Axis(a) => crate::axis::axis_box_height(a, cam, down, cfg),
        };
        match measured {
            Ok(m) => {
                let (height, sigma) = (m.height(), m.sigma_at(m.height()));
                cands.push(Candidate {
                    index,
                    height,
                    sigma,
                    prior_weight: match b.as_box() {
                        BoxRef::Oriented(o) => o.score,
                        BoxRef::Axis(a) => a.score,
                    },
                    m,
                });
                outcomes.push(BoxOutcome {
                    index,
                    status: BoxStatus::Used,
                    height_m: Some(height),
                    sigma_m: Some(sigma),
                    huber_weight: None,
                });
            }
            Err(status) => outcomes.push(BoxOutcome {
                index,
                status,
                height_m: None,
                sigma_m: None,
                huber_weight: None,
            }),
        }
    }
    (cands, outcomes)
}

/// The robust combination of one attitude's candidates, before the refusal rules.
pub(crate) struct Combined {
    pub(crate) estimate: AltitudeEstimate,
    pub(crate) outcomes: Vec<BoxOutcome>,
    /// Reduced chi-square of the kept boxes about the estimate (0 for one box).
    pub(crate) scatter_ratio: f64,
    /// Sum over kept boxes of the Huber loss of their standardised residuals.
    pub(crate) robust_loss: f64,
    /// Sum over kept boxes of ln(relative sigma) (the likelihood's normaliser).
    pub(crate) log_rel_sigma: f64,
    /// Sum over kept boxes of their shape log-likelihood.
    pub(crate) shape_log_lik: f64,
    /// Boxes that were measurable (kept or gated).
    pub(crate) measured: usize,
}

impl Combined {
    /// The refusal rules: boxes that disagree, or an estimate too uncertain to use.
    pub(crate) fn refuse(&self, cfg: &AltitudeConfig) -> Result<(), AltitudeError> {
        let e = &self.estimate;
        if e.used >= 2 && self.scatter_ratio > cfg.max_scatter_ratio {
            return Err(AltitudeError::Inconsistent {
                used: e.used,
                ratio: self.scatter_ratio,
                limit: cfg.max_scatter_ratio,
            });
        }
        if e.sigma_m > cfg.max_sigma_rel * e.height_m {
            return Err(AltitudeError::TooUncertain {
                height_m: e.height_m,
                sigma_m: e.sigma_m,
                rel_pct: 100.0 * e.sigma_m / e.height_m,
                limit_pct: 100.0 * cfg.max_sigma_rel,
            });
        }
        Ok(())
    }
}

pub(crate) fn combine(
    mut cands: Vec<Candidate>,
    mut outcomes: Vec<BoxOutcome>,
    total: usize,
    cfg: &AltitudeConfig,
) -> Result<Combined, AltitudeError> {
    let filtered = total - cands.len();
    if cands.is_empty() {
        return Err(AltitudeError::NoUsableBoxes {
            total,
            filtered,
            reasons: reason_counts(&outcomes),
        });
    }

    // Stage 1: median/MAD gate. The scale has a floor at the typical predicted sigma so that
    // a few agreeing boxes (MAD ≈ 0) do not turn ordinary noise into "outliers".
    let heights: Vec<f64> = cands.iter().map(|c| c.height).collect();
    let med = median(&heights);
    let mad = median(&heights.iter().map(|h| (h - med).abs()).collect::<Vec<_>>());
    let typical_sigma = median(&cands.iter().map(|c| c.sigma).collect::<Vec<_>>());
    let scale = (1.4826 * mad).max(typical_sigma);
    // Weights from sigmas evaluated at the median height, times the detector score: a box's
    // own estimate must not set its weight, or boxes that came out low (wide) would get
    // smaller sigmas and drag the mean down (−7 % at 200 m in simulation before this).
    for c in &mut cands {
        c.sigma = c.m.sigma_at(med);
        c.prior_weight /= c.sigma * c.sigma;
    }
    let mut kept: Vec<&Candidate> = Vec::with_capacity(cands.len());
    for c in &cands {
        if (c.height - med).abs() > cfg.mad_gate * scale {
            outcomes[c.index].status = BoxStatus::Outlier;
        } else {
            kept.push(c);
        }
    }

    if kept.len() < cfg.min_used.max(1) {
        return Err(AltitudeError::TooFewBoxes {
            used: kept.len(),
            need: cfg.min_used,
        });
    }

    // Stage 2: Huber M-estimator by IRLS, started at the median.
    let mut mu = med;
    let mut hw = vec![1.0; kept.len()];
    for _ in 0..50 {
        for (w, c) in hw.iter_mut().zip(&kept) {
            let z = ((c.height - mu) / c.sigma).abs();
            *w = if z <= cfg.huber_c {
                1.0
            } else {
                cfg.huber_c / z
            };
        }
        let (num, den) = kept.iter().zip(&hw).fold((0.0, 0.0), |(n, d), (c, w)| {
            let a = c.prior_weight * w;
            (n + a * c.height, d + a)
        });
        let next = num / den;
        let done = (next - mu).abs() < 1e-9 * mu.abs().max(1.0);
        mu = next;
        if done {
            break;
        }
    }

    // Sandwich variance of the weighted mean, inflated by the Birge ratio when boxes scatter
    // more than their predicted sigmas, plus the fleet-mean width error common to all boxes.
    let a: Vec<f64> = kept
        .iter()
        .zip(&hw)
        .map(|(c, w)| c.prior_weight * w)
        .collect();
    let sum_a: f64 = a.iter().sum();
    let var_mean: f64 = kept
        .iter()
        .zip(&a)
        .map(|(c, ai)| ai * ai * c.sigma * c.sigma)
        .sum::<f64>()
        / (sum_a * sum_a);
    let n = kept.len();
    let scatter_ratio = if n >= 2 {
        let chi2: f64 = kept
            .iter()
            .zip(&hw)
            .map(|(c, w)| w * ((c.height - mu) / c.sigma).powi(2))
            .sum();
        chi2 / (n - 1) as f64
    } else {
        0.0
    };
    let birge = scatter_ratio.max(1.0);
    let common = mu * cfg.fleet_width_sigma_rel;
    let sigma = (var_mean * birge + common * common).sqrt();
    // Every measured box scores the fit, a gated one at the gate's loss: comparing attitudes
    // (unknown tilt) by their kept boxes alone would favour the one that gates the most.
    let (mut robust_loss, mut log_rel_sigma, mut shape_log_lik) = (0.0, 0.0, 0.0);
    let huber = |z: f64| {
        if z <= cfg.huber_c {
            0.5 * z * z
        } else {
            cfg.huber_c * (z - 0.5 * cfg.huber_c)
        }
    };
    for c in &cands {
        let z = ((c.height - mu) / c.sigma).abs();
        robust_loss += huber(z.min(cfg.mad_gate * scale / c.sigma));
        log_rel_sigma += (c.sigma / mu.max(1e-3)).ln();
        shape_log_lik += c.m.log_lik;
    }
    for (c, w) in kept.iter().zip(&hw) {
        outcomes[c.index].huber_weight = Some(*w);
    }
    Ok(Combined {
        estimate: AltitudeEstimate {
            height_m: mu,
            sigma_m: sigma,
            used: n,
            rejected: cands.len() - n,
            filtered,
            tilt_from_nadir_deg: None,
            tilt_sigma_deg: None,
        },
        outcomes,
        scatter_ratio,
        robust_loss,
        log_rel_sigma,
        shape_log_lik,
        measured: cands.len(),
    })
}

/// Whether a pixel lies within `margin` of the image border (or outside it).
pub(crate) fn near_border(cam: &PinholeCamera, x: f64, y: f64, margin: f64) -> bool {
    x <= margin
        || y <= margin
        || x >= f64::from(cam.width) - margin
        || y >= f64::from(cam.height) - margin
}

/// One box's height above ground and sigma, or why it is unusable.
fn box_height(
    b: &ObbBox,
    cam: &PinholeCamera,
    down: &Unit<Vector3<f64>>,
    cfg: &AltitudeConfig,
) -> Result<BoxMeasure, BoxStatus> {
    let Some(class) = cfg.classes.iter().find(|c| c.name == b.class) else {
        return Err(BoxStatus::UnknownClass);
    };
    if !(b.score >= cfg.min_score && b.score <= 1.0) {
        return Err(BoxStatus::LowScore);
    }
    let finite = [b.cx, b.cy, b.w, b.h, b.angle_rad]
        .iter()
        .all(|v| v.is_finite());
    if !finite || b.w <= 0.0 || b.h <= 0.0 {
        return Err(BoxStatus::Invalid);
    }
    let short_px = b.w.min(b.h);
    if short_px < cfg.min_short_side_px {
        return Err(BoxStatus::TooSmall);
    }
    let corners = b.corners();
    if corners
        .iter()
        .any(|c| near_border(cam, c.x, c.y, cfg.border_margin_px))
    {
        return Err(BoxStatus::Truncated);
    }
    // Corners on the plane one metre below the camera, along their true rays.
    let backproject = |px: &Point2<f64>| -> Result<Vector3<f64>, BoxStatus> {
        let n = cam
            .undistort_normalized(px)
            .map_err(|_| BoxStatus::Invalid)?;
        let ray = Vector3::new(n.x, n.y, 1.0);
        let along = ray.dot(down);
        // Rays within ~3° of the horizon give unbounded ranges: unusable.
        if along <= 0.05 * ray.norm() {
            return Err(BoxStatus::AboveHorizon);
        }
        Ok(ray / along)
    };
    let mut g = [Vector3::zeros(); 4];
    for (gi, px) in g.iter_mut().zip(&corners) {
        *gi = backproject(px)?;
    }
    let side = |i: usize, j: usize| (g[i] - g[j]).norm();
    let w_pair = 0.5 * (side(0, 1) + side(2, 3));
    let h_pair = 0.5 * (side(1, 2) + side(3, 0));
    let axis = if w_pair >= h_pair {
        (g[1] - g[0]) + (g[2] - g[3])
    } else {
        (g[2] - g[1]) + (g[3] - g[0])
    };
    let e_l = axis - down.into_inner() * axis.dot(down);
    let Some(e_l) = e_l.try_normalize(1e-12) else {
        return Err(BoxStatus::Invalid);
    };
    let e_w = down.cross(&e_l);
    // Under tilt a ground rectangle images as a sheared trapezoid and the detector's rectangle
    // bounds it, so the back-projected box overstates the car (up to ~2 % at 25° tilt). Start
    // from the back-projection (width = area / length, the distance between the long sides)
    // and refine the ground rectangle until its projected bounding box matches the detection.
    let mut long1 = w_pair.max(h_pair);
    let mut short1 = 0.5 * (g[2] - g[0]).cross(&(g[3] - g[1])).norm() / long1;
    let mut centre = (g[0] + g[1] + g[2] + g[3]) / 4.0;
    let obs_long = b.w.max(b.h);
    let obs_centre = backproject(&Point2::new(b.cx, b.cy))?;
    for _ in 0..4 {
        let Some(pred) = project_rectangle(cam, &centre, &e_l, &e_w, long1, short1) else {
            break;
        };
        let (pl, ps) = (pred.w.max(pred.h), pred.w.min(pred.h));
        let Ok(pred_centre) = backproject(&Point2::new(pred.cx, pred.cy)) else {
            break;
        };
        if !(pl > 0.0 && ps > 0.0) {
            break;
        }
        long1 *= obs_long / pl;
        short1 *= short_px / ps;
        centre += obs_centre - pred_centre;
    }
    if !(short1 > 0.0 && short1.is_finite() && long1.is_finite()) {
        return Err(BoxStatus::Invalid);
    }
    let aspect = long1 / short1;
    if aspect < class.aspect_range.0 || aspect > class.aspect_range.1 {
        return Err(BoxStatus::Aspect);
    }
    // How car-like the ground-plane shape is: it depends on the attitude (foreshortening), so
    // it helps tell an unknown tilt.
    let width_sigma_px =
        (cfg.width_sigma_px.powi(2) + (cfg.box_sigma_rel * short_px).powi(2)).sqrt();
    let nominal = class.length_m / class.width_m;
    let sigma_ln_aspect = ((class.length_sigma_m / class.length_m).powi(2)
        + (class.width_sigma_m / class.width_m).powi(2)
        + 2.0 * (width_sigma_px / short_px).powi(2))
    .sqrt()
    .max(1e-3);
    let log_lik = -0.5 * ((aspect / nominal).ln() / sigma_ln_aspect).powi(2);
    Ok(BoxMeasure {
        h_plane: class.width_m / short1,
        short_px,
        plane_height: class.plane_height_m,
        plane_height_sigma: class.plane_height_sigma_m,
        rel_w: class.width_sigma_m / class.width_m,
        width_sigma_px,
        log_lik,
    })
}

/// A vehicle outline on the ground, in the level body frame (for simulation and tests).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundVehicle {
    /// Centre, metres forward of the camera's ground point.
    pub forward_m: f64,
    /// Centre, metres left of it.
    pub left_m: f64,
    /// Outline length (m).
    pub length_m: f64,
    /// Outline width (m).
    pub width_m: f64,
    /// Height of the outline plane above ground (m).
    pub plane_height_m: f64,
    /// Heading of the long axis from forward, counter-clockwise seen from above (radians).
    pub yaw_rad: f64,
}

/// Image corners of a vehicle outline seen by a camera `cam_height_m` above ground, or `None`
/// when a corner is behind the camera. Corners may fall outside the image.
pub fn project_vehicle(
    cam: &PinholeCamera,
    att: &CameraAttitude,
    cam_height_m: f64,
    v: &GroundVehicle,
) -> Option<[Point2<f64>; 4]> {
    let to_cam = att.camera_to_level().inverse();
    let (s, c) = v.yaw_rad.sin_cos();
    let mut out = [Point2::origin(); 4];
    for (k, (a, b)) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .enumerate()
    {
        let (dl, dw) = (a * v.length_m / 2.0, b * v.width_m / 2.0);
        let p_level = Vector3::new(
            v.forward_m + dl * c - dw * s,
            v.left_m + dl * s + dw * c,
            v.plane_height_m - cam_height_m,
        );
        out[k] = cam.project(&nalgebra::Point3::from(to_cam * p_level))?;
    }
    Some(out)
}

/// Project a rectangle on the unit plane (camera coordinates) and bound it like a detector.
fn project_rectangle(
    cam: &PinholeCamera,
    centre: &Vector3<f64>,
    e_l: &Vector3<f64>,
    e_w: &Vector3<f64>,
    long: f64,
    short: f64,
) -> Option<ObbBox> {
    let mut q = [Point2::origin(); 4];
    for (k, (a, b)) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .enumerate()
    {
        let p = centre + e_l * (a * long / 2.0) + e_w * (b * short / 2.0);
        q[k] = cam.project(&nalgebra::Point3::from(p))?;
    }
    Some(obb_of_quad(&q, "", 1.0))
}

/// The rotated rectangle a detector would fit to an imaged quad: aligned with its longer pair
/// of sides, bounding all four corners.
pub fn obb_of_quad(q: &[Point2<f64>; 4], class: &str, score: f64) -> ObbBox {
    let d1 = (q[1] - q[0]) + (q[2] - q[3]);
    let d2 = (q[2] - q[1]) + (q[3] - q[0]);
    let dir = if d1.norm() >= d2.norm() { d1 } else { d2 };
    let a = dir.y.atan2(dir.x);
    let u = nalgebra::Vector2::new(a.cos(), a.sin());
    let v = nalgebra::Vector2::new(-a.sin(), a.cos());
    let c = Point2::from((q[0].coords + q[1].coords + q[2].coords + q[3].coords) / 4.0);
    let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in q {
        let d = p - c;
        umin = umin.min(d.dot(&u));
        umax = umax.max(d.dot(&u));
        vmin = vmin.min(d.dot(&v));
        vmax = vmax.max(d.dot(&v));
    }
    let cu = 0.5 * (umin + umax);
    let cv = 0.5 * (vmin + vmax);
    ObbBox {
        class: class.into(),
        score,
        cx: c.x + cu * u.x + cv * v.x,
        cy: c.y + cu * u.y + cv * v.y,
        w: umax - umin,
        h: vmax - vmin,
        angle_rad: a,
    }
}

fn reason_counts(outcomes: &[BoxOutcome]) -> String {
    let mut counts: Vec<(String, usize)> = Vec::new();
    for o in outcomes {
        if o.status == BoxStatus::Used {
            continue;
        }
        let name = serde_json_name(o.status);
        match counts.iter_mut().find(|(n, _)| *n == name) {
            Some((_, k)) => *k += 1,
            None => counts.push((name, 1)),
        }
    }
    if counts.is_empty() {
        return "no boxes".into();
    }
    counts
        .iter()
        .map(|(n, k)| format!("{n}={k}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn serde_json_name(s: BoxStatus) -> String {
    match s {
        BoxStatus::Used => "used",
        BoxStatus::Outlier => "outlier",
        BoxStatus::UnknownClass => "unknown_class",
        BoxStatus::LowScore => "low_score",
        BoxStatus::Invalid => "invalid",
        BoxStatus::TooSmall => "too_small",
        BoxStatus::AboveHorizon => "above_horizon",
        BoxStatus::Aspect => "aspect",
        BoxStatus::Truncated => "truncated",
    }
    .to_string()
}

/// Median of a non-empty slice (mean of the middle two for even lengths).
pub(crate) fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// One frame of vehicle detections, as the CLI reads them (one JSON line per frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AltitudeFrame {
    /// Frame number.
    pub frame: u64,
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// Vehicle boxes, oriented or axis-aligned.
    pub boxes: Vec<VehicleBox>,
    /// Camera attitude at capture, when known (else the caller's default).
    #[serde(default)]
    pub attitude: Option<CameraAttitude>,
    /// True height above ground, for focal calibration and evaluation.
    #[serde(default)]
    pub known_height_m: Option<f64>,
}

/// Per-frame result, serialisable for `sarmap altitude` output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameAltitude {
    /// Frame number.
    pub frame: u64,
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// The estimate, when one could be made.
    pub estimate: Option<AltitudeEstimate>,
    /// Why not, otherwise.
    pub error: Option<String>,
    /// The refusal's short name ([`AltitudeError::reason`]).
    #[serde(default)]
    pub reason: Option<String>,
    /// Known height, echoed when the input carried one.
    pub known_height_m: Option<f64>,
    /// Estimate minus known height (m), when both exist.
    pub error_m: Option<f64>,
}

/// Run the estimator over frames; each frame uses its own attitude (known) or `default_tilt`.
pub fn estimate_frames(
    frames: &[AltitudeFrame],
    cam: &PinholeCamera,
    default_tilt: &Tilt,
    cfg: &AltitudeConfig,
) -> Vec<FrameAltitude> {
    frames
        .iter()
        .map(|f| {
            let tilt = f.attitude.map(Tilt::Known).unwrap_or(*default_tilt);
            let (estimate, error, reason) = match estimate_altitude_tilt(&f.boxes, cam, &tilt, cfg)
            {
                Ok(e) => (Some(e), None, None),
                Err(e) => (None, Some(e.to_string()), Some(e.reason().to_string())),
            };
            let error_m = estimate
                .as_ref()
                .zip(f.known_height_m)
                .map(|(e, k)| e.height_m - k);
            FrameAltitude {
                frame: f.frame,
                stamp_ns: f.stamp_ns,
                estimate,
                error,
                reason,
                known_height_m: f.known_height_m,
                error_m,
            }
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn cam() -> PinholeCamera {
        PinholeCamera::ideal(1920, 1080, 1416.0, 1416.0, 960.0, 540.0).unwrap()
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn project_car(
        cam: &PinholeCamera,
        att: &CameraAttitude,
        cam_height: f64,
        centre_fl: (f64, f64),
        length: f64,
        width: f64,
        plane_h: f64,
        yaw: f64,
    ) -> Option<[Point2<f64>; 4]> {
        let v = GroundVehicle {
            forward_m: centre_fl.0,
            left_m: centre_fl.1,
            length_m: length,
            width_m: width,
            plane_height_m: plane_h,
            yaw_rad: yaw,
        };
        project_vehicle(cam, att, cam_height, &v)
    }

    #[test]
    fn down_vector_matches_rotation() {
        for &(p, r) in &[(0.0, 0.0), (0.3, 0.0), (0.0, 0.2), (0.5, -0.1), (1.2, 0.3)] {
            let att = CameraAttitude {
                pitch_from_nadir_rad: p,
                roll_rad: r,
            };
            let from_rot = att.camera_to_level().inverse() * Vector3::new(0.0, 0.0, -1.0);
            assert!((from_rot - att.down_in_camera().into_inner()).norm() < 1e-12);
            let back = CameraAttitude::from_down_in_camera(&att.down_in_camera());
            assert!((back.pitch_from_nadir_rad - p).abs() < 1e-12);
            assert!((back.roll_rad - r).abs() < 1e-12);
        }
        // Pitch forward: the optical axis points forward-down in the level frame.
        let att = CameraAttitude {
            pitch_from_nadir_rad: 0.3,
            roll_rad: 0.0,
        };
        let z = att.camera_to_level() * Vector3::z();
        assert!(z.x > 0.0 && z.z < 0.0);
        assert!((att.depression_rad() - (std::f64::consts::FRAC_PI_2 - 0.3)).abs() < 1e-12);
    }

    #[test]
    fn nadir_centred_car_matches_research_formula() {
        // Plane height 0: H = f·W/w_pix exactly.
        let mut cfg = AltitudeConfig::default();
        cfg.classes[0].plane_height_m = 0.0;
        let b = ObbBox {
            class: "car".into(),
            score: 0.9,
            cx: 960.0,
            cy: 540.0,
            w: 180.0,
            h: 1416.0 * 1.85 / 30.0,
            angle_rad: 0.4,
        };
        let e = estimate_altitude(&[b], &cam(), &CameraAttitude::NADIR, &cfg).unwrap();
        assert!((e.height_m - 30.0).abs() < 1e-9, "{}", e.height_m);
        assert_eq!((e.used, e.rejected, e.filtered), (1, 0, 0));
    }

    #[test]
    fn tilted_off_axis_cars_recover_true_height() {
        let cam = cam();
        let att = CameraAttitude {
            pitch_from_nadir_rad: 25f64.to_radians(),
            roll_rad: 4f64.to_radians(),
        };
        let cfg = AltitudeConfig::default();
        let h = 42.0;
        let mut boxes = Vec::new();
        let mut naive = Vec::new();
        for (i, &(x, y, yaw)) in [
            (25.0, -12.0, 0.3),
            (10.0, 9.0, 1.2),
            (30.0, 14.0, -0.7),
            (14.0, -3.0, 2.0),
        ]
        .iter()
        .enumerate()
        {
            let q = project_car(&cam, &att, h, (x, y), 4.5, 1.85, 0.8, yaw).unwrap();
            let b = obb_of_quad(&q, "car", 0.8 + 0.01 * i as f64);
            naive.push(1416.0 * 1.85 / b.w.min(b.h) + 0.8);
            boxes.push(b);
        }
        let e = estimate_altitude(&boxes, &cam, &att, &cfg).unwrap();
        // Exact data: only the refinement's convergence limits the error.
        assert!((e.height_m - h).abs() < 0.002 * h, "{}", e.height_m);
        // Without tilt correction the naive formula is off by several metres.
        let naive_err = (median(&naive) - h).abs();
        assert!(
            naive_err > 3.0 * (e.height_m - h).abs(),
            "naive {naive_err}"
        );
    }

    #[test]
    fn outliers_and_filters() {
        let cam = cam();
        let att = CameraAttitude::NADIR;
        let cfg = AltitudeConfig::default();
        let h = 30.0;
        let mut boxes: Vec<ObbBox> = (0..6)
            .map(|i| {
                let q = project_car(
                    &cam,
                    &att,
                    h,
                    (-6.0 + 2.5 * i as f64, 3.0),
                    4.5,
                    1.85,
                    0.8,
                    0.2,
                )
                .unwrap();
                obb_of_quad(&q, "car", 0.9)
            })
            .collect();
        // A car-shaped false box three times too big (a shed roof).
        let mut shed = boxes[0].clone();
        shed.w *= 3.0;
        shed.h *= 3.0;
        shed.cy = 540.0;
        boxes.push(shed);
        // A square box (not car-shaped), a person, a low score.
        let mut square = boxes[1].clone();
        square.w = square.h;
        boxes.push(square);
        let mut person = boxes[2].clone();
        person.class = "person".into();
        boxes.push(person);
        let mut weak = boxes[3].clone();
        weak.score = 0.1;
        boxes.push(weak);
        let (e, out) = estimate_altitude_detailed(&boxes, &cam, &att, &cfg).unwrap();
        assert!((e.height_m - h).abs() < 0.05, "{}", e.height_m);
        assert_eq!((e.used, e.rejected, e.filtered), (6, 1, 3));
        assert_eq!(out[6].status, BoxStatus::Outlier);
        assert_eq!(out[7].status, BoxStatus::Aspect);
        assert_eq!(out[8].status, BoxStatus::UnknownClass);
        assert_eq!(out[9].status, BoxStatus::LowScore);
    }

    #[test]
    fn min_used_refuses_single_box() {
        let q = project_car(
            &cam(),
            &CameraAttitude::NADIR,
            30.0,
            (0.0, 0.0),
            4.5,
            1.85,
            0.8,
            0.0,
        )
        .unwrap();
        let boxes = [obb_of_quad(&q, "car", 0.9)];
        let cfg = AltitudeConfig {
            min_used: 2,
            ..AltitudeConfig::default()
        };
        assert_eq!(
            estimate_altitude(&boxes, &cam(), &CameraAttitude::NADIR, &cfg),
            Err(AltitudeError::TooFewBoxes { used: 1, need: 2 })
        );
        let one = AltitudeConfig::default();
        assert!(estimate_altitude(&boxes, &cam(), &CameraAttitude::NADIR, &one).is_ok());
    }

    #[test]
    fn sigma_grows_with_height() {
        let cam = cam();
        let cfg = AltitudeConfig::default();
        let s = |h: f64| {
            let q = project_car(
                &cam,
                &CameraAttitude::NADIR,
                h,
                (0.0, 0.0),
                4.5,
                1.85,
                0.8,
                0.0,
            )
            .unwrap();
            estimate_altitude(
                &[obb_of_quad(&q, "car", 0.9)],
                &cam,
                &CameraAttitude::NADIR,
                &cfg,
            )
            .unwrap()
            .sigma_m
        };
        let (a, b, c) = (s(20.0), s(60.0), s(180.0));
        assert!(a < b && b < c);
        // Pixel noise term makes growth faster than linear at long range.
        assert!(c / b > 3.0, "{a} {b} {c}");
    }

    #[test]
    fn no_usable_boxes_is_an_error() {
        let cfg = AltitudeConfig::default();
        let err =
            estimate_altitude::<ObbBox>(&[], &cam(), &CameraAttitude::NADIR, &cfg).unwrap_err();
        assert!(matches!(err, AltitudeError::NoUsableBoxes { total: 0, .. }));
        let b = ObbBox {
            class: "car".into(),
            score: 0.9,
            cx: f64::NAN,
            cy: 0.0,
            w: 10.0,
            h: 20.0,
            angle_rad: 0.0,
        };
        let err = estimate_altitude(&[b], &cam(), &CameraAttitude::NADIR, &cfg).unwrap_err();
        assert!(err.to_string().contains("invalid=1"), "{err}");
        let att = CameraAttitude {
            pitch_from_nadir_rad: 1.7,
            roll_rad: 0.0,
        };
        assert!(matches!(
            estimate_altitude::<ObbBox>(&[], &cam(), &att, &cfg),
            Err(AltitudeError::InvalidAttitude { .. })
        ));
    }

    #[test]
    fn frames_serialise() {
        let q = project_car(
            &cam(),
            &CameraAttitude::NADIR,
            30.0,
            (0.0, 0.0),
            4.5,
            1.85,
            0.8,
            0.0,
        )
        .unwrap();
        let frames = vec![
            AltitudeFrame {
                frame: 1,
                stamp_ns: 5,
                boxes: vec![obb_of_quad(&q, "car", 0.9).into()],
                attitude: None,
                known_height_m: Some(30.0),
            },
            AltitudeFrame {
                frame: 2,
                stamp_ns: 6,
                boxes: vec![],
                attitude: None,
                known_height_m: None,
            },
        ];
        let out = estimate_frames(
            &frames,
            &cam(),
            &Tilt::Known(CameraAttitude::NADIR),
            &AltitudeConfig::default(),
        );
        assert!(out[0].error_m.unwrap().abs() < 1e-6);
        assert!(out[1].estimate.is_none() && out[1].error.is_some());
        let json = serde_json::to_string(&out).unwrap();
        let back: Vec<FrameAltitude> = serde_json::from_str(&json).unwrap();
        assert_eq!(back, out);
        let line = serde_json::to_string(&frames[0]).unwrap();
        let f: AltitudeFrame = serde_json::from_str(&line).unwrap();
        assert_eq!(f, frames[0]);
    }

    mod prop {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #[test]
            fn arbitrary_boxes_never_panic(
                v in proptest::collection::vec(
                    (-1e4f64..1e4, -1e4f64..1e4, -10f64..1e4, -10f64..1e4, -10f64..10.0, -0.5f64..1.5),
                    0..12),
                pitch in -2.0f64..2.0, roll in -2.0f64..2.0,
            ) {
                let boxes: Vec<ObbBox> = v.iter().map(|&(cx, cy, w, h, a, s)| ObbBox {
                    class: "car".into(), score: s, cx, cy, w, h, angle_rad: a,
                }).collect();
                let att = CameraAttitude { pitch_from_nadir_rad: pitch, roll_rad: roll };
                if let Ok(e) = estimate_altitude(&boxes, &cam(), &att, &AltitudeConfig::default()) {
                    prop_assert!(e.height_m.is_finite() && e.sigma_m.is_finite() && e.sigma_m > 0.0);
                    prop_assert_eq!(e.used + e.rejected + e.filtered, boxes.len());
                }
            }
        }
    }
}

//! Agent configuration (TOML; see `config/agent.example.toml` and docs/agent.md).

// `!(x > t)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::{Path, PathBuf};

use sarmap_bus::BusConfig;
use sarmap_geometry::PinholeCamera;
use sarmap_protocol::{CameraInfo, PROTOCOL_VERSION, Transform};

use crate::altitude::AltitudeSection;
use crate::model::ModelConfig;
use crate::pose::PoseConfig;
use crate::source::SourceConfig;

/// Detection settings (the `[detect]` table).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectConfig {
    /// Minimum class score (0.5, as in the research).
    pub conf: f32,
    /// NMS IoU threshold (Ultralytics' default 0.7).
    pub iou: f32,
    /// Most detections per frame.
    pub max_det: usize,
    /// Class names of interest (empty: all classes).
    pub classes: Vec<String>,
    /// Class-agnostic NMS.
    pub agnostic: bool,
    /// Keypoints below this confidence are published as `null`.
    pub keypoint_min_conf: f32,
}

impl Default for DetectConfig {
    fn default() -> Self {
        DetectConfig {
            conf: 0.5,
            iou: 0.7,
            max_det: 300,
            classes: Vec::new(),
            agnostic: false,
            keypoint_min_conf: 0.0,
        }
    }
}

/// Camera model (the `[camera]` table).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// ROS `camera_info` YAML or OpenCV calibration YAML (detected by content).
    pub calibration: Option<PathBuf>,
    /// Without a calibration: horizontal field of view, degrees (ideal centred pinhole at the
    /// first frame's size).
    pub hfov_deg: Option<f64>,
    /// Undistort keypoints and box corners on the robot and publish ideal pixels with a
    /// zero-distortion camera model. Off by default: the server undistorts with the published model.
    pub undistort_points: bool,
    /// Camera optical frame -> body (FLU).
    pub camera_to_body: Transform,
}

/// Whole agent configuration.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Robot id.
    pub robot: String,
    /// Camera id.
    #[serde(default = "default_camera")]
    pub camera: String,
    /// Mission id.
    pub mission: String,
    /// Wire encoding, `cbor` (default) or `json`.
    #[serde(default = "default_encoding")]
    pub encoding: String,
    /// Re-send the camera model and latest pose this often, seconds (a server that joins or
    /// reconnects gets them within this delay).
    #[serde(default = "default_period")]
    pub republish_period_s: f64,
    /// At start, wait up to this long for a base station's subscription to arrive, seconds.
    #[serde(default = "default_connect_wait")]
    pub connect_wait_s: f64,
    /// Zenoh session.
    #[serde(default)]
    pub zenoh: BusConfig,
    /// The model.
    pub model: ModelConfig,
    /// Thresholds.
    #[serde(default)]
    pub detect: DetectConfig,
    /// Camera model.
    #[serde(default)]
    pub camera_model: CameraConfig,
    /// Frames.
    pub source: SourceConfig,
    /// Robot pose.
    #[serde(default)]
    pub pose: PoseConfig,
    /// Known-size altitude from the model's own vehicle OBBs (fused into the NMEA pose).
    #[serde(default)]
    pub altitude: AltitudeSection,
}

fn default_camera() -> String {
    "cam0".into()
}
fn default_encoding() -> String {
    "cbor".into()
}
fn default_connect_wait() -> f64 {
    3.0
}
fn default_period() -> f64 {
    2.0
}

/// Config errors.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// File unreadable.
    #[error("read {path}: {detail}")]
    Read {
        /// File.
        path: String,
        /// Error.
        detail: String,
    },
    /// TOML error.
    #[error("parse {path}: {detail}")]
    Parse {
        /// File.
        path: String,
        /// Error.
        detail: String,
    },
    /// Calibration error.
    #[error("camera calibration {path}: {detail}")]
    Calibration {
        /// File.
        path: String,
        /// Error.
        detail: String,
    },
    /// Invalid value.
    #[error("config: {0}")]
    Invalid(String),
}

impl AgentConfig {
    /// Parses TOML text; relative paths stay relative to the working directory.
    pub fn from_toml(text: &str, what: &str) -> Result<Self, ConfigError> {
        let c: AgentConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: what.into(),
            detail: e.to_string(),
        })?;
        c.validate()?;
        Ok(c)
    }

    /// Reads a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    fn validate(&self) -> Result<(), ConfigError> {
        if !sarmap_protocol::is_valid_id(&self.robot)
            || !sarmap_protocol::is_valid_id(&self.camera)
            || !sarmap_protocol::is_valid_id(&self.mission)
        {
            return Err(ConfigError::Invalid(format!(
                "robot {:?}, camera {:?} and mission {:?} must be valid ids",
                self.robot, self.camera, self.mission
            )));
        }
        if !(0.0..=1.0).contains(&self.detect.conf) || !(0.0..=1.0).contains(&self.detect.iou) {
            return Err(ConfigError::Invalid(format!(
                "detect.conf {} and detect.iou {} must be in [0, 1]",
                self.detect.conf, self.detect.iou
            )));
        }
        if self.detect.max_det == 0 || self.detect.max_det > sarmap_protocol::MAX_DETECTIONS {
            return Err(ConfigError::Invalid(format!(
                "detect.max_det {} must be in 1..={}",
                self.detect.max_det,
                sarmap_protocol::MAX_DETECTIONS
            )));
        }
        if !(self.republish_period_s > 0.0) {
            return Err(ConfigError::Invalid(format!(
                "republish_period_s {} must be > 0",
                self.republish_period_s
            )));
        }
        self.wire_encoding()?;
        match &self.pose {
            PoseConfig::Nmea(n) => n
                .validate()
                .map_err(|e| ConfigError::Invalid(e.to_string()))?,
            PoseConfig::Vo(v) => v
                .validate()
                .map_err(|e| ConfigError::Invalid(e.to_string()))?,
            _ => {}
        }
        self.altitude.validate()?;
        Ok(())
    }

    /// The wire encoding.
    pub fn wire_encoding(&self) -> Result<sarmap_protocol::Encoding, ConfigError> {
        match self.encoding.as_str() {
            "cbor" => Ok(sarmap_protocol::Encoding::Cbor),
            "json" => Ok(sarmap_protocol::Encoding::Json),
            e => Err(ConfigError::Invalid(format!(
                "encoding {e:?}: use cbor or json"
            ))),
        }
    }
}

/// Loads the camera from a ROS or OpenCV YAML (by content: ROS files have `camera_matrix:` with
/// `data:` and `image_width:`; OpenCV FileStorage files start with `%YAML` and use `!!opencv-matrix`).
pub fn load_calibration(path: &Path) -> Result<PinholeCamera, ConfigError> {
    let err = |detail: String| ConfigError::Calibration {
        path: path.display().to_string(),
        detail,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    if text.contains("opencv-matrix") {
        sarmap_geometry::from_opencv_yaml(&text).map_err(|e| err(e.to_string()))
    } else {
        sarmap_geometry::from_ros_yaml(&text).map_err(|e| err(e.to_string()))
    }
}

/// The camera model for frames of `width x height`: the calibration, else an ideal camera from
/// `hfov_deg`; None when neither is configured.
pub fn camera_model(
    cfg: &CameraConfig,
    width: u32,
    height: u32,
) -> Result<Option<PinholeCamera>, ConfigError> {
    if let Some(p) = &cfg.calibration {
        let cam = load_calibration(p)?;
        if (cam.width, cam.height) != (width, height) {
            return Err(ConfigError::Invalid(format!(
                "calibration {} is for {}x{} but frames are {width}x{height}; recalibrate or scale the stream",
                p.display(),
                cam.width,
                cam.height
            )));
        }
        return Ok(Some(cam));
    }
    match cfg.hfov_deg {
        Some(h) => PinholeCamera::from_hfov(width, height, h.to_radians())
            .map(Some)
            .map_err(|e| ConfigError::Invalid(format!("hfov_deg {h}: {e}"))),
        None => Ok(None),
    }
}

/// The `CameraInfo` message for a camera (zero distortion when points are undistorted on board).
pub fn camera_info(
    robot: &str,
    camera: &str,
    cam: &PinholeCamera,
    cfg: &CameraConfig,
    stamp_ns: i64,
) -> CameraInfo {
    let d = if cfg.undistort_points {
        sarmap_geometry::Distortion::default()
    } else {
        cam.distortion
    };
    CameraInfo {
        v: PROTOCOL_VERSION,
        robot: robot.into(),
        camera: camera.into(),
        stamp_ns,
        width: cam.width,
        height: cam.height,
        intrinsics: sarmap_protocol::Intrinsics {
            fx: cam.intrinsics.fx,
            fy: cam.intrinsics.fy,
            cx: cam.intrinsics.cx,
            cy: cam.intrinsics.cy,
            skew: cam.intrinsics.skew,
        },
        distortion: sarmap_protocol::Distortion {
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            k3: d.k3,
        },
        camera_to_body: cfg.camera_to_body,
        ground_homography: None,
        ground_z_m: 0.0,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn example_config_parses() {
        let text = include_str!("../../../config/agent.example.toml");
        let c = AgentConfig::from_toml(text, "example").unwrap();
        assert_eq!(c.detect.classes, vec!["person"]);
        assert!(matches!(c.source, SourceConfig::Ffmpeg { .. }));
        assert!(matches!(c.pose, PoseConfig::Nmea { .. }));
        // Every documented [altitude] key is set in the example, to its default.
        assert_eq!(c.altitude, AltitudeSection::default());
        let PoseConfig::Nmea(n) = &c.pose else {
            unreachable!()
        };
        let mut d = crate::pose::NmeaPoseConfig::new(&n.path);
        d.pace = n.pace;
        assert_eq!(*n, d, "example [pose] keys are the defaults");
    }

    #[test]
    fn example_vo_block_parses_when_uncommented() {
        let text = include_str!("../../../config/agent.example.toml");
        let start = text.find("# kind = \"vo\"").unwrap();
        let end = text[start..].find("\n\n").unwrap() + start;
        // The block is a mono_planar example; its stereo-only key stays commented.
        let vo: String = text[start..end]
            .lines()
            .filter(|l| l.starts_with("# ") && !l.contains("stereo only"))
            .map(|l| format!("{}\n", &l[2..]))
            .collect();
        let a = text.find("\n[pose]\n").unwrap();
        let b = text.find("\n[altitude]").unwrap();
        let cfg = format!("{}\n[pose]\n{vo}{}", &text[..a], &text[b..]);
        let c = AgentConfig::from_toml(&cfg, "example vo").unwrap();
        let PoseConfig::Vo(v) = &c.pose else {
            panic!("{:?}", c.pose)
        };
        assert_eq!(v.mode, crate::vo::VoMode::MonoPlanar);
        assert_eq!(v.height_m, Some(4.0));
        assert_eq!(v.gps.as_ref().unwrap().path, Path::new("/dev/ttyUSB0"));
        // Every other key is at its default.
        let mut d = crate::vo::VoPoseConfig::new(crate::vo::VoMode::MonoPlanar);
        d.position_enu = v.position_enu;
        d.height_m = v.height_m;
        d.gps = v.gps.clone();
        assert_eq!(**v, d);
        let bad = cfg.replace("features = 1000", "features = 3");
        let e = AgentConfig::from_toml(&bad, "x").unwrap_err().to_string();
        assert!(e.contains("pose.features") && e.contains('3'), "{e}");
        let bad = cfg.replace("pyramid_levels = 8", "pyramid_levels = 0");
        let e = AgentConfig::from_toml(&bad, "x").unwrap_err().to_string();
        assert!(e.contains("pose.pyramid_levels") && e.contains('0'), "{e}");
        let bad = cfg.replace("mode = \"mono_planar\"", "mode = \"stereo\"");
        let e = AgentConfig::from_toml(&bad, "x").unwrap_err().to_string();
        assert!(e.contains("baseline_m"), "{e}");
        let bad = cfg.replace("features = 1000", "feature = 1000");
        let e = AgentConfig::from_toml(&bad, "x").unwrap_err().to_string();
        assert!(e.contains("feature"), "unknown keys are refused: {e}");
    }

    #[test]
    fn bad_values_are_rejected_with_the_value() {
        let text =
            include_str!("../../../config/agent.example.toml").replace("conf = 0.5", "conf = 1.5");
        let e = AgentConfig::from_toml(&text, "x").unwrap_err().to_string();
        assert!(e.contains("1.5"), "{e}");
        let text = include_str!("../../../config/agent.example.toml")
            .replace("hold_growth_mps = 2.0", "hold_growth_mps = -3.0");
        let e = AgentConfig::from_toml(&text, "x").unwrap_err().to_string();
        assert!(e.contains("hold_growth_mps") && e.contains("-3"), "{e}");
        let text = include_str!("../../../config/agent.example.toml")
            .replace("width_m = 1.85", "width_m = 0.0");
        let e = AgentConfig::from_toml(&text, "x").unwrap_err().to_string();
        assert!(e.contains("width_m") && e.contains('0'), "{e}");
    }
}

//! Camera calibration files: ROS `camera_calibration` YAML and OpenCV FileStorage YAML.
//!
//! Pixel convention: OpenCV and ROS put pixel *centres* on integer coordinates (the centre
//! of the top-left pixel is (0, 0)); sarmap puts the *corner* there (that centre is
//! (0.5, 0.5)), matching detector box coordinates. The loaders therefore add
//! [`OPENCV_TO_SARMAP_PX`] to cx and cy; all other parameters are unchanged.
//!
//! Both parse from `&str` (no file I/O here). Only the plumb_bob (Brown–Conrady, five
//! coefficient) model is accepted; fisheye/equidistant or non-zero rational terms are
//! rejected with an error rather than silently mis-modelled.

use nalgebra::Matrix3;
use serde_yaml_ng::{Mapping, Value};

use crate::camera::{Distortion, Intrinsics, PinholeCamera};
use crate::error::GeometryError;

/// Offset added to OpenCV/ROS principal points (and pixel coordinates) to get sarmap pixels.
pub const OPENCV_TO_SARMAP_PX: f64 = 0.5;

fn err(msg: impl Into<String>) -> GeometryError {
    GeometryError::CalibrationParse(msg.into())
}

fn get<'a>(map: &'a Mapping, keys: &[&str]) -> Option<&'a Value> {
    keys.iter().find_map(|k| map.get(*k))
}

fn get_u32(map: &Mapping, keys: &[&str]) -> Result<u32, GeometryError> {
    let v = get(map, keys).ok_or_else(|| err(format!("missing field {}", keys[0])))?;
    v.as_u64()
        .and_then(|n| u32::try_from(n).ok())
        .ok_or_else(|| {
            err(format!(
                "{} must be a non-negative integer, got {v:?}",
                keys[0]
            ))
        })
}

fn as_f64(v: &Value, what: &str) -> Result<f64, GeometryError> {
    let x = v
        .as_f64()
        .ok_or_else(|| err(format!("{what}: expected a number, got {v:?}")))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(err(format!("{what}: non-finite value {x}")))
    }
}

/// Reads a `{rows, cols, data}` matrix (the tag is stripped beforehand) or a bare list.
fn matrix(v: &Value, what: &str) -> Result<(usize, usize, Vec<f64>), GeometryError> {
    let (rows, cols, data) = match v {
        Value::Mapping(m) => {
            let rows = get_u32(m, &["rows"])? as usize;
            let cols = get_u32(m, &["cols"])? as usize;
            let data = m
                .get("data")
                .and_then(Value::as_sequence)
                .ok_or_else(|| err(format!("{what}: missing data list")))?;
            (rows, cols, data)
        }
        Value::Sequence(s) => (1, s.len(), s),
        other => return Err(err(format!("{what}: expected a matrix, got {other:?}"))),
    };
    if rows * cols != data.len() {
        return Err(err(format!(
            "{what}: {rows}x{cols} matrix but {} data values",
            data.len()
        )));
    }
    let data = data
        .iter()
        .map(|x| as_f64(x, what))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((rows, cols, data))
}

fn intrinsics_from(data: &[f64], what: &str) -> Result<Intrinsics, GeometryError> {
    if data.len() != 9 {
        return Err(err(format!(
            "{what}: expected 9 values, got {}",
            data.len()
        )));
    }
    let k = Matrix3::from_row_slice(data);
    let scale = k[(2, 2)];
    if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || scale != 1.0 {
        return Err(err(format!(
            "{what}: not an upper-triangular camera matrix with K[2][2] = 1: {data:?}"
        )));
    }
    Ok(Intrinsics {
        fx: k[(0, 0)],
        fy: k[(1, 1)],
        cx: k[(0, 2)] + OPENCV_TO_SARMAP_PX,
        cy: k[(1, 2)] + OPENCV_TO_SARMAP_PX,
        skew: k[(0, 1)],
    })
}

fn distortion_from(v: Option<&Value>, what: &str) -> Result<Distortion, GeometryError> {
    match v {
        None | Some(Value::Null) => Ok(Distortion::NONE),
        Some(v) => {
            let (rows, cols, data) = matrix(v, what)?;
            if rows != 1 && cols != 1 {
                return Err(err(format!("{what}: expected a vector, got {rows}x{cols}")));
            }
            if data.is_empty() {
                return Ok(Distortion::NONE);
            }
            Distortion::from_slice(&data)
        }
    }
}

fn parse_root(text: &str) -> Result<Mapping, GeometryError> {
    let v: Value = serde_yaml_ng::from_str(text).map_err(|e| err(format!("YAML: {e}")))?;
    match v {
        Value::Mapping(m) => Ok(m),
        other => Err(err(format!(
            "expected a YAML mapping at top level, got {other:?}"
        ))),
    }
}

/// Parses a ROS `camera_calibration` file (as written by `camera_calibration_parsers`), or a
/// YAML dump of a `sensor_msgs/CameraInfo` message (`width`, `height`, `k`, `d`).
pub fn from_ros_yaml(text: &str) -> Result<PinholeCamera, GeometryError> {
    let root = parse_root(text)?;
    let model = get(&root, &["distortion_model"]).and_then(Value::as_str);
    if let Some(m) = model
        && m != "plumb_bob"
        && m != "rational_polynomial"
    {
        return Err(err(format!(
            "distortion_model {m:?} is not supported (only plumb_bob)"
        )));
    }
    let width = get_u32(&root, &["image_width", "width"])?;
    let height = get_u32(&root, &["image_height", "height"])?;
    let k = get(&root, &["camera_matrix", "k", "K"]).ok_or_else(|| err("missing camera_matrix"))?;
    let (_, _, kd) = matrix(k, "camera_matrix")?;
    let intrinsics = intrinsics_from(&kd, "camera_matrix")?;
    let distortion = distortion_from(
        get(&root, &["distortion_coefficients", "d", "D"]),
        "distortion_coefficients",
    )?;
    PinholeCamera::new(width, height, intrinsics, distortion)
}

/// Parses an OpenCV FileStorage YAML file (`%YAML:1.0` header, `!!opencv-matrix` tags), as
/// written by `cv::FileStorage` or OpenCV's calibration sample.
pub fn from_opencv_yaml(text: &str) -> Result<PinholeCamera, GeometryError> {
    // OpenCV writes a non-standard directive (`%YAML:1.0`) and a custom tag that YAML
    // parsers reject or mis-type; neither carries information we need.
    let cleaned: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("%YAML"))
        .map(|l| l.replace("!!opencv-matrix", ""))
        .collect::<Vec<_>>()
        .join("\n");
    let root = parse_root(&cleaned)?;
    let width = get_u32(&root, &["image_width", "imageWidth", "width"])?;
    let height = get_u32(&root, &["image_height", "imageHeight", "height"])?;
    let k = get(
        &root,
        &["camera_matrix", "cameraMatrix", "Camera_Matrix", "K"],
    )
    .ok_or_else(|| err("missing camera_matrix"))?;
    let (rows, cols, kd) = matrix(k, "camera_matrix")?;
    if (rows, cols) != (3, 3) {
        return Err(err(format!("camera_matrix must be 3x3, got {rows}x{cols}")));
    }
    let intrinsics = intrinsics_from(&kd, "camera_matrix")?;
    let distortion = distortion_from(
        get(
            &root,
            &[
                "distortion_coefficients",
                "distCoeffs",
                "Distortion_Coefficients",
                "D",
            ],
        ),
        "distortion_coefficients",
    )?;
    PinholeCamera::new(width, height, intrinsics, distortion)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROS: &str = "image_width: 1280
image_height: 720
camera_name: front
camera_matrix:
  rows: 3
  cols: 3
  data: [912.5, 0, 641.25, 0, 910.75, 362.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.281, 0.0921, 0.00101, -0.00052, -0.0103]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [912.5, 0, 641.25, 0, 0, 910.75, 362.5, 0, 0, 0, 1, 0]
";

    const OPENCV: &str = "%YAML:1.0
---
calibration_time: \"Sun 13 Dec 2026\"
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.2161910696979987e+02, 0., 3.1755491910920682e+02, 0.,
       5.2132946256749767e+02, 2.4019331678541088e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 1.8524e-01, -6.0102e-01, -1.1e-03, 2.2e-04, 5.0e-01 ]
avg_reprojection_error: 2.4e-01
";

    #[test]
    fn parses_ros_camera_calibration() {
        let c = from_ros_yaml(ROS).unwrap();
        assert_eq!((c.width, c.height), (1280, 720));
        assert_eq!(c.intrinsics.fx, 912.5);
        // Pixel-centre (ROS) to pixel-corner (sarmap) convention.
        assert_eq!(c.intrinsics.cy, 363.0);
        assert_eq!(c.intrinsics.cx, 641.75);
        assert_eq!(c.distortion.k3, -0.0103);
        assert_eq!(c.distortion.p2, -0.00052);
    }

    #[test]
    fn parses_opencv_filestorage() {
        let c = from_opencv_yaml(OPENCV).unwrap();
        assert_eq!((c.width, c.height), (640, 480));
        assert_eq!(
            c.intrinsics.fx,
            "5.2161910696979987e+02".parse::<f64>().unwrap()
        );
        assert_eq!(c.intrinsics.skew, 0.0);
        assert_eq!(c.distortion.k1, 1.8524e-01);
        assert_eq!(c.distortion.k3, 5.0e-01);
    }

    #[test]
    fn rejects_wrong_sizes_models_and_values() {
        let bad_k = ROS.replace("data: [912.5, 0, 641.25,", "data: [912.5, 0,");
        assert!(from_ros_yaml(&bad_k).is_err());
        let fisheye = ROS.replace("plumb_bob", "equidistant");
        let e = from_ros_yaml(&fisheye).unwrap_err();
        assert!(e.to_string().contains("equidistant"), "{e}");
        let neg_f = ROS.replace("912.5, 0, 641.25", "-912.5, 0, 641.25");
        assert!(matches!(
            from_ros_yaml(&neg_f),
            Err(GeometryError::InvalidFocalLength { .. })
        ));
        let nan = OPENCV.replace("1.8524e-01", ".nan");
        assert!(from_opencv_yaml(&nan).is_err());
        assert!(from_opencv_yaml("not: [valid").is_err());
        assert!(from_ros_yaml("image_width: 10").is_err());
    }

    #[test]
    fn parses_camera_info_message_dump() {
        let msg = "height: 480\nwidth: 640\ndistortion_model: plumb_bob\nd: [0.1, -0.2, 0.0, 0.0, 0.0]\nk: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]\n";
        let c = from_ros_yaml(msg).unwrap();
        assert_eq!(c.intrinsics.cx, 320.5);
        assert_eq!(c.distortion.k2, -0.2);
    }
}

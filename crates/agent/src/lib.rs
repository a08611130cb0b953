//! Robot agent: YOLO inference through ONNX Runtime on camera frames, publishing detections over Zenoh.
//!
//! Pipeline: a [`source`] thread captures frames into a single-slot mailbox (newest wins, drops
//! counted); the inference loop letterboxes ([`preprocess`]), runs the [`model`], decodes and
//! suppresses ([`decode`]), and [`run`] publishes `DetectionFrame`s plus the camera model and
//! robot pose ([`pose`], with the known-size altitude of [`altitude`], or the visual odometry of
//! [`vo`]) through `sarmap_bus`.

mod altitude;
pub use altitude::{
    AltitudeSection, AltitudeStats, KnownSizeAltitude, VehicleClassConfig, camera_attitude,
};
pub use config::{
    AgentConfig, CameraConfig, ConfigError, DetectConfig, camera_info, camera_model,
    load_calibration,
};
pub use decode::{
    DecodeConfig, DecodeError, Layout, RawDetection, Task, decode, iou, obb_corners, rotated_iou,
    to_detection,
};
pub use model::{
    Model, ModelConfig, ModelError, ModelInfo, Provider, parse_names, resolve_library,
};
pub use pipeline::{Pipeline, PipelineConfig, PipelineError, Timings};
pub use pose::{
    GPS_VERTICAL_RATIO, HDOP_WHEN_UNKNOWN, LogPacer, NmeaPoseConfig, NmeaPoseState, PoseConfig,
    PoseError, PoseStats, PoseUpdate, Withheld, diag_covariance, fix_sigma_h_m, fix_to_pose,
    line_time_of_day_s, open_nmea, read_nmea, run_nmea, static_pose,
};
pub use preprocess::{Letterbox, PreprocessError, Preprocessor};
pub use run::{RunStats, run};
pub use source::{
    Capture, Frame, FrameClock, Mailbox, SourceConfig, SourceError, decode_image, find_image,
    list_images, probe, start,
};
pub use vo::{
    GpsSample, Half, SharedHeight, VoMode, VoPoseConfig, VoPoseState, VoStats, body_from_camera,
    camera_from_body, camera_to_body_iso, left_half, rig_from_camera, to_gray,
};
mod config;
mod decode;
mod model;
mod pipeline;
mod pose;
mod preprocess;
mod run;
mod source;
mod vo;

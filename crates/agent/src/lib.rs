//! Robot agent: YOLO inference through ONNX Runtime on camera frames, publishing detections over Zenoh.
//!
//! Pipeline: a [`source`] thread captures frames into a single-slot mailbox (newest wins, drops
//! counted); the inference loop letterboxes ([`preprocess`]), runs the [`model`], decodes and
//! suppresses ([`decode`]), and [`run`] publishes `DetectionFrame`s plus the camera model and
//! robot pose ([`pose`], with the known-size altitude of [`altitude`]) through `sarmap_bus`.

pub mod altitude;
pub mod config;
pub mod decode;
pub mod model;
pub mod pipeline;
pub mod pose;
pub mod preprocess;
pub mod run;
pub mod source;

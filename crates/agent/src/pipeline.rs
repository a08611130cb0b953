//! One frame through the network: letterbox, inference, decode + NMS, mapping to pixels.

use std::time::Instant;

use sarmap_geometry::PinholeCamera;
use sarmap_protocol::{DetectionFrame, PROTOCOL_VERSION};
use thiserror::Error;

use crate::decode::{self, DecodeConfig, DecodeError};
use crate::model::{Model, ModelError};
use crate::preprocess::{PreprocessError, Preprocessor};
use crate::source::Frame;

/// Per-frame failures.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// Letterbox failed.
    #[error(transparent)]
    Preprocess(#[from] PreprocessError),
    /// Inference failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Decoding failed.
    #[error(transparent)]
    Decode(#[from] DecodeError),
}

/// Time spent in each stage of one frame, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    /// Image decode (JPEG/PNG or ffmpeg read), in the capture thread.
    pub decode_ns: u64,
    /// Letterbox into the input tensor.
    pub preprocess_ns: u64,
    /// ONNX Runtime `run` including the output copy.
    pub inference_ns: u64,
    /// Decode, threshold, NMS, mapping back.
    pub postprocess_ns: u64,
    /// Encode + Zenoh put (filled in by the publisher).
    pub publish_ns: u64,
}

/// Settings of [`Pipeline`] besides the model.
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// Robot id.
    pub robot: String,
    /// Camera id.
    pub camera: String,
    /// Thresholds and NMS.
    pub decode: DecodeConfig,
    /// Keypoints below this confidence are published as `null`.
    pub keypoint_min_conf: f32,
    /// Undistort keypoints and box corners with this camera (publish ideal pixels).
    pub undistort: Option<PinholeCamera>,
}

/// Reusable per-camera state (buffers kept between frames).
pub struct Pipeline {
    /// The model.
    pub model: Model,
    cfg: PipelineConfig,
    pre: Preprocessor,
    input: Vec<f32>,
    output: Vec<f32>,
}

impl Pipeline {
    /// A pipeline for `model`.
    pub fn new(model: Model, cfg: PipelineConfig) -> Self {
        Pipeline {
            model,
            cfg,
            pre: Preprocessor::new(),
            input: Vec::new(),
            output: Vec::new(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &PipelineConfig {
        &self.cfg
    }

    /// Processes one frame.
    pub fn process(&mut self, frame: &Frame) -> Result<(DetectionFrame, Timings), PipelineError> {
        let mut t = Timings {
            decode_ns: frame.decode_ns,
            ..Timings::default()
        };
        let (net_h, net_w) = self.model.info.imgsz;
        let t0 = Instant::now();
        let lb = self.pre.run(
            &frame.rgb,
            frame.width,
            frame.height,
            net_w,
            net_h,
            &mut self.input,
        )?;
        let t1 = Instant::now();
        self.model.infer(&self.input, &mut self.output)?;
        let t2 = Instant::now();
        let raw = decode::decode(&self.output, &self.model.layout, &self.cfg.decode)?;
        let undistort = self
            .cfg
            .undistort
            .as_ref()
            .filter(|c| !c.distortion.is_zero());
        let detections = raw
            .iter()
            .filter_map(|d| {
                decode::to_detection(
                    d,
                    &lb,
                    &self.model.info.names,
                    self.cfg.keypoint_min_conf,
                    undistort,
                )
            })
            .collect();
        let t3 = Instant::now();
        t.preprocess_ns = (t1 - t0).as_nanos() as u64;
        t.inference_ns = (t2 - t1).as_nanos() as u64;
        t.postprocess_ns = (t3 - t2).as_nanos() as u64;
        let df = DetectionFrame {
            v: PROTOCOL_VERSION,
            robot: self.cfg.robot.clone(),
            camera: self.cfg.camera.clone(),
            stamp_ns: frame.stamp_ns,
            frame: frame.index,
            image_width: frame.width,
            image_height: frame.height,
            detections,
        };
        Ok((df, t))
    }
}

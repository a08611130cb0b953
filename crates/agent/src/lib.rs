//! Robot agent: YOLO inference through ONNX Runtime on camera frames, publishing detections over Zenoh.

//! The base-station pipeline without I/O: validated messages in, localized detections and fused victim tracks out.

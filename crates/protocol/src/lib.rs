//! Wire protocol between sarmap agents and the base station.
//!
//! Every message is a plain struct with a `v` field carrying [`PROTOCOL_VERSION`]; the same
//! version appears in every Zenoh key expression (see [`keys`]). Payloads are JSON (required,
//! writable from any language) or CBOR (compact binary, RFC 8949), marked with Zenoh's
//! `Encoding` (`application/json` / `application/cbor`). Decoding goes through [`codec`], which
//! rejects oversized payloads, unknown versions, missing fields and every value that
//! [`Validate`] refuses (NaN/inf, boxes outside the image, scores outside [0, 1], …).
//!
//! Frames and units: world = local ENU mission frame in metres (x east, y north, z up) with an
//! optional WGS84 origin; camera = optical (x right, y down, z forward); body = FLU (x forward,
//! y left, z up). Quaternions are Hamilton, `[x, y, z, w]`, rotating child-frame vectors into the
//! parent frame. Times are `stamp_ns`: integer nanoseconds since the Unix epoch (UTC).

mod codec;
mod error;
mod keys;
mod messages;
mod output;
mod schema;
mod validate;

pub use codec::{Encoding, decode, decode_message, encode, encode_message};
pub use error::ProtocolError;
pub use keys::{
    KeyExpr, ROOT, SERVER_CHUNK, ServerTopic, Topic, VERSION_CHUNK, mission_selector, server_key,
};
pub use messages::*;
pub use output::*;
pub use schema::all_schemas;
pub use validate::{BOX_TOLERANCE_PX, MAX_IMAGE_EDGE, Validate, check_bbox, is_valid_id};

/// The protocol version this crate speaks; payloads and key expressions carry it.
pub const PROTOCOL_VERSION: u32 = 1;

/// Largest payload accepted by [`decode`], in bytes (a 300-detection pose frame in JSON is ~170 KiB).
pub const MAX_PAYLOAD_BYTES: usize = 256 * 1024;

/// Most detections accepted in one frame (Ultralytics' default `max_det`).
pub const MAX_DETECTIONS: usize = 300;

/// Number of COCO body keypoints.
pub const COCO_KEYPOINTS: usize = 17;

/// Names of the 17 COCO keypoints, in wire order.
pub const COCO_KEYPOINT_NAMES: [&str; COCO_KEYPOINTS] = [
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
];

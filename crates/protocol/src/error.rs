//! Errors raised while decoding or validating protocol messages.

use thiserror::Error;

/// Why a payload or message was refused. Every variant names the offending field and value so a
/// robot integrator can fix the sender from the server log alone.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ProtocolError {
    /// The payload exceeds [`crate::MAX_PAYLOAD_BYTES`].
    #[error("payload of {size} bytes exceeds the limit of {limit} bytes")]
    Oversized {
        /// Payload size in bytes.
        size: usize,
        /// The limit in bytes.
        limit: usize,
    },
    /// The payload is not valid JSON/CBOR for the expected message, or a field is missing.
    #[error("malformed {message} payload ({encoding}): {detail}")]
    Malformed {
        /// Message type that was expected.
        message: &'static str,
        /// Encoding used to decode.
        encoding: &'static str,
        /// Decoder's explanation (field, line and column where available).
        detail: String,
    },
    /// The message's `v` is not a version this server speaks.
    #[error("unsupported protocol version {found} (this build speaks {supported})")]
    UnsupportedVersion {
        /// Version found in the payload.
        found: u32,
        /// Version supported.
        supported: u32,
    },
    /// A numeric field is NaN or infinite.
    #[error("field `{field}` is not finite ({value})")]
    NotFinite {
        /// Field path.
        field: String,
        /// The value.
        value: f64,
    },
    /// A field is outside its allowed range.
    #[error("field `{field}` = {value} is outside {range}")]
    OutOfRange {
        /// Field path.
        field: String,
        /// The value.
        value: f64,
        /// Human-readable allowed range.
        range: &'static str,
    },
    /// A field breaks a structural rule (length, ordering, consistency).
    #[error("field `{field}` is invalid: {reason}")]
    Invalid {
        /// Field path.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A value is well-formed but physically impossible for what it describes (a focal length in
    /// the wrong unit, a principal point outside the image, a lens that folds the image back).
    #[error("field `{field}` is implausible: {reason}")]
    Implausible {
        /// Field path.
        field: String,
        /// Why it cannot describe a real camera or robot.
        reason: String,
    },
    /// An identifier (mission, robot, camera, marker) has characters not allowed in key expressions.
    #[error("identifier `{field}` = {value:?} must be 1-64 characters of [A-Za-z0-9_-]")]
    BadId {
        /// Field path.
        field: String,
        /// The offending identifier.
        value: String,
    },
    /// A Zenoh key expression does not follow the sarmap key layout.
    #[error("key expression {key:?} is not a sarmap key: {reason}")]
    BadKey {
        /// The key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// The robot/camera named in the payload disagrees with the key expression it arrived on.
    #[error("payload says {field} = {payload:?} but the key expression says {key:?}")]
    KeyMismatch {
        /// Field compared.
        field: &'static str,
        /// Value in the payload.
        payload: String,
        /// Value in the key.
        key: String,
    },
}

impl ProtocolError {
    /// A short stable label for counters and metrics (`malformed`, `version`, `range`, …).
    pub fn reason_label(&self) -> &'static str {
        match self {
            ProtocolError::Oversized { .. } => "oversized",
            ProtocolError::Malformed { .. } => "malformed",
            ProtocolError::UnsupportedVersion { .. } => "version",
            ProtocolError::NotFinite { .. } => "not_finite",
            ProtocolError::OutOfRange { .. } => "out_of_range",
            ProtocolError::Invalid { .. } => "invalid",
            ProtocolError::Implausible { .. } => "implausible",
            ProtocolError::BadId { .. } => "bad_id",
            ProtocolError::BadKey { .. } => "bad_key",
            ProtocolError::KeyMismatch { .. } => "key_mismatch",
        }
    }
}

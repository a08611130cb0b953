//! Encoding and decoding of payloads (JSON or CBOR), with size, version and semantic checks.

use crate::error::ProtocolError;
use crate::keys::{KeyExpr, Topic};
use crate::messages::*;
use crate::validate::Validate;
use crate::{MAX_PAYLOAD_BYTES, PROTOCOL_VERSION};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Payload encodings, marked on the wire with Zenoh's `Encoding`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Encoding {
    /// `application/json`: required; what every robot team can write.
    #[default]
    Json,
    /// `application/cbor` (RFC 8949): same data model, about half the size, no text parsing.
    Cbor,
}

impl Encoding {
    /// MIME type used as the Zenoh encoding.
    pub fn mime(self) -> &'static str {
        match self {
            Encoding::Json => "application/json",
            Encoding::Cbor => "application/cbor",
        }
    }

    /// Encoding for a MIME type (parameters after `;` ignored), if it is one sarmap speaks.
    pub fn from_mime(mime: &str) -> Option<Self> {
        match mime.split(';').next().map(str::trim) {
            Some("application/json") | Some("text/json") => Some(Encoding::Json),
            Some("application/cbor") => Some(Encoding::Cbor),
            _ => None,
        }
    }

    /// Guesses the encoding of an unmarked payload: JSON objects start with `{` (after spaces).
    pub fn sniff(bytes: &[u8]) -> Self {
        match bytes.iter().find(|b| !b.is_ascii_whitespace()) {
            Some(b'{') => Encoding::Json,
            _ => Encoding::Cbor,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Encoding::Json => "json",
            Encoding::Cbor => "cbor",
        }
    }
}

/// Serialises a message.
pub fn encode<T: Serialize>(msg: &T, encoding: Encoding) -> Result<Vec<u8>, ProtocolError> {
    let err = |detail: String| ProtocolError::Malformed {
        message: std::any::type_name::<T>()
            .rsplit("::")
            .next()
            .unwrap_or("message"),
        encoding: encoding.name(),
        detail,
    };
    match encoding {
        Encoding::Json => serde_json::to_vec(msg).map_err(|e| err(e.to_string())),
        Encoding::Cbor => {
            let mut out = Vec::with_capacity(256);
            ciborium::into_writer(msg, &mut out).map_err(|e| err(e.to_string()))?;
            Ok(out)
        }
    }
}

#[derive(serde::Deserialize)]
struct VersionProbe {
    v: Option<u32>,
}

fn parse<T: DeserializeOwned>(
    bytes: &[u8],
    encoding: Encoding,
    message: &'static str,
) -> Result<T, ProtocolError> {
    let err = |detail: String| ProtocolError::Malformed {
        message,
        encoding: encoding.name(),
        detail,
    };
    match encoding {
        Encoding::Json => serde_json::from_slice(bytes).map_err(|e| err(e.to_string())),
        Encoding::Cbor => ciborium::from_reader(bytes).map_err(|e| err(e.to_string())),
    }
}

/// Decodes and validates one message of type `T`.
///
/// The version is checked before the body so a future protocol's payload is reported as
/// "unsupported version", not as a confusing missing-field error.
pub fn decode<T: DeserializeOwned + Validate>(
    bytes: &[u8],
    encoding: Option<Encoding>,
    message: &'static str,
) -> Result<T, ProtocolError> {
    if bytes.len() > MAX_PAYLOAD_BYTES {
        return Err(ProtocolError::Oversized {
            size: bytes.len(),
            limit: MAX_PAYLOAD_BYTES,
        });
    }
    let encoding = encoding.unwrap_or_else(|| Encoding::sniff(bytes));
    let probe: VersionProbe = parse(bytes, encoding, message)?;
    match probe.v {
        None => {
            return Err(ProtocolError::Malformed {
                message,
                encoding: encoding.name(),
                detail: "missing field `v` (protocol version)".into(),
            });
        }
        Some(v) if v != PROTOCOL_VERSION => {
            return Err(ProtocolError::UnsupportedVersion {
                found: v,
                supported: PROTOCOL_VERSION,
            });
        }
        Some(_) => {}
    }
    let msg: T = parse(bytes, encoding, message)?;
    msg.validate()?;
    Ok(msg)
}

fn expect_same(field: &'static str, payload: &str, key: &str) -> Result<(), ProtocolError> {
    if payload == key {
        Ok(())
    } else {
        Err(ProtocolError::KeyMismatch {
            field,
            payload: payload.to_string(),
            key: key.to_string(),
        })
    }
}

/// Decodes a payload that arrived on `key`: parses the key, decodes the matching message type,
/// validates it, and checks that robot and camera in the payload agree with the key (a robot
/// cannot speak for another by writing its id in the body).
pub fn decode_message(
    key: &str,
    bytes: &[u8],
    encoding: Option<Encoding>,
) -> Result<(KeyExpr, Message), ProtocolError> {
    let k = KeyExpr::parse(key)?;
    let msg = match &k.topic {
        Topic::Camera(_) => Message::Camera(decode(bytes, encoding, "CameraInfo")?),
        Topic::Pose => Message::Pose(decode(bytes, encoding, "RobotPose")?),
        Topic::Detections(_) => Message::Detections(decode(bytes, encoding, "DetectionFrame")?),
        Topic::MarkerDrop => Message::MarkerDrop(decode(bytes, encoding, "MarkerDrop")?),
        Topic::MarkerSighting(_) => {
            Message::MarkerSighting(decode(bytes, encoding, "MarkerSighting")?)
        }
        Topic::MarkerRange => Message::MarkerRange(decode(bytes, encoding, "MarkerRange")?),
    };
    expect_same("robot", msg.robot(), &k.robot)?;
    let payload_camera = match &msg {
        Message::Camera(m) => Some(m.camera.as_str()),
        Message::Detections(m) => Some(m.camera.as_str()),
        Message::MarkerSighting(m) => Some(m.camera.as_str()),
        _ => None,
    };
    if let (Some(p), Some(c)) = (payload_camera, k.topic.camera()) {
        expect_same("camera", p, c)?;
    }
    Ok((k, msg))
}

/// Encodes any robot message (the inner struct, not the tagged [`Message`] wrapper).
pub fn encode_message(msg: &Message, encoding: Encoding) -> Result<Vec<u8>, ProtocolError> {
    match msg {
        Message::Camera(m) => encode(m, encoding),
        Message::Pose(m) => encode(m, encoding),
        Message::Detections(m) => encode(m, encoding),
        Message::MarkerDrop(m) => encode(m, encoding),
        Message::MarkerSighting(m) => encode(m, encoding),
        Message::MarkerRange(m) => encode(m, encoding),
    }
}

//! ROS 2 interop without ROS installed: the CDR payloads of `vision_msgs/Detection2DArray`,
//! `sensor_msgs/CameraInfo`, `geometry_msgs/PoseStamped`, `nav_msgs/Odometry` and
//! `sensor_msgs/NavSatFix` decoded into sarmap protocol messages; the victim map encoded as
//! `visualization_msgs/MarkerArray` and `sensor_msgs/NavSatFix`; rmw_zenoh's key layout and
//! attachment. Pure: no I/O; `sarmap ros2-bridge` moves the bytes.

pub mod cdr;
mod convert;
mod keys;
pub mod msgs;

pub use convert::{
    CameraBinding, camera_info, detections, navsat, pose, victim_fixes, victim_markers,
};
pub use keys::{
    MARKER_ARRAY_HASH, NAVSATFIX_HASH, attachment, dds_type_name, topic_chunks, topic_key,
    topic_selector,
};

/// Why a ROS 2 payload or name was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Ros2Error {
    /// The payload ends before a field.
    #[error("CDR payload truncated at byte {at} (a field needs {need} bytes)")]
    Truncated {
        /// Byte offset.
        at: usize,
        /// Bytes the field needs.
        need: usize,
    },
    /// Not plain CDR (XCDR2 or a parameter list).
    #[error("CDR encapsulation 0x{0:04x} not supported (plain CDR 0x0000/0x0001 only)")]
    Encapsulation(u16),
    /// A sequence or string claims more than the payload holds.
    #[error("CDR length {len} at byte {at} exceeds the payload")]
    Length {
        /// Byte offset.
        at: usize,
        /// Claimed length.
        len: usize,
    },
    /// A string is not UTF-8.
    #[error("CDR string at byte {at} is not UTF-8")]
    Utf8 {
        /// Byte offset.
        at: usize,
    },
    /// A value sarmap cannot represent.
    #[error("{0}")]
    Unsupported(String),
    /// A bad name or setting.
    #[error("{0}")]
    Invalid(String),
}

impl Ros2Error {
    /// A stable reason for counters: `malformed` (the payload), `unsupported`, `invalid`.
    pub fn reason(&self) -> &'static str {
        match self {
            Ros2Error::Unsupported(_) => "unsupported",
            Ros2Error::Invalid(_) => "invalid",
            _ => "malformed",
        }
    }
}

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
    CameraBinding, FrameMerger, camera_info, detections, navsat, pose, skeleton_detection,
    victim_fixes, victim_markers,
};
pub use keys::{
    MARKER_ARRAY_HASH, NAVSATFIX_HASH, attachment, dds_type_name, is_skeleton_topic,
    skeleton_selector, topic_chunks, topic_key, topic_selector,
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

#[cfg(test)]
mod tests {
    use crate::msgs::*;

    /// Decoders meet arbitrary bytes (a xorshift stream, every length up to 600, each with a
    /// valid header in front too): they answer or refuse, never panic or over-allocate.
    #[test]
    fn decoders_survive_arbitrary_bytes() {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        };
        for len in 0..600 {
            let raw: Vec<u8> = (0..len).map(|_| next()).collect();
            let mut framed = crate::cdr::CDR_LE.to_vec();
            framed.extend(&raw);
            for p in [&raw, &framed] {
                let _ = CameraInfo::decode(p);
                let _ = Detection2DArray::decode(p);
                let _ = PoseReading::decode_pose_stamped(p);
                let _ = PoseReading::decode_odometry(p);
                let _ = NavSatFix::decode(p);
                let _ = Skeleton2D::decode(p);
            }
        }
    }
}

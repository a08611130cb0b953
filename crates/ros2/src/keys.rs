//! rmw_zenoh's data key layout: `<domain_id>/<topic without leading or trailing '/'>/<DDS type
//! name>/<type hash>`, e.g. `0/ugv/detections/vision_msgs::msg::dds_::Detection2DArray_/RIHS01_…`
//! (rmw_zenoh_cpp `TopicInfo`), and the attachment every sample carries.

use crate::Ros2Error;

/// ROS 2 Jazzy type hash (REP 2011, `RIHS01_` + SHA-256 of the type description) of
/// `visualization_msgs/msg/MarkerArray`. A ROS subscriber declares its key with the hash of its
/// own definition, so a publisher must put on exactly that key; checked against rosbags'
/// `hash_rihs01` in `crates/ros2/tests/rosbags.rs`.
pub const MARKER_ARRAY_HASH: &str =
    "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf";
/// Jazzy type hash of `sensor_msgs/msg/NavSatFix` (see [`MARKER_ARRAY_HASH`]).
pub const NAVSATFIX_HASH: &str =
    "RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404";

/// `pkg/msg/Name` → `pkg::msg::dds_::Name_`, the type chunk rmw_zenoh uses.
pub fn dds_type_name(ros_type: &str) -> Result<String, Ros2Error> {
    let parts: Vec<&str> = ros_type.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", name] if ident(pkg) && ident(name) => Ok(format!("{pkg}::msg::dds_::{name}_")),
        _ => Err(Ros2Error::Invalid(format!(
            "ROS type {ros_type:?}: expected package/msg/Name"
        ))),
    }
}

fn ident(s: &str) -> bool {
    !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Checks a fully qualified ROS topic name and returns it without its leading `/`.
pub fn topic_chunks(topic: &str) -> Result<&str, Ros2Error> {
    let t = topic.strip_prefix('/').unwrap_or(topic);
    let t = t.strip_suffix('/').unwrap_or(t);
    let ok = !t.is_empty()
        && t.split('/').all(|c| {
            !c.is_empty()
                && c.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
                && !c.starts_with(|ch: char| ch.is_ascii_digit())
        });
    if ok {
        Ok(t)
    } else {
        Err(Ros2Error::Invalid(format!(
            "ROS topic {topic:?}: expected a fully qualified name like /ugv/detections"
        )))
    }
}

/// The key a publisher of `ros_type` on `topic` puts on.
pub fn topic_key(
    domain: u32,
    topic: &str,
    ros_type: &str,
    hash: &str,
) -> Result<String, Ros2Error> {
    if hash.is_empty() || hash.contains(['/', '*', '$', '?', '#']) {
        return Err(Ros2Error::Invalid(format!("type hash {hash:?}")));
    }
    Ok(format!(
        "{domain}/{}/{}/{hash}",
        topic_chunks(topic)?,
        dds_type_name(ros_type)?
    ))
}

/// What a subscriber to `ros_type` on `topic` listens on: any type hash (Humble's
/// `TypeHashNotSupported` included), so a robot built against another release still connects.
pub fn topic_selector(domain: u32, topic: &str, ros_type: &str) -> Result<String, Ros2Error> {
    Ok(format!(
        "{domain}/{}/{}/*",
        topic_chunks(topic)?,
        dds_type_name(ros_type)?
    ))
}

/// What a subscriber to every body's `hri_msgs/Skeleton2D` under `prefix` listens on: REP 155
/// publishes one topic per body, `<prefix>/<body_id>/skeleton2d` (prefix `/humans/bodies`).
pub fn skeleton_selector(domain: u32, prefix: &str) -> Result<String, Ros2Error> {
    Ok(format!(
        "{domain}/{}/*/skeleton2d/{}/*",
        topic_chunks(prefix)?,
        dds_type_name("hri_msgs/msg/Skeleton2D")?
    ))
}

/// Whether `topic` is a body's skeleton topic under `prefix` (`<prefix>/<body_id>/skeleton2d`).
pub fn is_skeleton_topic(prefix: &str, topic: &str) -> bool {
    let p = prefix.trim_matches('/');
    topic
        .trim_matches('/')
        .strip_prefix(p)
        .and_then(|r| r.strip_prefix('/'))
        .and_then(|r| r.strip_suffix("/skeleton2d"))
        .is_some_and(|id| !id.is_empty() && !id.contains('/'))
}

/// rmw_zenoh's sample attachment: sequence number, source timestamp (ns), publisher GID, in
/// zenoh-ext serialization (two little-endian `i64`, then the 16 GID bytes of a fixed array).
pub fn attachment(sequence: i64, stamp_ns: i64, gid: [u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(32);
    a.extend(sequence.to_le_bytes());
    a.extend(stamp_ns.to_le_bytes());
    a.extend(gid);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_rmw_zenoh() {
        assert_eq!(
            topic_key(
                0,
                "/sarmap/victims",
                "visualization_msgs/msg/MarkerArray",
                MARKER_ARRAY_HASH
            )
            .unwrap(),
            format!(
                "0/sarmap/victims/visualization_msgs::msg::dds_::MarkerArray_/{MARKER_ARRAY_HASH}"
            )
        );
        assert_eq!(
            topic_selector(7, "/ugv/camera_info/", "sensor_msgs/msg/CameraInfo").unwrap(),
            "7/ugv/camera_info/sensor_msgs::msg::dds_::CameraInfo_/*"
        );
        for bad in ["", "/", "//a", "/a//b", "/a/*", "/a/$b", "/1a"] {
            assert!(topic_chunks(bad).is_err(), "{bad:?}");
        }
        assert!(dds_type_name("sensor_msgs/CameraInfo").is_err());
        assert!(topic_key(0, "/a", "std_msgs/msg/String", "x/y").is_err());
        assert_eq!(
            skeleton_selector(0, "/humans/bodies").unwrap(),
            "0/humans/bodies/*/skeleton2d/hri_msgs::msg::dds_::Skeleton2D_/*"
        );
        assert!(is_skeleton_topic(
            "/humans/bodies",
            "/humans/bodies/b7/skeleton2d"
        ));
        assert!(!is_skeleton_topic(
            "/humans/bodies",
            "/humans/bodies/skeleton2d"
        ));
        assert!(!is_skeleton_topic(
            "/humans/bodies",
            "/humans/bodies/a/b/skeleton2d"
        ));
        let a = attachment(3, -1, [9; 16]);
        assert_eq!(a.len(), 32);
        assert_eq!(&a[..8], &3i64.to_le_bytes());
        assert_eq!(&a[8..16], &(-1i64).to_le_bytes());
    }
}

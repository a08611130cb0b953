//! Zenoh key expressions.
//!
//! Layout (after ROS 2 rmw_zenoh and keelson: a fixed root, the protocol version, the mission as
//! the domain, then the entity and its subject):
//!
//! ```text
//! sarmap/@v1/<mission>/<robot>/camera/<camera>            CameraInfo
//! sarmap/@v1/<mission>/<robot>/pose                       RobotPose
//! sarmap/@v1/<mission>/<robot>/detections/<camera>        DetectionFrame
//! sarmap/@v1/<mission>/<robot>/marker/drop                MarkerDrop
//! sarmap/@v1/<mission>/<robot>/marker/sighting/<camera>   MarkerSighting
//! sarmap/@v1/<mission>/<robot>/marker/range               MarkerRange
//! sarmap/@v1/<mission>/@server/{victims,robots,terrain}   what the base station publishes
//! ```
//!
//! `@v1` and `@server` are Zenoh *verbatim* chunks: wildcards never match them. A subscriber on
//! `sarmap/@v1/<mission>/**` therefore receives every robot's stream but never the server's own
//! output, and a future `@v2` never leaks into a v1 subscriber.

use crate::error::ProtocolError;
use crate::messages::Message;
use crate::validate::{check_id, is_valid_id};

/// First chunk of every sarmap key.
pub const ROOT: &str = "sarmap";
/// Version chunk for [`crate::PROTOCOL_VERSION`].
pub const VERSION_CHUNK: &str = "@v1";
/// Chunk under which the base station publishes.
pub const SERVER_CHUNK: &str = "@server";

/// What a robot key carries.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Topic {
    /// Camera model of one camera.
    Camera(String),
    /// Robot pose.
    Pose,
    /// Detections of one camera.
    Detections(String),
    /// Marker dropped.
    MarkerDrop,
    /// Marker seen by one camera.
    MarkerSighting(String),
    /// Drone-supplied marker distance.
    MarkerRange,
}

impl Topic {
    /// The topic a message belongs on.
    pub fn of(msg: &Message) -> Topic {
        match msg {
            Message::Camera(m) => Topic::Camera(m.camera.clone()),
            Message::Pose(_) => Topic::Pose,
            Message::Detections(m) => Topic::Detections(m.camera.clone()),
            Message::MarkerDrop(_) => Topic::MarkerDrop,
            Message::MarkerSighting(m) => Topic::MarkerSighting(m.camera.clone()),
            Message::MarkerRange(_) => Topic::MarkerRange,
        }
    }

    /// Camera named by the topic, if any.
    pub fn camera(&self) -> Option<&str> {
        match self {
            Topic::Camera(c) | Topic::Detections(c) | Topic::MarkerSighting(c) => Some(c),
            _ => None,
        }
    }
}

/// A parsed robot key expression.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct KeyExpr {
    /// Mission id.
    pub mission: String,
    /// Robot id.
    pub robot: String,
    /// Subject.
    pub topic: Topic,
}

impl KeyExpr {
    /// Builds a key, checking the identifiers.
    pub fn new(mission: &str, robot: &str, topic: Topic) -> Result<Self, ProtocolError> {
        check_id("mission", mission)?;
        check_id("robot", robot)?;
        if let Some(c) = topic.camera() {
            check_id("camera", c)?;
        }
        Ok(KeyExpr {
            mission: mission.to_string(),
            robot: robot.to_string(),
            topic,
        })
    }

    /// The key a message from `mission` belongs on.
    pub fn for_message(mission: &str, msg: &Message) -> Result<Self, ProtocolError> {
        Self::new(mission, msg.robot(), Topic::of(msg))
    }

    /// Parses a concrete key (no wildcards).
    pub fn parse(key: &str) -> Result<Self, ProtocolError> {
        let bad = |reason: &str| ProtocolError::BadKey {
            key: key.to_string(),
            reason: reason.to_string(),
        };
        let parts: Vec<&str> = key.split('/').collect();
        if parts.len() < 5 {
            return Err(bad("expected sarmap/@v1/<mission>/<robot>/<subject>"));
        }
        if parts[0] != ROOT {
            return Err(bad("first chunk must be `sarmap`"));
        }
        if parts[1] != VERSION_CHUNK {
            return Err(bad("unsupported version chunk (this build speaks @v1)"));
        }
        let (mission, robot) = (parts[2], parts[3]);
        if !is_valid_id(mission) {
            return Err(bad("mission id must be 1-64 of [A-Za-z0-9_-]"));
        }
        if !is_valid_id(robot) {
            return Err(bad("robot id must be 1-64 of [A-Za-z0-9_-]"));
        }
        let cam = |c: &str| -> Result<String, ProtocolError> {
            if is_valid_id(c) {
                Ok(c.to_string())
            } else {
                Err(bad("camera id must be 1-64 of [A-Za-z0-9_-]"))
            }
        };
        let topic = match &parts[4..] {
            ["camera", c] => Topic::Camera(cam(c)?),
            ["pose"] => Topic::Pose,
            ["detections", c] => Topic::Detections(cam(c)?),
            ["marker", "drop"] => Topic::MarkerDrop,
            ["marker", "sighting", c] => Topic::MarkerSighting(cam(c)?),
            ["marker", "range"] => Topic::MarkerRange,
            _ => return Err(bad("unknown subject")),
        };
        Ok(KeyExpr {
            mission: mission.to_string(),
            robot: robot.to_string(),
            topic,
        })
    }
}

impl std::fmt::Display for KeyExpr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{ROOT}/{VERSION_CHUNK}/{}/{}/", self.mission, self.robot)?;
        match &self.topic {
            Topic::Camera(c) => write!(f, "camera/{c}"),
            Topic::Pose => write!(f, "pose"),
            Topic::Detections(c) => write!(f, "detections/{c}"),
            Topic::MarkerDrop => write!(f, "marker/drop"),
            Topic::MarkerSighting(c) => write!(f, "marker/sighting/{c}"),
            Topic::MarkerRange => write!(f, "marker/range"),
        }
    }
}

/// Selector matching every robot stream of a mission (and never the server's output).
pub fn mission_selector(mission: &str) -> String {
    format!("{ROOT}/{VERSION_CHUNK}/{mission}/**")
}

/// What the base station publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServerTopic {
    /// [`crate::VictimsSnapshot`].
    Victims,
    /// [`crate::RobotsSnapshot`].
    Robots,
    /// [`crate::TerrainSnapshot`].
    Terrain,
}

/// Key of a server output stream.
pub fn server_key(mission: &str, topic: ServerTopic) -> String {
    let t = match topic {
        ServerTopic::Victims => "victims",
        ServerTopic::Robots => "robots",
        ServerTopic::Terrain => "terrain",
    };
    format!("{ROOT}/{VERSION_CHUNK}/{mission}/{SERVER_CHUNK}/{t}")
}

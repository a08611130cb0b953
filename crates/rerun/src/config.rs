//! The `[rerun]` table of the server configuration.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Where the Rerun stream goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RerunMode {
    /// No Rerun stream (default: the bridge costs nothing).
    #[default]
    Off,
    /// Write a `.rrd` recording to `path`.
    Save,
    /// Stream over gRPC to a running viewer at `url`.
    Connect,
    /// Start a `rerun` viewer from `PATH` (or reuse one on the default port) and stream to it.
    Spawn,
}

impl RerunMode {
    /// Lower-case name as written in the config.
    pub fn as_str(self) -> &'static str {
        match self {
            RerunMode::Off => "off",
            RerunMode::Save => "save",
            RerunMode::Connect => "connect",
            RerunMode::Spawn => "spawn",
        }
    }
}

/// Rerun bridge settings (`[rerun]` in `config/sarmap.toml`, which documents every key).
///
/// Rates are in Hz and bound what reaches the viewer, whose memory grows with everything logged:
/// `0` turns a stream off. Detection frames and poses are limited per robot camera / robot on
/// their capture stamps (so a replay at any speed logs the same frames); snapshots are limited
/// on the receive clock and the latest one skipped is logged when its turn comes, so the
/// recording always ends with the final map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RerunConfig {
    /// `off`, `save`, `connect` or `spawn`.
    pub mode: RerunMode,
    /// Recording file for `save` (overwritten on start).
    pub path: PathBuf,
    /// Viewer gRPC address for `connect` (`rerun+http://HOST:PORT/proxy`).
    pub url: String,
    /// Application id shown by the viewer; the recording id is the mission id.
    pub application_id: String,
    /// Most detection frames logged per second per robot camera (capture time).
    pub detections_hz: f64,
    /// Most poses logged per second per robot (capture time).
    pub poses_hz: f64,
    /// Most victim snapshots logged per second (receive time).
    pub victims_hz: f64,
    /// Most robot snapshots logged per second (receive time).
    pub robots_hz: f64,
    /// Most terrain snapshots logged per second (receive time).
    pub terrain_hz: f64,
    /// Most points kept in one victim or robot trail (the oldest are dropped).
    pub trail_points: usize,
    /// Least movement that adds a trail point, metres (a still victim adds none).
    pub trail_min_step_m: f64,
    /// Uncertainty ellipse size in standard deviations (2 = the browser UI's ellipse).
    pub ellipse_sigma: f64,
    /// Line segments of one uncertainty ellipse.
    pub ellipse_segments: usize,
    /// Samples queued between Zenoh and the bridge; beyond it samples are dropped and counted.
    pub queue_capacity: usize,
}

impl Default for RerunConfig {
    fn default() -> Self {
        RerunConfig {
            mode: RerunMode::Off,
            path: PathBuf::from("var/sarmap.rrd"),
            url: "rerun+http://127.0.0.1:9876/proxy".into(),
            application_id: "sarmap".into(),
            detections_hz: 5.0,
            poses_hz: 10.0,
            victims_hz: 2.0,
            robots_hz: 1.0,
            terrain_hz: 0.5,
            trail_points: 200,
            trail_min_step_m: 0.25,
            ellipse_sigma: 2.0,
            ellipse_segments: 32,
            queue_capacity: 4096,
        }
    }
}

/// A `[rerun]` value out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config key `{key}` = {value}: {reason}")]
pub struct RerunConfigError {
    /// Key, e.g. `rerun.victims_hz`.
    pub key: &'static str,
    /// Value given.
    pub value: String,
    /// What is wrong.
    pub reason: &'static str,
}

impl RerunConfig {
    /// Checks values serde cannot.
    pub fn check(&self) -> Result<(), RerunConfigError> {
        let rates = [
            ("rerun.detections_hz", self.detections_hz),
            ("rerun.poses_hz", self.poses_hz),
            ("rerun.victims_hz", self.victims_hz),
            ("rerun.robots_hz", self.robots_hz),
            ("rerun.terrain_hz", self.terrain_hz),
        ];
        for (key, v) in rates {
            if !(v.is_finite() && v >= 0.0) {
                return Err(RerunConfigError {
                    key,
                    value: v.to_string(),
                    reason: "must be a finite rate >= 0 (0 turns the stream off)",
                });
            }
        }
        let positive = [
            ("rerun.trail_min_step_m", self.trail_min_step_m, true),
            ("rerun.ellipse_sigma", self.ellipse_sigma, false),
        ];
        for (key, v, zero_ok) in positive {
            if !(v.is_finite() && (v > 0.0 || (zero_ok && v == 0.0))) {
                return Err(RerunConfigError {
                    key,
                    value: v.to_string(),
                    reason: if zero_ok {
                        "must be finite and >= 0"
                    } else {
                        "must be finite and > 0"
                    },
                });
            }
        }
        if self.ellipse_segments < 3 {
            return Err(RerunConfigError {
                key: "rerun.ellipse_segments",
                value: self.ellipse_segments.to_string(),
                reason: "must be at least 3",
            });
        }
        if self.queue_capacity == 0 {
            return Err(RerunConfigError {
                key: "rerun.queue_capacity",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.application_id.trim().is_empty() {
            return Err(RerunConfigError {
                key: "rerun.application_id",
                value: format!("{:?}", self.application_id),
                reason: "must not be empty",
            });
        }
        if self.mode == RerunMode::Save && self.path.as_os_str().is_empty() {
            return Err(RerunConfigError {
                key: "rerun.path",
                value: "\"\"".into(),
                reason: "mode = \"save\" needs a file path",
            });
        }
        if self.mode == RerunMode::Connect && !self.url.starts_with("rerun") {
            return Err(RerunConfigError {
                key: "rerun.url",
                value: self.url.clone(),
                reason: "must be a Rerun gRPC url like rerun+http://127.0.0.1:9876/proxy",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn defaults_are_valid_and_off() {
        let c = RerunConfig::default();
        assert_eq!(c.mode, RerunMode::Off);
        c.check().unwrap();
    }

    #[test]
    fn bad_values_name_their_key() {
        let mut c = RerunConfig {
            victims_hz: f64::NAN,
            ..RerunConfig::default()
        };
        assert_eq!(c.check().unwrap_err().key, "rerun.victims_hz");
        c.victims_hz = -1.0;
        assert_eq!(c.check().unwrap_err().key, "rerun.victims_hz");
        c.victims_hz = 0.0;
        c.check().unwrap();
        c.ellipse_segments = 2;
        assert_eq!(c.check().unwrap_err().key, "rerun.ellipse_segments");
        c.ellipse_segments = 16;
        c.mode = RerunMode::Connect;
        c.url = "http://x".into();
        assert_eq!(c.check().unwrap_err().key, "rerun.url");
    }
}

//! Poses from the agent's visual odometry (`vo`, `vo_gps`) are ingested like any other, and the
//! robot state shows their tracking quality, so a crew sees a pose frozen by a loss as lost.
#![allow(clippy::unwrap_used)]

use sarmap_fusion::{Fusion, FusionConfig, RobotConfig, RobotKind};
use sarmap_protocol::{Message, PROTOCOL_VERSION, PoseQuality, PoseSource, RobotPose};

const T0: i64 = 1_760_000_000_000_000_000;

fn pose(k: i64, quality: PoseQuality) -> Message {
    let mut cov = vec![0.0; 36];
    for i in 0..6 {
        cov[i * 7] = if i < 3 { 0.25 } else { 0.01 };
    }
    Message::Pose(RobotPose {
        v: PROTOCOL_VERSION,
        robot: "drone".into(),
        stamp_ns: T0 + k * 50_000_000,
        position_enu: Some([k as f64 * 0.1, 0.0, 4.0]),
        geodetic: None,
        height_agl_m: Some(4.0),
        orientation: [0.0, 0.0, 0.0, 1.0],
        covariance: Some(cov),
        source: PoseSource::Vo,
        fix: None,
        quality: Some(quality),
    })
}

#[test]
fn vo_poses_are_accepted_and_their_quality_is_reported() {
    let mut f = Fusion::new(FusionConfig {
        robots: vec![RobotConfig {
            id: "drone".into(),
            kind: RobotKind::Drone,
            cameras: vec![],
            noise: None,
        }],
        ..FusionConfig::default()
    })
    .unwrap();
    f.ingest(&pose(0, PoseQuality::Good), T0).unwrap();
    let r = &f.robots()[0];
    assert_eq!(r.pose_source, Some(PoseSource::Vo));
    assert_eq!(r.pose_quality, Some(PoseQuality::Good));
    f.ingest(&pose(1, PoseQuality::Lost), T0 + 50_000_000)
        .unwrap();
    let r = &f.robots()[0];
    assert_eq!(r.pose_quality, Some(PoseQuality::Lost));
    assert_eq!(r.position_enu, Some([0.1, 0.0, 4.0]));
}

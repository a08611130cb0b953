//! Odometry on short rendered sequences (small images, few frames: light in debug builds).

use nalgebra::Isometry3;
use sarmap_vo::{
    GrayImage, SequenceKind, TrackingState, Vo, VoConfig, VoError, evaluate_trajectory, sequence,
};

fn run(
    kind: SequenceKind,
    stereo: bool,
    frames: usize,
    start: usize,
) -> (Vec<Isometry3<f64>>, Vec<sarmap_vo::VoEstimate>) {
    let seq = sequence(kind, stereo, 376, start + frames, 20.0).expect("sequence");
    let init = seq.poses[start].1;
    let cfg = VoConfig {
        orb: sarmap_vo::OrbConfig {
            n_features: 500,
            ..Default::default()
        },
        ..VoConfig::default()
    };
    let mut vo = if stereo {
        Vo::stereo(seq.rig, cfg, init).expect("vo")
    } else {
        Vo::mono_planar(seq.rig, cfg.monocular(), init, 0.0).expect("vo")
    };
    let mut out = Vec::new();
    for i in start..start + frames {
        let (l, r) = seq.render(i).expect("render");
        let e = match r {
            Some(r) => vo.track_stereo(&l, &r, seq.poses[i].0),
            None => vo.track_mono(&l, seq.height_reading(i), seq.poses[i].0),
        }
        .expect("track");
        out.push(e);
    }
    (seq.poses[start..].iter().map(|p| p.1).collect(), out)
}

fn ate(gt: &[Isometry3<f64>], est: &[sarmap_vo::VoEstimate]) -> sarmap_vo::TrajectoryReport {
    let poses: Vec<_> = est.iter().map(|e| e.pose).collect();
    let lost: Vec<_> = est.iter().map(|e| e.state == TrackingState::Lost).collect();
    evaluate_trajectory(gt, &poses, &lost).expect("report")
}

#[test]
fn stereo_ground_robot_follows_the_true_path() {
    let (gt, est) = run(SequenceKind::GroundRobot, true, 16, 0);
    let r = ate(&gt, &est);
    assert_eq!(r.lost, 0);
    assert_eq!(est[0].state, TrackingState::Initialised);
    assert!(est[1..].iter().all(|e| e.state == TrackingState::Tracking));
    // 0.5 m driven; the error stays at the centimetre level.
    assert!(r.path_m > 0.4, "path {}", r.path_m);
    assert!(r.ate_raw_m < 0.03, "ATE {}", r.ate_raw_m);
}

#[test]
fn stereo_drone_take_off_tracks_the_climb() {
    // Frames 20..32: the climb at its fastest (≈ 1.6 m/s, 4 % scale change per frame).
    let (gt, est) = run(SequenceKind::DroneTakeoff, true, 12, 20);
    let r = ate(&gt, &est);
    assert_eq!(r.lost, 0);
    let climbed = est[11].pose.translation.z - est[0].pose.translation.z;
    let truth = gt[11].translation.z - gt[0].translation.z;
    assert!(
        truth > 0.5 && (climbed - truth).abs() < 0.05 * truth,
        "climbed {climbed} of {truth}"
    );
}

#[test]
fn monocular_over_the_floor_keeps_metric_scale_from_height_readings() {
    let (gt, est) = run(SequenceKind::DroneTakeoff, false, 12, 70);
    let r = ate(&gt, &est);
    assert_eq!(r.lost, 0);
    let moved = (est[11].pose.translation.vector - est[0].pose.translation.vector).norm();
    let truth = (gt[11].translation.vector - gt[0].translation.vector).norm();
    assert!(
        truth > 0.3 && (moved - truth).abs() < 0.1 * truth,
        "moved {moved} of {truth}"
    );
    assert!(r.ate_raw_m < 0.05, "ATE {}", r.ate_raw_m);
}

#[test]
fn covariance_grows_with_distance() {
    let (_, est) = run(SequenceKind::GroundRobot, true, 10, 0);
    let var: Vec<f64> = est.iter().map(|e| e.covariance[(0, 0)]).collect();
    assert!(est.windows(2).all(|w| w[1].distance_m >= w[0].distance_m));
    assert!(var[9] > var[0] * 1.2, "{var:?}");
}

#[test]
fn a_blank_frame_is_flagged_lost_at_the_last_good_pose_and_tracking_resumes() {
    let seq = sequence(SequenceKind::GroundRobot, true, 376, 8, 20.0).expect("sequence");
    let mut vo = Vo::stereo(seq.rig, VoConfig::default(), seq.poses[0].1).expect("vo");
    let mut last_good = seq.poses[0].1;
    for i in 0..4 {
        let (l, r) = seq.render(i).expect("render");
        last_good = vo
            .track_stereo(&l, &r.expect("stereo"), 0.0)
            .expect("track")
            .pose;
    }
    let blank = GrayImage::new(
        seq.rig.width,
        seq.rig.height,
        vec![90; seq.rig.width * seq.rig.height],
    )
    .expect("image");
    let e = vo.track_stereo(&blank, &blank, 0.2).expect("track");
    assert_eq!(e.state, TrackingState::Lost);
    assert_eq!(e.pose, last_good, "the pose is the last good one, flagged");
    let sigma_lost = e.covariance[(0, 0)].sqrt();
    assert!(sigma_lost > 0.4, "σ after a loss {sigma_lost}");
    // Re-initialised on the blank frame (no features): the next textured frames restart.
    let mut states = Vec::new();
    for i in 4..8 {
        let (l, r) = seq.render(i).expect("render");
        states.push(
            vo.track_stereo(&l, &r.expect("stereo"), 0.0)
                .expect("track")
                .state,
        );
    }
    assert_eq!(states.last(), Some(&TrackingState::Tracking), "{states:?}");
}

#[test]
fn bad_input_is_refused_not_panicked_on() {
    let seq = sequence(SequenceKind::GroundRobot, true, 376, 2, 20.0).expect("sequence");
    let mut vo = Vo::stereo(seq.rig, VoConfig::default(), seq.poses[0].1).expect("vo");
    let small = GrayImage::new(100, 100, vec![0; 10_000]).expect("image");
    assert!(matches!(
        vo.track_stereo(&small, &small, 0.0),
        Err(VoError::Image(_))
    ));
    let (l, _) = seq.render(0).expect("render");
    assert!(
        vo.track_mono(&l, Some(1.0), 0.0).is_err(),
        "a stereo VO refuses mono frames"
    );
    let mut nan = seq.poses[0].1;
    nan.translation.x = f64::NAN;
    assert!(vo.set_pose(nan).is_err());
    assert!(
        Vo::stereo(
            sarmap_vo::StereoRig {
                baseline: 0.0,
                ..seq.rig
            },
            VoConfig::default(),
            seq.poses[0].1
        )
        .is_err()
    );
    assert!(
        Vo::stereo(
            seq.rig,
            VoConfig {
                search_radius_px: f64::NAN,
                ..VoConfig::default()
            },
            seq.poses[0].1
        )
        .is_err()
    );
    let mut mono =
        Vo::mono_planar(seq.rig, VoConfig::default(), seq.poses[0].1, 0.0).expect("mono");
    assert!(
        mono.track_mono(&l, Some(-1.0), 0.0).is_err(),
        "negative height reading"
    );
}

#[test]
fn set_pose_restarts_there() {
    let seq = sequence(SequenceKind::GroundRobot, true, 376, 3, 20.0).expect("sequence");
    let mut vo = Vo::stereo(seq.rig, VoConfig::default(), Isometry3::identity()).expect("vo");
    let (l, r) = seq.render(0).expect("render");
    let r = r.expect("stereo");
    vo.track_stereo(&l, &r, 0.0).expect("track");
    let there = Isometry3::translation(10.0, -3.0, 1.0);
    vo.set_pose(there).expect("set");
    let e = vo.track_stereo(&l, &r, 0.05).expect("track");
    assert_eq!(e.state, TrackingState::Initialised);
    assert_eq!(e.pose, there);
}

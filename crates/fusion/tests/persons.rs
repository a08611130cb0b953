//! Persons seen by a moving ground robot with a 6-DoF pose: ray cast + body-proportion distance,
//! keypoint completion for a person with hidden legs, posture classes on the victims.
#![allow(clippy::unwrap_used)]

use nalgebra::{Isometry3, Point3, Translation3};
use sarmap_body::{
    Articulation, BodyModel, Pinhole, Posture, body_joints, body_to_world, look_at, project_joints,
    to_world,
};
use sarmap_body::{Joint, SplitMix64};
use sarmap_fusion::{Fusion, FusionConfig, KeypointCompleter, Method, RobotConfig, RobotKind};
use sarmap_protocol::{
    BBox, CameraInfo, Detection, DetectionFrame, Distortion, Intrinsics, Keypoint, Message,
    PROTOCOL_VERSION, PoseSource, PostureClass, RobotPose, Transform,
};

const T0: i64 = 1_760_000_000_000_000_000;

struct Person {
    posture: Posture,
    x: f64,
    y: f64,
    yaw: f64,
    legs_hidden: bool,
}

fn truth(p: &Person) -> [f64; 2] {
    let j = to_world(
        &body_joints(
            &BodyModel::standard(1.70),
            &Articulation::neutral(p.posture),
        ),
        &body_to_world(p.x, p.y, 0.0, p.yaw),
    );
    let (a, b) = match p.posture {
        Posture::Lying => (Joint::LeftHip, Joint::RightHip),
        _ => (Joint::LeftAnkle, Joint::RightAnkle),
    };
    let (pa, pb) = (j.joints[a.index()], j.joints[b.index()]);
    [(pa.x + pb.x) / 2.0, (pa.y + pb.y) / 2.0]
}

fn stream(persons: &[Person]) -> Vec<(Message, i64)> {
    let cam = Pinhole {
        fx: 900.0,
        fy: 900.0,
        cx: 640.0,
        cy: 360.0,
        width: 1280,
        height: 720,
    };
    // Camera mounted 1.2 m up, looking north and slightly down; the robot drives east at 0.2 m/s.
    let mount = look_at(&Point3::new(0.0, 0.0, 1.2), &Point3::new(0.0, 7.5, 0.5)).unwrap();
    let body_at = |t: f64| {
        Isometry3::from_parts(
            Translation3::new(-1.0 + 0.2 * t, -6.0, 0.0),
            Default::default(),
        )
    };
    let q = mount.rotation;
    let mut out = vec![(
        Message::Camera(CameraInfo {
            v: PROTOCOL_VERSION,
            robot: "ugv".into(),
            camera: "front".into(),
            stamp_ns: T0 - 1,
            width: 1280,
            height: 720,
            intrinsics: Intrinsics {
                fx: 900.0,
                fy: 900.0,
                cx: 640.0,
                cy: 360.0,
                skew: 0.0,
            },
            distortion: Distortion::default(),
            camera_to_body: Transform {
                translation: [0.0, 0.0, 1.2],
                rotation: [q.i, q.j, q.k, q.w],
            },
            ground_homography: None,
            ground_z_m: 0.0,
        }),
        T0,
    )];
    let mount = Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.2), q);
    let mut rng = SplitMix64::new(3);
    for k in 0..150u64 {
        let t = k as f64 / 15.0;
        let stamp = T0 + (t * 1e9) as i64;
        if k % 2 == 0 {
            // 7.5 Hz poses: detections in between are interpolated.
            let b = body_at(t);
            out.push((
                Message::Pose(RobotPose {
                    v: PROTOCOL_VERSION,
                    robot: "ugv".into(),
                    stamp_ns: stamp,
                    position_enu: Some([b.translation.x, b.translation.y, 0.0]),
                    geodetic: None,
                    height_agl_m: None,
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    covariance: None,
                    source: PoseSource::Sim,
                    fix: None,
                    quality: None,
                }),
                stamp,
            ));
        }
        let c2w = body_at(t) * mount;
        let mut detections = Vec::new();
        for p in persons {
            let j = to_world(
                &body_joints(
                    &BodyModel::standard(1.70),
                    &Articulation::neutral(p.posture),
                ),
                &body_to_world(p.x, p.y, 0.0, p.yaw),
            );
            let (s, bbox) = project_joints(&j, &c2w, &cam);
            let [bx, by, bw, mut bh] = bbox.unwrap();
            let mut kps = Vec::new();
            let mut vis_max_y = f64::NEG_INFINITY;
            for jt in Joint::ALL {
                let hidden = p.legs_hidden
                    && matches!(
                        jt,
                        Joint::LeftKnee | Joint::RightKnee | Joint::LeftAnkle | Joint::RightAnkle
                    );
                kps.push(match s.get(jt) {
                    Some(kp) if !hidden => {
                        vis_max_y = vis_max_y.max(kp.y);
                        Some(Keypoint(kp.x + rng.normal(), kp.y + rng.normal(), 0.9))
                    }
                    _ => None,
                });
            }
            if p.legs_hidden {
                // The detector boxes only what it sees.
                bh = vis_max_y + 0.05 * bh - by;
            }
            detections.push(Detection {
                class: "person".into(),
                class_id: Some(0),
                score: 0.85,
                bbox: BBox {
                    x_min: bx.max(0.0),
                    y_min: by.max(0.0),
                    x_max: (bx + bw).min(1280.0),
                    y_max: (by + bh).min(720.0),
                },
                obb: None,
                keypoints: Some(kps),
            });
        }
        out.push((
            Message::Detections(DetectionFrame {
                v: PROTOCOL_VERSION,
                robot: "ugv".into(),
                camera: "front".into(),
                stamp_ns: stamp,
                frame: k,
                image_width: 1280,
                image_height: 720,
                detections,
            }),
            stamp + 30_000_000,
        ));
    }
    out
}

#[test]
fn persons_localized_classified_and_completed_by_either_completer() {
    let ankle = persons_localized_classified_and_completed(KeypointCompleter::Gaussian);
    // The deployed completer is the one configured: its ankle differs from the rule table's.
    let rules = persons_localized_classified_and_completed(KeypointCompleter::AffineRules);
    let d = (ankle.x - rules.x).hypot(ankle.y - rules.y);
    assert!(
        d > 0.5,
        "gaussian and affine rules completed the same ankle ({d:.3} px apart)"
    );
}

/// Runs the three-person scene with `completer`; the completed left ankle of the person whose
/// legs are hidden (last victim snapshot).
fn persons_localized_classified_and_completed(
    completer: KeypointCompleter,
) -> sarmap_protocol::SkeletonPoint {
    let persons = [
        Person {
            posture: Posture::Standing,
            x: 1.0,
            y: 2.0,
            yaw: 0.3,
            legs_hidden: false,
        },
        Person {
            posture: Posture::Lying,
            x: -2.0,
            y: 1.0,
            yaw: 0.0,
            legs_hidden: false,
        },
        Person {
            posture: Posture::Standing,
            x: 3.0,
            y: 3.5,
            yaw: 1.2,
            legs_hidden: true,
        },
    ];
    let cfg = FusionConfig {
        robots: vec![RobotConfig {
            id: "ugv".into(),
            kind: RobotKind::Ground,
            cameras: vec![],
            noise: None,
        }],
        localization_log: 100_000,
        keypoint_completer: completer,
        ..FusionConfig::default()
    };
    let mut f = Fusion::new(cfg).unwrap();
    for (m, recv) in stream(&persons) {
        f.ingest(&m, recv).unwrap();
        f.advance(m.stamp_ns());
    }
    f.flush();
    let counts = &f.counters().localized;
    assert_eq!(
        counts.get("ray_cast_pinhole").copied().unwrap_or(0),
        450,
        "{counts:?} {:?}",
        f.counters()
    );
    assert!(
        f.last_localizations()
            .all(|l| l.method == Method::RayCastPinhole && l.distance_m.is_some())
    );
    for l in f
        .last_localizations()
        .filter(|l| l.position[0] > 2.0)
        .take(3)
    {
        println!("{l:?}");
    }
    for p in &persons {
        let t = truth(p);
        let near: Vec<_> = f
            .last_localizations()
            .filter(|l| (l.position[0] - t[0]).hypot(l.position[1] - t[1]) < 1.5)
            .collect();
        let n = near.len().max(1) as f64;
        let mx = near.iter().map(|l| l.position[0] - t[0]).sum::<f64>() / n;
        let my = near.iter().map(|l| l.position[1] - t[1]).sum::<f64>() / n;
        let d = near.iter().filter_map(|l| l.distance_m).sum::<f64>() / n;
        println!(
            "{:?}: {} localizations, mean offset ({mx:.3}, {my:.3}), mean depth {d:.2}, ref {:?}",
            p.posture,
            near.len(),
            near.first().map(|l| l.reference.clone())
        );
    }
    let victims = f.victims();
    assert_eq!(victims.len(), 3, "{victims:?}");
    let mut hidden_ankle = None;
    for p in &persons {
        let t = truth(p);
        let v = victims
            .iter()
            .min_by(|a, b| {
                let d = |v: &sarmap_protocol::Victim| {
                    (v.position_enu[0] - t[0]).hypot(v.position_enu[1] - t[1])
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let err = (v.position_enu[0] - t[0]).hypot(v.position_enu[1] - t[1]);
        let pose = v.posture.as_ref().unwrap();
        println!(
            "{:?} legs_hidden={} -> victim {} {:?}, error {err:.3} m",
            p.posture, p.legs_hidden, v.id, pose.class
        );
        assert!(err < 0.35, "{:?} error {err}", p.posture);
        let want = match p.posture {
            Posture::Lying => PostureClass::Lying,
            _ => PostureClass::Standing,
        };
        assert_eq!(pose.class, want);
        let sk = v.skeleton.as_ref().unwrap();
        assert_eq!(sk.len(), 17);
        let completed = sk.iter().flatten().filter(|p| !p.observed).count();
        if p.legs_hidden {
            let ankle = sk[Joint::LeftAnkle.index()].unwrap();
            assert!(!ankle.observed, "hidden ankle reported as completed");
            assert!(completed >= 4);
            hidden_ankle = Some(ankle);
        } else {
            assert_eq!(completed, 0);
        }
    }
    hidden_ankle.unwrap()
}

//! The `vo` pose source end to end over real Zenoh on loopback: frames rendered by sarmap-vo
//! with exact ground truth (a downward drone camera over a textured floor, flying level at 4 m
//! with roll, pitch and yaw) are written as PNGs, the agent runs on them with
//! `pose.kind = "vo"` (planar monocular, fixed height reading), and the published poses must
//! come for every frame, follow the true body pose, carry a covariance that grows with the
//! distance flown, and flag a cut in the footage (a black frame) as lost, never as good.
//! A second part runs the same per-frame state without Zenoh with GPS fixes that drop out.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sarmap_agent::{AgentConfig, GpsSample, VoMode, VoPoseConfig, VoPoseState};
use sarmap_protocol::{GeoPoint, Message, PoseQuality, PoseSource, RobotPose, Transform, Validate};
use sarmap_vo::{GrayImage, SequenceKind, StereoRig};
use serde_json::json;

const W: usize = 376;
const H: usize = 240;
const HFOV_DEG: f64 = 80.0;
/// Frame 80 of the take-off sequence (t = 4 s): the climb is over, the drone flies at 4 m.
const START: usize = 80;
const FPS: f64 = 20.0;

/// The camera the agent's `hfov_deg` model describes, in the odometry's pixel convention
/// (centres on integers: sarmap's centred principal point minus half a pixel).
fn rig() -> StereoRig {
    let f = W as f64 / 2.0 / (HFOV_DEG.to_radians() / 2.0).tan();
    StereoRig {
        width: W,
        height: H,
        fx: f,
        fy: f,
        cx: W as f64 / 2.0 - 0.5,
        cy: H as f64 / 2.0 - 0.5,
        baseline: 0.0,
    }
}

/// Downward camera, image top towards the nose, 10 cm ahead of and 5 cm below the body origin.
fn mount() -> (Transform, Isometry3<f64>) {
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let t = Transform {
        translation: [0.1, 0.0, -0.05],
        rotation: [s, -s, 0.0, 0.0],
    };
    // Written out independently of the agent's conversion: optical x = body −y,
    // optical y = body −x, optical z = body −z.
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0,
    ));
    let iso = Isometry3::from_parts(
        Translation3::new(0.1, 0.0, -0.05),
        UnitQuaternion::from_rotation_matrix(&r),
    );
    (t, iso)
}

/// Ground-truth camera poses and rendered frames of the level flight.
fn flight(frames: usize) -> (Vec<Isometry3<f64>>, Vec<GrayImage>) {
    let seq =
        sarmap_vo::sequence(SequenceKind::DroneTakeoff, false, W, START + frames, FPS).unwrap();
    let rig = rig();
    let poses: Vec<Isometry3<f64>> = seq.poses[START..].iter().map(|p| p.1).collect();
    let imgs = poses
        .iter()
        .enumerate()
        .map(|(i, p)| sarmap_vo::render_frame(&seq.scene, &rig, p, 2 * i as u64 + 1).unwrap())
        .collect();
    (poses, imgs)
}

fn body_truth(camera: &Isometry3<f64>) -> Isometry3<f64> {
    camera * mount().1.inverse()
}

fn quat(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

/// What one agent run published.
struct Run {
    stats: sarmap_agent::RunStats,
    poses: Vec<RobotPose>,
    /// Widths of the published camera models.
    camera_widths: Vec<u32>,
}

/// `[pose]` lines for a planar monocular start at `body` with a fixed 4 m height reading.
fn mono_pose(body: &Isometry3<f64>) -> String {
    let p = body.translation.vector;
    format!(
        "kind = \"vo\"\nmode = \"mono_planar\"\nposition_enu = [{}, {}, {}]\norientation = {:?}\nheight_m = 4.0\n",
        p.x,
        p.y,
        p.z,
        quat(&body.rotation)
    )
}

/// Runs the agent on `frames` (PNG files, 20 fps stamps, lossless) with `mount` as
/// `camera_to_body` and `pose` as the `[pose]` table body.
fn run_agent(
    lib: &std::path::Path,
    py: &std::path::Path,
    dir: &std::path::Path,
    frames: &[image::GrayImage],
    mount: &Transform,
    pose: &str,
) -> Run {
    let model = common::spec_model(
        py,
        dir,
        "empty",
        &json!({"task": "detect", "names": ["person"], "output": common::output_json(5, 4, &[], 0.0)}),
    );
    let img_dir = dir.join("frames");
    std::fs::create_dir_all(&img_dir).unwrap();
    for (i, f) in frames.iter().enumerate() {
        f.save(img_dir.join(format!("{i:03}.png"))).unwrap();
    }
    let (sub_port, agent_port) = (common::free_port(), common::free_port());
    let cfg_text = format!(
        r#"
robot = "drone1"
mission = "vo"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{agent_port}"]
connect = ["tcp/127.0.0.1:{sub_port}"]
[model]
path = "{model}"
ort_library = "{lib}"
[camera_model]
hfov_deg = {HFOV_DEG}
[camera_model.camera_to_body]
translation = {tr:?}
rotation = {rot:?}
[source]
kind = "directory"
path = "{imgs}"
fps = {FPS}
[pose]
{pose}
"#,
        model = model.display(),
        lib = lib.display(),
        imgs = img_dir.display(),
        tr = mount.translation,
        rot = mount.rotation,
    );
    let cfg = AgentConfig::from_toml(&cfg_text, "test").unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let session = sarmap_bus::open(&sarmap_bus::BusConfig::loopback(sub_port, &[]))
            .await
            .unwrap();
        let mut sub =
            sarmap_bus::subscribe(&session, &sarmap_protocol::mission_selector("vo"), 4096)
                .await
                .unwrap();
        let stats = sarmap_agent::run(cfg, std::future::pending())
            .await
            .unwrap();
        let mut poses = Vec::new();
        let mut camera_widths = Vec::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        while let Ok(Some(s)) = tokio::time::timeout_at(deadline, sub.rx.recv()).await {
            let (_, m) = sarmap_protocol::decode_message(&s.key, &s.payload, s.encoding).unwrap();
            match m {
                Message::Pose(p) => poses.push(p),
                Message::Camera(c) => camera_widths.push(c.width),
                _ => {}
            }
        }
        poses.sort_by_key(|p| p.stamp_ns);
        // The agent re-sends its latest pose on the republish period: same stamp, dropped.
        poses.dedup_by_key(|p| p.stamp_ns);
        Run {
            stats,
            poses,
            camera_widths,
        }
    })
}

fn png(img: &GrayImage) -> image::GrayImage {
    image::GrayImage::from_raw(img.width() as u32, img.height() as u32, img.data().to_vec())
        .unwrap()
}

/// Frame index of each pose, from its stamp (frames are `1 / FPS` apart).
fn indices(poses: &[RobotPose]) -> Vec<usize> {
    let t0 = poses[0].stamp_ns;
    poses
        .iter()
        .map(|p| ((p.stamp_ns - t0) as f64 * 1e-9 * FPS).round() as usize)
        .collect()
}

fn position(p: &RobotPose) -> Vector3<f64> {
    let [x, y, z] = p.position_enu.expect("a VO pose without GPS is in ENU");
    Vector3::new(x, y, z)
}

fn up_axis(p: &RobotPose) -> Vector3<f64> {
    let [x, y, z, w] = p.orientation;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)) * Vector3::z()
}

#[test]
fn vo_poses_follow_the_flight_and_a_cut_is_flagged_lost() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let n = 40;
    let (truth, frames) = flight(n);
    let body0 = body_truth(&truth[0]);

    // 1. Clean footage: a pose per frame, close to the truth, covariance growing.
    let dir = tempfile::tempdir().unwrap();
    let pngs: Vec<_> = frames.iter().map(png).collect();
    let Run { stats, poses, .. } =
        run_agent(&lib, &py, dir.path(), &pngs, &mount().0, &mono_pose(&body0));
    assert_eq!(stats.vo.frames, n as u64, "{:?}", stats.vo);
    assert_eq!(stats.vo.lost, 0, "{:?}", stats.vo);
    assert_eq!(stats.vo.with_height, n as u64);
    assert_eq!(poses.len(), n, "one pose per frame: {:?}", stats.vo);
    let idx = indices(&poses);
    assert_eq!(idx, (0..n).collect::<Vec<_>>());
    let mut worst: f64 = 0.0;
    for (p, i) in poses.iter().zip(&idx) {
        // What the server checks on ingest: the new source and flag are accepted.
        p.validate().unwrap();
        assert_eq!(p.source, PoseSource::Vo);
        assert_eq!(p.quality, Some(PoseQuality::Good), "frame {i}");
        let want = body_truth(&truth[*i]);
        let err = (position(p) - want.translation.vector).norm();
        worst = worst.max(err);
        // The body's up axis, not the camera's optical axis, comes out as up.
        assert!(up_axis(p).z > 0.15f64.cos(), "frame {i}: {:?}", up_axis(p));
        let [x, y, z, w] = p.orientation;
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        assert!(q.angle_to(&want.rotation) < 0.03, "frame {i} attitude");
    }
    eprintln!(
        "vo agent: {} poses for {n} frames, worst position error {worst:.3} m",
        poses.len()
    );
    assert!(worst < 0.2, "worst position error {worst} m");
    let path: f64 = truth
        .windows(2)
        .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
        .sum();
    assert!(path > 0.8, "the drone flies {path} m");
    let var = |p: &RobotPose| p.covariance.as_ref().unwrap()[0];
    let (a, b, c) = (var(&poses[1]), var(&poses[n / 2]), var(&poses[n - 1]));
    assert!(
        a < b && b < c,
        "x variance must grow with distance: {a} {b} {c}"
    );
    // The drift term alone: (0.02 m/m × distance)².
    assert!(c >= (0.02 * 0.8f64).powi(2), "{c}");

    // 2. A cut (a black frame) mid-way: flagged lost at the last good pose, never good after.
    let cut = 20;
    let mut cut_frames = frames.clone();
    cut_frames[cut] = GrayImage::new(W, H, vec![0; W * H]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let pngs: Vec<_> = cut_frames.iter().map(png).collect();
    let Run { stats, poses, .. } =
        run_agent(&lib, &py, dir.path(), &pngs, &mount().0, &mono_pose(&body0));
    assert_eq!(poses.len(), n, "{:?}", stats.vo);
    assert!(
        stats.vo.lost >= 1 && stats.vo.reinitialised >= 1,
        "{:?}",
        stats.vo
    );
    poses.iter().for_each(|p| p.validate().unwrap());
    let q: Vec<_> = poses.iter().map(|p| p.quality.unwrap()).collect();
    assert!(q[..cut].iter().all(|q| *q == PoseQuality::Good), "{q:?}");
    assert_eq!(q[cut], PoseQuality::Lost, "{q:?}");
    assert_eq!(
        position(&poses[cut]),
        position(&poses[cut - 1]),
        "the lost frame carries the last good pose"
    );
    assert!(
        q[cut..].iter().all(|q| *q != PoseQuality::Good),
        "after a loss no pose is good until a GPS fix: {q:?}"
    );
    assert!(
        var(&poses[cut]) > 0.2,
        "σ² after a loss {}",
        var(&poses[cut])
    );
}

/// GPS + VO without Zenoh: fixes every 10 frames (σ 0.5 m horizontally, 1 m vertically) from
/// the truth, none in frames 15–34 (a dropout). Poses become `vo_gps` in WGS84 at the first
/// fix, stay continuous and close to the truth through the dropout (the odometry bridges it)
/// while their variance grows, and shrink again at the next fix.
#[test]
fn gps_anchors_the_odometry_and_vo_bridges_a_dropout() {
    let n = 45;
    let (truth, frames) = flight(n);
    let body0 = body_truth(&truth[0]);
    let (t, _) = mount();
    let mut cfg = VoPoseConfig::new(VoMode::MonoPlanar);
    // Deliberately wrong initial position: the first fix places the trajectory.
    cfg.position_enu = [50.0, -20.0, 4.0];
    cfg.orientation = quat(&body0.rotation);
    cfg.height_m = Some(4.0);
    let mut st = VoPoseState::new(&cfg, "drone1", &t).unwrap();
    let cam = sarmap_geometry::PinholeCamera::from_hfov(W as u32, H as u32, HFOV_DEG.to_radians())
        .unwrap();
    let origin = sarmap_geometry::EnuFrame::new(
        sarmap_geometry::Geodetic::new(48.1173, 11.5167, 500.0).unwrap(),
    );
    let geo = |v: Vector3<f64>| {
        let g = origin.to_geodetic(&v);
        GeoPoint {
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            alt_m: g.alt_m,
        }
    };
    let mut poses = Vec::new();
    for (i, img) in frames.iter().enumerate() {
        let rgb: Vec<u8> = img.data().iter().flat_map(|v| [*v, *v, *v]).collect();
        let frame = sarmap_agent::Frame {
            index: i as u64,
            stamp_ns: 1_000_000_000 + (i as f64 * 1e9 / FPS) as i64,
            width: W as u32,
            height: H as u32,
            rgb,
            decode_ns: 0,
        };
        let p = st.on_frame(&frame, Some(&cam), Some(4.0)).unwrap();
        if i % 10 == 0 && !(15..35).contains(&i) {
            // The first fix is at frame 0, the origin of the local frame: the truth's body
            // position there maps to the origin's geodetic point plus the truth offset.
            st.on_gps(&GpsSample {
                geodetic: geo(body_truth(&truth[i]).translation.vector),
                sigma_m: [0.5, 0.5, 1.0],
            });
        }
        poses.push(p);
    }
    let s = st.stats();
    assert_eq!(s.gps_applied, 3, "{s:?}");
    assert_eq!(s.gps_refused, 0, "{s:?}");
    assert_eq!(s.lost, 0, "{s:?}");
    // Frame 0 was published before the first fix (configured position, ENU); every later pose
    // is anchored.
    assert_eq!(poses[0].source, PoseSource::Vo);
    let mut prev: Option<Vector3<f64>> = None;
    let mut worst: f64 = 0.0;
    for (i, p) in poses.iter().enumerate().skip(1) {
        p.validate().unwrap();
        assert_eq!(p.source, PoseSource::VoGps, "frame {i}");
        assert_eq!(p.quality, Some(PoseQuality::Good));
        let g = p.geodetic.expect("anchored poses are WGS84");
        let enu =
            origin.to_enu(&sarmap_geometry::Geodetic::new(g.lat_deg, g.lon_deg, g.alt_m).unwrap());
        let err = (enu - body_truth(&truth[i]).translation.vector).norm();
        worst = worst.max(err);
        if let Some(q) = prev {
            assert!(
                (enu - q).norm() < 0.15,
                "frame {i}: a jump of {} m",
                (enu - q).norm()
            );
        }
        prev = Some(enu);
    }
    eprintln!("vo+gps: worst position error {worst:.3} m");
    assert!(worst < 0.3, "worst error {worst} m");
    let var = |i: usize| poses[i].covariance.as_ref().unwrap()[0];
    // Through the dropout (last fix after frame 10, next after frame 40) the variance grows
    // by what the odometry admits; the next fix brings it down from frame 41 on.
    assert!(
        var(14) < var(25) && var(25) < var(40),
        "{} {} {}",
        var(14),
        var(25),
        var(40)
    );
    assert!(var(41) < 0.8 * var(40), "{} then {}", var(40), var(41));
}

/// Side-by-side stereo without Zenoh: the ground robot's rendered rectified pairs (baseline
/// 0.11 m) joined into one frame, the camera model the left camera's; with an identity mount
/// the body poses are the camera's, and they follow the truth.
#[test]
fn side_by_side_stereo_frames_track() {
    let n = 12;
    let seq = sarmap_vo::sequence(SequenceKind::GroundRobot, true, W, n, FPS).unwrap();
    let r = seq.rig;
    let cam = sarmap_geometry::PinholeCamera::ideal(
        r.width as u32,
        r.height as u32,
        r.fx,
        r.fy,
        r.cx + 0.5,
        r.cy + 0.5,
    )
    .unwrap();
    let mut cfg = VoPoseConfig::new(VoMode::Stereo);
    cfg.baseline_m = Some(r.baseline);
    cfg.position_enu = seq.poses[0].1.translation.vector.into();
    cfg.orientation = quat(&seq.poses[0].1.rotation);
    let mut st = VoPoseState::new(&cfg, "ugv1", &Transform::default()).unwrap();
    let mut worst: f64 = 0.0;
    for i in 0..n {
        let (l, rt) = seq.render(i).unwrap();
        let rt = rt.unwrap();
        let mut rgb = Vec::with_capacity(2 * r.width * r.height * 3);
        for y in 0..r.height {
            for img in [&l, &rt] {
                for v in &img.data()[y * r.width..(y + 1) * r.width] {
                    rgb.extend_from_slice(&[*v, *v, *v]);
                }
            }
        }
        let frame = sarmap_agent::Frame {
            index: i as u64,
            stamp_ns: (i as f64 * 1e9 / FPS) as i64,
            width: 2 * r.width as u32,
            height: r.height as u32,
            rgb,
            decode_ns: 0,
        };
        let p = st.on_frame(&frame, Some(&cam), None).unwrap();
        p.validate().unwrap();
        assert_eq!(p.quality, Some(PoseQuality::Good), "frame {i}");
        let err = (position(&p) - seq.poses[i].1.translation.vector).norm();
        worst = worst.max(err);
    }
    let moved = (seq.poses[n - 1].1.translation.vector - seq.poses[0].1.translation.vector).norm();
    eprintln!("stereo: worst position error {worst:.3} m over {moved:.2} m");
    assert!(moved > 0.3, "{moved}");
    assert!(worst < 0.05, "worst error {worst} m");
    assert_eq!(st.stats().tracked, n as u64);
}

fn gga(t: &str) -> String {
    let body = format!("GPGGA,{t},4807.038,N,01131.000,E,1,08,1.0,545.4,M,46.9,M,,");
    format!(
        "${body}*{:02X}",
        sarmap_navigation::checksum(body.as_bytes())
    )
}

/// Through the agent: an NMEA log read at once (not paced) anchors the odometry from the
/// frame after the fixes arrive: `vo_gps` poses in WGS84 starting at the fix, none after
/// that falls back to `vo`.
#[test]
fn agent_gps_fixes_anchor_the_vo_poses() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let n = 20;
    let (truth, frames) = flight(n);
    let body0 = body_truth(&truth[0]);
    let dir = tempfile::tempdir().unwrap();
    let log: String = (0..4)
        .map(|k| gga(&format!("1200{k:02}.00")) + "\n")
        .collect();
    let nmea = dir.path().join("gps.nmea");
    std::fs::write(&nmea, log).unwrap();
    let pose = format!(
        "{}[pose.gps]\npath = \"{}\"\npace = false\n",
        mono_pose(&body0),
        nmea.display()
    );
    let pngs: Vec<_> = frames.iter().map(png).collect();
    let Run { stats, poses, .. } = run_agent(&lib, &py, dir.path(), &pngs, &mount().0, &pose);
    assert_eq!(poses.len(), n, "{:?}", stats.vo);
    assert!(stats.vo.gps_applied >= 1, "{:?}", stats.vo);
    let first = poses
        .iter()
        .position(|p| p.source == PoseSource::VoGps)
        .unwrap_or_else(|| panic!("no vo_gps pose: {:?}", stats.vo));
    assert!(first <= 3, "anchored from frame {first}");
    assert!(poses[first..].iter().all(|p| p.source == PoseSource::VoGps));
    assert!(poses[..first].iter().all(|p| p.source == PoseSource::Vo));
    // The fix: 48°07.038' N, 11°31.000' E, 545.4 m MSL + 46.9 m geoid = 592.3 m ellipsoidal.
    let fix =
        sarmap_geometry::Geodetic::new(48.0 + 7.038 / 60.0, 11.0 + 31.0 / 60.0, 592.3).unwrap();
    let local = sarmap_geometry::EnuFrame::new(fix);
    let g = poses[first].geodetic.unwrap();
    let enu = local.to_enu(&sarmap_geometry::Geodetic::new(g.lat_deg, g.lon_deg, g.alt_m).unwrap());
    assert!(enu.norm() < 0.2, "first anchored pose {enu} m from the fix");
    for p in &poses {
        p.validate().unwrap();
    }
}

/// Through the agent: side-by-side stereo frames (left camera in the left half) of the
/// ground robot's room; detections and the camera model are the left half's, and the poses
/// follow the truth (identity mount: body = camera).
#[test]
fn agent_side_by_side_stereo() {
    let Some((lib, py)) = common::externals() else {
        return;
    };
    let n = 12;
    let seq = sarmap_vo::sequence(SequenceKind::GroundRobot, true, W, n, FPS).unwrap();
    let rig = StereoRig {
        baseline: 0.11,
        ..rig()
    };
    let mut pngs = Vec::new();
    for (i, (_, pose)) in seq.poses.iter().enumerate() {
        let l = sarmap_vo::render_frame(&seq.scene, &rig, pose, 2 * i as u64 + 1).unwrap();
        let rp = pose * Translation3::new(rig.baseline, 0.0, 0.0);
        let r = sarmap_vo::render_frame(&seq.scene, &rig, &rp, 2 * i as u64 + 2).unwrap();
        pngs.push(image::GrayImage::from_fn(2 * W as u32, H as u32, |x, y| {
            let (img, x) = if (x as usize) < W {
                (&l, x as usize)
            } else {
                (&r, x as usize - W)
            };
            image::Luma([img.data()[y as usize * W + x]])
        }));
    }
    let p0 = seq.poses[0].1;
    let t = p0.translation.vector;
    let pose = format!(
        "kind = \"vo\"\nmode = \"stereo\"\nbaseline_m = 0.11\nposition_enu = [{}, {}, {}]\norientation = {:?}\n",
        t.x,
        t.y,
        t.z,
        quat(&p0.rotation)
    );
    let dir = tempfile::tempdir().unwrap();
    let run = run_agent(&lib, &py, dir.path(), &pngs, &Transform::default(), &pose);
    assert!(
        !run.camera_widths.is_empty() && run.camera_widths.iter().all(|w| *w == W as u32),
        "camera model of the left half: {:?}",
        run.camera_widths
    );
    assert_eq!(run.poses.len(), n, "{:?}", run.stats.vo);
    let mut worst: f64 = 0.0;
    for (p, (_, truth)) in run.poses.iter().zip(&seq.poses) {
        assert_eq!(p.quality, Some(PoseQuality::Good));
        worst = worst.max((position(p) - truth.translation.vector).norm());
    }
    eprintln!("agent stereo: worst position error {worst:.3} m");
    assert!(worst < 0.05, "{worst}");
}

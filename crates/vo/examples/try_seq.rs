//! Tuning aid: runs one rendered sequence and prints the report.
use sarmap_vo::*;
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let kind = if args.get(1).map(|s| s.as_str()) == Some("ground") {
        SequenceKind::GroundRobot
    } else {
        SequenceKind::DroneTakeoff
    };
    let stereo = args.get(2).map(|s| s.as_str()) != Some("mono");
    let frames: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(200);
    let width: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(752);
    let rate: f64 = std::env::var("RATE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let seq = sequence(kind, stereo, width, frames, rate)?;
    let init = seq.poses[0].1;
    let mut vo = if stereo {
        Vo::stereo(seq.rig, VoConfig::default(), init)?
    } else {
        Vo::mono_planar(
            seq.rig,
            VoConfig {
                search_radius_px: 15.0,
                ..VoConfig::default()
            },
            init,
            0.0,
        )?
    };
    let (mut est, mut lost) = (Vec::new(), Vec::new());
    let t0 = std::time::Instant::now();
    let mut track_t = 0.0;
    for i in 0..frames {
        let (l, r) = seq.render(i)?;
        let t1 = std::time::Instant::now();
        let e = match r {
            Some(r) => vo.track_stereo(&l, &r, seq.poses[i].0)?,
            None => vo.track_mono(&l, seq.height_reading(i), seq.poses[i].0)?,
        };
        track_t += t1.elapsed().as_secs_f64();
        let g = seq.poses[i].1.translation.vector;
        if i % 10 == 0 || std::env::var_os("ALL").is_some() || e.state != TrackingState::Tracking {
            println!(
                "{i} {:?} inl {} kf {} est {:.3} {:.3} {:.3} gt {:.3} {:.3} {:.3} sig {:.3}",
                e.state,
                e.inliers,
                e.keyframe,
                e.pose.translation.x,
                e.pose.translation.y,
                e.pose.translation.z,
                g.x,
                g.y,
                g.z,
                e.covariance[(0, 0)].sqrt()
            );
        }
        lost.push(e.state == TrackingState::Lost);
        est.push(e.pose);
    }
    let gt: Vec<_> = seq.poses.iter().map(|p| p.1).collect();
    let r = evaluate_trajectory(&gt, &est, &lost)?;
    println!("{r:#?}");
    println!(
        "total {:.1}s track {:.1} ms/frame",
        t0.elapsed().as_secs_f64(),
        1000.0 * track_t / frames as f64
    );
    Ok(())
}

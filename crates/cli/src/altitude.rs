//! `sarmap altitude`: drone height above ground from vehicles of known width seen as oriented
//! boxes, offline over detection frames (the protocol's JSON, one frame per line).

use anyhow::{Context, bail};
use sarmap_geometry::PinholeCamera;
use sarmap_navigation::fit_focal;
use sarmap_navigation::{AltitudeConfig, AltitudeFrame, CameraAttitude, ObbBox, estimate_frames};
use sarmap_protocol::DetectionFrame;
use std::io::BufRead;
use std::path::PathBuf;

/// Arguments of `sarmap altitude`.
#[derive(clap::Args)]
pub struct Args {
    /// Detection frames, one protocol `DetectionFrame` JSON per line (`-` for stdin). A line may
    /// carry an extra `known_height_m` (ground truth, used by `--fit-focal`) and an optional
    /// `pitch_from_nadir_deg`.
    frames: PathBuf,
    /// Camera model: ROS camera_info / OpenCV YAML, or a protocol `CameraInfo` JSON.
    #[arg(long)]
    camera: PathBuf,
    /// Camera pitch forward from nadir in degrees when a frame does not carry it (0 = straight
    /// down; the research's 18° tilt below the horizon is 72).
    #[arg(long, default_value_t = 0.0)]
    pitch_from_nadir_deg: f64,
    /// Known vehicle width per class, `class=metres` (repeatable; default car=1.85).
    #[arg(long = "width", value_parser = parse_width)]
    widths: Vec<(String, f64)>,
    /// Fit the focal length from frames that carry `known_height_m` instead of estimating.
    #[arg(long)]
    fit_focal: bool,
    /// Print JSON (one object per frame, or the fit) instead of a table.
    #[arg(long)]
    json: bool,
}

fn parse_width(s: &str) -> Result<(String, f64), String> {
    let (c, w) = s.split_once('=').ok_or("expected class=metres")?;
    let w: f64 = w.parse().map_err(|e| format!("width {w:?}: {e}"))?;
    if !(w.is_finite() && w > 0.0 && w < 10.0) {
        return Err(format!("width {w} m is not a vehicle width"));
    }
    Ok((c.to_string(), w))
}

#[derive(serde::Deserialize)]
struct Extra {
    known_height_m: Option<f64>,
    pitch_from_nadir_deg: Option<f64>,
}

fn load_camera(path: &PathBuf) -> anyhow::Result<PinholeCamera> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    if text.trim_start().starts_with('{') {
        let ci: sarmap_protocol::CameraInfo = sarmap_protocol::decode(
            text.as_bytes(),
            Some(sarmap_protocol::Encoding::Json),
            "CameraInfo",
        )
        .with_context(|| format!("{} is not a valid CameraInfo", path.display()))?;
        return sarmap_fusion::pinhole_from_camera_info(&ci)
            .with_context(|| format!("camera model in {}", path.display()));
    }
    sarmap_geometry::from_ros_yaml(&text)
        .or_else(|ros| {
            sarmap_geometry::from_opencv_yaml(&text).map_err(|cv| {
                anyhow::anyhow!("neither ROS camera_info ({ros}) nor OpenCV YAML ({cv})")
            })
        })
        .with_context(|| format!("camera model in {}", path.display()))
}

fn read_frames(path: &PathBuf) -> anyhow::Result<Vec<AltitudeFrame>> {
    let reader: Box<dyn BufRead> = if path.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        Box::new(std::io::BufReader::new(
            std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?,
        ))
    };
    let mut out = Vec::new();
    for (n, line) in reader.lines().enumerate() {
        let line = line.with_context(|| format!("reading line {}", n + 1))?;
        if line.trim().is_empty() {
            continue;
        }
        let f: DetectionFrame = sarmap_protocol::decode(
            line.as_bytes(),
            Some(sarmap_protocol::Encoding::Json),
            "DetectionFrame",
        )
        .with_context(|| format!("line {}", n + 1))?;
        let extra: Extra =
            serde_json::from_str(&line).with_context(|| format!("line {}", n + 1))?;
        let boxes = ObbBox::all_in(&f);
        out.push(AltitudeFrame {
            frame: f.frame,
            stamp_ns: f.stamp_ns,
            boxes,
            attitude: extra.pitch_from_nadir_deg.map(|p| CameraAttitude {
                pitch_from_nadir_rad: p.to_radians(),
                roll_rad: 0.0,
            }),
            known_height_m: extra.known_height_m,
        });
    }
    Ok(out)
}

/// Runs `sarmap altitude`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cam = load_camera(&args.camera)?;
    let frames = read_frames(&args.frames)?;
    if frames.is_empty() {
        bail!("{} holds no detection frames", args.frames.display());
    }
    let mut cfg = AltitudeConfig::default();
    for (class, width) in &args.widths {
        match cfg.classes.iter_mut().find(|c| c.name == *class) {
            Some(c) => c.width_m = *width,
            None => {
                let mut c = sarmap_navigation::VehicleClass::car();
                c.name = class.clone();
                c.width_m = *width;
                cfg.classes.push(c);
            }
        }
    }
    let attitude = CameraAttitude {
        pitch_from_nadir_rad: args.pitch_from_nadir_deg.to_radians(),
        roll_rad: 0.0,
    };
    if args.fit_focal {
        let fit = fit_focal(&frames, &cam, &attitude, &cfg).context("fitting the focal length")?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&fit)?);
        } else {
            println!(
                "focal {:.1} ± {:.1} px from {} frames (initial {:.1} px)",
                fit.focal_px,
                fit.sigma_px,
                fit.used,
                cam.focal_px()
            );
            println!(
                "residual RMS {:.3} m ({:.2} %)",
                fit.rms_residual_m,
                100.0 * fit.rms_relative
            );
            println!(
                "{:>8} {:>10} {:>10} {:>9}",
                "frame", "known m", "est. m", "resid m"
            );
            for r in &fit.residuals {
                println!(
                    "{:>8} {:>10.2} {:>10.2} {:>9.3}",
                    r.frame, r.known_height_m, r.estimated_height_m, r.residual_m
                );
            }
        }
        return Ok(());
    }
    let results = estimate_frames(&frames, &cam, &attitude, &cfg);
    if args.json {
        for r in &results {
            println!("{}", serde_json::to_string(r)?);
        }
        return Ok(());
    }
    println!(
        "{:>8} {:>20} {:>10} {:>8} {:>5} {:>5}  note",
        "frame", "stamp_ns", "height m", "±1σ m", "used", "rej"
    );
    for r in &results {
        match &r.estimate {
            Some(e) => println!(
                "{:>8} {:>20} {:>10.2} {:>8.2} {:>5} {:>5}  {}",
                r.frame,
                r.stamp_ns,
                e.height_m,
                e.sigma_m,
                e.used,
                e.rejected,
                r.error_m
                    .map(|d| format!("error {d:+.2} m"))
                    .unwrap_or_default()
            ),
            None => println!(
                "{:>8} {:>20} {:>10} {:>8} {:>5} {:>5}  {}",
                r.frame,
                r.stamp_ns,
                "-",
                "-",
                0,
                0,
                r.error.as_deref().unwrap_or("")
            ),
        }
    }
    Ok(())
}

//! `sarmap altitude`: drone height above ground from vehicles of known width seen as oriented
//! boxes, offline over detection frames (the protocol's JSON, one frame per line).

use anyhow::{Context, bail};
use sarmap_geometry::PinholeCamera;
use sarmap_navigation::fit_focal;
use sarmap_navigation::{
    AltitudeConfig, AltitudeFrame, CameraAttitude, Tilt, VehicleBox, estimate_frames,
};
use sarmap_protocol::DetectionFrame;
use std::io::BufRead;
use std::path::PathBuf;

/// Arguments of `sarmap altitude`.
#[derive(clap::Args)]
pub struct Args {
    /// Vehicle detections: protocol `DetectionFrame` JSON, one per line (`-` for stdin; a
    /// detection's oriented box is used when it has one, else its axis-aligned box; a line may
    /// add `known_height_m` and `pitch_from_nadir_deg`), a COCO annotation file (boxes are
    /// axis-aligned; an image entry may add the same two fields), or Pascal VOC XML files (one
    /// file, or a folder of them).
    frames: PathBuf,
    /// Camera model: ROS camera_info / OpenCV YAML, or a protocol `CameraInfo` JSON.
    #[arg(long)]
    camera: PathBuf,
    /// Camera pitch forward from nadir in degrees for frames that do not carry it (0 = straight
    /// down; the research's 18° below the horizon is 72). Without it the tilt is unknown: it is
    /// searched from the boxes (up to --max-tilt-deg) and frames whose boxes cannot tell it are
    /// refused.
    #[arg(long)]
    pitch_from_nadir_deg: Option<f64>,
    /// Largest tilt from nadir searched when the tilt is unknown, degrees.
    #[arg(long, default_value_t = 60.0)]
    max_tilt_deg: f64,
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

type Sized = Vec<(AltitudeFrame, (u32, u32))>;

fn read_frames(path: &PathBuf) -> anyhow::Result<Sized> {
    if path.is_dir() {
        return crate::altitude_formats::read_voc_dir(path);
    }
    if path.as_os_str() != "-" {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let head = text.trim_start();
        if head.starts_with('<') {
            return Ok(vec![
                crate::altitude_formats::parse_voc(&text, 0)
                    .with_context(|| format!("{} (Pascal VOC)", path.display()))?,
            ]);
        }
        if head.starts_with('{') && crate::altitude_formats::looks_like_coco(&text) {
            return crate::altitude_formats::parse_coco(&text)
                .with_context(|| format!("{} (COCO)", path.display()));
        }
        return read_lines(text.as_bytes());
    }
    read_lines(std::io::stdin().lock())
}

fn read_lines(reader: impl BufRead) -> anyhow::Result<Sized> {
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
        out.push((
            AltitudeFrame {
                frame: f.frame,
                stamp_ns: f.stamp_ns,
                boxes: VehicleBox::all_in(&f),
                attitude: extra.pitch_from_nadir_deg.map(pitch_attitude),
                known_height_m: extra.known_height_m,
            },
            (f.image_width, f.image_height),
        ));
    }
    Ok(out)
}

/// A camera pitched forward from nadir, no roll.
pub(crate) fn pitch_attitude(deg: f64) -> CameraAttitude {
    CameraAttitude {
        pitch_from_nadir_rad: deg.to_radians(),
        roll_rad: 0.0,
    }
}

/// Runs `sarmap altitude`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.max_tilt_deg.is_finite() && (0.0..90.0).contains(&args.max_tilt_deg)) {
        bail!("--max-tilt-deg {} must be in [0, 90)", args.max_tilt_deg);
    }
    let tilt = match args.pitch_from_nadir_deg {
        Some(p) if !(p.is_finite() && (-90.0..90.0).contains(&p)) => {
            bail!("--pitch-from-nadir-deg {p} must be in (-90, 90)")
        }
        Some(p) => Tilt::Known(pitch_attitude(p)),
        None => Tilt::Unknown {
            max_pitch_from_nadir_rad: args.max_tilt_deg.to_radians(),
        },
    };
    let cam = load_camera(&args.camera)?;
    let sized = read_frames(&args.frames)?;
    if sized.is_empty() {
        bail!("{} holds no detection frames", args.frames.display());
    }
    // Which boxes the border cuts, and where the rays point, depend on the image the boxes
    // were drawn on: it must be the one the camera model describes.
    if let Some((f, (w, h))) = sized
        .iter()
        .find(|(_, size)| *size != (cam.width, cam.height))
    {
        bail!(
            "frame {} is {w}x{h} px but the camera model in {} is {}x{} px: boxes and camera must describe the same image",
            f.frame,
            args.camera.display(),
            cam.width,
            cam.height
        );
    }
    let frames: Vec<AltitudeFrame> = sized.into_iter().map(|(f, _)| f).collect();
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
    if args.fit_focal {
        let fit = fit_focal(&frames, &cam, &tilt, &cfg).context("fitting the focal length")?;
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
    let results = estimate_frames(&frames, &cam, &tilt, &cfg);
    // The tally goes to stderr so that stdout stays one table row (or JSON object) per frame.
    let mut refused: std::collections::BTreeMap<&str, usize> = Default::default();
    for r in &results {
        if let Some(k) = r.reason.as_deref() {
            *refused.entry(k).or_default() += 1;
        }
    }
    let estimated = results.iter().filter(|r| r.estimate.is_some()).count();
    eprintln!(
        "{} frames: {estimated} estimated, {} refused{}",
        results.len(),
        results.len() - estimated,
        if refused.is_empty() {
            String::new()
        } else {
            format!(
                " ({})",
                refused
                    .iter()
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    );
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
                [
                    e.tilt_from_nadir_deg
                        .zip(e.tilt_sigma_deg)
                        .map(|(t, s)| format!("tilt {t:.0}±{s:.0}°")),
                    r.error_m.map(|d| format!("error {d:+.2} m")),
                ]
                .into_iter()
                .flatten()
                .collect::<Vec<_>>()
                .join(" ")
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

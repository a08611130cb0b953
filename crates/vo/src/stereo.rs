//! Stereo: the rectified rig, rectification of raw calibrated pairs, and matching of left
//! keypoints along rectified rows with sub-pixel refinement.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point2, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use sarmap_geometry::{Distortion, Intrinsics};
use serde_yaml_ng::Value;

use crate::error::{VoError, positive};
use crate::image::GrayImage;
use crate::orb::{Features, hamming};

/// A rectified stereo pair (or one camera when `baseline` is 0): ideal pinhole, square
/// image rows shared by both cameras, right camera `baseline` metres along the left camera's x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoRig {
    /// Image width (px).
    pub width: usize,
    /// Image height (px).
    pub height: usize,
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px, pixel centres on integers).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Baseline (m); 0 for a monocular camera.
    pub baseline: f64,
}

impl StereoRig {
    /// Refuses non-finite or non-positive intrinsics, a negative baseline or an empty image.
    pub fn validate(&self) -> Result<(), VoError> {
        positive("focal length fx", self.fx)?;
        positive("focal length fy", self.fy)?;
        for (what, v) in [
            ("principal point cx", self.cx),
            ("principal point cy", self.cy),
        ] {
            if !v.is_finite() {
                return Err(VoError::Param {
                    what,
                    value: v,
                    expected: "finite",
                });
            }
        }
        if !(self.baseline.is_finite() && self.baseline >= 0.0) {
            return Err(VoError::Param {
                what: "stereo baseline",
                value: self.baseline,
                expected: "finite and ≥ 0 (0 = monocular)",
            });
        }
        if self.width < 64 || self.height < 64 {
            return Err(VoError::Image(format!(
                "camera of {}x{} px is too small for VO (64x64 at least)",
                self.width, self.height
            )));
        }
        Ok(())
    }

    /// Baseline times focal length (px·m): disparity = bf / depth.
    pub fn bf(&self) -> f64 {
        self.baseline * self.fx
    }

    /// Projects a camera-frame point to the left image; None behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        (p.z > 1e-6)
            .then(|| Point2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Camera-frame point at pixel (u, v) and depth z.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }
}

/// One camera of a EuRoC / Kimera sensor YAML (`intrinsics`, `distortion_coefficients`,
/// `resolution`, `T_BS`).
#[derive(Debug, Clone, PartialEq)]
pub struct CalibratedCamera {
    /// Image width and height (px).
    pub resolution: (usize, usize),
    /// Intrinsics, OpenCV pixel convention (centres on integers).
    pub intrinsics: Intrinsics,
    /// Radial-tangential distortion.
    pub distortion: Distortion,
    /// Camera → body.
    pub body_from_camera: Isometry3<f64>,
}

impl CalibratedCamera {
    /// Parses a EuRoC `sensor.yaml` (the OpenCV `%YAML:1.0` line is tolerated).
    pub fn from_euroc_yaml(text: &str) -> Result<Self, VoError> {
        let clean: String = text
            .lines()
            .filter(|l| !l.trim_start().starts_with('%'))
            .map(|l| format!("{l}\n"))
            .collect();
        let v: Value = serde_yaml_ng::from_str(&clean)
            .map_err(|e| VoError::Calibration(format!("not YAML: {e}")))?;
        let nums = |key: &str| -> Result<Vec<f64>, VoError> {
            let node = v
                .get(key)
                .ok_or_else(|| VoError::Calibration(format!("missing {key}")))?;
            let seq = node
                .get("data")
                .unwrap_or(node)
                .as_sequence()
                .ok_or_else(|| VoError::Calibration(format!("{key} is not a list")))?;
            seq.iter()
                .map(|x| {
                    x.as_f64().filter(|f| f.is_finite()).ok_or_else(|| {
                        VoError::Calibration(format!("{key}: {x:?} is not a finite number"))
                    })
                })
                .collect()
        };
        if let Some(model) = v.get("camera_model").and_then(Value::as_str)
            && model != "pinhole"
        {
            return Err(VoError::Calibration(format!(
                "camera_model {model:?}: only pinhole is supported"
            )));
        }
        if let Some(model) = v.get("distortion_model").and_then(Value::as_str)
            && model != "radial-tangential"
            && model != "radtan"
        {
            return Err(VoError::Calibration(format!(
                "distortion_model {model:?}: only radial-tangential is supported"
            )));
        }
        let k = nums("intrinsics")?;
        let res = nums("resolution")?;
        let d = nums("distortion_coefficients")?;
        let t = nums("T_BS")?;
        if k.len() != 4 || res.len() != 2 || t.len() != 16 {
            return Err(VoError::Calibration(format!(
                "expected 4 intrinsics, 2 resolution values and a 4x4 T_BS, got {}, {}, {}",
                k.len(),
                res.len(),
                t.len()
            )));
        }
        let distortion = Distortion::from_slice(&d)
            .map_err(|e| VoError::Calibration(format!("distortion: {e}")))?;
        let m = Matrix4::from_row_slice(&t);
        let r = m.fixed_view::<3, 3>(0, 0).into_owned();
        // Calibration rotations are orthonormal only to ~1e-6: project onto SO(3).
        let rot = Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity());
        if (rot.matrix() - r).abs().max() > 1e-3 {
            return Err(VoError::Calibration(
                "T_BS rotation is not orthonormal".into(),
            ));
        }
        let body_from_camera = Isometry3::from_parts(
            Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let intrinsics = Intrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            skew: 0.0,
        };
        positive("calibration fx", intrinsics.fx)?;
        positive("calibration fy", intrinsics.fy)?;
        Ok(Self {
            resolution: (res[0] as usize, res[1] as usize),
            intrinsics,
            distortion,
            body_from_camera,
        })
    }
}

/// Resamples raw (distorted, unaligned) stereo images into a common rectified frame.
///
/// The rectified frame follows Bouguet's construction without the OpenCV dependency: x along
/// the baseline, y perpendicular to it and to the mean optical axis; both cameras keep the
/// same mean focal length and principal point, so rows match and disparity is x_l − x_r.
#[derive(Debug, Clone)]
pub struct Rectifier {
    rig: StereoRig,
    /// Per rectified pixel: source (x, y) in the raw left and right images.
    map_left: Vec<(f32, f32)>,
    map_right: Vec<(f32, f32)>,
    /// Rectified left camera → raw left camera.
    left_from_rect: Rotation3<f64>,
}

impl Rectifier {
    /// Builds the rectification of a left/right pair (right to the right of left).
    pub fn new(left: &CalibratedCamera, right: &CalibratedCamera) -> Result<Self, VoError> {
        if left.resolution != right.resolution {
            return Err(VoError::Calibration(format!(
                "left is {:?} px, right {:?} px",
                left.resolution, right.resolution
            )));
        }
        let (w, h) = left.resolution;
        // Right camera → left camera.
        let l_from_r = left.body_from_camera.inverse() * right.body_from_camera;
        let t = l_from_r.translation.vector;
        let baseline = t.norm();
        if baseline.is_nan() || baseline <= 1e-4 {
            return Err(VoError::Calibration(format!(
                "stereo baseline {baseline} m is degenerate"
            )));
        }
        let e1 = t / baseline;
        if e1.x < 0.5 {
            return Err(VoError::Calibration(format!(
                "right camera is not to the right of the left one (direction {:.2},{:.2},{:.2})",
                e1.x, e1.y, e1.z
            )));
        }
        let z_mean = (Vector3::z() + l_from_r.rotation * Vector3::z()).normalize();
        let e2 = z_mean.cross(&e1).normalize();
        let e3 = e1.cross(&e2);
        let rect_from_l = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
            e1.transpose(),
            e2.transpose(),
            e3.transpose(),
        ]));
        let rect_from_r = rect_from_l * l_from_r.rotation.to_rotation_matrix();
        let (kl, kr) = (left.intrinsics, right.intrinsics);
        let f = (kl.fx + kl.fy + kr.fx + kr.fy) / 4.0;
        let rig = StereoRig {
            width: w,
            height: h,
            fx: f,
            fy: f,
            cx: (kl.cx + kr.cx) / 2.0,
            cy: (kl.cy + kr.cy) / 2.0,
            baseline,
        };
        rig.validate()?;
        let build = |rect_from_cam: &Rotation3<f64>, cam: &CalibratedCamera| {
            let cam_from_rect = rect_from_cam.inverse();
            let mut map = Vec::with_capacity(w * h);
            for v in 0..h {
                for u in 0..w {
                    let ray = Vector3::new((u as f64 - rig.cx) / f, (v as f64 - rig.cy) / f, 1.0);
                    let c = cam_from_rect * ray;
                    if c.z <= 1e-9 {
                        map.push((-1.0, -1.0));
                        continue;
                    }
                    let n = cam.distortion.distort(&Point2::new(c.x / c.z, c.y / c.z));
                    let p = cam.intrinsics.normalized_to_pixel(&n);
                    map.push((p.x as f32, p.y as f32));
                }
            }
            map
        };
        Ok(Self {
            rig,
            map_left: build(&rect_from_l, left),
            map_right: build(&rect_from_r, right),
            left_from_rect: rect_from_l.inverse(),
        })
    }

    /// The rectified rig the VO runs on.
    pub fn rig(&self) -> StereoRig {
        self.rig
    }

    /// Rotation from the rectified left camera to the raw left camera (to report poses of the
    /// physical camera).
    pub fn left_from_rect(&self) -> Rotation3<f64> {
        self.left_from_rect
    }

    /// Rectifies a raw pair; refuses images of another size than the calibration's.
    pub fn rectify(
        &self,
        left: &GrayImage,
        right: &GrayImage,
    ) -> Result<(GrayImage, GrayImage), VoError> {
        Ok((
            self.remap(left, &self.map_left)?,
            self.remap(right, &self.map_right)?,
        ))
    }

    fn remap(&self, img: &GrayImage, map: &[(f32, f32)]) -> Result<GrayImage, VoError> {
        if (img.width(), img.height()) != (self.rig.width, self.rig.height) {
            return Err(VoError::Image(format!(
                "raw image is {}x{}, calibration says {}x{}",
                img.width(),
                img.height(),
                self.rig.width,
                self.rig.height
            )));
        }
        let (w, h) = (img.width() as f32, img.height() as f32);
        let data = map
            .iter()
            .map(|&(x, y)| {
                if x < 0.0 || y < 0.0 || x > w - 1.0 || y > h - 1.0 {
                    0
                } else {
                    img.bilinear(f64::from(x), f64::from(y)).round() as u8
                }
            })
            .collect();
        GrayImage::new(self.rig.width, self.rig.height, data)
    }
}

/// Settings of the stereo matcher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoConfig {
    /// Largest Hamming distance for a left/right candidate (ORB-SLAM2: midway between its
    /// high and low thresholds).
    pub max_hamming: u32,
    /// Nearest depth searched (m): bounds the disparity range.
    pub min_depth: f64,
    /// Half-width of the SAD window (px of the level).
    pub sad_half_window: usize,
    /// Half-range of the SAD slide around the descriptor match (px of the level).
    pub sad_slide: usize,
}

impl Default for StereoConfig {
    fn default() -> Self {
        Self {
            max_hamming: 75,
            min_depth: 0.1,
            sad_half_window: 5,
            sad_slide: 5,
        }
    }
}

/// Right-image column (level-0 px, sub-pixel) of each left keypoint, None where unmatched.
///
/// Candidates are right keypoints within ±2 level-pixels of the left row and in the disparity
/// range; the best descriptor wins, then a SAD search on the pyramid level refines it and a
/// parabola through the three best costs gives the sub-pixel column. Matches whose SAD cost is
/// far above the median are dropped (occlusions, repeated texture).
pub fn match_stereo(
    left: &Features,
    right: &Features,
    rig: &StereoRig,
    cfg: &StereoConfig,
) -> Vec<Option<f64>> {
    let n = left.keypoints.len();
    let mut out = vec![None; n];
    if rig.baseline <= 0.0 || right.keypoints.is_empty() {
        return out;
    }
    let rows = rig.height;
    let mut by_row: Vec<Vec<usize>> = vec![Vec::new(); rows];
    for (i, k) in right.keypoints.iter().enumerate() {
        let r = 2.0 * right.pyramid.scale(k.level);
        let lo = (k.y - r).floor().max(0.0) as usize;
        let hi = ((k.y + r).ceil() as usize).min(rows - 1);
        for row in by_row.iter_mut().take(hi + 1).skip(lo) {
            row.push(i);
        }
    }
    let max_d = rig.bf() / cfg.min_depth;
    let mut costs = Vec::with_capacity(n);
    for (il, kl) in left.keypoints.iter().enumerate() {
        let row = kl.y.round();
        if row < 0.0 || row as usize >= rows {
            continue;
        }
        let mut best = (u32::MAX, usize::MAX);
        for &ir in &by_row[row as usize] {
            let kr = &right.keypoints[ir];
            if kr.level + 1 < kl.level || kr.level > kl.level + 1 {
                continue;
            }
            let d = kl.x - kr.x;
            if !(-1.0..=max_d).contains(&d) {
                continue;
            }
            let h = hamming(&left.descriptors[il], &right.descriptors[ir]);
            if h < best.0 {
                best = (h, ir);
            }
        }
        if best.0 > cfg.max_hamming {
            continue;
        }
        let kr = &right.keypoints[best.1];
        if let Some((ur, cost)) = refine(left, right, kl.level, kl.x, kl.y, kr.x, cfg) {
            let disp = kl.x - ur;
            if disp > 0.0 && disp < max_d {
                out[il] = Some(ur);
                costs.push((il, cost));
            }
        }
    }
    if !costs.is_empty() {
        let mut c: Vec<f64> = costs.iter().map(|x| x.1).collect();
        c.sort_by(f64::total_cmp);
        let th = 1.5 * 1.4 * c[c.len() / 2];
        for (il, cost) in costs {
            if cost > th {
                out[il] = None;
            }
        }
    }
    out
}

/// SAD refinement on the left keypoint's level; (right column at level 0, best SAD cost).
fn refine(
    left: &Features,
    right: &Features,
    level: usize,
    ul: f64,
    vl: f64,
    ur: f64,
    cfg: &StereoConfig,
) -> Option<(f64, f64)> {
    let s = left.pyramid.scale(level);
    let il = left.pyramid.levels.get(level)?;
    let ir = right.pyramid.levels.get(level)?;
    let to_lvl = |u: f64| (u + 0.5) / s - 0.5;
    let xl = to_lvl(ul).round() as isize;
    let yl = to_lvl(vl).round() as isize;
    let xr0 = to_lvl(ur).round() as isize;
    let w = cfg.sad_half_window as isize;
    let slide = cfg.sad_slide as isize;
    let (wl, hl) = (il.width() as isize, il.height() as isize);
    if yl - w < 0 || yl + w >= hl || xl - w < 0 || xl + w >= wl {
        return None;
    }
    if xr0 - slide - w < 0 || xr0 + slide + w >= ir.width() as isize {
        return None;
    }
    let cl = il.ati(xl, yl);
    let mut dist = Vec::with_capacity((2 * slide + 1) as usize);
    for inc in -slide..=slide {
        let xc = xr0 + inc;
        let cr = ir.ati(xc, yl);
        let mut sad = 0i32;
        for dy in -w..=w {
            for dx in -w..=w {
                // Centre-relative intensities: a gain offset between the cameras cancels.
                sad += ((il.ati(xl + dx, yl + dy) - cl) - (ir.ati(xc + dx, yl + dy) - cr)).abs();
            }
        }
        dist.push(f64::from(sad));
    }
    let (bi, &bd) = dist.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    if bi == 0 || bi + 1 == dist.len() {
        return None;
    }
    let (d1, d3) = (dist[bi - 1], dist[bi + 1]);
    let denom = 2.0 * (d1 + d3 - 2.0 * bd);
    let delta = if denom > 0.0 { (d1 - d3) / denom } else { 0.0 };
    if !(-1.0..=1.0).contains(&delta) {
        return None;
    }
    let xr = (xr0 + bi as isize - slide) as f64 + delta;
    Some(((xr + 0.5) * s - 0.5, bd))
}

//! ORB features: FAST-9 corners in a scale pyramid, spread over a grid, oriented by the
//! intensity centroid and described by rotated BRIEF (256 bits).
//!
//! Written here rather than taken from `imageproc`: its FAST and BRIEF have neither the
//! orientation (rotated BRIEF) nor the per-level feature budget and grid spreading that keep
//! ORB matchable across the 1.2× pyramid steps, and adding it would pull a large dependency
//! tree into the CI build for ~300 lines. The design follows ORB-SLAM2 (Mur-Artal & Tardós,
//! 2017): geometric per-level budget, two FAST thresholds per cell, a 31-pixel patch on a σ = 2
//! blurred image; the BRIEF test pattern is our own (seeded Gaussian pairs, Calonder et al.'s
//! G II sampling), not ORB-SLAM2's table.

use crate::error::{VoError, positive};
use crate::image::GrayImage;

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Hamming distance between two descriptors.
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

/// Settings of the ORB extractor (defaults: ORB-SLAM2's EuRoC settings).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbConfig {
    /// Features wanted over all levels.
    pub n_features: usize,
    /// Scale step between pyramid levels (> 1).
    pub scale_factor: f64,
    /// Number of pyramid levels (≥ 1).
    pub n_levels: usize,
    /// FAST threshold tried first in each grid cell (grey levels).
    pub ini_th_fast: u8,
    /// FAST threshold used where a cell has no corner at the first one.
    pub min_th_fast: u8,
    /// Grid cell size (pixels of the level) over which features are spread.
    pub cell_px: usize,
}

impl Default for OrbConfig {
    fn default() -> Self {
        Self {
            n_features: 1000,
            scale_factor: 1.2,
            n_levels: 8,
            ini_th_fast: 20,
            min_th_fast: 7,
            cell_px: 30,
        }
    }
}

impl OrbConfig {
    /// Refuses settings that cannot build a pyramid or a grid.
    pub fn validate(&self) -> Result<(), VoError> {
        positive("ORB scale factor - 1", self.scale_factor - 1.0)?;
        if self.n_levels == 0 || self.n_levels > 16 {
            return Err(VoError::Param {
                what: "ORB pyramid levels",
                value: self.n_levels as f64,
                expected: "1..=16",
            });
        }
        if self.n_features == 0 || self.cell_px < 8 || self.min_th_fast == 0 {
            return Err(VoError::Param {
                what: "ORB feature count / cell size / FAST threshold",
                value: self.n_features as f64,
                expected: "n_features ≥ 1, cell_px ≥ 8, min_th_fast ≥ 1",
            });
        }
        Ok(())
    }
}

/// An oriented corner, in level-0 pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyPoint {
    /// Column (level-0 pixels, centres on integers).
    pub x: f64,
    /// Row (level-0 pixels).
    pub y: f64,
    /// Pyramid level it was found on.
    pub level: usize,
    /// Orientation (radians, image x towards y).
    pub angle: f64,
    /// FAST score (the largest threshold at which it is still a corner).
    pub score: u8,
}

/// The pyramid of one image: levels and their blurred copies.
#[derive(Debug, Clone)]
pub struct Pyramid {
    /// Level images, level 0 = the input.
    pub(crate) levels: Vec<GrayImage>,
    /// Scale of each level relative to level 0.
    pub(crate) scales: Vec<f64>,
}

impl Pyramid {
    /// Builds `cfg.n_levels` levels (fewer where the image gets too small for a patch).
    pub fn new(img: &GrayImage, cfg: &OrbConfig) -> Result<Self, VoError> {
        cfg.validate()?;
        let mut levels = vec![img.clone()];
        let mut scales = vec![1.0];
        for l in 1..cfg.n_levels {
            let s = cfg.scale_factor.powi(l as i32);
            let prev = &levels[l - 1];
            // From the level above, one 1.2 step at a time: cheap, and the small resampling
            // blur it accumulates is the anti-aliasing a coarser level wants anyway.
            let lvl = prev.downscale_to(
                ((img.width() as f64 / s).round() as usize).max(1),
                ((img.height() as f64 / s).round() as usize).max(1),
            );
            if lvl.width() < 2 * BORDER + 8 || lvl.height() < 2 * BORDER + 8 {
                break;
            }
            levels.push(lvl);
            scales.push(s);
        }
        Ok(Self { levels, scales })
    }

    /// Scale of a level relative to level 0.
    pub fn scale(&self, level: usize) -> f64 {
        self.scales[level.min(self.scales.len() - 1)]
    }

    /// Number of levels built.
    pub fn len(&self) -> usize {
        self.levels.len()
    }

    /// Always false: a pyramid has level 0.
    pub fn is_empty(&self) -> bool {
        self.levels.is_empty()
    }
}

/// Features of one image: keypoints, their descriptors, and the pyramid they came from.
#[derive(Debug, Clone)]
pub struct Features {
    /// The keypoints.
    pub keypoints: Vec<KeyPoint>,
    /// One descriptor per keypoint.
    pub descriptors: Vec<Descriptor>,
    /// The pyramid (stereo refinement reads its levels).
    pub pyramid: Pyramid,
}

/// Patch radius for orientation (ORB's 31-pixel patch).
const HALF_PATCH: isize = 15;
/// Keypoints keep this far from the level border: the orientation circle plus FAST's radius.
pub(crate) const BORDER: usize = 19;
/// BRIEF test points stay within this radius, so any rotation stays inside the patch.
const PATTERN_RADIUS: f64 = 13.0;

/// FAST-16 circle of radius 3, clockwise from the top.
const CIRCLE: [(isize, isize); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// Whether a 16-bit circular mask has 9 consecutive set bits.
#[inline]
fn has_arc9(mask: u32) -> bool {
    let m = mask | (mask << 16);
    let mut run = m;
    for k in 1..9 {
        run &= m >> k;
    }
    run != 0
}

/// FAST-9 score: the largest t for which 9 contiguous circle pixels are all brighter than the
/// centre + t or all darker than centre − t; 0 when not a corner at `th`.
#[inline]
fn fast_score(img: &GrayImage, x: usize, y: usize, th: i32) -> u8 {
    let w = img.width();
    let data = img.data();
    let base = y * w + x;
    let c = i32::from(data[base]);
    let at = |i: usize| {
        let (dx, dy) = CIRCLE[i];
        i32::from(data[(base as isize + dy * w as isize + dx) as usize]) - c
    };
    // Any 9-arc covers point 0 or point 8, and two of the four compass points: cheap
    // rejections first (most pixels leave after two reads).
    let (n, s) = (at(0), at(8));
    if n.abs() <= th && s.abs() <= th {
        return 0;
    }
    let (e, wv) = (at(4), at(12));
    let bright = (n > th) as u8 + (e > th) as u8 + (s > th) as u8 + (wv > th) as u8;
    let dark = (n < -th) as u8 + (e < -th) as u8 + (s < -th) as u8 + (wv < -th) as u8;
    if bright < 2 && dark < 2 {
        return 0;
    }
    let mut dv = [0i32; 16];
    let (mut mb, mut md) = (0u32, 0u32);
    for (i, v) in dv.iter_mut().enumerate() {
        *v = at(i);
        mb |= u32::from(*v > th) << i;
        md |= u32::from(*v < -th) << i;
    }
    if !has_arc9(mb) && !has_arc9(md) {
        return 0;
    }
    // Score only for real corners: the best arc's weakest contrast. Minima over every 9-arc
    // by doubling (pairs, fours, eights, then the ninth point): 4 steps instead of 9.
    let ext: [i32; 24] = std::array::from_fn(|i| dv[i & 15]);
    let mut best = 0i32;
    for sign in [1, -1] {
        let v: [i32; 24] = std::array::from_fn(|i| sign * ext[i]);
        let m2: [i32; 23] = std::array::from_fn(|i| v[i].min(v[i + 1]));
        let m4: [i32; 21] = std::array::from_fn(|i| m2[i].min(m2[i + 2]));
        let m8: [i32; 17] = std::array::from_fn(|i| m4[i].min(m4[i + 4]));
        for start in 0..16 {
            best = best.max(m8[start].min(v[start + 8]));
        }
    }
    if best > th { best.min(255) as u8 } else { 0 }
}

/// Pixels [`fast_row`] tests at once: one 128-bit register of u8 lanes.
const LANES: usize = 16;

/// [`fast_score`] of pixels `x0 .. x0 + out.len()` of row `y`, into `out`; identical results.
/// Why not a loop over `fast_score`: on textured images most pixels pass its cheap rejections
/// and then read the circle one pixel at a time. Here 16 neighbouring pixels are compared with
/// each circle point at once (fixed-size loops the compiler keeps in SIMD registers), the
/// 9-arc test runs on the resulting masks, and only the corners it finds (a few per cent) are
/// scored one by one.
fn fast_row(img: &GrayImage, y: usize, x0: usize, th: u8, out: &mut [u8]) {
    let n = out.len();
    if n < LANES {
        for (x, o) in out.iter_mut().enumerate() {
            *o = fast_score(img, x0 + x, y, i32::from(th));
        }
        return;
    }
    let w = img.width();
    let data = img.data();
    // The last block ends at the row's end, overlapping the one before: no read past it.
    let starts = (0..n - LANES)
        .step_by(LANES)
        .chain(std::iter::once(n - LANES));
    for start in starts {
        let at = y * w + x0 + start;
        let c: &[u8; LANES] = data[at..at + LANES].try_into().unwrap_or(&[0; LANES]);
        let mut bright = [0u16; LANES];
        let mut dark = [0u16; LANES];
        for (i, (dx, dy)) in CIRCLE.iter().enumerate() {
            let from = (at as isize + dy * w as isize + dx) as usize;
            let ring: &[u8; LANES] = data[from..from + LANES].try_into().unwrap_or(&[0; LANES]);
            for k in 0..LANES {
                // p − c > th and p − c < −th without leaving u8: a saturated bound admits
                // nothing, as the signed test would.
                bright[k] |= u16::from(ring[k] > c[k].saturating_add(th)) << i;
                dark[k] |= u16::from(ring[k] < c[k].saturating_sub(th)) << i;
            }
        }
        for k in 0..LANES {
            out[start + k] = u8::from(arc9(bright[k]) | arc9(dark[k]) != 0);
        }
    }
    for (x, o) in out.iter_mut().enumerate().filter(|(_, o)| **o != 0) {
        *o = fast_score(img, x0 + x, y, i32::from(th));
    }
}

/// Non-zero when the 16-bit circular mask has 9 consecutive set bits ([`has_arc9`] by
/// doubling: runs of 2, 4, 8, then 9).
#[inline]
fn arc9(mask: u16) -> u32 {
    let m = u32::from(mask) | (u32::from(mask) << 16);
    let r2 = m & (m >> 1);
    let r4 = r2 & (r2 >> 2);
    let r8 = r4 & (r4 >> 4);
    r8 & (m >> 8)
}

/// Orientation by the intensity centroid of the circular patch.
fn orientation(img: &GrayImage, x: usize, y: usize, umax: &[isize]) -> f64 {
    let (xi, yi) = (x as isize, y as isize);
    let mut m01 = 0i64;
    let mut m10 = 0i64;
    for v in -HALF_PATCH..=HALF_PATCH {
        let um = umax[v.unsigned_abs()];
        for u in -um..=um {
            let p = i64::from(img.ati(xi + u, yi + v));
            m10 += u as i64 * p;
            m01 += v as i64 * p;
        }
    }
    (m01 as f64).atan2(m10 as f64)
}

/// The BRIEF test pattern: 256 point pairs, Gaussian around the centre (σ = patch/5), seeded.
fn pattern() -> &'static [[f64; 4]; 256] {
    use std::sync::OnceLock;
    static P: OnceLock<[[f64; 4]; 256]> = OnceLock::new();
    P.get_or_init(|| {
        let mut state = 0x5EED_0F0Bu64;
        let mut next = || {
            // splitmix64: deterministic, dependency-free.
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let sigma = 31.0 / 5.0;
        let mut gauss_point = || loop {
            let (u1, u2) = (next().max(1e-12), next());
            let r = sigma * (-2.0 * u1.ln()).sqrt();
            let (a, b) = (
                r * (std::f64::consts::TAU * u2).cos(),
                r * (std::f64::consts::TAU * u2).sin(),
            );
            if a.hypot(b) <= PATTERN_RADIUS {
                return (a, b);
            }
        };
        let mut p = [[0.0; 4]; 256];
        for pair in p.iter_mut() {
            let (a, b) = gauss_point();
            let (c, d) = gauss_point();
            *pair = [a, b, c, d];
        }
        p
    })
}

/// Orientation bins of the precomputed rotated patterns (12° each, as ORB).
const ANGLE_BINS: usize = 30;

/// The BRIEF pattern rotated to each orientation bin, as pixel offsets.
fn rotated_patterns() -> &'static Vec<[[i8; 4]; 256]> {
    use std::sync::OnceLock;
    static P: OnceLock<Vec<[[i8; 4]; 256]>> = OnceLock::new();
    P.get_or_init(|| {
        (0..ANGLE_BINS)
            .map(|b| {
                let a = b as f64 * std::f64::consts::TAU / ANGLE_BINS as f64;
                let (s, c) = a.sin_cos();
                let mut out = [[0i8; 4]; 256];
                for (o, q) in out.iter_mut().zip(pattern().iter()) {
                    let rot = |u: f64, v: f64| {
                        ((c * u - s * v).round() as i8, (s * u + c * v).round() as i8)
                    };
                    let (u1, v1) = rot(q[0], q[1]);
                    let (u2, v2) = rot(q[2], q[3]);
                    *o = [u1, v1, u2, v2];
                }
                out
            })
            .collect()
    })
}

fn describe(blurred: &GrayImage, x: usize, y: usize, angle: f64) -> Descriptor {
    let bin = ((angle.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * ANGLE_BINS as f64)
        .round() as usize)
        % ANGLE_BINS;
    let pat = &rotated_patterns()[bin];
    let w = blurred.width() as isize;
    let data = blurred.data();
    let base = (y * blurred.width() + x) as isize;
    let px = |u: i8, v: i8| data[(base + isize::from(v) * w + isize::from(u)) as usize];
    let mut d = [0u64; 4];
    for (i, q) in pat.iter().enumerate() {
        if px(q[0], q[1]) < px(q[2], q[3]) {
            d[i / 64] |= 1 << (i % 64);
        }
    }
    d
}

/// Detects and describes ORB features in one image.
pub fn extract(img: &GrayImage, cfg: &OrbConfig) -> Result<Features, VoError> {
    let pyramid = Pyramid::new(img, cfg)?;
    if img.width() < 2 * BORDER + 8 || img.height() < 2 * BORDER + 8 {
        return Err(VoError::Image(format!(
            "{}x{} is too small for ORB (needs at least {}x{})",
            img.width(),
            img.height(),
            2 * BORDER + 8,
            2 * BORDER + 8
        )));
    }
    let umax: Vec<isize> = (0..=HALF_PATCH)
        .map(|v| ((HALF_PATCH * HALF_PATCH - v * v) as f64).sqrt().round() as isize)
        .collect();
    let n_levels = pyramid.len();
    // Geometric budget: each level gets 1/scale_factor of the one below (its area shrinks so).
    let f = 1.0 / cfg.scale_factor;
    let n0 = cfg.n_features as f64 * (1.0 - f) / (1.0 - f.powi(n_levels as i32));
    let mut keypoints = Vec::new();
    let mut descriptors = Vec::new();
    let mut assigned = 0usize;
    for (l, lvl) in pyramid.levels.iter().enumerate() {
        let want = if l + 1 == n_levels {
            cfg.n_features.saturating_sub(assigned)
        } else {
            (n0 * f.powi(l as i32)).round() as usize
        };
        let picked = detect_level(lvl, cfg, want);
        assigned += picked.len();
        let blurred = lvl.blur7();
        let s = pyramid.scales[l];
        for (x, y, score) in picked {
            let angle = orientation(lvl, x, y, &umax);
            descriptors.push(describe(&blurred, x, y, angle));
            keypoints.push(KeyPoint {
                x: (x as f64 + 0.5) * s - 0.5,
                y: (y as f64 + 0.5) * s - 0.5,
                level: l,
                angle,
                score,
            });
        }
    }
    Ok(Features {
        keypoints,
        descriptors,
        pyramid,
    })
}

/// FAST with 3×3 non-maximum suppression, then an even spread: every grid cell contributes its
/// best corner before any cell contributes a second (cells without a corner at the high
/// threshold fall back to the low one, as ORB-SLAM2 does).
fn detect_level(img: &GrayImage, cfg: &OrbConfig, want: usize) -> Vec<(usize, usize, u8)> {
    let (w, h) = (img.width(), img.height());
    if want == 0 || w < 2 * BORDER + 2 || h < 2 * BORDER + 2 {
        return Vec::new();
    }
    let cw = cfg.cell_px;
    let ncx = (w - 2 * BORDER).div_ceil(cw);
    let ncy = (h - 2 * BORDER).div_ceil(cw);
    // The high threshold everywhere, the low one only in cells left empty: a corner test at
    // the low threshold passes most textured pixels and is the front end's main cost.
    let mut score = vec![0u8; w * h];
    let mut found = vec![false; ncx * ncy];
    for y in BORDER..h - BORDER {
        let row = &mut score[y * w + BORDER..y * w + w - BORDER];
        fast_row(img, y, BORDER, cfg.ini_th_fast, row);
        for (i, _) in row.iter().enumerate().filter(|(_, s)| **s > 0) {
            found[((y - BORDER) / cw) * ncx + i / cw] = true;
        }
    }
    for (c, _) in found.iter().enumerate().filter(|(_, f)| !**f) {
        let (cx, cy) = (c % ncx, c / ncx);
        let (x0, y0) = (BORDER + cx * cw, BORDER + cy * cw);
        let x1 = (x0 + cw).min(w - BORDER);
        for y in y0..(y0 + cw).min(h - BORDER) {
            let row = &mut score[y * w + x0..y * w + x1];
            fast_row(img, y, x0, cfg.min_th_fast, row);
        }
    }
    let mut cells: Vec<Vec<(usize, usize, u8)>> = vec![Vec::new(); ncx * ncy];
    for y in BORDER..h - BORDER {
        for x in BORDER..w - BORDER {
            let s = score[y * w + x];
            if s == 0 {
                continue;
            }
            // Strict maximum over the upper-left half, non-strict over the rest: ties keep one.
            let mut keep = true;
            'nms: for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let o = score[(y as isize + dy) as usize * w + (x as isize + dx) as usize];
                    if o > s || (o == s && (dy < 0 || (dy == 0 && dx < 0))) {
                        keep = false;
                        break 'nms;
                    }
                }
            }
            if keep {
                let c = ((y - BORDER) / cw) * ncx + (x - BORDER) / cw;
                cells[c].push((x, y, s));
            }
        }
    }
    for cell in cells.iter_mut() {
        if cell.iter().any(|c| c.2 > cfg.ini_th_fast) {
            cell.retain(|c| c.2 > cfg.ini_th_fast);
        }
        cell.sort_by_key(|c| std::cmp::Reverse(c.2));
    }
    let mut out = Vec::with_capacity(want);
    let mut rank = 0;
    loop {
        let mut tier: Vec<(usize, usize, u8)> =
            cells.iter().filter_map(|c| c.get(rank).copied()).collect();
        if tier.is_empty() {
            break;
        }
        tier.sort_by_key(|c| std::cmp::Reverse(c.2));
        let room = want - out.len();
        out.extend(tier.into_iter().take(room));
        if out.len() >= want {
            break;
        }
        rank += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(w: usize, h: usize, cell: usize, shift: usize) -> GrayImage {
        let mut data = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let v = ((x + shift) / cell + y / cell) % 2;
                let hash = ((x + shift) / cell * 7 + (y / cell) * 13) % 5;
                data[y * w + x] = if v == 0 {
                    30 + 20 * hash as u8
                } else {
                    220 - 15 * hash as u8
                };
            }
        }
        GrayImage::new(w, h, data).expect("image")
    }

    #[test]
    fn corners_of_a_checkerboard_are_found_and_spread() {
        let img = checker(160, 120, 12, 0);
        let cfg = OrbConfig {
            n_features: 150,
            n_levels: 2,
            ..OrbConfig::default()
        };
        let f = extract(&img, &cfg).expect("extract");
        assert!(f.keypoints.len() > 40, "{} keypoints", f.keypoints.len());
        // Level-0 corners lie next to checker corners (multiples of 12, ±2 px).
        for k in f.keypoints.iter().filter(|k| k.level == 0) {
            let dx = (k.x + 0.5) % 12.0;
            let dy = (k.y + 0.5) % 12.0;
            let near = |d: f64| d.min(12.0 - d) <= 2.5;
            assert!(near(dx) && near(dy), "keypoint at {},{}", k.x, k.y);
        }
        // Spread: keypoints in both halves of the image.
        assert!(f.keypoints.iter().any(|k| k.x < 60.0) && f.keypoints.iter().any(|k| k.x > 100.0));
    }

    #[test]
    fn descriptors_match_a_shifted_copy() {
        let a = extract(
            &checker(160, 120, 12, 0),
            &OrbConfig {
                n_features: 100,
                n_levels: 1,
                ..OrbConfig::default()
            },
        )
        .expect("a");
        let b = extract(
            &checker(160, 120, 12, 5),
            &OrbConfig {
                n_features: 100,
                n_levels: 1,
                ..OrbConfig::default()
            },
        )
        .expect("b");
        // For each keypoint of a, the one of b at x − 5 has a near-identical descriptor.
        let mut matched = 0;
        for (ka, da) in a.keypoints.iter().zip(&a.descriptors) {
            if let Some((_, db)) = b
                .keypoints
                .iter()
                .zip(&b.descriptors)
                .find(|(kb, _)| (kb.x - (ka.x - 5.0)).abs() < 0.5 && (kb.y - ka.y).abs() < 0.5)
            {
                assert!(hamming(da, db) < 40, "distance {}", hamming(da, db));
                matched += 1;
            }
        }
        assert!(matched > 20, "{matched} matched");
    }

    #[test]
    fn orientation_follows_rotation() {
        // A bright half-plane to the right: centroid along +x, angle ≈ 0; flipped: ≈ π.
        let mut data = vec![50u8; 64 * 64];
        for y in 0..64 {
            for x in 33..64 {
                data[y * 64 + x] = 200;
            }
        }
        let img = GrayImage::new(64, 64, data.clone()).expect("image");
        let umax: Vec<isize> = (0..=HALF_PATCH)
            .map(|v| ((HALF_PATCH * HALF_PATCH - v * v) as f64).sqrt().round() as isize)
            .collect();
        assert!(orientation(&img, 32, 32, &umax).abs() < 0.05);
        let flipped: Vec<u8> = (0..64 * 64)
            .map(|i| data[(i / 64) * 64 + 63 - i % 64])
            .collect();
        let img = GrayImage::new(64, 64, flipped).expect("image");
        assert!((orientation(&img, 31, 32, &umax).abs() - std::f64::consts::PI).abs() < 0.05);
    }

    /// The score as first written: every arc's minimum in full.
    fn score_reference(img: &GrayImage, x: usize, y: usize, th: i32) -> u8 {
        let c = i32::from(img.at(x, y));
        let dv: Vec<i32> = CIRCLE
            .iter()
            .map(|(dx, dy)| img.ati(x as isize + dx, y as isize + dy) - c)
            .collect();
        let mut best = 0i32;
        for start in 0..16 {
            let (mut mn_b, mut mn_d) = (i32::MAX, i32::MAX);
            for k in 0..9 {
                let v = dv[(start + k) & 15];
                mn_b = mn_b.min(v);
                mn_d = mn_d.min(-v);
            }
            best = best.max(mn_b).max(mn_d);
        }
        if best > th { best.min(255) as u8 } else { 0 }
    }

    #[test]
    fn arc9_agrees_with_has_arc9_on_every_mask() {
        for mask in 0..=u16::MAX {
            assert_eq!(arc9(mask) != 0, has_arc9(u32::from(mask)), "{mask:016b}");
        }
    }

    /// The row-wise detector scores every pixel exactly as the pixel-wise one, at both
    /// thresholds, on texture, flat areas, saturated pixels and edges.
    #[test]
    fn fast_rows_score_exactly_as_fast_score() {
        let (w, h) = (97, 61);
        let mut state = 7u32;
        let data: Vec<u8> = (0..w * h)
            .map(|i| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                let (x, y) = (i % w, i / w);
                match (x / 24, y / 20) {
                    (0, _) => 0,
                    (1, 0) => 255,
                    (1, _) => ((x / 5 + y / 5) % 2 * 255) as u8,
                    _ => (state >> 24) as u8,
                }
            })
            .collect();
        let img = GrayImage::new(w, h, data).unwrap();
        let mut corners = 0;
        for th in [1u8, 7, 20, 60, 254] {
            // Whole rows, and short segments (fewer pixels than one block, and just more).
            for (x0, len) in [(3, w - 6), (10, 5), (40, 17), (3, 16)] {
                for y in 3..h - 3 {
                    let mut row = vec![0u8; len];
                    fast_row(&img, y, x0, th, &mut row);
                    for (i, s) in row.iter().enumerate() {
                        let want = fast_score(&img, x0 + i, y, i32::from(th));
                        assert_eq!(want, score_reference(&img, x0 + i, y, i32::from(th)));
                        assert_eq!(*s, want, "({}, {y}) th {th}", x0 + i);
                        corners += usize::from(*s > 0);
                    }
                }
            }
        }
        assert!(corners > 1000, "{corners}");
    }

    #[test]
    fn tiny_images_are_refused() {
        let img = GrayImage::new(20, 20, vec![0; 400]).expect("image");
        assert!(extract(&img, &OrbConfig::default()).is_err());
    }
}

//! 8-bit grey images and the few operations the front end needs (resize, blur, sampling).
//!
//! Own type rather than `image::GrayImage`: the crate stays free of codec dependencies and
//! callers hand over any row-major buffer (camera driver, decoded PNG, renderer).
//! Pixel centres sit on integer coordinates (OpenCV convention) throughout this crate.

use crate::error::VoError;

/// A row-major 8-bit grey image.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl GrayImage {
    /// Wraps a row-major buffer; refuses a size that does not match it or is empty.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self, VoError> {
        if width == 0 || height == 0 {
            return Err(VoError::Image(format!("empty image {width}x{height}")));
        }
        if data.len() != width * height {
            return Err(VoError::Image(format!(
                "{width}x{height} image needs {} bytes, got {}",
                width * height,
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The row-major pixels.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Pixel at (x, y); the caller keeps it inside.
    #[inline]
    pub(crate) fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }

    /// Signed pixel at (x, y) for offset arithmetic.
    #[inline]
    pub(crate) fn ati(&self, x: isize, y: isize) -> i32 {
        i32::from(self.data[y as usize * self.width + x as usize])
    }

    /// Bilinear sample at continuous (x, y), clamped to the border.
    pub(crate) fn bilinear(&self, x: f64, y: f64) -> f64 {
        let xm = (self.width - 1) as f64;
        let ym = (self.height - 1) as f64;
        let x = x.clamp(0.0, xm);
        let y = y.clamp(0.0, ym);
        let x0 = x.floor() as usize;
        let y0 = y.floor() as usize;
        let x1 = (x0 + 1).min(self.width - 1);
        let y1 = (y0 + 1).min(self.height - 1);
        let fx = x - x0 as f64;
        let fy = y - y0 as f64;
        let a = f64::from(self.at(x0, y0));
        let b = f64::from(self.at(x1, y0));
        let c = f64::from(self.at(x0, y1));
        let d = f64::from(self.at(x1, y1));
        (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy
    }

    /// Resampled copy of `w`×`h` (smaller): bilinear at the pixel centres' preimages,
    /// (i + 0.5)·(W/w) − 0.5. The caller steps by small factors (≤ 1.5), so one bilinear read
    /// per pixel does not alias.
    pub(crate) fn downscale_to(&self, w: usize, h: usize) -> GrayImage {
        let sx = self.width as f64 / w as f64;
        let sy = self.height as f64 / h as f64;
        // Fixed-point (8-bit) weights, columns precomputed: the pyramid is a large share of
        // the front end's time.
        let taps = |i: usize, s: f64, n: usize| {
            let f = ((i as f64 + 0.5) * s - 0.5).clamp(0.0, (n - 1) as f64);
            let i0 = f.floor() as usize;
            let i1 = (i0 + 1).min(n - 1);
            let wgt = ((f - i0 as f64) * 256.0).round() as u32;
            (i0, i1, wgt)
        };
        let cols: Vec<(usize, usize, u32)> = (0..w).map(|x| taps(x, sx, self.width)).collect();
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            let (y0, y1, wy) = taps(y, sy, self.height);
            let r0 = &self.data[y0 * self.width..(y0 + 1) * self.width];
            let r1 = &self.data[y1 * self.width..(y1 + 1) * self.width];
            for &(x0, x1, wx) in &cols {
                let top = u32::from(r0[x0]) * (256 - wx) + u32::from(r0[x1]) * wx;
                let bot = u32::from(r1[x0]) * (256 - wx) + u32::from(r1[x1]) * wx;
                data.push(((top * (256 - wy) + bot * wy + (1 << 15)) >> 16) as u8);
            }
        }
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Gaussian blur, 7 taps, σ = 2 (what rotated BRIEF is defined on: tests are robust to noise).
    pub(crate) fn blur7(&self) -> GrayImage {
        let (w, h) = (self.width, self.height);
        let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
        // Horizontal pass into u16 (at most 255 · 102), one tap at a time over the row's
        // interior so each pass is a plain multiply-add over slices (SIMD); the three pixels at
        // each end read the clamped border.
        let mut tmp = vec![0u16; w * h];
        for y in 0..h {
            let row = &self.data[y * w..(y + 1) * w];
            let out = &mut tmp[y * w..(y + 1) * w];
            if w > 6 {
                for (k, &kv) in BLUR_K.iter().enumerate() {
                    let kv = kv as u16;
                    for (o, &p) in out[3..w - 3].iter_mut().zip(&row[k..w - 6 + k]) {
                        *o += kv * u16::from(p);
                    }
                }
            }
            for x in (0..3.min(w)).chain(w.saturating_sub(3).max(3.min(w))..w) {
                out[x] = BLUR_K
                    .iter()
                    .enumerate()
                    .map(|(k, &kv)| {
                        kv as u16 * u16::from(row[clamp(x as isize + k as isize - 3, w)])
                    })
                    .sum();
            }
        }
        let mut data = vec![0u8; w * h];
        let mut acc = vec![0u32; w];
        for y in 0..h {
            acc.iter_mut().for_each(|a| *a = BLUR_S * BLUR_S / 2);
            for (k, &kv) in BLUR_K.iter().enumerate() {
                let r = clamp(y as isize + k as isize - 3, h) * w;
                for (a, &t) in acc.iter_mut().zip(&tmp[r..r + w]) {
                    *a += kv * u32::from(t);
                }
            }
            for (o, &a) in data[y * w..(y + 1) * w].iter_mut().zip(&acc) {
                *o = (a / (BLUR_S * BLUR_S)) as u8;
            }
        }
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }
}

/// The blur's kernel: σ ≈ 2, sums to [`BLUR_S`].
const BLUR_K: [u32; 7] = [4, 12, 22, 26, 22, 12, 4];
const BLUR_S: u32 = 102;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_buffer_size_is_refused() {
        assert!(GrayImage::new(4, 4, vec![0; 15]).is_err());
        assert!(GrayImage::new(0, 4, vec![]).is_err());
        assert!(GrayImage::new(4, 4, vec![0; 16]).is_ok());
    }

    /// The blur as first written (per pixel, clamped taps), against the sliced one.
    #[test]
    fn blur_matches_the_per_pixel_definition() {
        for (w, h) in [(40, 23), (7, 9), (3, 3), (1, 5)] {
            let mut state = 1u32;
            let data: Vec<u8> = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 24) as u8
                })
                .collect();
            let img = GrayImage::new(w, h, data).expect("image");
            let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
            let got = img.blur7();
            for y in 0..h {
                for x in 0..w {
                    let mut acc = 0u32;
                    for (j, kj) in BLUR_K.iter().enumerate() {
                        for (i, ki) in BLUR_K.iter().enumerate() {
                            let p = img.at(
                                clamp(x as isize + i as isize - 3, w),
                                clamp(y as isize + j as isize - 3, h),
                            );
                            acc += kj * ki * u32::from(p);
                        }
                    }
                    let want = ((acc + BLUR_S * BLUR_S / 2) / (BLUR_S * BLUR_S)) as u8;
                    assert_eq!(got.at(x, y), want, "({x}, {y}) of {w}x{h}");
                }
            }
        }
    }

    #[test]
    fn downscale_keeps_a_ramp_a_ramp() {
        let data = (0..64 * 8).map(|i| ((i % 64) * 4) as u8).collect();
        let img = GrayImage::new(64, 8, data).expect("image");
        let half = img.downscale_to(32, 4);
        assert_eq!((half.width(), half.height()), (32, 4));
        // Pixel 10 of the half image sits at source x = 20.5: value 4 · 20.5 = 82.
        assert!((i32::from(half.at(10, 2)) - 82).abs() <= 1);
    }
}

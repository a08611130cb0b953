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

    /// Downscaled copy by `scale` (> 1): pixel i maps to (i + 0.5)·scale − 0.5 in the source.
    ///
    /// A 2×2 box before the bilinear read limits aliasing at the pyramid's 1.2 steps without the
    /// cost of a full Gaussian per level.
    pub(crate) fn downscale(&self, scale: f64) -> GrayImage {
        let w = ((self.width as f64 / scale).round() as usize).max(1);
        let h = ((self.height as f64 / scale).round() as usize).max(1);
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            let sy = (y as f64 + 0.5) * scale - 0.5;
            for x in 0..w {
                let sx = (x as f64 + 0.5) * scale - 0.5;
                let v = 0.25
                    * (self.bilinear(sx - 0.25, sy - 0.25)
                        + self.bilinear(sx + 0.25, sy - 0.25)
                        + self.bilinear(sx - 0.25, sy + 0.25)
                        + self.bilinear(sx + 0.25, sy + 0.25));
                data.push(v.round().clamp(0.0, 255.0) as u8);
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
        const K: [u32; 7] = [4, 12, 22, 26, 22, 12, 4]; // σ ≈ 2, sums to 102
        const S: u32 = 102;
        let (w, h) = (self.width, self.height);
        let mut tmp = vec![0u32; w * h];
        for y in 0..h {
            let row = &self.data[y * w..(y + 1) * w];
            for x in 0..w {
                let mut acc = 0;
                for (k, kv) in K.iter().enumerate() {
                    let xx = (x + k).saturating_sub(3).min(w - 1);
                    acc += kv * u32::from(row[xx]);
                }
                tmp[y * w + x] = acc;
            }
        }
        let mut data = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0;
                for (k, kv) in K.iter().enumerate() {
                    let yy = (y + k).saturating_sub(3).min(h - 1);
                    acc += kv * tmp[yy * w + x];
                }
                data[y * w + x] = ((acc + S * S / 2) / (S * S)) as u8;
            }
        }
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_buffer_size_is_refused() {
        assert!(GrayImage::new(4, 4, vec![0; 15]).is_err());
        assert!(GrayImage::new(0, 4, vec![]).is_err());
        assert!(GrayImage::new(4, 4, vec![0; 16]).is_ok());
    }

    #[test]
    fn downscale_keeps_a_ramp_a_ramp() {
        let data = (0..64 * 8).map(|i| ((i % 64) * 4) as u8).collect();
        let img = GrayImage::new(64, 8, data).expect("image");
        let half = img.downscale(2.0);
        assert_eq!((half.width(), half.height()), (32, 4));
        // Pixel 10 of the half image covers source pixels 20..21: value ≈ 4 · 20.5 = 82.
        assert!((i32::from(half.at(10, 2)) - 82).abs() <= 1);
    }
}

//! Letterbox preprocessing: resize keeping aspect, pad with gray 114, RGB, /255, NCHW f32.
//!
//! The frame is resized in u8 by `fast_image_resize` (SIMD, runtime-dispatched) with a fixed
//! 2x2 bilinear kernel and OpenCV's `INTER_LINEAR` pixel-centre convention, which is what
//! Ultralytics' `LetterBox` uses, so the tensor matches a Python pipeline to within one grey
//! level; one pass then writes the normalised NCHW planes and fills only the padding.

use fast_image_resize as fr;
use thiserror::Error;

/// Preprocessing failures.
#[derive(Debug, Error, PartialEq)]
pub enum PreprocessError {
    /// The frame buffer does not hold `width * height * 3` bytes.
    #[error("frame buffer has {got} bytes, expected {expected} for {width}x{height} RGB")]
    BufferSize {
        /// Bytes given.
        got: usize,
        /// Bytes expected.
        expected: usize,
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
    },
    /// A zero-sized frame or network input.
    #[error("degenerate size: frame {width}x{height}, network input {net_w}x{net_h}")]
    Degenerate {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Network width.
        net_w: u32,
        /// Network height.
        net_h: u32,
    },
    /// The resampler refused the sizes (should not happen after the checks above).
    #[error("resize: {0}")]
    Resize(String),
}

/// The letterbox transform: network pixel = original pixel * `gain` + `(pad_x, pad_y)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Scale from original to network pixels.
    pub gain: f64,
    /// Left padding, network px.
    pub pad_x: f64,
    /// Top padding, network px.
    pub pad_y: f64,
    /// Resized (unpadded) width, network px.
    pub new_w: u32,
    /// Resized (unpadded) height, network px.
    pub new_h: u32,
    /// Original width, px.
    pub src_w: u32,
    /// Original height, px.
    pub src_h: u32,
    /// Network input width, px.
    pub net_w: u32,
    /// Network input height, px.
    pub net_h: u32,
}

impl Letterbox {
    /// Ultralytics' `LetterBox(auto=False, center=True)` geometry for a `src_w x src_h` frame
    /// into a `net_w x net_h` input (exported models have a fixed input size, so the padding
    /// fills it rather than stopping at the next stride multiple).
    pub fn new(src_w: u32, src_h: u32, net_w: u32, net_h: u32) -> Result<Self, PreprocessError> {
        if src_w == 0 || src_h == 0 || net_w == 0 || net_h == 0 {
            return Err(PreprocessError::Degenerate {
                width: src_w,
                height: src_h,
                net_w,
                net_h,
            });
        }
        let r = (net_w as f64 / src_w as f64).min(net_h as f64 / src_h as f64);
        let new_w = ((src_w as f64 * r).round() as u32).clamp(1, net_w);
        let new_h = ((src_h as f64 * r).round() as u32).clamp(1, net_h);
        let dw = (net_w - new_w) as f64 / 2.0;
        let dh = (net_h - new_h) as f64 / 2.0;
        // Ultralytics rounds (d - 0.1) so odd padding puts the extra pixel right/bottom.
        let pad_x = (dw - 0.1).round().max(0.0);
        let pad_y = (dh - 0.1).round().max(0.0);
        Ok(Letterbox {
            gain: r,
            pad_x,
            pad_y,
            new_w,
            new_h,
            src_w,
            src_h,
            net_w,
            net_h,
        })
    }

    /// Network pixel -> original pixel (not clipped).
    pub fn to_original(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.pad_x) / self.gain, (y - self.pad_y) / self.gain)
    }

    /// Original pixel -> network pixel.
    pub fn to_network(&self, x: f64, y: f64) -> (f64, f64) {
        (x * self.gain + self.pad_x, y * self.gain + self.pad_y)
    }
}

/// Reusable letterbox writer (keeps its resizer and resized-image buffer between frames).
#[derive(Default)]
pub struct Preprocessor {
    resizer: fr::Resizer,
    resized: Vec<u8>,
}

impl std::fmt::Debug for Preprocessor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Preprocessor")
            .field("resized_bytes", &self.resized.len())
            .finish_non_exhaustive()
    }
}

const PAD: f32 = 114.0 / 255.0;

impl Preprocessor {
    /// A preprocessor with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Letterboxes an RGB8 frame (`width * height * 3` bytes, row-major) into `out`
    /// (`3 * net_h * net_w` floats, NCHW planes R, G, B, values in [0, 1]).
    pub fn run(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
        net_w: u32,
        net_h: u32,
        out: &mut Vec<f32>,
    ) -> Result<Letterbox, PreprocessError> {
        let lb = Letterbox::new(width, height, net_w, net_h)?;
        let expected = width as usize * height as usize * 3;
        if rgb.len() != expected {
            return Err(PreprocessError::BufferSize {
                got: rgb.len(),
                expected,
                width,
                height,
            });
        }
        // Resize in u8 as cv2.resize does for Ultralytics, so the network sees the same
        // rounded pixels; `Interpolation` keeps the 2x2 bilinear kernel at every scale
        // (OpenCV's INTER_LINEAR), where `Convolution` would widen it to antialias.
        let src: &[u8] = if (lb.new_w, lb.new_h) == (width, height) {
            rgb
        } else {
            let n = lb.new_w as usize * lb.new_h as usize * 3;
            self.resized.resize(n, 0);
            let src_img = fr::images::ImageRef::new(width, height, rgb, fr::PixelType::U8x3)
                .map_err(|e| PreprocessError::Resize(e.to_string()))?;
            let mut dst_img = fr::images::Image::from_slice_u8(
                lb.new_w,
                lb.new_h,
                &mut self.resized,
                fr::PixelType::U8x3,
            )
            .map_err(|e| PreprocessError::Resize(e.to_string()))?;
            let opts = fr::ResizeOptions::new()
                .resize_alg(fr::ResizeAlg::Interpolation(fr::FilterType::Bilinear));
            self.resizer
                .resize(&src_img, &mut dst_img, &opts)
                .map_err(|e| PreprocessError::Resize(e.to_string()))?;
            &self.resized
        };
        let (nw, nh) = (net_w as usize, net_h as usize);
        let (w, h) = (lb.new_w as usize, lb.new_h as usize);
        let (px, py) = (lb.pad_x as usize, lb.pad_y as usize);
        let plane = nw * nh;
        out.resize(3 * plane, 0.0);
        let (r_plane, rest) = out.split_at_mut(plane);
        let (g_plane, b_plane) = rest.split_at_mut(plane);
        const INV: f32 = 1.0 / 255.0;
        for p in [&mut *r_plane, &mut *g_plane, &mut *b_plane] {
            // Only the padding is filled: the image area is written once below.
            p[..py * nw].fill(PAD);
            p[(py + h) * nw..].fill(PAD);
            for row in p[py * nw..(py + h) * nw].chunks_exact_mut(nw) {
                row[..px].fill(PAD);
                row[px + w..].fill(PAD);
            }
        }
        for (y, src_row) in src.chunks_exact(w * 3).enumerate() {
            let base = (py + y) * nw + px;
            let r = &mut r_plane[base..base + w];
            let g = &mut g_plane[base..base + w];
            let b = &mut b_plane[base..base + w];
            for (((px3, r), g), b) in src_row.chunks_exact(3).zip(r).zip(g).zip(b) {
                *r = px3[0] as f32 * INV;
                *g = px3[1] as f32 * INV;
                *b = px3[2] as f32 * INV;
            }
        }
        Ok(lb)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn letterbox_geometry_matches_ultralytics_for_bus_jpg() {
        // bus.jpg is 810x1080: r = 640/1080, new = 480x640, pad_x = 80.
        let lb = Letterbox::new(810, 1080, 640, 640).unwrap();
        assert_eq!((lb.new_w, lb.new_h), (480, 640));
        assert_eq!((lb.pad_x, lb.pad_y), (80.0, 0.0));
        let (x, y) = lb.to_original(80.0 + 240.0, 320.0);
        assert!((x - 405.0).abs() < 1e-9 && (y - 540.0).abs() < 1e-9);
    }

    #[test]
    fn identity_size_copies_pixels_and_pads_nothing() {
        let (w, h) = (4u32, 4u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 5 % 256) as u8).collect();
        let mut p = Preprocessor::new();
        let mut out = Vec::new();
        p.run(&rgb, w, h, w, h, &mut out).unwrap();
        for y in 0..4usize {
            for x in 0..4usize {
                for c in 0..3usize {
                    let want = rgb[(y * 4 + x) * 3 + c] as f32 / 255.0;
                    assert!((out[c * 16 + y * 4 + x] - want).abs() < 1e-6);
                }
            }
        }
    }

    /// OpenCV `INTER_LINEAR` written out in f64: half-pixel centres, clamped edges.
    fn reference(rgb: &[u8], w: u32, h: u32, nw: u32, nh: u32) -> Vec<f32> {
        let lb = Letterbox::new(w, h, nw, nh).unwrap();
        let mut out = vec![PAD; 3 * (nw * nh) as usize];
        let tap = |src: u32, dst: u32, d: u32| {
            let s = ((d as f64 + 0.5) * src as f64 / dst as f64 - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(src as usize - 1);
            (i0, (i0 + 1).min(src as usize - 1), s - i0 as f64)
        };
        for dy in 0..lb.new_h {
            let (y0, y1, wy) = tap(h, lb.new_h, dy);
            for dx in 0..lb.new_w {
                let (x0, x1, wx) = tap(w, lb.new_w, dx);
                for c in 0..3 {
                    let p = |x: usize, y: usize| rgb[(y * w as usize + x) * 3 + c] as f64;
                    let v = p(x0, y0) * (1.0 - wx) * (1.0 - wy)
                        + p(x1, y0) * wx * (1.0 - wy)
                        + p(x0, y1) * (1.0 - wx) * wy
                        + p(x1, y1) * wx * wy;
                    let i = c * (nw * nh) as usize
                        + (dy as usize + lb.pad_y as usize) * nw as usize
                        + dx as usize
                        + lb.pad_x as usize;
                    out[i] = (v / 255.0) as f32;
                }
            }
        }
        out
    }

    #[test]
    fn matches_opencv_bilinear_within_one_grey_level_down_and_up() {
        // Down by 1.69 (bus.jpg's ratio), down by 4 (a 4K frame), and up by 3.
        for (w, h, nw, nh) in [(101, 135, 64, 64), (160, 90, 40, 40), (10, 6, 32, 32)] {
            let rgb: Vec<u8> = (0..w * h * 3)
                .map(|i| ((i * 37 + (i / 7) * 11) % 256) as u8)
                .collect();
            let mut out = Vec::new();
            Preprocessor::new()
                .run(&rgb, w, h, nw, nh, &mut out)
                .unwrap();
            let want = reference(&rgb, w, h, nw, nh);
            assert_eq!(out.len(), want.len());
            let worst = out
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs() * 255.0)
                .fold(0.0f32, f32::max);
            assert!(
                worst <= 1.0 + 1e-3,
                "{w}x{h} -> {nw}x{nh}: off by {worst} levels"
            );
        }
    }

    #[test]
    fn buffers_are_reused_across_frame_sizes() {
        let mut p = Preprocessor::new();
        let mut out = Vec::new();
        let a = vec![200u8; 40 * 20 * 3];
        let b = vec![10u8; 20 * 40 * 3];
        p.run(&a, 40, 20, 16, 16, &mut out).unwrap();
        p.run(&b, 20, 40, 16, 16, &mut out).unwrap();
        // Portrait frame: left and right columns are padding, the centre is the image.
        assert!((out[0] - PAD).abs() < 1e-7);
        assert!((out[8 * 16 + 8] - 10.0 / 255.0).abs() < 1e-6);
        assert_eq!(out.len(), 3 * 256);
    }

    #[test]
    fn wide_frame_is_padded_top_and_bottom_with_114() {
        let rgb = vec![255u8; 8 * 4 * 3];
        let mut out = Vec::new();
        let lb = Preprocessor::new().run(&rgb, 8, 4, 8, 8, &mut out).unwrap();
        assert_eq!((lb.pad_x, lb.pad_y, lb.new_h), (0.0, 2.0, 4));
        assert!((out[0] - PAD).abs() < 1e-7); // row 0 is padding
        assert!((out[2 * 8] - 1.0).abs() < 1e-6); // row 2 is image
        assert!((out[6 * 8] - PAD).abs() < 1e-7); // row 6 is padding
    }

    #[test]
    fn wrong_buffer_size_is_an_error() {
        let err = Preprocessor::new()
            .run(&[0u8; 10], 4, 4, 8, 8, &mut Vec::new())
            .unwrap_err();
        assert!(matches!(
            err,
            PreprocessError::BufferSize {
                got: 10,
                expected: 48,
                ..
            }
        ));
    }
}

//! Letterbox preprocessing: resize keeping aspect, pad with gray 114, RGB, /255, NCHW f32.
//!
//! One fused pass writes the network input straight from the RGB8 frame (no intermediate resized
//! image, no HWC->CHW copy). Resampling is bilinear with OpenCV's `INTER_LINEAR` pixel-centre
//! convention, which is what Ultralytics' `LetterBox` uses, so the tensor matches a Python
//! pipeline to within rounding.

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

/// Reusable letterbox writer (keeps its coordinate tables between frames of one size).
#[derive(Debug, Default)]
pub struct Preprocessor {
    key: (u32, u32, u32, u32),
    xs: Vec<(usize, usize, f32)>,
    ys: Vec<(usize, usize, f32)>,
}

const PAD: f32 = 114.0 / 255.0;

fn table(src: u32, dst: u32) -> Vec<(usize, usize, f32)> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let s = ((d as f64 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(src as usize - 1);
            let i1 = (i0 + 1).min(src as usize - 1);
            (i0, i1, (s - i0 as f64) as f32)
        })
        .collect()
}

impl Preprocessor {
    /// A preprocessor with empty tables.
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
        let key = (width, height, lb.new_w, lb.new_h);
        if self.key != key || self.xs.is_empty() {
            self.xs = table(width, lb.new_w)
                .into_iter()
                .map(|(a, b, w)| (a * 3, b * 3, w))
                .collect();
            self.ys = table(height, lb.new_h);
            self.key = key;
        }
        let (nw, nh) = (net_w as usize, net_h as usize);
        let plane = nw * nh;
        out.clear();
        out.resize(3 * plane, PAD);
        let stride = width as usize * 3;
        let (px, py) = (lb.pad_x as usize, lb.pad_y as usize);
        let (r_plane, rest) = out.split_at_mut(plane);
        let (g_plane, b_plane) = rest.split_at_mut(plane);
        const INV: f32 = 1.0 / 255.0;
        for (dy, &(y0, y1, wy)) in self.ys.iter().enumerate() {
            let row0 = &rgb[y0 * stride..(y0 + 1) * stride];
            let row1 = &rgb[y1 * stride..(y1 + 1) * stride];
            let base = (py + dy) * nw + px;
            let r = &mut r_plane[base..base + self.xs.len()];
            let g = &mut g_plane[base..base + self.xs.len()];
            let b = &mut b_plane[base..base + self.xs.len()];
            for (dx, &(x0, x1, wx)) in self.xs.iter().enumerate() {
                let w00 = (1.0 - wx) * (1.0 - wy) * INV;
                let w01 = wx * (1.0 - wy) * INV;
                let w10 = (1.0 - wx) * wy * INV;
                let w11 = wx * wy * INV;
                let f = |c: usize| {
                    row0[x0 + c] as f32 * w00
                        + row0[x1 + c] as f32 * w01
                        + row1[x0 + c] as f32 * w10
                        + row1[x1 + c] as f32 * w11
                };
                r[dx] = f(0);
                g[dx] = f(1);
                b[dx] = f(2);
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

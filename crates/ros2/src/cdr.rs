//! OMG CDR (XCDR1, the encoding ROS 2 uses over rmw_zenoh and in bags): a 4-byte encapsulation
//! header, then fields with natural alignment counted from the end of that header.
//!
//! Hand-written rather than taken from a crate: the crates.io CDR crates (`cdr`, `cdr-encoding`)
//! are serde-based and need every ROS type mirrored as a serde struct with the exact CDR
//! conventions (bounded strings with NUL, sequences of structs); the seven message types here
//! are read and written field by field in `msgs.rs`, checked against rosbags' serialiser.

use crate::Ros2Error;

/// Encapsulation header of little-endian plain CDR.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header of big-endian plain CDR.
pub const CDR_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];
/// Longest sequence or string a reader accepts: a hostile length never allocates beyond this.
pub const MAX_LEN: usize = 1 << 20;

/// Reads CDR fields from one payload, bounds-checked.
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> Reader<'a> {
    /// Starts after the encapsulation header (plain CDR, either byte order).
    pub fn new(payload: &'a [u8]) -> Result<Self, Ros2Error> {
        let head = payload
            .get(..4)
            .ok_or(Ros2Error::Truncated { at: 0, need: 4 })?;
        let little = match [head[0], head[1]] {
            [0x00, 0x01] => true,
            [0x00, 0x00] => false,
            other => {
                return Err(Ros2Error::Encapsulation(u16::from_be_bytes(other)));
            }
        };
        Ok(Reader {
            buf: &payload[4..],
            pos: 0,
            little,
        })
    }

    fn align(&mut self, n: usize) {
        let r = self.pos % n;
        if r != 0 {
            self.pos += n - r;
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], Ros2Error> {
        let end = self.pos.checked_add(n).filter(|e| *e <= self.buf.len());
        let Some(end) = end else {
            return Err(Ros2Error::Truncated {
                at: self.pos + 4,
                need: n,
            });
        };
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self) -> Result<[u8; N], Ros2Error> {
        self.align(N);
        let mut b = [0u8; N];
        b.copy_from_slice(self.take(N)?);
        if !self.little {
            b.reverse();
        }
        Ok(b)
    }

    /// `uint8` / `bool` / `byte`.
    pub fn u8(&mut self) -> Result<u8, Ros2Error> {
        Ok(self.take(1)?[0])
    }
    /// `int8`.
    pub fn i8(&mut self) -> Result<i8, Ros2Error> {
        Ok(self.u8()? as i8)
    }
    /// `uint16`.
    pub fn u16(&mut self) -> Result<u16, Ros2Error> {
        Ok(u16::from_le_bytes(self.fixed()?))
    }
    /// `int32`.
    pub fn i32(&mut self) -> Result<i32, Ros2Error> {
        Ok(i32::from_le_bytes(self.fixed()?))
    }
    /// `uint32`.
    pub fn u32(&mut self) -> Result<u32, Ros2Error> {
        Ok(u32::from_le_bytes(self.fixed()?))
    }
    /// `float32`.
    pub fn f32(&mut self) -> Result<f32, Ros2Error> {
        Ok(f32::from_le_bytes(self.fixed()?))
    }
    /// `float64`.
    pub fn f64(&mut self) -> Result<f64, Ros2Error> {
        Ok(f64::from_le_bytes(self.fixed()?))
    }
    /// A sequence or string length, bounded by [`MAX_LEN`] and by the bytes left.
    pub fn len(&mut self, min_elem: usize) -> Result<usize, Ros2Error> {
        let n = self.u32()? as usize;
        let left = self.buf.len().saturating_sub(self.pos);
        if n > MAX_LEN || n.saturating_mul(min_elem.max(1)) > left {
            return Err(Ros2Error::Length {
                at: self.pos + 4,
                len: n,
            });
        }
        Ok(n)
    }
    /// `string` (length with the terminating NUL, then the bytes and the NUL).
    pub fn string(&mut self) -> Result<String, Ros2Error> {
        let n = self.len(1)?;
        if n == 0 {
            return Ok(String::new());
        }
        let b = self.take(n)?;
        let text = b.strip_suffix(&[0]).unwrap_or(b);
        String::from_utf8(text.to_vec()).map_err(|_| Ros2Error::Utf8 { at: self.pos + 4 })
    }
    /// `float64[N]`.
    pub fn f64s<const N: usize>(&mut self) -> Result<[f64; N], Ros2Error> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f64()?;
        }
        Ok(a)
    }
    /// `float64[]`.
    pub fn f64_seq(&mut self) -> Result<Vec<f64>, Ros2Error> {
        let n = self.len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }
    /// `uint8[]`.
    pub fn bytes(&mut self) -> Result<Vec<u8>, Ros2Error> {
        let n = self.len(1)?;
        Ok(self.take(n)?.to_vec())
    }
}

/// Writes little-endian CDR with its encapsulation header.
#[derive(Default)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    /// A payload with the little-endian header.
    pub fn new() -> Self {
        Writer {
            buf: CDR_LE.to_vec(),
        }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let r = pos % n;
        if r != 0 {
            self.buf.resize(self.buf.len() + n - r, 0);
        }
    }

    /// `uint8` / `bool`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    /// `int8`.
    pub fn i8(&mut self, v: i8) {
        self.buf.push(v as u8);
    }
    /// `uint16`.
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend(v.to_le_bytes());
    }
    /// `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }
    /// `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }
    /// `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }
    /// `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend(v.to_le_bytes());
    }
    /// `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
    }
    /// A sequence's element count.
    pub fn len(&mut self, n: usize) {
        self.u32(n as u32);
    }
    /// `float64[N]`.
    pub fn f64s(&mut self, a: &[f64]) {
        for x in a {
            self.f64(*x);
        }
    }
    /// The payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

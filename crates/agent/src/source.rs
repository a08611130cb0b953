//! Frame sources (image directory, ffmpeg-decoded video/stream, MCAP recording) and the
//! single-slot mailbox between the capture thread and inference.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use thiserror::Error;

/// Capture failures.
#[derive(Debug, Error)]
pub enum SourceError {
    /// `ffmpeg`/`ffprobe` is not installed.
    #[error(
        "`{tool}` not found on PATH ({detail}). Fix: install it (Debian: `apt-get install -y ffmpeg`)"
    )]
    NoFfmpeg {
        /// Program name.
        tool: &'static str,
        /// Spawn error.
        detail: String,
    },
    /// I/O error with the path involved.
    #[error("{what} {path}: {detail}")]
    Io {
        /// Operation.
        what: &'static str,
        /// Path or URL.
        path: String,
        /// Error text.
        detail: String,
    },
    /// An image could not be decoded.
    #[error("decode {path}: {detail}")]
    Decode {
        /// Where the image came from.
        path: String,
        /// Error text.
        detail: String,
    },
    /// Bad source configuration.
    #[error("source config: {0}")]
    Config(String),
}

/// One captured RGB8 frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Frame number from the camera, increasing (gaps where frames were dropped).
    pub index: u64,
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Row-major RGB8, `width * height * 3` bytes.
    pub rgb: Vec<u8>,
    /// Time spent decoding this frame in the capture thread, ns.
    pub decode_ns: u64,
}

/// Single-slot mailbox: the producer overwrites an unconsumed frame (newest wins) and counts
/// the drop, or in lossless mode waits until the slot is free.
#[derive(Debug, Default)]
pub struct Mailbox {
    slot: Mutex<(Option<Frame>, bool)>,
    cv: Condvar,
    dropped: AtomicU64,
    captured: AtomicU64,
    undecodable: AtomicU64,
}

impl Mailbox {
    /// An empty open mailbox.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Offers a frame. `lossless`: wait for the consumer instead of dropping.
    pub fn put(&self, f: Frame, lossless: bool) {
        self.captured.fetch_add(1, Ordering::Relaxed);
        let Ok(mut g) = self.slot.lock() else { return };
        if lossless {
            while g.0.is_some() && !g.1 {
                g = match self.cv.wait(g) {
                    Ok(g) => g,
                    Err(_) => return,
                };
            }
        }
        if g.0.replace(f).is_some() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.cv.notify_all();
    }

    /// Marks the end of the stream; `take` returns None once the slot is empty.
    pub fn close(&self) {
        if let Ok(mut g) = self.slot.lock() {
            g.1 = true;
        }
        self.cv.notify_all();
    }

    /// Waits for the next frame; None when closed and empty.
    pub fn take(&self) -> Option<Frame> {
        let mut g = self.slot.lock().ok()?;
        loop {
            if let Some(f) = g.0.take() {
                self.cv.notify_all();
                return Some(f);
            }
            if g.1 {
                return None;
            }
            g = self.cv.wait(g).ok()?;
        }
    }

    /// Frames overwritten before inference took them.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Frames captured.
    pub fn captured(&self) -> u64 {
        self.captured.load(Ordering::Relaxed)
    }

    /// Counts an image the source read but could not decode (skipped, the stream goes on).
    pub fn note_undecodable(&self) {
        self.undecodable.fetch_add(1, Ordering::Relaxed);
    }

    /// Images skipped because they could not be decoded.
    pub fn undecodable(&self) -> u64 {
        self.undecodable.load(Ordering::Relaxed)
    }
}

/// Where a directory source's frame stamps come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameClock {
    /// Each file's modification time; with `fps`, the first file's plus `i / fps`.
    #[default]
    File,
    /// The wall clock when the frame is read (with `fps` and not `realtime`: the start of
    /// the capture plus `i / fps`, so replayed frames keep their spacing).
    Capture,
}

/// Where frames come from (the `[source]` table of the agent config).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SourceConfig {
    /// A directory of `.jpg`/`.jpeg`/`.png` files, processed in file-name order.
    Directory {
        /// The directory.
        path: PathBuf,
        /// Frame rate: stamps are `start_ns + i / fps` (start: first file's mtime, or now).
        /// Absent: each file's modification time.
        #[serde(default)]
        fps: Option<f64>,
        /// Play at `fps` in real time (frames may drop); else as fast as inference goes, lossless.
        #[serde(default)]
        realtime: bool,
        /// Repeat the directory this many times (benchmarks); 0 or 1: once.
        #[serde(default)]
        repeat: u32,
        /// Where frame stamps come from: the files (recorded timing, the default) or the
        /// wall clock when each frame is read (a live feed into a running server, which
        /// treats frames older than its reordering window as late).
        #[serde(default)]
        clock: FrameClock,
    },
    /// A video file or stream (`rtsp://…`, `/dev/video0`, `file.mp4`) decoded by `ffmpeg`.
    Ffmpeg {
        /// File path, URL or V4L2 device.
        url: String,
        /// Scale to this width (with `height`); else the stream's size from `ffprobe`.
        #[serde(default)]
        width: Option<u32>,
        /// Scale to this height.
        #[serde(default)]
        height: Option<u32>,
        /// Read a file at its native rate (ffmpeg `-re`) so frames drop like a live camera.
        #[serde(default)]
        realtime: bool,
    },
    /// JPEG/PNG images in an MCAP recording.
    Mcap {
        /// The `.mcap` file.
        path: PathBuf,
        /// Topic (channel) carrying the images.
        topic: String,
    },
}

impl SourceConfig {
    /// Whether the source waits for its consumer rather than dropping frames (recordings
    /// played as fast as they are processed), so every frame reaches inference.
    pub fn lossless(&self) -> bool {
        match self {
            SourceConfig::Directory { realtime, .. } => !realtime,
            SourceConfig::Ffmpeg { url, realtime, .. } => !realtime && Path::new(url).is_file(),
            SourceConfig::Mcap { .. } => true,
        }
    }
}

fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

fn mtime_ns(p: &Path) -> Option<i64> {
    let t = std::fs::metadata(p).ok()?.modified().ok()?;
    Some(t.duration_since(UNIX_EPOCH).ok()?.as_nanos() as i64)
}

/// Decodes a JPEG/PNG into a frame.
pub fn decode_image(
    bytes: &[u8],
    what: &str,
    index: u64,
    stamp_ns: i64,
) -> Result<Frame, SourceError> {
    let t0 = Instant::now();
    let img = image::load_from_memory(bytes)
        .map_err(|e| SourceError::Decode {
            path: what.to_string(),
            detail: e.to_string(),
        })?
        .into_rgb8();
    let (width, height) = img.dimensions();
    Ok(Frame {
        index,
        stamp_ns,
        width,
        height,
        rgb: img.into_raw(),
        decode_ns: t0.elapsed().as_nanos() as u64,
    })
}

/// Image files of a directory in file-name order.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let rd = std::fs::read_dir(dir).map_err(|e| SourceError::Io {
        what: "read dir",
        path: dir.display().to_string(),
        detail: e.to_string(),
    })?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .map(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
                .unwrap_or(false)
        })
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(SourceError::Config(format!(
            "no .jpg/.jpeg/.png files in {}",
            dir.display()
        )));
    }
    Ok(v)
}

/// Capture thread handle.
#[derive(Debug)]
pub struct Capture {
    /// Mailbox the frames arrive in.
    pub mailbox: Arc<Mailbox>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<(), SourceError>>>,
}

impl Capture {
    /// Asks the capture thread to stop.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
        self.mailbox.close();
    }

    /// Waits for the capture thread and returns its result.
    pub fn join(mut self) -> Result<(), SourceError> {
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(SourceError::Config("capture thread panicked".into())),
            None => Ok(()),
        }
    }
}

/// Starts capturing from `cfg` on a thread. Setup errors (missing ffmpeg, empty directory,
/// unreadable file) are reported here, before the thread starts.
pub fn start(cfg: &SourceConfig) -> Result<Capture, SourceError> {
    let mailbox = Mailbox::new();
    let stop = Arc::new(AtomicBool::new(false));
    let (mb, st) = (mailbox.clone(), stop.clone());
    let body: Box<dyn FnOnce() -> Result<(), SourceError> + Send> = match cfg.clone() {
        SourceConfig::Directory {
            path,
            fps,
            realtime,
            repeat,
            clock,
        } => {
            let files = list_images(&path)?;
            if let Some(f) = fps
                && !(f > 0.0 && f.is_finite())
            {
                return Err(SourceError::Config(format!("fps must be > 0, got {f}")));
            }
            let timing = DirTiming {
                fps,
                realtime,
                clock,
            };
            Box::new(move || run_directory(files, timing, repeat.max(1), &mb, &st))
        }
        SourceConfig::Ffmpeg {
            url,
            width,
            height,
            realtime,
        } => {
            let (w, h, fps) = match (width, height) {
                (Some(w), Some(h)) if w > 0 && h > 0 => (w, h, probe(&url).ok().and_then(|p| p.2)),
                (None, None) => probe(&url)?,
                _ => {
                    return Err(SourceError::Config(
                        "give both width and height, or neither".into(),
                    ));
                }
            };
            let child = spawn_ffmpeg(&url, width.zip(height), realtime)?;
            let live = realtime || is_live(&url);
            Box::new(move || run_ffmpeg(child, w, h, fps, live, &mb, &st))
        }
        SourceConfig::Mcap { path, topic } => {
            let bytes = std::fs::read(&path).map_err(|e| SourceError::Io {
                what: "read",
                path: path.display().to_string(),
                detail: e.to_string(),
            })?;
            Box::new(move || run_mcap(&bytes, &topic, &mb, &st))
        }
    };
    let mb2 = mailbox.clone();
    let thread = std::thread::Builder::new()
        .name("sarmap-capture".into())
        .spawn(move || {
            let r = body();
            mb2.close();
            r
        })
        .map_err(|e| SourceError::Config(format!("spawn capture thread: {e}")))?;
    Ok(Capture {
        mailbox,
        stop,
        thread: Some(thread),
    })
}

/// How a directory source paces and stamps its frames.
#[derive(Debug, Clone, Copy)]
struct DirTiming {
    fps: Option<f64>,
    realtime: bool,
    clock: FrameClock,
}

impl DirTiming {
    /// The stamp of frame `index` read from `file`, given the capture's start stamp.
    fn stamp(&self, start_ns: i64, index: u64, file: &Path) -> i64 {
        match (self.clock, self.fps) {
            (FrameClock::File, None) => mtime_ns(file).unwrap_or_else(now_ns),
            (FrameClock::Capture, Some(_)) if self.realtime => now_ns(),
            (FrameClock::Capture, None) => now_ns(),
            (_, Some(f)) => start_ns + (index as f64 * 1e9 / f) as i64,
        }
    }
}

fn run_directory(
    files: Vec<PathBuf>,
    timing: DirTiming,
    repeat: u32,
    mb: &Mailbox,
    stop: &AtomicBool,
) -> Result<(), SourceError> {
    let DirTiming { fps, realtime, .. } = timing;
    let start_ns = match timing.clock {
        FrameClock::File => files.first().and_then(|p| mtime_ns(p)),
        FrameClock::Capture => None,
    }
    .unwrap_or_else(now_ns);
    let t0 = Instant::now();
    let mut index = 0u64;
    for _ in 0..repeat {
        for p in &files {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            if let (Some(f), true) = (fps, realtime) {
                let due = Duration::from_secs_f64(index as f64 / f);
                if let Some(wait) = due.checked_sub(t0.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            let bytes = std::fs::read(p).map_err(|e| SourceError::Io {
                what: "read",
                path: p.display().to_string(),
                detail: e.to_string(),
            })?;
            // Stamped after the pacing wait, when the frame is "captured".
            let stamp = timing.stamp(start_ns, index, p);
            match decode_image(&bytes, &p.display().to_string(), index, stamp) {
                Ok(f) => mb.put(f, !realtime),
                Err(e) => {
                    mb.note_undecodable();
                    tracing::warn!(error = %e, "skipping undecodable image");
                }
            }
            index += 1;
        }
    }
    Ok(())
}

fn is_live(url: &str) -> bool {
    let u = url.to_ascii_lowercase();
    [
        "rtsp://", "rtsps://", "rtmp://", "udp://", "tcp://", "srt://", "http://", "https://",
    ]
    .iter()
    .any(|p| u.starts_with(p))
        || u.starts_with("/dev/video")
}

fn input_args(url: &str) -> Vec<String> {
    let mut a = Vec::new();
    if url.to_ascii_lowercase().starts_with("rtsp") {
        // TCP keeps frames whole over lossy WiFi (UDP loses slices and smears them).
        a.extend(["-rtsp_transport".into(), "tcp".into()]);
    }
    if url.starts_with("/dev/video") {
        a.extend(["-f".into(), "v4l2".into()]);
    }
    a.extend(["-i".into(), url.to_string()]);
    a
}

/// `(width, height, fps)` of the first video stream, by `ffprobe`.
pub fn probe(url: &str) -> Result<(u32, u32, Option<f64>), SourceError> {
    let mut cmd = Command::new("ffprobe");
    cmd.args([
        "-v",
        "error",
        "-select_streams",
        "v:0",
        "-show_entries",
        "stream=width,height,avg_frame_rate",
        "-of",
        "csv=p=0",
    ]);
    if url.to_ascii_lowercase().starts_with("rtsp") {
        cmd.args(["-rtsp_transport", "tcp"]);
    }
    let out = cmd.arg(url).output().map_err(|e| SourceError::NoFfmpeg {
        tool: "ffprobe",
        detail: e.to_string(),
    })?;
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().next().unwrap_or("");
    let f: Vec<&str> = line.split(',').map(str::trim).collect();
    let bad = || SourceError::Io {
        what: "ffprobe",
        path: url.to_string(),
        detail: format!(
            "no video stream size in {line:?}; stderr: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ),
    };
    let w: u32 = f.first().and_then(|s| s.parse().ok()).ok_or_else(bad)?;
    let h: u32 = f.get(1).and_then(|s| s.parse().ok()).ok_or_else(bad)?;
    let fps = f.get(2).and_then(|s| {
        let (n, d) = s.split_once('/')?;
        let (n, d): (f64, f64) = (n.parse().ok()?, d.parse().ok()?);
        (d > 0.0 && n > 0.0).then_some(n / d)
    });
    Ok((w, h, fps))
}

fn spawn_ffmpeg(
    url: &str,
    scale: Option<(u32, u32)>,
    realtime: bool,
) -> Result<std::process::Child, SourceError> {
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-hide_banner", "-loglevel", "error", "-nostdin"]);
    if realtime {
        cmd.arg("-re");
    }
    cmd.args(input_args(url));
    if let Some((w, h)) = scale {
        cmd.args(["-vf", &format!("scale={w}:{h}")]);
    }
    cmd.args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"]);
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .stdin(Stdio::null());
    cmd.spawn().map_err(|e| SourceError::NoFfmpeg {
        tool: "ffmpeg",
        detail: e.to_string(),
    })
}

fn run_ffmpeg(
    mut child: std::process::Child,
    w: u32,
    h: u32,
    fps: Option<f64>,
    live: bool,
    mb: &Mailbox,
    stop: &AtomicBool,
) -> Result<(), SourceError> {
    let size = w as usize * h as usize * 3;
    let mut stdout = child
        .stdout
        .take()
        .ok_or_else(|| SourceError::Config("ffmpeg stdout not piped".into()))?;
    let start_ns = now_ns();
    let mut index = 0u64;
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        let mut buf = vec![0u8; size];
        let t0 = Instant::now();
        match stdout.read_exact(&mut buf) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break Ok(()),
            Err(e) => {
                break Err(SourceError::Io {
                    what: "read ffmpeg output",
                    path: String::new(),
                    detail: e.to_string(),
                });
            }
        }
        // Live streams: the arrival time is the best capture time we have. Files: nominal rate.
        let stamp = match (live, fps) {
            (false, Some(f)) => start_ns + (index as f64 * 1e9 / f) as i64,
            _ => now_ns(),
        };
        mb.put(
            Frame {
                index,
                stamp_ns: stamp,
                width: w,
                height: h,
                rgb: buf,
                decode_ns: t0.elapsed().as_nanos() as u64,
            },
            !live,
        );
        index += 1;
    };
    let _ = child.kill();
    let _ = child.wait();
    result
}

/// Finds an embedded JPEG or PNG in a message payload (raw image bytes, or a ROS
/// `sensor_msgs/CompressedImage` in CDR/ROS1 serialisation, whose `data` field ends the message).
pub fn find_image(payload: &[u8]) -> Option<&[u8]> {
    const JPEG: &[u8] = &[0xFF, 0xD8, 0xFF];
    const PNG: &[u8] = &[0x89, b'P', b'N', b'G'];
    let pos = payload
        .windows(3)
        .position(|w| w == JPEG)
        .or_else(|| payload.windows(4).position(|w| w == PNG))?;
    Some(&payload[pos..])
}

fn run_mcap(bytes: &[u8], topic: &str, mb: &Mailbox, stop: &AtomicBool) -> Result<(), SourceError> {
    let stream = mcap::MessageStream::new(bytes).map_err(|e| SourceError::Decode {
        path: "mcap".into(),
        detail: e.to_string(),
    })?;
    let mut index = 0u64;
    let mut seen = false;
    for m in stream {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let m = m.map_err(|e| SourceError::Decode {
            path: "mcap".into(),
            detail: e.to_string(),
        })?;
        if m.channel.topic != topic {
            continue;
        }
        seen = true;
        let Some(img) = find_image(&m.data) else {
            tracing::warn!(topic, "mcap message without JPEG/PNG payload skipped");
            continue;
        };
        match decode_image(img, topic, index, m.log_time as i64) {
            Ok(f) => mb.put(f, true),
            Err(e) => {
                mb.note_undecodable();
                tracing::warn!(error = %e, "skipping undecodable mcap image");
            }
        }
        index += 1;
    }
    if !seen {
        return Err(SourceError::Config(format!(
            "no messages on topic {topic:?} in the mcap file"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn frame(i: u64) -> Frame {
        Frame {
            index: i,
            stamp_ns: i as i64,
            width: 1,
            height: 1,
            rgb: vec![0; 3],
            decode_ns: 0,
        }
    }

    #[test]
    fn mailbox_keeps_newest_and_counts_drops() {
        let mb = Mailbox::new();
        for i in 0..5 {
            mb.put(frame(i), false);
        }
        mb.close();
        assert_eq!(mb.take().unwrap().index, 4);
        assert!(mb.take().is_none());
        assert_eq!((mb.dropped(), mb.captured()), (4, 5));
    }

    #[test]
    fn lossless_mailbox_waits_for_the_consumer() {
        let mb = Mailbox::new();
        let p = mb.clone();
        let t = std::thread::spawn(move || {
            for i in 0..50 {
                p.put(frame(i), true);
            }
            p.close();
        });
        let mut got = Vec::new();
        while let Some(f) = mb.take() {
            got.push(f.index);
        }
        t.join().unwrap();
        assert_eq!(got, (0..50).collect::<Vec<_>>());
        assert_eq!(mb.dropped(), 0);
    }

    /// Stamps of every frame a directory source yields with `clock`, for files last modified
    /// on 2020-01-01.
    fn stamps(clock: FrameClock, fps: Option<f64>) -> Vec<i64> {
        let dir = tempfile::tempdir().unwrap();
        let old = UNIX_EPOCH + Duration::from_secs(1_577_836_800);
        for i in 0..3 {
            let p = dir.path().join(format!("{i}.png"));
            image::RgbImage::new(2, 2).save(&p).unwrap();
            std::fs::File::options()
                .write(true)
                .open(&p)
                .unwrap()
                .set_modified(old + Duration::from_secs(i))
                .unwrap();
        }
        let cap = start(&SourceConfig::Directory {
            path: dir.path().into(),
            fps,
            realtime: false,
            repeat: 1,
            clock,
        })
        .unwrap();
        let mut got = Vec::new();
        while let Some(f) = cap.mailbox.take() {
            got.push(f.stamp_ns);
        }
        cap.join().unwrap();
        got
    }

    #[test]
    fn directory_stamps_come_from_the_files_or_the_capture_clock() {
        let old_ns = 1_577_836_800_000_000_000i64;
        assert_eq!(
            stamps(FrameClock::File, None),
            vec![old_ns, old_ns + 1_000_000_000, old_ns + 2_000_000_000]
        );
        assert_eq!(
            stamps(FrameClock::File, Some(10.0)),
            vec![old_ns, old_ns + 100_000_000, old_ns + 200_000_000]
        );
        let before = now_ns();
        let live = stamps(FrameClock::Capture, None);
        let paced = stamps(FrameClock::Capture, Some(10.0));
        let after = now_ns();
        assert_eq!(live.len(), 3);
        assert!(live.windows(2).all(|w| w[0] <= w[1]), "{live:?}");
        assert!(
            live.iter().all(|&t| (before..=after).contains(&t)),
            "{live:?}"
        );
        // Not paced in real time: the capture's start plus i / fps.
        assert!((before..=after).contains(&paced[0]), "{paced:?}");
        assert_eq!(paced[2] - paced[0], 200_000_000);
    }

    #[test]
    fn undecodable_files_are_skipped_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        image::RgbImage::new(4, 2)
            .save(dir.path().join("0.png"))
            .unwrap();
        // A truncated JPEG (valid start marker) and a text file named as an image.
        std::fs::write(dir.path().join("1.jpg"), [0xFF, 0xD8, 0xFF, 0xE0, 0, 16]).unwrap();
        std::fs::write(dir.path().join("2.png"), b"not a png").unwrap();
        image::RgbImage::new(2, 4)
            .save(dir.path().join("3.png"))
            .unwrap();
        let cap = start(&SourceConfig::Directory {
            path: dir.path().into(),
            fps: None,
            realtime: false,
            repeat: 1,
            clock: FrameClock::File,
        })
        .unwrap();
        let mut sizes = Vec::new();
        while let Some(f) = cap.mailbox.take() {
            sizes.push((f.index, f.width, f.height));
        }
        let mb = cap.mailbox.clone();
        cap.join().unwrap();
        // Good frames keep their position in the folder as their index.
        assert_eq!(sizes, vec![(0, 4, 2), (3, 2, 4)]);
        assert_eq!((mb.undecodable(), mb.captured(), mb.dropped()), (2, 2, 0));
    }

    #[test]
    fn finds_jpeg_inside_a_cdr_payload() {
        let mut p = vec![0, 1, 0, 0, 5, 0, 0, 0, b'j', b'p', b'e', b'g', 0];
        p.extend_from_slice(&[0xFF, 0xD8, 0xFF, 0xE0, 1, 2]);
        assert_eq!(find_image(&p).unwrap(), &[0xFF, 0xD8, 0xFF, 0xE0, 1, 2]);
        assert!(find_image(b"no image").is_none());
    }
}

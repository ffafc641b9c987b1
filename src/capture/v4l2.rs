//! Cameras through Video4Linux2 (the `v4l` crate for opening, capabilities and format
//! negotiation; the mmap ring is ours, see [`Ring`]).
//!
//! [`V4l2Source::open`] takes a [`CameraDevice`]: a path, or a bare `/dev/v4l/by-id`
//! name (stable across reboots and USB ports, unlike `/dev/videoN`). It checks the node
//! is a streaming capture device, sets the configured size and pixel format (it fails,
//! listing what the camera offers, rather than calibrate at a size the driver picked),
//! asks for the frame rate (best effort: externally triggered cameras often ignore it),
//! and streams through a few mmap buffers. Each frame is converted into the caller's
//! grey buffer: GREY and YUYV without allocating, MJPEG through zune-jpeg (which
//! allocates its decoding buffers per frame).
//!
//! Time stamps: the driver's buffer time stamp, when the buffer says it is on
//! CLOCK_MONOTONIC (`V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`, what every current driver sets);
//! otherwise the host's CLOCK_MONOTONIC when the frame was dequeued (later by the
//! transfer time). `V4L2_BUF_FLAG_TSTAMP_SRC_SOE` says the stamp is the start of the
//! exposure; without it (UVC, most USB cameras) it is the end of the frame: a constant
//! delay the time synchroniser has to absorb. [`V4l2Source::clock`] reports which.
//!
//! A camera that is unplugged makes `next_frame` return [`CaptureError::Disconnected`];
//! [`Reconnecting`] reopens it every so often until it is back.

use super::{CaptureError, FrameBuf, FrameMeta, FrameSource};
use crate::config::{CameraDevice, PixelFormat};
use std::fmt::Write as _;
use std::io;
use std::os::raw::{c_int, c_void};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use v4l::capability::Flags as Caps;
use v4l::format::FourCC;
use v4l::frameinterval::FrameIntervalEnum;
use v4l::framesize::FrameSizeEnum;
use v4l::v4l_sys::{v4l2_buffer, v4l2_requestbuffers};
use v4l::video::Capture;
use v4l::{Device, Format, Fraction};
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

/// mmap buffers asked of the driver: enough to ride out a late reader for a frame or
/// two, few enough that a frame is not stale when read.
pub const BUFFERS: u32 = 4;

const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
const MEMORY_MMAP: u32 = 1;
const BUF_FLAG_ERROR: u32 = 0x0000_0040;
const BUF_FLAG_TIMESTAMP_MASK: u32 = 0x0000_e000;
const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
const BUF_FLAG_TSTAMP_SRC_SOE: u32 = 0x0001_0000;

/// Where a source's time stamps come from (known after the first frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clock {
    /// The driver's CLOCK_MONOTONIC stamp; `start_of_exposure` false: end of frame.
    Driver { start_of_exposure: bool },
    /// The driver's stamp is on another clock: host CLOCK_MONOTONIC at dequeue.
    HostAtDequeue,
}

/// What was agreed with the driver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Negotiated {
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
    /// Bytes per line (≥ width × bytes per pixel; 0 for MJPEG).
    pub stride: u32,
    /// The frame rate the driver accepted, if it takes one.
    pub fps: Option<f64>,
}

/// A V4L2 camera; implements [`FrameSource`].
pub struct V4l2Source {
    // the ring unmaps before the device closes its descriptor: field order matters
    ring: Ring,
    /// Owns the descriptor the ring streams from.
    _dev: Device,
    name: String,
    negotiated: Negotiated,
    converter: Converter,
    clock: Option<Clock>,
}

impl V4l2Source {
    /// Opens, checks, negotiates and starts streaming.
    pub fn open(cam: &CameraDevice) -> Result<V4l2Source, CaptureError> {
        let path = cam.device_path();
        let (dev, _) = open_device(&path)?;
        let negotiated = negotiate(&dev, &path, cam)?;
        let ring = Ring::start(dev.handle().fd(), BUFFERS)
            .map_err(|e| os_error(&path, "cannot start mmap streaming", e))?;
        Ok(V4l2Source {
            ring,
            _dev: dev,
            name: path.display().to_string(),
            negotiated,
            converter: Converter::default(),
            clock: None,
        })
    }

    pub fn negotiated(&self) -> &Negotiated {
        &self.negotiated
    }

    /// The time stamps' source, once a frame came.
    pub fn clock(&self) -> Option<Clock> {
        self.clock
    }

    fn meta(&mut self, b: &v4l2_buffer) -> FrameMeta {
        let monotonic = b.flags & BUF_FLAG_TIMESTAMP_MASK == BUF_FLAG_TIMESTAMP_MONOTONIC;
        let clock = if monotonic {
            Clock::Driver {
                start_of_exposure: b.flags & BUF_FLAG_TSTAMP_SRC_SOE != 0,
            }
        } else {
            Clock::HostAtDequeue
        };
        self.clock = Some(clock);
        // time_t and suseconds_t are narrower on 32-bit targets
        #[allow(clippy::unnecessary_cast)]
        let t_mono_ns = match clock {
            Clock::Driver { .. } => {
                timeval_ns(b.timestamp.tv_sec as i64, b.timestamp.tv_usec as i64)
            }
            Clock::HostAtDequeue => super::synthetic::monotonic_ns(),
        };
        FrameMeta {
            sequence: b.sequence,
            t_mono_ns,
            width: self.negotiated.width,
            height: self.negotiated.height,
        }
    }
}

impl FrameSource for V4l2Source {
    /// A frame that cannot be converted (a corrupt MJPEG frame) is an `Other` error for
    /// that frame only: the stream goes on, the next call gets the next frame.
    fn next_frame(
        &mut self,
        buf: &mut FrameBuf,
        timeout: Duration,
    ) -> Result<FrameMeta, CaptureError> {
        let deadline = Instant::now() + timeout;
        loop {
            let b = match self.ring.dequeue(deadline) {
                Ok(Some(b)) => b,
                Ok(None) => return Err(CaptureError::Timeout),
                Err(e) => return Err(stream_error(&self.name, e)),
            };
            // before converting: a host time stamp is taken as early as can be
            let meta = self.meta(&b);
            let n = &self.negotiated;
            let converted = if b.flags & BUF_FLAG_ERROR != 0 {
                None // the driver says the frame is corrupt: wait for the next
            } else {
                let bytes = self.ring.bytes(&b);
                Some(
                    self.converter
                        .convert(n.format, n.width, n.height, n.stride, bytes, buf),
                )
            };
            self.ring
                .queue(b.index)
                .map_err(|e| stream_error(&self.name, e))?;
            match converted {
                Some(Ok(())) => return Ok(meta),
                Some(Err(e)) => return Err(CaptureError::Other(format!("{}: {e}", self.name))),
                None => continue,
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

/// CLOCK_MONOTONIC seconds and microseconds → ns (negative parts clamp to 0).
pub fn timeval_ns(sec: i64, usec: i64) -> u64 {
    (sec.max(0) as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(usec.max(0) as u64 * 1000)
}

/// The device path of a `device` setting: a path as it is, a bare name under
/// `/dev/v4l/by-id`.
pub fn device_path(device: &str) -> PathBuf {
    CameraDevice {
        device: device.into(),
        ..CameraDevice::default()
    }
    .device_path()
}

// ---------------------------------------------------------------------------------
// Opening and negotiating

fn open_device(path: &Path) -> Result<(Device, v4l::Capabilities), CaptureError> {
    let shown = path.display();
    let meta = std::fs::metadata(path).map_err(|e| os_error(path, "cannot open", e))?;
    if !std::os::unix::fs::FileTypeExt::is_char_device(&meta.file_type()) {
        return Err(not_video(path, "it is not a device node"));
    }
    if path.as_os_str().as_encoded_bytes().contains(&0) {
        return Err(CaptureError::Other(format!(
            "{shown}: a path cannot hold a NUL byte"
        )));
    }
    let dev = Device::with_path(path).map_err(|e| os_error(path, "cannot open", e))?;
    let caps = dev.query_caps().map_err(|e| match e.raw_os_error() {
        Some(libc::ENOTTY) | Some(libc::EINVAL) => not_video(path, "VIDIOC_QUERYCAP is refused"),
        _ => os_error(path, "cannot query the capabilities", e),
    })?;
    if !caps.capabilities.contains(Caps::VIDEO_CAPTURE) {
        let hint = if caps.capabilities.contains(Caps::VIDEO_CAPTURE_MPLANE) {
            " (multi-planar capture is not supported)"
        } else if caps.capabilities.contains(Caps::META_CAPTURE) {
            " (a metadata node: UVC cameras have one next to the video node; use the other)"
        } else {
            ""
        };
        return Err(CaptureError::Other(format!(
            "{shown} ({} {}) is not a video capture device{hint}: it offers {}",
            caps.driver, caps.card, caps.capabilities
        )));
    }
    if !caps.capabilities.contains(Caps::STREAMING) {
        return Err(CaptureError::Other(format!(
            "{shown} ({}) does not stream (no mmap I/O): it offers {}",
            caps.card, caps.capabilities
        )));
    }
    Ok((dev, caps))
}

fn fourcc(f: PixelFormat) -> FourCC {
    FourCC::new(match f {
        PixelFormat::Grey => b"GREY",
        PixelFormat::Yuyv => b"YUYV",
        PixelFormat::Mjpeg => b"MJPG",
    })
}

fn negotiate(dev: &Device, path: &Path, cam: &CameraDevice) -> Result<Negotiated, CaptureError> {
    let want = fourcc(cam.pixel_format);
    let offered = dev
        .enum_formats()
        .map_err(|e| os_error(path, "cannot list the pixel formats", e))?;
    if !offered.iter().any(|d| d.fourcc == want) {
        let list: Vec<String> = offered
            .iter()
            .map(|d| format!("{} ({})", d.fourcc, d.description))
            .collect();
        return Err(CaptureError::Other(format!(
            "{} does not offer pixel_format {}; it offers {}: set pixel_format to one srecal reads (GREY, YUYV, MJPEG) among them",
            path.display(),
            cam.pixel_format,
            if list.is_empty() {
                "none".into()
            } else {
                list.join(", ")
            }
        )));
    }
    let got = dev
        .set_format(&Format::new(cam.width, cam.height, want))
        .map_err(|e| os_error(path, "cannot set the format", e))?;
    if got.fourcc != want || (got.width, got.height) != (cam.width, cam.height) {
        return Err(CaptureError::Other(format!(
            "{} gives {}×{} {} when asked for {}×{} {}; its {} sizes: {} (`srecal probe-camera {}` lists all)",
            path.display(),
            got.width,
            got.height,
            got.fourcc,
            cam.width,
            cam.height,
            cam.pixel_format,
            want,
            sizes_text(dev, want),
            path.display()
        )));
    }
    let per_pixel = if cam.pixel_format == PixelFormat::Yuyv {
        2
    } else {
        1
    };
    if cam.pixel_format != PixelFormat::Mjpeg && got.stride < cam.width * per_pixel {
        return Err(CaptureError::Other(format!(
            "{}: the driver reports {} bytes per line for a {}-pixel {} line",
            path.display(),
            got.stride,
            cam.width,
            cam.pixel_format
        )));
    }
    Ok(Negotiated {
        width: got.width,
        height: got.height,
        format: cam.pixel_format,
        stride: got.stride,
        fps: set_fps(dev, cam.fps),
    })
}

/// Best effort: `None` when the driver does not take a frame interval.
fn set_fps(dev: &Device, fps: f64) -> Option<f64> {
    let interval = Fraction::new(1000, (fps * 1000.0).round().max(1.0) as u32);
    let got = dev
        .set_params(&v4l::video::capture::Parameters::new(interval))
        .ok()?;
    let (n, d) = (got.interval.numerator, got.interval.denominator);
    (n > 0).then(|| d as f64 / n as f64)
}

fn sizes_text(dev: &Device, f: FourCC) -> String {
    let Ok(sizes) = dev.enum_framesizes(f) else {
        return "unknown".into();
    };
    let list: Vec<String> = sizes
        .iter()
        .map(|s| match &s.size {
            FrameSizeEnum::Discrete(d) => format!("{}×{}", d.width, d.height),
            FrameSizeEnum::Stepwise(s) => format!(
                "{}..{} (step {}) × {}..{} (step {})",
                s.min_width, s.max_width, s.step_width, s.min_height, s.max_height, s.step_height
            ),
        })
        .collect();
    list.join(", ")
}

/// The error for a failed system call on `path`, saying what to do.
fn os_error(path: &Path, what: &str, e: io::Error) -> CaptureError {
    let p = path.display();
    let msg = match e.raw_os_error() {
        Some(libc::ENOENT) => {
            format!("no such camera {p}: check `ls /dev/v4l/by-id` and the cable")
        }
        Some(libc::EACCES) | Some(libc::EPERM) => format!(
            "permission denied on {p}: add the user to the `video` group (`sudo usermod -aG video $USER`, then log in again)"
        ),
        Some(libc::EBUSY) => {
            format!("{p} is busy: another program streams from it (`fuser -v {p}` names it)")
        }
        Some(libc::ENODEV) | Some(libc::ENXIO) => {
            format!("no such camera {p}: the node exists but its device is gone; check the cable")
        }
        Some(libc::EISDIR) | Some(libc::ENOTTY) => return not_video(path, "it is not a device"),
        _ => format!("{p}: {what}: {e}"),
    };
    CaptureError::Other(msg)
}

fn not_video(path: &Path, why: &str) -> CaptureError {
    CaptureError::Other(format!(
        "{} is not a video device ({why}): set the camera to /dev/videoN or a /dev/v4l/by-id name (`v4l2-ctl --list-devices`)",
        path.display()
    ))
}

/// An error while streaming: a vanished device is [`CaptureError::Disconnected`].
fn stream_error(name: &str, e: io::Error) -> CaptureError {
    match e.raw_os_error() {
        Some(libc::ENODEV) | Some(libc::ENXIO) | Some(libc::EIO) | Some(libc::EPIPE) => {
            CaptureError::Disconnected(format!("{name}: {e}"))
        }
        _ => CaptureError::Other(format!("{name}: streaming failed: {e}")),
    }
}

// ---------------------------------------------------------------------------------
// The mmap ring

/// Driver buffers mapped into our memory. Every buffer is queued except while one frame
/// is being converted, so a timeout or an error never leaves one out of the ring (the
/// v4l crate's own stream re-queues a buffer it never got back after a timeout, and
/// panics when dropped on an error).
struct Ring {
    fd: c_int,
    maps: Vec<(*mut c_void, usize)>,
}

// SAFETY: the mappings belong to this ring alone; moving it to another thread moves
// their only user.
unsafe impl Send for Ring {}

impl Ring {
    fn start(fd: c_int, count: u32) -> io::Result<Ring> {
        let mut req = v4l2_requestbuffers {
            count,
            type_: BUF_TYPE_VIDEO_CAPTURE,
            memory: MEMORY_MMAP,
            // SAFETY: a plain C struct, all zero is valid
            ..unsafe { std::mem::zeroed() }
        };
        // SAFETY: `req` is the struct VIDIOC_REQBUFS reads and writes
        unsafe { ioctl(fd, v4l::v4l2::vidioc::VIDIOC_REQBUFS, &mut req)? };
        if req.count == 0 {
            return Err(io::Error::other("the driver gave no mmap buffers"));
        }
        let mut ring = Ring {
            fd,
            maps: Vec::new(),
        };
        for index in 0..req.count {
            let mut b = ring.desc(index);
            // SAFETY: `b` is the struct VIDIOC_QUERYBUF reads and writes
            unsafe { ioctl(fd, v4l::v4l2::vidioc::VIDIOC_QUERYBUF, &mut b)? };
            // SAFETY: maps the driver's buffer `index` at the offset it gave; unmapped in Drop
            let p = unsafe {
                v4l::v4l2::mmap(
                    std::ptr::null_mut(),
                    b.length as usize,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    fd,
                    b.m.offset as libc::off_t,
                )?
            };
            ring.maps.push((p, b.length as usize));
        }
        for index in 0..req.count {
            ring.queue(index)?;
        }
        let mut typ = BUF_TYPE_VIDEO_CAPTURE as c_int;
        // SAFETY: VIDIOC_STREAMON reads the buffer type
        unsafe { ioctl(fd, v4l::v4l2::vidioc::VIDIOC_STREAMON, &mut typ)? };
        Ok(ring)
    }

    fn desc(&self, index: u32) -> v4l2_buffer {
        v4l2_buffer {
            index,
            type_: BUF_TYPE_VIDEO_CAPTURE,
            memory: MEMORY_MMAP,
            // SAFETY: a plain C struct, all zero is valid
            ..unsafe { std::mem::zeroed() }
        }
    }

    fn queue(&self, index: u32) -> io::Result<()> {
        let mut b = self.desc(index);
        // SAFETY: `b` is the struct VIDIOC_QBUF reads and writes
        unsafe { ioctl(self.fd, v4l::v4l2::vidioc::VIDIOC_QBUF, &mut b) }
    }

    /// The next filled buffer, or `None` at the deadline.
    fn dequeue(&self, deadline: Instant) -> io::Result<Option<v4l2_buffer>> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let mut pfd = libc::pollfd {
                fd: self.fd,
                events: libc::POLLIN,
                revents: 0,
            };
            let ms = left.as_micros().div_ceil(1000).min(i32::MAX as u128) as c_int;
            // SAFETY: one valid pollfd
            let r = unsafe { libc::poll(&mut pfd, 1, ms) };
            if r < 0 {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(e);
            }
            if r == 0 {
                return Ok(None);
            }
            let mut b = self.desc(0);
            // SAFETY: `b` is the struct VIDIOC_DQBUF reads and writes
            match unsafe { ioctl(self.fd, v4l::v4l2::vidioc::VIDIOC_DQBUF, &mut b) } {
                Ok(()) if (b.index as usize) < self.maps.len() => return Ok(Some(b)),
                Ok(()) => return Err(io::Error::other("the driver returned an unknown buffer")),
                Err(e) if e.raw_os_error() == Some(libc::EAGAIN) => {
                    if Instant::now() >= deadline {
                        return Ok(None);
                    }
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// The filled part of a dequeued buffer.
    fn bytes(&self, b: &v4l2_buffer) -> &[u8] {
        let (p, len) = self.maps[b.index as usize];
        let used = if b.bytesused == 0 {
            len
        } else {
            (b.bytesused as usize).min(len)
        };
        // SAFETY: `p` maps `len` bytes for the ring's lifetime; the buffer is dequeued,
        // so the driver does not write it until it is queued again
        unsafe { std::slice::from_raw_parts(p as *const u8, used) }
    }
}

impl Drop for Ring {
    fn drop(&mut self) {
        // errors ignored: an unplugged device refuses all of this, and nothing is left
        // to do about it
        let mut typ = BUF_TYPE_VIDEO_CAPTURE as c_int;
        // SAFETY: as in `start`
        let _ = unsafe { ioctl(self.fd, v4l::v4l2::vidioc::VIDIOC_STREAMOFF, &mut typ) };
        for &(p, len) in &self.maps {
            // SAFETY: mapped in `start`, unmapped once
            let _ = unsafe { v4l::v4l2::munmap(p, len) };
        }
        let mut req = v4l2_requestbuffers {
            count: 0,
            type_: BUF_TYPE_VIDEO_CAPTURE,
            memory: MEMORY_MMAP,
            // SAFETY: a plain C struct, all zero is valid
            ..unsafe { std::mem::zeroed() }
        };
        // SAFETY: as in `start`
        let _ = unsafe { ioctl(self.fd, v4l::v4l2::vidioc::VIDIOC_REQBUFS, &mut req) };
    }
}

/// `v4l::v4l2::ioctl` with a typed argument, retried on EINTR.
///
/// # Safety
/// `arg` must be the type `request` reads or writes.
unsafe fn ioctl<T>(
    fd: c_int,
    request: v4l::v4l2::vidioc::_IOC_TYPE,
    arg: &mut T,
) -> io::Result<()> {
    loop {
        // SAFETY: the caller's contract
        match unsafe { v4l::v4l2::ioctl(fd, request, arg as *mut T as *mut c_void) } {
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            r => return r,
        }
    }
}

// ---------------------------------------------------------------------------------
// Pixel formats → grey

/// Converts camera frames into grey [`FrameBuf`]s; keeps its scratch space between
/// frames.
#[derive(Default)]
pub struct Converter {
    scratch: Vec<u8>,
}

impl Converter {
    /// Writes the grey image of `bytes` (a `format` frame, `stride` bytes per line) into
    /// `buf`, resized to `width × height`.
    pub fn convert(
        &mut self,
        format: PixelFormat,
        width: u32,
        height: u32,
        stride: u32,
        bytes: &[u8],
        buf: &mut FrameBuf,
    ) -> Result<(), String> {
        buf.resize(width, height);
        let (w, h, s) = (width as usize, height as usize, stride as usize);
        let per_pixel = match format {
            PixelFormat::Grey => 1,
            PixelFormat::Yuyv => 2,
            PixelFormat::Mjpeg => return self.mjpeg(bytes, buf),
        };
        let need = if h == 0 {
            0
        } else {
            s * (h - 1) + w * per_pixel
        };
        if s < w * per_pixel || bytes.len() < need {
            return Err(format!(
                "short {format} frame: {} bytes for {width}×{height} at {stride} bytes a line",
                bytes.len()
            ));
        }
        for (y, out) in buf.data.chunks_exact_mut(w.max(1)).enumerate().take(h) {
            let line = &bytes[y * s..];
            match format {
                PixelFormat::Grey => out.copy_from_slice(&line[..w]),
                // Y0 U Y1 V: the luma is every other byte
                _ => out
                    .iter_mut()
                    .zip(line.iter().step_by(2))
                    .for_each(|(o, &y)| *o = y),
            }
        }
        Ok(())
    }

    fn mjpeg(&mut self, bytes: &[u8], buf: &mut FrameBuf) -> Result<(), String> {
        let jpeg = if has_huffman_tables(bytes) {
            bytes
        } else {
            // UVC cameras leave out the (standard) Huffman tables; zune-jpeg supplies
            // them for a frame marked as AVI1 Motion-JPEG
            self.scratch.clear();
            self.scratch.extend_from_slice(&bytes[..2.min(bytes.len())]);
            self.scratch
                .extend_from_slice(&[0xff, 0xe0, 0, 7, b'A', b'V', b'I', b'1', 0]);
            self.scratch
                .extend_from_slice(bytes.get(2..).unwrap_or_default());
            &self.scratch
        };
        let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::Luma);
        let mut d = JpegDecoder::new_with_options(ZCursor::new(jpeg), options);
        d.decode_headers()
            .map_err(|e| format!("bad MJPEG frame: {e:?}"))?;
        let (w, h) = d.dimensions().unwrap_or((0, 0));
        if (w as u32, h as u32) != (buf.width, buf.height) {
            return Err(format!(
                "MJPEG frame is {w}×{h}, the negotiated size {}×{}",
                buf.width, buf.height
            ));
        }
        d.decode_into(&mut buf.data)
            .map_err(|e| format!("bad MJPEG frame: {e:?}"))
    }
}

/// Whether a JPEG has a DHT segment before its first scan.
fn has_huffman_tables(jpeg: &[u8]) -> bool {
    let mut i = 2; // after SOI
    while i + 4 <= jpeg.len() && jpeg[i] == 0xff {
        match jpeg[i + 1] {
            0xc4 => return true,
            0xda => return false, // start of scan
            0xff => i += 1,       // fill byte
            _ => i += 2 + u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize,
        }
    }
    false
}

// ---------------------------------------------------------------------------------
// Reconnecting

/// A source that comes back: when it is disconnected (or cannot be opened), `open` is
/// retried every `retry_every` until it succeeds; meanwhile `next_frame` returns
/// [`CaptureError::Disconnected`] with the last reason once its timeout has run out.
pub struct Reconnecting<S, F> {
    open: F,
    source: Option<S>,
    retry_every: Duration,
    next_try: Instant,
    name: String,
    last_error: String,
    opened: u64,
}

impl<S: FrameSource, F: FnMut() -> Result<S, CaptureError> + Send> Reconnecting<S, F> {
    /// Opens lazily, at the first `next_frame`.
    pub fn new(name: impl Into<String>, retry_every: Duration, open: F) -> Self {
        Reconnecting {
            open,
            source: None,
            retry_every: retry_every.max(Duration::from_millis(1)),
            next_try: Instant::now(),
            name: name.into(),
            last_error: "not opened yet".into(),
            opened: 0,
        }
    }

    /// Starts with `source`, opened by the caller (so that a wrong device fails at
    /// start-up with its reason instead of being retried for ever); `open` brings it back.
    pub fn with_source(source: S, retry_every: Duration, open: F) -> Self {
        let mut r = Self::new(source.name().to_string(), retry_every, open);
        r.source = Some(source);
        r.opened = 1;
        r
    }

    pub fn is_connected(&self) -> bool {
        self.source.is_some()
    }

    /// The open source, if connected.
    pub fn source(&self) -> Option<&S> {
        self.source.as_ref()
    }

    /// Successful opens after the first.
    pub fn reconnects(&self) -> u64 {
        self.opened.saturating_sub(1)
    }

    /// Why it is (or last was) disconnected.
    pub fn last_error(&self) -> &str {
        &self.last_error
    }

    fn try_open(&mut self, now: Instant) {
        self.next_try = now + self.retry_every;
        match (self.open)() {
            Ok(s) => {
                self.source = Some(s);
                self.opened += 1;
            }
            Err(e) => self.last_error = e.to_string(),
        }
    }
}

impl<S: FrameSource, F: FnMut() -> Result<S, CaptureError> + Send> FrameSource
    for Reconnecting<S, F>
{
    fn next_frame(
        &mut self,
        buf: &mut FrameBuf,
        timeout: Duration,
    ) -> Result<FrameMeta, CaptureError> {
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            if let Some(s) = self.source.as_mut() {
                match s.next_frame(buf, deadline.saturating_duration_since(now)) {
                    Err(CaptureError::Disconnected(why)) => {
                        self.last_error = why;
                        self.source = None;
                        self.next_try = now + self.retry_every;
                        continue;
                    }
                    r => return r,
                }
            }
            if now >= self.next_try {
                self.try_open(now);
                continue;
            }
            if self.next_try >= deadline {
                std::thread::sleep(deadline.saturating_duration_since(now));
                return Err(CaptureError::Disconnected(self.last_error.clone()));
            }
            std::thread::sleep(self.next_try - now);
        }
    }

    fn name(&self) -> &str {
        &self.name
    }
}

// ---------------------------------------------------------------------------------
// probe-camera

/// What a camera offers, as text: identity, capabilities, the current format, and every
/// pixel format with its sizes and frame rates.
pub fn probe(device: &str) -> Result<String, CaptureError> {
    let path = device_path(device);
    let (dev, caps) = open_device(&path)?;
    let mut s = String::new();
    let target = std::fs::canonicalize(&path).unwrap_or_else(|_| path.clone());
    let _ = writeln!(s, "device:       {} ({})", path.display(), target.display());
    let _ = writeln!(s, "card:         {}", caps.card);
    let _ = writeln!(
        s,
        "driver:       {} {}.{}.{}",
        caps.driver, caps.version.0, caps.version.1, caps.version.2
    );
    let _ = writeln!(s, "bus:          {}", caps.bus);
    let _ = writeln!(s, "capabilities: {}", caps.capabilities);
    if let Ok(f) = dev.format() {
        let _ = writeln!(
            s,
            "current:      {}×{} {} ({} bytes a line)",
            f.width, f.height, f.fourcc, f.stride
        );
    }
    let formats = dev
        .enum_formats()
        .map_err(|e| os_error(&path, "cannot list the pixel formats", e))?;
    for d in &formats {
        let usable = [PixelFormat::Grey, PixelFormat::Yuyv, PixelFormat::Mjpeg]
            .into_iter()
            .find(|&p| fourcc(p) == d.fourcc);
        let note = match usable {
            Some(p) => format!("pixel_format = \"{p}\""),
            None => "not read by srecal".into(),
        };
        let _ = writeln!(s, "format {} ({}): {note}", d.fourcc, d.description);
        for size in dev.enum_framesizes(d.fourcc).unwrap_or_default() {
            // a stepwise range is printed as one (its `to_discrete` could be millions)
            let line = match &size.size {
                FrameSizeEnum::Discrete(z) => format!(
                    "{}×{}: {}",
                    z.width,
                    z.height,
                    rates_text(&dev, d.fourcc, z.width, z.height)
                ),
                FrameSizeEnum::Stepwise(_) => size.size.to_string(),
            };
            let _ = writeln!(s, "  {line}");
        }
    }
    Ok(s)
}

fn rates_text(dev: &Device, f: FourCC, w: u32, h: u32) -> String {
    let Ok(list) = dev.enum_frameintervals(f, w, h) else {
        return "rates unknown".into();
    };
    let fps = |fr: &Fraction| fr.denominator as f64 / fr.numerator.max(1) as f64;
    let rates: Vec<String> = list
        .iter()
        .map(|i| match &i.interval {
            FrameIntervalEnum::Discrete(fr) => format!("{:.4} fps", fps(fr)),
            FrameIntervalEnum::Stepwise(st) => {
                format!("{:.4}..{:.4} fps", fps(&st.max), fps(&st.min))
            }
        })
        .collect();
    rates.join(", ")
}

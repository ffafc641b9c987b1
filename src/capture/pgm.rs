//! Binary 8-bit PGM (netpbm P5): the dataset folder's image format.
//!
//! A header `P5 <width> <height> <maxval>` (whitespace-separated, `#` comments to the
//! end of a line), one whitespace byte, then `width × height` bytes row by row. Only
//! maxval ≤ 255 is read (8-bit); the samples are kept as they are, not rescaled.

use super::FrameBuf;
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Larger images are refused before any allocation (a corrupt header must not ask for
/// gigabytes).
pub const MAX_SIDE: u32 = 1 << 15;

#[derive(Debug)]
pub struct PgmError {
    pub path: Option<PathBuf>,
    pub message: String,
}

impl fmt::Display for PgmError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.path {
            Some(p) => write!(f, "{}: {}", p.display(), self.message),
            None => f.write_str(&self.message),
        }
    }
}

impl std::error::Error for PgmError {}

fn err<T>(message: impl Into<String>) -> Result<T, PgmError> {
    Err(PgmError {
        path: None,
        message: message.into(),
    })
}

/// Decodes a P5 image into `buf` (resized; allocates only when it grows).
pub fn decode_into(bytes: &[u8], buf: &mut FrameBuf) -> Result<(), PgmError> {
    let (width, height, data) = parse(bytes)?;
    buf.resize(width, height);
    buf.data.copy_from_slice(data);
    Ok(())
}

/// Decodes a P5 image.
pub fn decode(bytes: &[u8]) -> Result<FrameBuf, PgmError> {
    let mut buf = FrameBuf::default();
    decode_into(bytes, &mut buf)?;
    Ok(buf)
}

/// Appends `buf` as a P5 image (maxval 255) to `out`.
pub fn encode(buf: &FrameBuf, out: &mut Vec<u8>) {
    // writing into a Vec cannot fail
    let _ = write!(out, "P5\n{} {}\n255\n", buf.width, buf.height);
    out.extend_from_slice(&buf.data);
}

/// Reads a P5 file into `buf`, with `file` as the reusable byte buffer: no allocation
/// once both have grown to the image size.
pub fn read_into(path: &Path, file: &mut Vec<u8>, buf: &mut FrameBuf) -> Result<(), PgmError> {
    let with_path = |e: PgmError| PgmError {
        path: Some(path.to_path_buf()),
        ..e
    };
    file.clear();
    let mut f = std::fs::File::open(path).map_err(|e| with_path(io_error(e)))?;
    std::io::Read::read_to_end(&mut f, file).map_err(|e| with_path(io_error(e)))?;
    decode_into(file, buf).map_err(with_path)
}

/// Reads a P5 file.
pub fn read(path: &Path) -> Result<FrameBuf, PgmError> {
    let mut buf = FrameBuf::default();
    read_into(path, &mut Vec::new(), &mut buf)?;
    Ok(buf)
}

/// Writes `buf` as a P5 file (the whole file at once; not atomic).
pub fn write(path: &Path, buf: &FrameBuf) -> Result<(), PgmError> {
    let mut out = Vec::with_capacity(buf.data.len() + 32);
    encode(buf, &mut out);
    std::fs::write(path, out).map_err(|e| PgmError {
        path: Some(path.to_path_buf()),
        message: format!("cannot write: {e}"),
    })
}

fn io_error(e: std::io::Error) -> PgmError {
    PgmError {
        path: None,
        message: format!("cannot read: {e}"),
    }
}

/// (width, height, pixel bytes) of a P5 image.
fn parse(bytes: &[u8]) -> Result<(u32, u32, &[u8]), PgmError> {
    match bytes.get(..2) {
        Some(b"P5") => {}
        Some(b"P2") => return err("ASCII PGM (P2) is not supported: save it as binary P5"),
        Some(b"P6") | Some(b"P3") => {
            return err("a colour PPM, not a grey PGM: convert it to 8-bit grey P5");
        }
        _ => return err("not a PGM image (it must start with \"P5\")"),
    }
    let mut pos = 2;
    let width = header_number(bytes, &mut pos, "width")?;
    let height = header_number(bytes, &mut pos, "height")?;
    let maxval = header_number(bytes, &mut pos, "maxval")?;
    if !(1..=MAX_SIDE).contains(&width) || !(1..=MAX_SIDE).contains(&height) {
        return err(format!(
            "size {width}×{height} is outside 1..={MAX_SIDE} each way"
        ));
    }
    if !(1..=255).contains(&maxval) {
        return err(format!(
            "maxval {maxval}: only 8-bit PGM (maxval 1..=255) is read; convert 16-bit images to 8-bit"
        ));
    }
    match bytes.get(pos) {
        Some(b) if b.is_ascii_whitespace() => pos += 1,
        _ => return err("the header must end with one whitespace byte before the pixels"),
    }
    let n = width as usize * height as usize;
    let data = &bytes[pos..];
    if data.len() < n {
        return err(format!(
            "truncated: {} of the {n} pixel bytes of a {width}×{height} image",
            data.len()
        ));
    }
    Ok((width, height, &data[..n]))
}

/// The next decimal number of the header, skipping whitespace and `#` comments.
fn header_number(bytes: &[u8], pos: &mut usize, what: &str) -> Result<u32, PgmError> {
    loop {
        match bytes.get(*pos) {
            Some(b'#') => {
                while bytes.get(*pos).is_some_and(|&b| b != b'\n') {
                    *pos += 1;
                }
            }
            Some(b) if b.is_ascii_whitespace() => *pos += 1,
            _ => break,
        }
    }
    let start = *pos;
    let mut value: u32 = 0;
    while let Some(&b) = bytes.get(*pos).filter(|b| b.is_ascii_digit()) {
        value = match value
            .checked_mul(10)
            .and_then(|v| v.checked_add((b - b'0') as u32))
        {
            Some(v) => v,
            None => return err(format!("header {what} is too large")),
        };
        *pos += 1;
    }
    if *pos == start {
        return err(format!("header: expected the {what} as a decimal number"));
    }
    Ok(value)
}

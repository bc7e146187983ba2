//! Image files: PNG (8-bit RGB) and animated GIF (a palette per frame, looping). Both are
//! deterministic: the same image gives the same bytes.

use std::io::Write;
use std::path::Path;

use super::raster::Image;

/// An image file that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// The file could not be created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The encoder refused the image.
    #[error("{path}: {message}")]
    Encode {
        /// The file.
        path: String,
        /// The encoder's message.
        message: String,
    },
}

/// The PNG encoding of `img`.
pub fn png_bytes(img: &Image) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width as u32, img.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        w.write_image_data(&img.rgb)?;
        w.finish()?;
    }
    Ok(out)
}

/// Writes `img` as a PNG file.
pub fn write_png(path: &Path, img: &Image) -> Result<(), EncodeError> {
    let bytes = png_bytes(img).map_err(|e| EncodeError::Encode {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    write_file(path, &bytes)
}

/// Writes `frames` (all the same size) as a looping animated GIF, `delay_ms` per frame.
pub fn write_gif(path: &Path, frames: &[Image], delay_ms: u32) -> Result<(), EncodeError> {
    let fail = |message: String| EncodeError::Encode {
        path: path.display().to_string(),
        message,
    };
    let first = frames.first().ok_or_else(|| fail("no frames".into()))?;
    let (w, h) = (first.width, first.height);
    if w > usize::from(u16::MAX) || h > usize::from(u16::MAX) {
        return Err(fail(format!("{w} x {h} is larger than GIF allows")));
    }
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w as u16, h as u16, &[])
            .map_err(|e| fail(e.to_string()))?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(|e| fail(e.to_string()))?;
        for f in frames {
            if (f.width, f.height) != (w, h) {
                return Err(fail("frames differ in size".into()));
            }
            let mut frame = gif::Frame::from_rgb_speed(w as u16, h as u16, &f.rgb, 10);
            frame.delay = (delay_ms / 10).max(1) as u16;
            enc.write_frame(&frame).map_err(|e| fail(e.to_string()))?;
        }
    }
    write_file(path, &bytes)
}

/// Writes bytes to a file through a temporary sibling, so a failed write leaves no
/// half-written image behind.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), EncodeError> {
    let io = |source| EncodeError::Io {
        path: path.display().to_string(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let tmp = path.with_extension("partial");
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)
}

//! Frame loading: PNG or JPEG, 8- or 16-bit, grey or colour, to interleaved 8-bit RGB
//! (16-bit samples are scaled to 8 bits), with errors naming the file.

use std::path::Path;

use crate::error::{Error, Result};
use crate::layers::{MAX_FRAME_PIXELS, MAX_FRAME_SIDE};

/// An 8-bit RGB frame, interleaved.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb8 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// The frame at `path` as 8-bit RGB (grey is replicated, 16-bit samples scaled).
pub fn load_rgb8(path: &Path) -> Result<Rgb8> {
    let img = decode_image(path)?;
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    if w == 0 || h == 0 {
        return Err(Error::file(path, "empty image"));
    }
    Ok(Rgb8 { width: w as usize, height: h as usize, data: rgb.into_raw() })
}

/// Refuses a frame size above the documented bounds: `MAX_FRAME_SIDE` per side and
/// `MAX_FRAME_PIXELS` in all (an 8K frame fits).
pub fn check_frame_size(path: &Path, w: u32, h: u32) -> Result<()> {
    let (wu, hu) = (w as usize, h as usize);
    if w == 0 || h == 0 {
        return Err(Error::file(path, format!("is {w}x{h}: an empty image")));
    }
    if wu > MAX_FRAME_SIDE || hu > MAX_FRAME_SIDE || wu * hu > MAX_FRAME_PIXELS {
        return Err(Error::file(
            path,
            format!(
                "is {w}x{h}; frames are at most {MAX_FRAME_SIDE} pixels per side and {MAX_FRAME_PIXELS} pixels in all"
            ),
        ));
    }
    Ok(())
}

fn decoder(path: &Path) -> Result<Box<dyn image::ImageDecoder>> {
    crate::io::require_regular_file(path, "an image file")?;
    let reader = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    if reader.format().is_none() {
        return Err(Error::file(path, "is not an image (neither PNG nor JPEG by its first bytes)"));
    }
    let decoder = reader.into_decoder().map_err(|e| Error::file(path, format!("cannot decode image: {e}")))?;
    Ok(Box::new(decoder))
}

/// The (width, height) in an image file's header, checked against the frame bounds; no
/// pixel is read.
pub fn header_size(path: &Path) -> Result<(u32, u32)> {
    use image::ImageDecoder;
    let (w, h) = decoder(path)?.dimensions();
    check_frame_size(path, w, h)?;
    Ok((w, h))
}

/// Decodes the image at `path` (format from its bytes), refusing a header above the frame
/// bounds (`check_frame_size`) before any pixel is allocated.
pub fn decode_image(path: &Path) -> Result<image::DynamicImage> {
    use image::ImageDecoder;
    let decoder = decoder(path)?;
    let (w, h) = decoder.dimensions();
    check_frame_size(path, w, h)?;
    image::DynamicImage::from_decoder(decoder).map_err(|e| Error::file(path, format!("cannot decode image: {e}")))
}

/// Bilinear resize of an 8-bit RGB frame (align_corners=False), used when a sequence's
/// frames differ from the model's input size.
pub fn resize_rgb8(img: &Rgb8, width: usize, height: usize) -> Rgb8 {
    if (img.width, img.height) == (width, height) {
        return img.clone();
    }
    Rgb8 { width, height, data: resize_rgb8_pixels(&img.data, (img.width, img.height), (width, height)) }
}

/// `resize_rgb8` of packed pixels of size `from` (width, height) to `to`.
pub fn resize_rgb8_pixels(data: &[u8], from: (usize, usize), to: (usize, usize)) -> Vec<u8> {
    let src = image::ImageBuffer::<image::Rgb<u8>, &[u8]>::from_raw(from.0 as u32, from.1 as u32, data)
        .expect("buffer matches its size");
    image::imageops::resize(&src, to.0 as u32, to.1 as u32, image::imageops::FilterType::Triangle).into_raw()
}

/// Writes an RGB8 PNG (through a temporary file).
pub fn save_png_rgb8(path: &Path, width: usize, height: usize, data: &[u8]) -> Result<()> {
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(data, width as u32, height as u32, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::file(path, format!("PNG encoding failed: {e}")))?;
    crate::io::write_atomically(path, &bytes)
}

use image::ImageEncoder;

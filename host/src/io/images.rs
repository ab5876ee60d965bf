//! Image files: PNG encoding, RGB8 reading with its size limit, and the checks for
//! files cut short.

use anyhow::{ensure, Context, Result};
use std::fs;
use std::path::Path;

/// The largest image side the loaders decode, pixels (larger files are refused
/// before decoding, so a corrupt or hostile header cannot ask for gigabytes).
pub const MAX_IMAGE_SIDE: usize = 16384;

/// Whether `bytes` start as a JPEG (SOI marker `FF D8`) but lack the end-of-image
/// marker `FF D9` in their last 64 bytes (a file cut short; writers may append a
/// few padding bytes after the marker, hence the window).
pub fn is_truncated_jpeg(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(64)..];
    bytes.starts_with(&[0xFF, 0xD8]) && !tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

/// Whether an RGB8 image's last full row of 16x16 tiles is one textured tile
/// repeated across the whole width (at least 4 tiles). A JPEG decoder that runs
/// out of data (a file cut short and closed with an end marker) decodes every
/// missing block from the same padding bits, so they come out identical; a
/// photograph has no such row (a uniform border is identical but flat, and is
/// not counted).
pub fn looks_cut_short(w: usize, h: usize, rgb: &[u8]) -> bool {
    const T: usize = 16;
    let (tiles, rows) = (w / T, h / T);
    if tiles < 4 || rows == 0 || rgb.len() != w * h * 3 {
        return false;
    }
    let y0 = (rows - 1) * T;
    let tile =
        |t: usize, y: usize| &rgb[((y0 + y) * w + t * T) * 3..((y0 + y) * w + t * T + T) * 3];
    let first: Vec<&[u8]> = (0..T).map(|y| tile(0, y)).collect();
    let textured = first
        .iter()
        .any(|row| row.chunks(3).any(|p| p != &row[..3]))
        || first.iter().any(|row| row != &first[0]);
    textured && (1..tiles).all(|t| (0..T).all(|y| tile(t, y) == first[y]))
}

/// Encodes an 8-bit RGB image as PNG.
pub fn png_rgb8(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
        .context("RGB buffer size does not match the image size")?;
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
    Ok(out)
}

/// Encodes a 16-bit grey image as PNG.
pub fn png_gray16(width: usize, height: usize, v: &[u16]) -> Result<Vec<u8>> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        width as u32,
        height as u32,
        v.to_vec(),
    )
    .context("buffer size does not match the image size")?;
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
    Ok(out)
}

/// Reads an image (PNG, JPEG, ...) as 8-bit RGB: `(width, height, rgb)`.
pub fn read_rgb8(path: &Path) -> Result<(usize, usize, Vec<u8>)> {
    let bytes = fs::read(path).with_context(|| format!("cannot read image {}", path.display()))?;
    ensure!(
        !is_truncated_jpeg(&bytes),
        "image {} is a truncated JPEG (no end-of-image marker): the decoder would fill \
         the missing rows with grey",
        path.display()
    );
    let reader = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .with_context(|| format!("cannot read image {}", path.display()))?;
    let (w, h) = reader
        .into_dimensions()
        .with_context(|| format!("cannot read image {}", path.display()))?;
    ensure!(
        w as usize <= MAX_IMAGE_SIDE && h as usize <= MAX_IMAGE_SIDE,
        "image {} is {w}x{h}, above the largest image read, {MAX_IMAGE_SIDE} on a side",
        path.display()
    );
    let img = image::load_from_memory(&bytes)
        .with_context(|| format!("cannot read image {}", path.display()))?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    if bytes.starts_with(&[0xFF, 0xD8]) && looks_cut_short(w, h, img.as_raw()) {
        eprintln!(
            "warning: image {}: its last row of 16x16 blocks repeats one textured block across the \
             whole width, as a JPEG cut short and closed with an end marker decodes; the file is \
             probably damaged",
            path.display()
        );
    }
    Ok((w, h, img.into_raw()))
}

/// The PNG end chunk (`IEND`, length 0, its CRC): the last 12 bytes of every
/// complete PNG file.
const PNG_END: [u8; 12] = [0, 0, 0, 0, 0x49, 0x45, 0x4E, 0x44, 0xAE, 0x42, 0x60, 0x82];

/// Whether `path` is a PNG (by its signature) whose last 12 bytes are not the
/// end chunk: a file cut short.
pub(crate) fn is_truncated_png(path: &Path) -> Result<bool> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut head = [0u8; 8];
    if f.read_exact(&mut head).is_err()
        || head != [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n']
    {
        return Ok(false);
    }
    let mut tail = [0u8; 12];
    let ok = f.seek(SeekFrom::End(-12)).is_ok() && f.read_exact(&mut tail).is_ok();
    Ok(!ok || tail != PNG_END)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An image whose header asks for more than the largest side is refused before
    /// it is decoded (a PNM header of 20000x20000 with three bytes of data).
    #[test]
    fn images_past_the_largest_side_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("huge.ppm");
        fs::write(&path, b"P6\n20000 20000\n255\nabc").unwrap();
        let err = format!("{:#}", read_rgb8(&path).unwrap_err());
        assert!(err.contains("above the largest image"), "{err}");
        let small = tmp.path().join("small.ppm");
        fs::write(&small, b"P6\n1 1\n255\nabc").unwrap();
        assert_eq!(read_rgb8(&small).unwrap(), (1, 1, b"abc".to_vec()));
    }

    /// A JPEG cut short is an error naming the file; the whole file reads.
    #[test]
    fn truncated_jpegs_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let img =
            image::RgbImage::from_fn(32, 24, |x, y| image::Rgb([x as u8 * 8, y as u8 * 10, 7]));
        let mut jpeg = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
        assert!(!is_truncated_jpeg(&jpeg));
        let whole = tmp.path().join("whole.jpg");
        fs::write(&whole, &jpeg).unwrap();
        assert_eq!(read_rgb8(&whole).unwrap().0, 32);
        let cut = tmp.path().join("cut.jpg");
        fs::write(&cut, &jpeg[..jpeg.len() * 2 / 3]).unwrap();
        let err = format!("{:#}", read_rgb8(&cut).unwrap_err());
        assert!(
            err.contains("truncated JPEG") && err.contains("cut.jpg"),
            "{err}"
        );
    }
}

#[cfg(test)]
mod jpeg_tests {
    use super::*;

    /// A JPEG the test encodes reads back clean; cut in half and closed with an
    /// end marker it decodes without an error (the decoder fills the rest), with
    /// one textured block repeated along its bottom, which read_rgb8 warns of.
    #[test]
    fn a_half_jpeg_with_an_end_marker_is_recognised() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let mut bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 90)
            .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.jpg");
        fs::write(&good, &bytes).unwrap();
        let mut cut = bytes[..bytes.len() / 2].to_vec();
        cut.extend_from_slice(&[0xFF, 0xD9]);
        let bad = dir.path().join("cut.jpg");
        fs::write(&bad, &cut).unwrap();
        // It decodes without an error, so read_rgb8 warns from its pixels.
        let (_, _, pixels) = read_rgb8(&bad).unwrap();
        assert!(looks_cut_short(64, 48, &pixels));
        let (_, _, pixels) = read_rgb8(&good).unwrap();
        assert!(!looks_cut_short(64, 48, &pixels));
        // A flat border (identical, untextured tiles) is not taken for damage.
        let mut border = pixels.clone();
        border[(32 * 64 * 3)..].fill(0);
        assert!(!looks_cut_short(64, 48, &border));
    }
}

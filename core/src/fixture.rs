//! The golden fixture's input (`input.bin`) and the depth digest, shared by the
//! firmware, the core's tests and the host (which writes the file).
//!
//! `input.bin`, little-endian: magic `b"CDIN"`, u32 images, u32 width, u32
//! height; per image `fx fy cx cy` and the 4x4 camera-to-world pose, row-major
//! (20 f32, image 0 the reference); then the RGB8 images (HWC), one after another.

use crate::error::Error;
use crate::geometry::{Cameras, Intrinsics, Pose, MAX_SOURCE_VIEWS};

/// The file's first four bytes.
pub const MAGIC: [u8; 4] = *b"CDIN";

/// Bytes of the header before the cameras.
pub const HEADER_BYTES: usize = 16;

/// Bytes per camera (20 f32).
pub const CAMERA_BYTES: usize = 80;

/// A parsed `input.bin`.
pub struct FixtureInput<'a> {
    /// Width of every image.
    pub width: usize,
    /// Height of every image.
    pub height: usize,
    /// The cameras (validated by [`Cameras::new`]).
    pub cameras: Cameras,
    /// The RGB8 images, reference first.
    pub images: heapless::Vec<&'a [u8], { MAX_SOURCE_VIEWS + 1 }>,
}

fn truncated() -> Error {
    Error::BadParameter {
        what: "input.bin is truncated",
    }
}

fn u32_at(b: &[u8], offset: usize) -> Result<usize, Error> {
    let bytes = b.get(offset..offset + 4).ok_or_else(truncated)?;
    Ok(u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as usize)
}

fn f32_at(b: &[u8], offset: usize) -> Result<f32, Error> {
    let bytes = b.get(offset..offset + 4).ok_or_else(truncated)?;
    Ok(f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]))
}

/// One camera: intrinsics and pose of image `index`.
fn camera(b: &[u8], index: usize) -> Result<(Intrinsics, Pose), Error> {
    let o = HEADER_BYTES + index * CAMERA_BYTES;
    let k = Intrinsics::new(
        f32_at(b, o)?,
        f32_at(b, o + 4)?,
        f32_at(b, o + 8)?,
        f32_at(b, o + 12)?,
    )?;
    let mut m = [[0.0f32; 4]; 4];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = f32_at(b, o + 16 + 4 * (4 * r + c))?;
        }
    }
    Ok((k, Pose::from_matrix(&m, index)?))
}

/// Parses `input.bin` (see the module docs); every size is checked.
pub fn parse(b: &[u8]) -> Result<FixtureInput<'_>, Error> {
    if b.get(..4) != Some(&MAGIC[..]) {
        return Err(Error::BadParameter {
            what: "input.bin does not start with CDIN",
        });
    }
    let (count, width, height) = (u32_at(b, 4)?, u32_at(b, 8)?, u32_at(b, 12)?);
    if !(2..=MAX_SOURCE_VIEWS + 1).contains(&count) {
        return Err(Error::ViewCount {
            got: count.saturating_sub(1),
            min: 1,
            max: MAX_SOURCE_VIEWS,
        });
    }
    let (reference, pose_ref) = camera(b, 0)?;
    let mut sources: heapless::Vec<(Intrinsics, Pose), MAX_SOURCE_VIEWS> = heapless::Vec::new();
    for i in 1..count {
        // `count` is at most MAX_SOURCE_VIEWS + 1: cannot overflow.
        sources.push(camera(b, i)?).map_err(|_| truncated())?;
    }
    let cameras = Cameras::new(reference, &pose_ref, &sources)?;
    let image_bytes = width
        .checked_mul(height)
        .and_then(|p| p.checked_mul(3))
        .ok_or(Error::BadDimensions {
            what: "input.bin image size overflows",
        })?;
    let mut images = heapless::Vec::new();
    let start = HEADER_BYTES + count * CAMERA_BYTES;
    for i in 0..count {
        let from = start + i * image_bytes;
        let image = b.get(from..from + image_bytes).ok_or_else(truncated)?;
        images.push(image).map_err(|_| truncated())?;
    }
    Ok(FixtureInput {
        width,
        height,
        cameras,
        images,
    })
}

/// FNV-1a (64-bit) of the little-endian bytes of `depth`: the digest every
/// target's q8 output is compared by.
pub fn digest(depth: &[f32]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for x in depth {
        for b in x.to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// FNV-1a 64 of the empty input is the offset basis; of one zero f32
    /// (four zero bytes) the published recurrence applied four times.
    #[test]
    fn digest_is_fnv1a_64() {
        assert_eq!(digest(&[]), 0xcbf2_9ce4_8422_2325);
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for _ in 0..4 {
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        assert_eq!(digest(&[0.0]), h);
    }

    #[test]
    fn bad_files_are_errors() {
        assert!(parse(b"").is_err());
        assert!(parse(b"XXXX").is_err());
        let mut b = MAGIC.to_vec();
        for v in [3u32, 8, 8] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        assert!(parse(&b).is_err(), "no cameras");
    }
}

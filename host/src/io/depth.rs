//! Depth files: f32 `.npy` arrays, PFM disparity maps, and depth maps read in
//! metres from any of the manifest's formats.

use anyhow::{bail, Context, Result};
use std::fs;
use std::path::Path;

/// Encodes a little-endian f32 `.npy` array (format 1.0) of shape `(h, w)`.
pub fn npy_f32(height: usize, width: usize, v: &[f32]) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    // Magic (6) + version (2) + header length (2) + header + '\n' padded to 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 4 * v.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// Decodes a 2-D little-endian f32 or f64 `.npy` array (C order): `(h, w, values)`.
pub fn parse_npy(bytes: &[u8]) -> Result<(usize, usize, Vec<f32>)> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("not a .npy file");
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => bail!(".npy version {v} not supported"),
    };
    let header = std::str::from_utf8(
        bytes
            .get(start..start + hlen)
            .context("truncated .npy header")?,
    )?;
    let descr = if header.contains("'<f4'") {
        4
    } else if header.contains("'<f8'") {
        8
    } else {
        bail!(".npy dtype must be little-endian f4 or f8: {header}");
    };
    if header.contains("'fortran_order': True") {
        bail!("Fortran-order .npy not supported");
    }
    let shape_txt = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split('(').nth(1))
        .and_then(|s| s.split(')').next())
        .context("no shape in .npy header")?;
    let dims: Vec<usize> = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let (h, w) = match dims.as_slice() {
        [h, w] => (*h, *w),
        [h, w, 1] => (*h, *w),
        _ => bail!(".npy depth must be 2-D, got shape {dims:?}"),
    };
    let data = &bytes[start + hlen..];
    if data.len() != h * w * descr {
        bail!(
            ".npy holds {} bytes, shape ({h}, {w}) needs {}",
            data.len(),
            h * w * descr
        );
    }
    let v = if descr == 4 {
        data.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    } else {
        data.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
            .collect()
    };
    Ok((h, w, v))
}

/// Decodes a greyscale PFM (`Pf`, scale < 0 little-endian, > 0 big-endian, rows
/// stored bottom to top): `(width, height, values)` top row first.
pub fn parse_pfm(bytes: &[u8]) -> Result<(usize, usize, Vec<f32>)> {
    // Three whitespace-separated header tokens after the magic, then one byte.
    let mut fields = Vec::new();
    let mut pos = 0;
    while fields.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            bail!("truncated PFM header");
        }
        fields.push(std::str::from_utf8(&bytes[start..pos])?.to_string());
    }
    pos += 1;
    if fields[0] != "Pf" {
        bail!(
            "only greyscale PFM (`Pf`) is supported, found `{}`",
            fields[0]
        );
    }
    let w: usize = fields[1].parse().context("PFM width")?;
    let h: usize = fields[2].parse().context("PFM height")?;
    let scale: f64 = fields[3].parse().context("PFM scale")?;
    let need = w
        .checked_mul(h)
        .and_then(|n| n.checked_mul(4))
        .context("PFM size overflows")?;
    let data = bytes
        .get(pos..pos + need)
        .context("PFM data shorter than its header says")?;
    let mut out = vec![0.0f32; w * h];
    for (i, c) in data.chunks_exact(4).enumerate() {
        let b = [c[0], c[1], c[2], c[3]];
        let v = if scale < 0.0 {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        };
        let (row, col) = (i / w, i % w);
        out[(h - 1 - row) * w + col] = v;
    }
    Ok((w, h, out))
}

/// Reads a depth map in metres: `.npy` (f32/f64), `.pfm`, or a 16-bit PNG/PGM, times `scale`.
/// Returns `(width, height, depth)`; no-value pixels (stored 0, non-finite, or equal to
/// `invalid`) are 0.
pub fn read_depth(
    path: &Path,
    scale: f64,
    invalid: Option<f64>,
) -> Result<(usize, usize, Vec<f32>)> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let (w, h, raw) = if ext == "pfm" {
        let bytes = fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        parse_pfm(&bytes).with_context(|| format!("in {}", path.display()))?
    } else if ext == "npy" {
        let bytes = fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let (h, w, v) = parse_npy(&bytes).with_context(|| format!("in {}", path.display()))?;
        (w, h, v)
    } else {
        let img =
            image::open(path).with_context(|| format!("cannot read depth {}", path.display()))?;
        let img = match img {
            // An 8-bit grey image cannot hold millimetres; PGM with maxval > 255 is 16-bit.
            image::DynamicImage::ImageLuma16(i) => i,
            other => bail!(
                "{}: depth PNG must be 16-bit grey, got {:?}",
                path.display(),
                other.color()
            ),
        };
        (
            img.width() as usize,
            img.height() as usize,
            img.into_raw().into_iter().map(f32::from).collect(),
        )
    };
    let depth = raw
        .into_iter()
        .map(|v| {
            let d = (v as f64 * scale) as f32;
            if d.is_finite() && d > 0.0 && Some(v as f64) != invalid {
                d
            } else {
                0.0
            }
        })
        .collect();
    Ok((w, h, depth))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trip() {
        let v: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 1.0).collect();
        let bytes = npy_f32(3, 4, &v);
        // The header (magic, version, length, text) is padded to 64 bytes.
        assert_eq!((bytes.len() - 4 * v.len()) % 64, 0);
        let (h, w, back) = parse_npy(&bytes).unwrap();
        assert_eq!((h, w), (3, 4));
        assert_eq!(back, v);
        assert!(parse_npy(&bytes[..bytes.len() - 1]).is_err());
        assert!(parse_npy(b"hello world").is_err());
    }
}

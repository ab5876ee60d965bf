//! The core's weights file: parsed zero-copy from `&[u8]` (RAM or flash).
//!
//! # Format, byte by byte (all integers little-endian)
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `b"CDW1"` |
//! | 4 | 2 | format version, `1` ([`VERSION`]) |
//! | 6 | 1 | precision: 0 = f32, 1 = f16, 2 = q8 ([`Precision`]) |
//! | 7 | 1 | reserved, 0 |
//! | 8 | 48 | the [`Spec`] ([`encode_spec`]; unused bytes 0) |
//! | 56 | 4 | tensor count `n` |
//! | 60 | 4 | total file length in bytes, CRC included |
//! | 64 | 80 n | tensor table, one [`TABLE_ENTRY`]-byte entry per tensor (below) |
//! | .. | .. | tensor data, each tensor at a 16-byte aligned offset, zero padding between |
//! | len - 4 | 4 | CRC-32 (IEEE 802.3, reflected, init and final xor `0xFFFFFFFF`) of bytes `0 .. len - 4` |
//!
//! Table entry (80 bytes): name (48 bytes, UTF-8, zero padded, at least one zero),
//! dtype (1 byte: 0 f32, 1 f16, 2 i8, 3 i16, 4 i32), ndim (1 byte, 0..=4),
//! reserved (2 bytes, 0), shape (4 x u32, unused dims 0), data offset from the file
//! start (u32, multiple of 16), data length in bytes (u32, = product of the shape x
//! element size), quantization scale (f32: the real value of one integer step for
//! per-tensor quantized entries, `act.*`; 0 otherwise).
//!
//! # Tensors
//! Names are the layer names of [`crate::spec::layers`], the same as in the
//! safetensors file. Float files hold `{layer}.weight` (`[cout, kh, kw, cin]`,
//! OHWI, unlike safetensors' OIHW) and `{layer}.bias` (`[cout]`) in the file's
//! precision. q8 files hold `{layer}.weight` (int8, OHWI, per-output-channel
//! symmetric with the input scales folded in), `{layer}.bias` (int32, in units of
//! the accumulator), and `{layer}.requant` (int32 `[cout, 2]`: multiplier, shift)
//! or, for the heads that output f32, `{layer}.scale` (f32 `[cout]`); plus the
//! entries the engine lists in [`crate::engine`]'s q8 docs (`act.*`, `corr.*`,
//! `*.add`, `*.hidden`).
//!
//! The buffer must start on a 16-byte boundary (use [`Aligned`] with
//! `include_bytes!`); only little-endian targets are supported.

use crate::error::Error;
use crate::spec::{Arch, GruKind, Spec};
use half::f16;

/// File magic.
pub const MAGIC: [u8; 4] = *b"CDW1";
/// Format version this core reads.
pub const VERSION: u16 = 1;
/// Header bytes before the table.
pub const HEADER: usize = 64;
/// Bytes per table entry.
pub const TABLE_ENTRY: usize = 80;
/// Bytes of a name field.
pub const NAME_LEN: usize = 48;
/// Bytes of the encoded spec.
pub const SPEC_LEN: usize = 48;

/// Numeric precision of a weights file and of the engine that runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum Precision {
    /// f32 weights and activations.
    F32 = 0,
    /// IEEE half storage, f32 arithmetic.
    F16 = 1,
    /// int8 weights and activations, int32 accumulation, int16 GRU.
    Q8 = 2,
}

impl Precision {
    /// From the header byte.
    pub fn from_u8(v: u8) -> Option<Precision> {
        match v {
            0 => Some(Precision::F32),
            1 => Some(Precision::F16),
            2 => Some(Precision::Q8),
            _ => None,
        }
    }

    /// `"f32"`, `"f16"` or `"q8"`.
    pub fn name(&self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F16 => "f16",
            Precision::Q8 => "q8",
        }
    }
}

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum DType {
    /// f32.
    F32 = 0,
    /// IEEE half.
    F16 = 1,
    /// int8.
    I8 = 2,
    /// int16.
    I16 = 3,
    /// int32.
    I32 = 4,
}

impl DType {
    /// From the table byte.
    pub fn from_u8(v: u8) -> Option<DType> {
        Some(match v {
            0 => DType::F32,
            1 => DType::F16,
            2 => DType::I8,
            3 => DType::I16,
            4 => DType::I32,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub const fn size(&self) -> usize {
        match self {
            DType::F32 | DType::I32 => 4,
            DType::F16 | DType::I16 => 2,
            DType::I8 => 1,
        }
    }
}

/// Element types a tensor can be read as, zero-copy.
pub trait TensorElem: crate::arena::Element {
    /// The matching dtype.
    const DTYPE: DType;
}
impl TensorElem for f32 {
    const DTYPE: DType = DType::F32;
}
impl TensorElem for f16 {
    const DTYPE: DType = DType::F16;
}
impl TensorElem for i8 {
    const DTYPE: DType = DType::I8;
}
impl TensorElem for i16 {
    const DTYPE: DType = DType::I16;
}
impl TensorElem for i32 {
    const DTYPE: DType = DType::I32;
}

/// A 16-byte aligned wrapper for `include_bytes!`:
/// `static W: &Aligned<[u8]> = &Aligned(*include_bytes!("tiny-q8.cdw"));`
#[repr(C, align(16))]
pub struct Aligned<T: ?Sized>(pub T);

/// One table entry.
#[derive(Clone, Copy, Debug)]
pub struct TensorInfo<'w> {
    /// Name.
    pub name: &'w str,
    /// Element type.
    pub dtype: DType,
    /// Dimensions used.
    pub ndim: usize,
    /// Shape (unused dims 0).
    pub shape: [u32; 4],
    /// Quantization scale (0 when not per-tensor quantized).
    pub scale: f32,
    /// The data bytes.
    pub data: &'w [u8],
}

impl TensorInfo<'_> {
    /// Elements (product of the used dims; 1 for a scalar).
    pub fn len(&self) -> usize {
        self.shape[..self.ndim]
            .iter()
            .map(|&d| d as usize)
            .product()
    }

    /// True when the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A parsed, checksummed weights file.
#[derive(Clone, Copy)]
pub struct WeightsFile<'w> {
    bytes: &'w [u8],
    precision: Precision,
    spec: Spec,
    count: usize,
}

/// CRC-32 (IEEE) table, computed at compile time.
const CRC_TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// CRC-32 (IEEE 802.3) of `data`, as zlib's `crc32`.
pub fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c = CRC_TABLE[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    c ^ 0xFFFF_FFFF
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

/// Encodes a spec into its 48 header bytes: width, height (u16); views, stem_k
/// (u8); enc\[3\], feat, hidden, context, flow_hidden, flow_context, motion\[3\],
/// cenc\[2\], denc\[2\], up\[3\] (u16 each); flow_iters, depth_iters, gru, arch
/// (u8); zeros. (`arch` came later in a byte that was zero: files of
/// [`Arch::Plain`] specs are unchanged.)
pub fn encode_spec(s: &Spec) -> [u8; SPEC_LEN] {
    let mut b = [0u8; SPEC_LEN];
    let mut o = 0;
    let put16 = |b: &mut [u8; SPEC_LEN], o: &mut usize, v: u16| {
        b[*o..*o + 2].copy_from_slice(&v.to_le_bytes());
        *o += 2;
    };
    put16(&mut b, &mut o, s.width);
    put16(&mut b, &mut o, s.height);
    b[o] = s.views;
    b[o + 1] = s.stem_k;
    o += 2;
    let u16s = [
        s.enc[0],
        s.enc[1],
        s.enc[2],
        s.feat,
        s.hidden,
        s.context,
        s.flow_hidden,
        s.flow_context,
        s.motion[0],
        s.motion[1],
        s.motion[2],
        s.cenc[0],
        s.cenc[1],
        s.denc[0],
        s.denc[1],
        s.up[0],
        s.up[1],
        s.up[2],
    ];
    for v in u16s {
        put16(&mut b, &mut o, v);
    }
    b[o] = s.flow_iters;
    b[o + 1] = s.depth_iters;
    b[o + 2] = s.gru as u8;
    b[o + 3] = s.arch as u8;
    b
}

/// Decodes [`encode_spec`]'s bytes (and validates the spec).
pub fn decode_spec(b: &[u8]) -> Result<Spec, Error> {
    if b.len() < SPEC_LEN {
        return Err(bad("", "spec field truncated"));
    }
    let v = |i: usize| u16_at(b, 6 + 2 * i);
    let o = 6 + 2 * 18;
    let gru = match b[o + 2] {
        0 => GruKind::Conv,
        1 => GruKind::SepConv,
        _ => return Err(bad("", "unknown GRU kind in the spec")),
    };
    let arch = match b[o + 3] {
        0 => Arch::Plain,
        1 => Arch::RaftSmall,
        _ => return Err(bad("", "unknown architecture in the spec")),
    };
    let s = Spec {
        width: u16_at(b, 0),
        height: u16_at(b, 2),
        views: b[4],
        stem_k: b[5],
        enc: [v(0), v(1), v(2)],
        feat: v(3),
        hidden: v(4),
        context: v(5),
        flow_hidden: v(6),
        flow_context: v(7),
        motion: [v(8), v(9), v(10)],
        cenc: [v(11), v(12)],
        denc: [v(13), v(14)],
        up: [v(15), v(16), v(17)],
        flow_iters: b[o],
        depth_iters: b[o + 1],
        gru,
        arch,
    };
    s.validate()
        .map_err(|_| bad("", "the spec in the file is invalid"))?;
    Ok(s)
}

fn bad(tensor: &'static str, what: &'static str) -> Error {
    Error::BadWeights { tensor, what }
}

impl<'w> WeightsFile<'w> {
    /// Parses and checks a weights file: length, magic, version, CRC, precision,
    /// spec, and every table entry (name, dtype, shape vs length, alignment and
    /// bounds of the data).
    pub fn parse(bytes: &'w [u8]) -> Result<Self, Error> {
        if cfg!(target_endian = "big") {
            return Err(bad("", "big-endian targets are not supported"));
        }
        if bytes.len() < HEADER + 4 {
            return Err(bad("", "file truncated: shorter than the header"));
        }
        if bytes[0..4] != MAGIC {
            return Err(bad("", "not a corrdepth weights file (bad magic)"));
        }
        let version = u16_at(bytes, 4);
        if version != VERSION {
            return Err(bad(
                "",
                "unsupported weights format version (this core reads 1)",
            ));
        }
        let total = u32_at(bytes, 60) as usize;
        if total != bytes.len() {
            return Err(bad(
                "",
                "file length differs from the header's (truncated or padded)",
            ));
        }
        let stored = u32_at(bytes, total - 4);
        if crc32(&bytes[..total - 4]) != stored {
            return Err(bad("", "CRC mismatch: the file is corrupted"));
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(16) {
            return Err(bad("", "weights buffer must start on a 16-byte boundary"));
        }
        let precision =
            Precision::from_u8(bytes[6]).ok_or(bad("", "unknown precision in the header"))?;
        let spec = decode_spec(&bytes[8..8 + SPEC_LEN])?;
        let count = u32_at(bytes, 56) as usize;
        let table_end = count
            .checked_mul(TABLE_ENTRY)
            .and_then(|t| t.checked_add(HEADER))
            .ok_or(bad("", "tensor table too large"))?;
        if table_end > total - 4 {
            return Err(bad("", "tensor table runs past the end of the file"));
        }
        let f = WeightsFile {
            bytes,
            precision,
            spec,
            count,
        };
        for i in 0..count {
            f.entry(i)?;
        }
        Ok(f)
    }

    /// The precision of the file.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The spec of the file.
    pub fn spec(&self) -> Spec {
        self.spec
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.count
    }

    /// True when the file has no tensors.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Table entry `i`.
    pub fn entry(&self, i: usize) -> Result<TensorInfo<'w>, Error> {
        if i >= self.count {
            return Err(bad("", "tensor index out of range"));
        }
        let b = self.bytes;
        let e = &b[HEADER + i * TABLE_ENTRY..HEADER + (i + 1) * TABLE_ENTRY];
        let nl = e[..NAME_LEN]
            .iter()
            .position(|&c| c == 0)
            .ok_or(bad("", "tensor name not zero-terminated"))?;
        let name =
            core::str::from_utf8(&e[..nl]).map_err(|_| bad("", "tensor name is not UTF-8"))?;
        let dtype = DType::from_u8(e[48]).ok_or(bad("", "unknown tensor dtype"))?;
        let ndim = e[49] as usize;
        if ndim > 4 {
            return Err(bad("", "tensor has more than 4 dimensions"));
        }
        let mut shape = [0u32; 4];
        for (d, s) in shape.iter_mut().enumerate() {
            *s = u32_at(e, 52 + 4 * d);
        }
        let off = u32_at(e, 68) as usize;
        let nbytes = u32_at(e, 72) as usize;
        let scale = f32::from_le_bytes([e[76], e[77], e[78], e[79]]);
        let elems = shape[..ndim]
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d as usize))
            .ok_or(bad("", "tensor shape overflows"))?;
        if elems.checked_mul(dtype.size()) != Some(nbytes) {
            return Err(bad("", "tensor byte length does not match its shape"));
        }
        if !off.is_multiple_of(16) {
            return Err(bad("", "tensor data not 16-byte aligned"));
        }
        let table_end = HEADER + self.count * TABLE_ENTRY;
        let end = off
            .checked_add(nbytes)
            .ok_or(bad("", "tensor data out of bounds"))?;
        if off < table_end || end > b.len() - 4 {
            return Err(bad("", "tensor data out of bounds"));
        }
        if !scale.is_finite() || scale < 0.0 {
            return Err(bad(
                "",
                "tensor quantization scale is negative or not finite",
            ));
        }
        Ok(TensorInfo {
            name,
            dtype,
            ndim,
            shape,
            scale,
            data: &b[off..end],
        })
    }

    /// The entry called `name` (a linear scan of the table).
    pub fn find(&self, name: &str) -> Option<TensorInfo<'w>> {
        // Only an entry whose name field holds `name` and its terminator can match,
        // so the byte comparison skips parsing (and UTF-8 checking) the others:
        // the engine looks its layers up on every call. The terminator is checked
        // first: one byte rules out every name of another length without a
        // comparison of the bytes.
        let key = name.as_bytes();
        (0..self.count)
            .filter(|&i| {
                let start = HEADER + i * TABLE_ENTRY;
                let field = self.bytes.get(start..start + NAME_LEN).unwrap_or(&[]);
                field.get(key.len()) == Some(&0) && field.get(..key.len()) == Some(key)
            })
            .filter_map(|i| self.entry(i).ok())
            .find(|t| t.name == name)
    }

    /// Tensor `name` as a typed slice of exactly `len` elements of type `T`.
    /// `label` (a `'static` name, usually the layer) goes into the error.
    pub fn typed<T: TensorElem>(
        &self,
        name: &str,
        label: &'static str,
        len: usize,
    ) -> Result<&'w [T], Error> {
        let t = self
            .find(name)
            .ok_or(bad(label, "tensor missing from the weights file"))?;
        if t.dtype != T::DTYPE {
            return Err(bad(label, "tensor has the wrong dtype for this precision"));
        }
        if t.len() != len {
            return Err(bad(label, "tensor has the wrong shape for the spec"));
        }
        Ok(cast(t.data))
    }

    /// The per-tensor scale of entry `name`.
    pub fn scale(&self, name: &str, label: &'static str) -> Result<f32, Error> {
        let t = self
            .find(name)
            .ok_or(bad(label, "tensor missing from the weights file"))?;
        if t.scale.is_nan() || t.scale <= 0.0 {
            return Err(bad(label, "quantization scale must be > 0"));
        }
        Ok(t.scale)
    }
}

/// Reinterprets aligned, length-checked bytes (see [`WeightsFile::entry`]).
fn cast<T: TensorElem>(b: &[u8]) -> &[T] {
    let n = b.len() / core::mem::size_of::<T>();
    if n == 0 || !(b.as_ptr() as usize).is_multiple_of(core::mem::align_of::<T>()) {
        return &[];
    }
    // SAFETY: the data is 16-byte aligned (file start and offsets are checked),
    // holds n * size_of::<T>() bytes, and every bit pattern is a valid T (Element).
    unsafe { core::slice::from_raw_parts(b.as_ptr().cast::<T>(), n) }
}

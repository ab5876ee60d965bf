//! The one error type of the core.
//!
//! Every public function that can be handed bad input returns `Result<_, Error>`;
//! nothing reachable from the public API panics. Each variant says *what* is wrong
//! and, where it helps, *where* (which buffer, which view) and by how much.

use core::fmt;

/// Which caller buffer an [`Error::BufferSize`] refers to.
pub type BufferName = &'static str;

/// Everything that can go wrong in the core.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Error {
    /// A caller-provided slice has the wrong number of elements.
    BufferSize {
        /// The argument, e.g. `"ref_features"`.
        buffer: BufferName,
        /// Elements the call needs.
        expected: usize,
        /// Elements the caller passed.
        got: usize,
    },
    /// The arena cannot hold the next buffer.
    ArenaTooSmall {
        /// What was being allocated.
        buffer: BufferName,
        /// Bytes the whole request needs from the start of the arena
        /// (already used + padding + this buffer).
        needed: usize,
        /// Bytes the arena has in total.
        available: usize,
    },
    /// Image or feature-map dimensions are zero, too large, or inconsistent.
    BadDimensions {
        /// What is wrong, e.g. `"feature map has zero width"`.
        what: &'static str,
    },
    /// Intrinsics with a zero, negative or non-finite focal length, or a
    /// non-finite principal point.
    BadIntrinsics {
        /// View index (0 = reference, k = source k).
        view: usize,
    },
    /// A pose with a non-finite entry, or whose rotation is not orthonormal with
    /// determinant +1 (to 1e-3), or whose last row is not (0, 0, 0, 1).
    BadPose {
        /// View index (0 = reference, k = source k).
        view: usize,
        /// What is wrong with it.
        what: &'static str,
    },
    /// A count of views outside what the call supports.
    ViewCount {
        /// Views passed.
        got: usize,
        /// Smallest number supported.
        min: usize,
        /// Largest number supported.
        max: usize,
    },
    /// A weights file that is truncated, corrupted, of another version or spec, or
    /// lacks a tensor the network needs.
    BadWeights {
        /// The layer or tensor concerned (`""` for the file as a whole).
        tensor: &'static str,
        /// What is wrong.
        what: &'static str,
    },
    /// A numeric parameter out of range (e.g. a non-positive quantization scale).
    BadParameter {
        /// Which parameter, and the rule it breaks.
        what: &'static str,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::BufferSize {
                buffer,
                expected,
                got,
            } => write!(
                f,
                "buffer `{buffer}` has {got} elements, the call needs {expected}"
            ),
            Error::ArenaTooSmall {
                buffer,
                needed,
                available,
            } => write!(
                f,
                "arena too small for `{buffer}`: needs {needed} bytes, has {available}"
            ),
            Error::BadDimensions { what } => write!(f, "bad dimensions: {what}"),
            Error::BadIntrinsics { view } => write!(
                f,
                "view {view}: intrinsics must have finite fx, fy > 0 and finite cx, cy"
            ),
            Error::BadPose { view, what } => write!(f, "view {view}: bad pose: {what}"),
            Error::ViewCount { got, min, max } => {
                write!(
                    f,
                    "{got} source views given, between {min} and {max} supported"
                )
            }
            Error::BadWeights { tensor: "", what } => write!(f, "bad weights file: {what}"),
            Error::BadWeights { tensor, what } => write!(f, "bad weights file: `{tensor}`: {what}"),
            Error::BadParameter { what } => write!(f, "bad parameter: {what}"),
        }
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for Error {
    fn format(&self, f: defmt::Formatter<'_>) {
        match *self {
            Error::BufferSize {
                buffer,
                expected,
                got,
            } => defmt::write!(
                f,
                "buffer {=str}: {=usize} elements, needs {=usize}",
                buffer,
                got,
                expected
            ),
            Error::ArenaTooSmall {
                buffer,
                needed,
                available,
            } => defmt::write!(
                f,
                "arena too small for {=str}: needs {=usize} B, has {=usize} B",
                buffer,
                needed,
                available
            ),
            Error::BadDimensions { what } => defmt::write!(f, "bad dimensions: {=str}", what),
            Error::BadIntrinsics { view } => {
                defmt::write!(f, "view {=usize}: bad intrinsics", view)
            }
            Error::BadPose { view, what } => {
                defmt::write!(f, "view {=usize}: bad pose: {=str}", view, what)
            }
            Error::ViewCount { got, min, max } => defmt::write!(
                f,
                "{=usize} views, {=usize}..={=usize} supported",
                got,
                min,
                max
            ),
            Error::BadWeights { tensor, what } => {
                defmt::write!(f, "bad weights: {=str}: {=str}", tensor, what)
            }
            Error::BadParameter { what } => defmt::write!(f, "bad parameter: {=str}", what),
        }
    }
}

/// Checks that `buf` has exactly `expected` elements.
#[inline]
pub(crate) fn check_len<T>(buffer: BufferName, buf: &[T], expected: usize) -> Result<(), Error> {
    if buf.len() == expected {
        Ok(())
    } else {
        Err(Error::BufferSize {
            buffer,
            expected,
            got: buf.len(),
        })
    }
}

//! Caller-owned memory: a bump arena over a `&mut [u8]`.
//!
//! The core never allocates. Every buffer a computation needs comes either from a
//! slice the caller passes in or from an [`Arena`] over a caller-owned byte buffer
//! (in firmware, a `static`). Buffer sizes are `const fn`s of the problem size
//! (see `CorrPyramid::storage_len` in the correlation module, and friends) so a firmware image can
//! size its static storage at compile time; [`bytes_for`] turns an element count
//! into the arena bytes it takes.
//!
//! Layout rule: every allocation starts on an [`ALIGN`]-byte boundary and occupies a
//! multiple of [`ALIGN`] bytes, so a plan is the sum of [`bytes_for`] over its
//! buffers, plus at most `ALIGN - 1` bytes of lead-in when the caller's buffer does
//! not itself start on a boundary ([`Arena::required_len`]). [`Arena::used`] reports
//! the bytes consumed after the lead-in, which equals the plan exactly.

use crate::error::Error;
use core::mem::{align_of, size_of};

/// Alignment, in bytes, of every arena allocation (enough for 128-bit SIMD loads).
pub const ALIGN: usize = 16;

/// Plain-old-data element types the arena may hand out.
///
/// # Safety
/// Implementors must be `Copy`, have no padding, accept **every** bit pattern
/// (in particular all-zero) as a valid value, and have an alignment of at most
/// [`ALIGN`]: buffers are reinterpreted from bytes (the engine's arena regions, the
/// weights file).
pub unsafe trait Element: Copy + 'static {}

// SAFETY: primitive numeric types: no padding, every bit pattern is valid, align <= 16.
unsafe impl Element for u8 {}
unsafe impl Element for i8 {}
unsafe impl Element for u16 {}
unsafe impl Element for i16 {}
unsafe impl Element for u32 {}
unsafe impl Element for i32 {}
unsafe impl Element for f32 {}
// SAFETY: `half::f16` is `repr(transparent)` over `u16`.
unsafe impl Element for half::f16 {}

/// Arena bytes taken by a buffer of `n` elements of `elem_size` bytes:
/// `n * elem_size` rounded up to a multiple of [`ALIGN`].
pub const fn bytes_for(n: usize, elem_size: usize) -> usize {
    let b = n.saturating_mul(elem_size);
    if b > usize::MAX - ALIGN {
        return usize::MAX; // saturated: no such buffer exists
    }
    b.div_ceil(ALIGN) * ALIGN
}

/// A bump allocator over a caller-owned byte buffer. Allocations live as long as
/// the buffer (`'a`); there is no free, a new computation makes a new `Arena`.
pub struct Arena<'a> {
    rest: &'a mut [u8],
    capacity: usize,
    used: usize,
}

impl<'a> Arena<'a> {
    /// Total buffer length needed for a plan of `payload` bytes (the sum of
    /// [`bytes_for`] over the buffers), whatever the buffer's own alignment.
    pub const fn required_len(payload: usize) -> usize {
        payload + ALIGN - 1
    }

    /// Wraps `buf`. Up to `ALIGN - 1` leading bytes are skipped so that every
    /// allocation is aligned.
    pub fn new(buf: &'a mut [u8]) -> Self {
        let lead = buf.as_ptr().align_offset(ALIGN).min(buf.len());
        let (_, rest) = buf.split_at_mut(lead);
        let capacity = rest.len();
        Arena {
            rest,
            capacity,
            used: 0,
        }
    }

    /// Bytes usable after the alignment lead-in.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Bytes handed out so far (after the lead-in), padding included. Allocation
    /// only grows, so this is also the peak.
    pub fn used(&self) -> usize {
        self.used
    }

    /// Allocates `n` zeroed elements of `T`. `buffer` names the request in the
    /// error, which states the bytes needed in total.
    pub fn alloc<T: Element>(
        &mut self,
        buffer: &'static str,
        n: usize,
    ) -> Result<&'a mut [T], Error> {
        const { assert!(align_of::<T>() <= ALIGN) };
        let too_big = Error::ArenaTooSmall {
            buffer,
            needed: usize::MAX,
            available: self.capacity,
        };
        let bytes = n.checked_mul(size_of::<T>()).ok_or(too_big)?;
        let padded = bytes.checked_next_multiple_of(ALIGN).ok_or(too_big)?;
        if padded > self.rest.len() {
            return Err(Error::ArenaTooSmall {
                buffer,
                needed: self.used.saturating_add(padded),
                available: self.capacity,
            });
        }
        let rest = core::mem::take(&mut self.rest);
        let (head, tail) = rest.split_at_mut(padded);
        self.rest = tail;
        self.used += padded;
        head.fill(0);
        // SAFETY: `head` starts on an ALIGN boundary (the start was aligned and every
        // allocation is a multiple of ALIGN), ALIGN >= align_of::<T>(), it holds at
        // least n * size_of::<T>() bytes, is exclusively borrowed for 'a, and all-zero
        // bytes are a valid T (Element's contract).
        Ok(unsafe { core::slice::from_raw_parts_mut(head.as_mut_ptr().cast::<T>(), n) })
    }
}

/// Views `bytes` as `n` elements of `T` without touching them (their bytes are
/// whatever an earlier phase left there). Errors when `bytes` is misaligned for
/// `T` or shorter than `n` elements.
pub fn cast_mut<T: Element>(bytes: &mut [u8], n: usize) -> Result<&mut [T], Error> {
    let need = n.saturating_mul(size_of::<T>());
    if need > bytes.len() || !(bytes.as_ptr() as usize).is_multiple_of(align_of::<T>()) {
        return Err(Error::BadParameter {
            what: "arena region misaligned or too short (internal layout error)",
        });
    }
    // SAFETY: aligned for T, at least n * size_of::<T>() bytes, exclusively
    // borrowed for the returned lifetime, and every bit pattern is a valid T.
    Ok(unsafe { core::slice::from_raw_parts_mut(bytes.as_mut_ptr().cast::<T>(), n) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_equals_use_and_alignment_holds() {
        let mut buf = [0u8; 256 + ALIGN];
        let plan = bytes_for(3, 4) + bytes_for(5, 2) + bytes_for(17, 1);
        let mut arena = Arena::new(&mut buf[1..]);
        let a: &mut [f32] = arena.alloc("a", 3).unwrap();
        let b: &mut [i16] = arena.alloc("b", 5).unwrap();
        let c: &mut [u8] = arena.alloc("c", 17).unwrap();
        assert_eq!(a.as_ptr() as usize % ALIGN, 0);
        assert_eq!(b.as_ptr() as usize % ALIGN, 0);
        assert_eq!((a.len(), b.len(), c.len()), (3, 5, 17));
        assert_eq!(arena.used(), plan);
    }

    #[test]
    fn too_small_says_how_much() {
        let mut buf = [0u8; 64 + ALIGN];
        let mut arena = Arena::new(&mut buf);
        let _x: &mut [f32] = arena.alloc("x", 8).unwrap();
        let err = arena.alloc::<f32>("y", 16).unwrap_err();
        assert_eq!(
            err,
            Error::ArenaTooSmall {
                buffer: "y",
                needed: 32 + 64,
                available: arena.capacity()
            }
        );
        assert!(matches!(
            arena.alloc::<f32>("z", usize::MAX / 2),
            Err(Error::ArenaTooSmall { .. })
        ));
    }
}

//! The 32-bit Arm kernels' views of int8 and int16 data as words: the column
//! scratch ([`words`], [`words_mut`]) and four int8 ([`load_u32`]).

/// The int16 columns as little-endian words (word k = `(cols[2k], cols[2k+1])`);
/// `None` unless 4-byte aligned (which the block driver checks up front).
#[inline(always)]
pub(super) fn words(cols: &[i16]) -> Option<&[u32]> {
    if !(cols.as_ptr() as usize).is_multiple_of(4) {
        return None;
    }
    // SAFETY: aligned for u32, `len / 2` words lie inside `cols`, any bits are valid.
    Some(unsafe { core::slice::from_raw_parts(cols.as_ptr().cast::<u32>(), cols.len() / 2) })
}

/// Mutable [`words`].
#[inline(always)]
pub(super) fn words_mut(cols: &mut [i16]) -> Option<&mut [u32]> {
    if !(cols.as_ptr() as usize).is_multiple_of(4) {
        return None;
    }
    // SAFETY: as in `words`, and the borrow of `cols` is exclusive for the result's life.
    Some(unsafe {
        core::slice::from_raw_parts_mut(cols.as_mut_ptr().cast::<u32>(), cols.len() / 2)
    })
}

/// The first four int8 of `q` as a little-endian word (one unaligned LDR).
#[inline(always)]
pub(super) fn load_u32(q: &[i8]) -> u32 {
    if q.len() < 4 {
        return 0;
    }
    // SAFETY: at least 4 readable bytes; `read_unaligned` has no alignment
    // requirement, and any bits are a valid u32.
    unsafe { q.as_ptr().cast::<u32>().read_unaligned() }
}

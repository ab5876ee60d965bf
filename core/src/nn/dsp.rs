//! The Arm DSP-extension instructions the int8 kernels use (`SXTB16`, `SMLAD`),
//! through inline `asm!` where `cfg(corrdepth_dsp)` is set (see the build script)
//! and as portable Rust with the same results on other 32-bit Arm cores.

/// `SXTB16`: bytes 0 and 2 of `x`, sign-extended into the two halfwords.
#[cfg(corrdepth_dsp)]
#[inline(always)]
pub(crate) fn sxtb16(x: u32) -> u32 {
    let r: u32;
    // SAFETY: register-only arithmetic.
    unsafe {
        core::arch::asm!("sxtb16 {r}, {x}", x = in(reg) x, r = lateout(reg) r, options(pure, nomem, nostack));
    }
    r
}

/// `SXTB16 ..., ROR #8`: bytes 1 and 3 of `x`, sign-extended.
#[cfg(corrdepth_dsp)]
#[inline(always)]
pub(crate) fn sxtb16_ror8(x: u32) -> u32 {
    let r: u32;
    // SAFETY: register-only arithmetic.
    unsafe {
        core::arch::asm!("sxtb16 {r}, {x}, ror #8", x = in(reg) x, r = lateout(reg) r, options(pure, nomem, nostack));
    }
    r
}

/// Portable `SXTB16 ..., ROR #8`.
#[cfg(not(corrdepth_dsp))]
#[inline(always)]
pub(crate) fn sxtb16_ror8(x: u32) -> u32 {
    sxtb16(x.rotate_right(8))
}

/// `SMLAD`: `acc + lo(a) lo(b) + hi(a) hi(b)` over signed halfwords (may set Q,
/// which nothing reads; the q8 sums never overflow i32).
#[cfg(corrdepth_dsp)]
#[inline(always)]
pub(crate) fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let r: i32;
    // SAFETY: register-only arithmetic.
    unsafe {
        core::arch::asm!(
            "smlad {r}, {a}, {b}, {c}",
            a = in(reg) a,
            b = in(reg) b,
            c = in(reg) acc,
            r = lateout(reg) r,
            options(pure, nomem, nostack),
        );
    }
    r
}

/// Portable `SXTB16` (Cortex-M0/M3 and other Arm cores without DSP).
#[cfg(not(corrdepth_dsp))]
#[inline(always)]
pub(crate) fn sxtb16(x: u32) -> u32 {
    let lo = (x as u8 as i8 as i16) as u16 as u32;
    let hi = ((x >> 16) as u8 as i8 as i16) as u16 as u32;
    lo | (hi << 16)
}

/// Portable `SMLAD`.
#[cfg(not(corrdepth_dsp))]
#[inline(always)]
pub(crate) fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let p = |x: u32, y: u32| (x as u16 as i16 as i32) * (y as u16 as i16 as i32);
    acc.wrapping_add(p(a, b)).wrapping_add(p(a >> 16, b >> 16))
}

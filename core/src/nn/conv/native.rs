//! The build's instruction set: the one table of `#[cfg]` lines that chooses
//! among the instruction sets' folders ([`super::isa`] says what each
//! provides). A new instruction set is one more line here.

/// The instruction set of this build: x86-64 with AVX2.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
pub(crate) type Native = super::x86_64::Avx2;

/// The instruction set of this build: aarch64 (NEON, and `SDOT` where the
/// caller found it).
#[cfg(target_arch = "aarch64")]
pub(crate) type Native = super::aarch64::Neon;

/// The instruction set of this build: 32-bit Arm (the DSP extension on
/// Cortex-M4/M7).
#[cfg(target_arch = "arm")]
pub(crate) type Native = super::arm::Arm;

/// The instruction set of this build: the portable kernels (no folder of its
/// own for this target).
#[cfg(not(any(
    all(target_arch = "x86_64", target_feature = "avx2"),
    target_arch = "aarch64",
    target_arch = "arm"
)))]
pub(crate) type Native = super::portable::Portable;

/// int16 scratch of the x86-64 strip ([`super::conv_q8_strip_len`]); 0 on
/// targets without one. A `const fn`, so not a method of the trait.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
pub(crate) const fn strip_len(s: &super::shape::ConvShape) -> usize {
    super::x86_64::strip_len(s)
}

/// int16 scratch of the x86-64 strip ([`super::conv_q8_strip_len`]); 0 on
/// targets without one.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
pub(crate) const fn strip_len(_: &super::shape::ConvShape) -> usize {
    0
}

//! The kernel choice every computation takes: [`Kernel`].

/// Which implementation of a kernel to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Kernel {
    /// The portable scalar reference: plain loops, obviously correct.
    Scalar,
    /// The SIMD version, held to the scalar one by the tests: `wide` vectors for
    /// the float kernels, `core::arch` intrinsics (AVX2, NEON) and inline `asm!`
    /// (Cortex-M `SMLAD`) for most q8 ones.
    Simd,
    /// [`Kernel::Simd`] with the q8 convolutions' and the q8 correlation's dot
    /// products on the CPU's int8 dot-product instruction: `SDOT` (Armv8.2
    /// FEAT_DotProd) on aarch64. On every other target it runs exactly
    /// [`Kernel::Simd`]. Integer sums are exact, so all three give the same bits.
    ///
    /// The `no_std` core cannot ask the CPU what it has; the caller does (the host:
    /// `is_aarch64_feature_detected!("dotprod")`) and vouches for it through
    /// [`DotProduct::assume_present`].
    SimdDot(DotProduct),
}

impl Kernel {
    /// `Some` when the q8 dot products may use the CPU's dot-product instruction.
    #[inline(always)]
    pub(crate) fn dot_product(self) -> Option<DotProduct> {
        match self {
            Kernel::SimdDot(d) => Some(d),
            _ => None,
        }
    }
}

/// Proof, given by the caller, that the CPU running the core has the int8
/// dot-product instruction [`Kernel::SimdDot`] uses (aarch64 FEAT_DotProd).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DotProduct(());

impl DotProduct {
    /// The token for [`Kernel::SimdDot`].
    ///
    /// # Safety
    ///
    /// On aarch64, every CPU that runs a computation given
    /// `Kernel::SimdDot(token)` must implement FEAT_DotProd (`SDOT`): on one that
    /// does not, the instruction is undefined. A `std` caller checks
    /// `std::arch::is_aarch64_feature_detected!("dotprod")` first. On other
    /// targets the token is never used to select an instruction and this is
    /// always safe.
    pub const unsafe fn assume_present() -> DotProduct {
        DotProduct(())
    }
}

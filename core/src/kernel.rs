//! The kernel choice every computation takes: [`Kernel`].

/// Which implementation of a kernel to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Kernel {
    /// The portable scalar reference: plain loops, obviously correct.
    Scalar,
    /// The SIMD version (`wide`), held to the scalar one by the tests.
    Simd,
}

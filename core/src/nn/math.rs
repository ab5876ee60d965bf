//! The transcendental functions of the float paths and of the final depth:
//! `exp`, `ln` and `tanh` in f32. From libm (correctly rounded to about 1 ulp)
//! by default; with the `micromath` feature from micromath's approximations
//! (fewer instructions on cores without an FPU for them, relative errors up to
//! about 1e-3), on every target alike, so a build gives the same bits everywhere.

/// `e^x`.
#[inline]
pub fn expf(x: f32) -> f32 {
    #[cfg(feature = "micromath")]
    {
        micromath::F32Ext::exp(x)
    }
    #[cfg(not(feature = "micromath"))]
    {
        libm::expf(x)
    }
}

/// Natural logarithm.
#[inline]
pub fn logf(x: f32) -> f32 {
    #[cfg(feature = "micromath")]
    {
        micromath::F32Ext::ln(x)
    }
    #[cfg(not(feature = "micromath"))]
    {
        libm::logf(x)
    }
}

/// Hyperbolic tangent (with micromath: `1 - 2 / (e^(2x) + 1)`, saturating to
/// +-1 past |x| = 10, where it is 1 in f32).
#[inline]
pub fn tanhf(x: f32) -> f32 {
    #[cfg(feature = "micromath")]
    {
        if x.abs() > 10.0 {
            return if x > 0.0 { 1.0 } else { -1.0 };
        }
        1.0 - 2.0 / (expf(2.0 * x) + 1.0)
    }
    #[cfg(not(feature = "micromath"))]
    {
        libm::tanhf(x)
    }
}

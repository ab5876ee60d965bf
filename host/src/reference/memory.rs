//! How much memory a forward pass of the float reference may take, and the
//! estimate that refuses a spec before it allocates.

use corrdepth_core::spec::Spec;

/// The default of [`set_memory_limit`]: 8 GiB.
pub const DEFAULT_MEMORY_LIMIT: u64 = 8 << 30;

pub(super) static MEMORY_LIMIT: std::sync::atomic::AtomicU64 =
    std::sync::atomic::AtomicU64::new(DEFAULT_MEMORY_LIMIT);

/// Sets the most memory a forward pass of the reference may need, bytes (the
/// CLI's `--memory-limit`); [`Reference::forward`] refuses a spec whose
/// [`memory_estimate`] is above it before allocating anything.
pub fn set_memory_limit(bytes: u64) {
    MEMORY_LIMIT.store(bytes, std::sync::atomic::Ordering::Relaxed);
}

/// Bytes a forward pass of `spec` holds at its peak, from above: per source
/// view the correlation pyramid twice (its levels and their flattened copies,
/// `n (n + n/3 + 4)` f32 for `n` cells at 1/8) plus the `n x n` product it is
/// made from, and the encoders' largest activations (every image at 1/2 with
/// up to 64 channels, three copies).
pub fn memory_estimate(spec: &Spec) -> u64 {
    let n = (spec.width as u64 / 8) * (spec.height as u64 / 8);
    let pyramid = n.saturating_mul(n + n / 3 + 4).saturating_mul(2);
    let correlation = pyramid.saturating_add(n.saturating_mul(n));
    let half = (spec.width as u64 / 2) * (spec.height as u64 / 2);
    let images = spec.views as u64 + 1;
    let encoders = half
        .saturating_mul(64)
        .saturating_mul(images)
        .saturating_mul(3);
    correlation
        .saturating_mul(spec.views as u64)
        .saturating_add(encoders)
        .saturating_mul(4)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{Inject, Input, Reference};
    use crate::weights::Weights;

    /// A spec past the limit is refused before any allocation (the 2048x2048
    /// one needs about 46 GiB), and `tiny` is far below it.
    #[test]
    fn huge_specs_are_refused_before_allocating() {
        let huge = Spec {
            width: 2048,
            height: 2048,
            ..Spec::TINY
        };
        assert!(memory_estimate(&huge) > 40 << 30);
        assert!(memory_estimate(&Spec::TINY) < 64 << 20);
        let w = Weights::init(&huge, 0).unwrap();
        let image = vec![0.5f32; 2048 * 2048 * 3];
        let identity = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let input = Input {
            images: vec![&image[..]; 3],
            k: vec![[500.0, 500.0, 1024.0, 1024.0]; 3],
            poses: vec![identity; 3],
        };
        let err = Reference::new(&w)
            .forward(&input, &Inject::default())
            .err()
            .expect("a 46 GiB forward pass was attempted");
        assert!(err.to_string().contains("--memory-limit"), "{err}");
    }
}

//! # corrdepth-host
//!
//! The std side of corrdepth. For now it holds the benchmark that compares the
//! core's correlation volume with `candle-core`'s CPU matmul (`benches/`); the float
//! reference network, loaders, synthetic scenes, metrics and the full CLI follow.

pub use corrdepth_core as core;

/// Deterministic pseudo-random feature maps for tests and benchmarks
/// (SplitMix64, uniform in [-1, 1)).
pub fn random_features(seed: u64, n: usize) -> Vec<f32> {
    let mut state = seed;
    (0..n)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

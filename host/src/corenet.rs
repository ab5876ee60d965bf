//! Running the no_std core ([`corrdepth_core::Engine`]) from the host: aligned
//! weight buffers, an arena, cameras from manifest-style inputs, and taps
//! collected into memory.

use crate::split::HelperArena;
use anyhow::{anyhow, ensure, Result};
use corrdepth_core::engine::{Input, NoTaps, Tap, Taps};
use corrdepth_core::{Engine, Kernel, Precision, RunStats};
use std::collections::BTreeMap;

/// 16 bytes on a 16-byte boundary (`u128` is only 8-aligned on some targets).
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct Block([u8; 16]);

/// Bytes on a 16-byte boundary (what [`Engine::new`] requires).
#[derive(Clone)]
pub struct AlignedBytes {
    words: Vec<Block>,
    len: usize,
}

impl AlignedBytes {
    /// Copies `b`.
    pub fn new(b: &[u8]) -> Self {
        let mut words = vec![Block([0; 16]); b.len().div_ceil(16)];
        let len = b.len();
        // SAFETY-free copy through the byte view.
        let dst = bytes_mut(&mut words);
        dst[..len].copy_from_slice(b);
        AlignedBytes { words, len }
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        let all = bytes(&self.words);
        &all[..self.len]
    }
}

fn bytes(w: &[Block]) -> &[u8] {
    // SAFETY: Block is 16 plain bytes without padding.
    unsafe { std::slice::from_raw_parts(w.as_ptr().cast::<u8>(), w.len() * 16) }
}

fn bytes_mut(w: &mut [Block]) -> &mut [u8] {
    // SAFETY: as above, and every byte pattern is a valid Block.
    unsafe { std::slice::from_raw_parts_mut(w.as_mut_ptr().cast::<u8>(), w.len() * 16) }
}

/// The fastest kernels of the core on this CPU: [`Kernel::SimdDot`] on an
/// aarch64 CPU with the int8 dot-product instruction (FEAT_DotProd, detected here
/// at run time: the `no_std` core cannot ask), else [`Kernel::Simd`]. On x86-64 the
/// SIMD instruction set is fixed when building (`.cargo/config.toml` builds for
/// x86-64-v3, AVX2). Every choice gives the same output bits.
pub fn fastest_kernel() -> Kernel {
    #[cfg(target_arch = "aarch64")]
    if std::arch::is_aarch64_feature_detected!("dotprod") {
        // SAFETY: the CPU running this process implements FEAT_DotProd.
        return Kernel::SimdDot(unsafe { corrdepth_core::DotProduct::assume_present() });
    }
    Kernel::Simd
}

/// A core network: its weights file, the engine over it (parsed and checked once,
/// when the network is made, as a firmware does at start-up: not again for every
/// inference) and an arena sized for it, on the [`fastest_kernel`] unless
/// [`CoreNet::set_kernel`] chooses another.
pub struct CoreNet {
    /// Borrows `bytes`' heap buffer (see [`CoreNet::new`]); declared first so that
    /// it is dropped before the buffer.
    engine: Box<Engine<'static>>,
    arena: Vec<u8>,
    /// The second arena of [`CoreNet::run_split`], allocated on its first call.
    helper: Option<HelperArena>,
    bytes: AlignedBytes,
}

/// An owned tuple: RGB8 images, intrinsics and camera-to-world poses, reference first.
pub type Views8 = (Vec<Vec<u8>>, Vec<[f64; 4]>, Vec<[[f64; 4]; 4]>);

/// One inference's input in manifest form (reference first).
pub struct CoreInput<'a> {
    /// RGB8 images at the spec's size.
    pub images: Vec<&'a [u8]>,
    /// Intrinsics.
    pub k: Vec<[f64; 4]>,
    /// Camera-to-world poses.
    pub poses: Vec<[[f64; 4]; 4]>,
}

/// The largest arena the host allocates for a core network, bytes (16 GiB; the
/// `paper` spec's q8 arena is 143 MB, the largest spec the core accepts, 2048x2048,
/// needs about 46 GB at f32).
pub const MAX_ARENA: usize = 16 << 30;

/// An error when `spec`'s core arena at `precision` is past [`MAX_ARENA`] (the
/// check [`CoreNet::new`] makes, for callers that would work before it).
pub fn check_arena(
    spec: &corrdepth_core::spec::Spec,
    precision: corrdepth_core::Precision,
) -> Result<()> {
    check_arena_len(corrdepth_core::Engine::arena_len(spec, precision))
}

/// An error when an arena of `len` bytes is past [`MAX_ARENA`].
pub fn check_arena_len(len: usize) -> Result<()> {
    anyhow::ensure!(
        len <= MAX_ARENA,
        "the spec needs an arena of {len} bytes, above the host's limit of {MAX_ARENA} \
         (16 GiB): use a smaller spec or a lower precision"
    );
    Ok(())
}

/// A zeroed arena of `len` bytes, or an error (past [`MAX_ARENA`], or when the
/// memory is not there) instead of an allocation abort.
pub(crate) fn allocate_arena(len: usize) -> Result<Vec<u8>> {
    check_arena_len(len)?;
    let mut arena = Vec::new();
    arena
        .try_reserve_exact(len)
        .map_err(|_| anyhow!("cannot allocate the core arena of {len} bytes"))?;
    arena.resize(len, 0);
    Ok(arena)
}

impl CoreNet {
    /// Parses and checks a core weights file.
    pub fn new(file: &[u8]) -> Result<Self> {
        let bytes = AlignedBytes::new(file);
        // SAFETY: the slice points into `bytes.words`' heap buffer, which stays at
        // one address while the `AlignedBytes` moves (into the struct below) and is
        // never written or freed while the engine lives: `bytes` is private,
        // never mutated, and dropped after `engine` (field order). The `'static`
        // never leaves the struct: every method hands out `&self`-bounded borrows.
        // Keep it so: `words` stays a `Vec` (its buffer does not move with it), no
        // method may hand out `&mut Engine` or a borrow of the file that outlives
        // `&self`, and nothing may replace or write `bytes`.
        let view: &'static [u8] = unsafe { &*(bytes.as_slice() as *const [u8]) };
        let mut engine = Engine::new(view).map_err(|e| anyhow!("core weights: {e}"))?;
        engine.set_kernel(fastest_kernel());
        let arena = allocate_arena(Engine::arena_len(engine.spec(), engine.precision()))?;
        Ok(CoreNet {
            engine: Box::new(engine),
            arena,
            helper: None,
            bytes,
        })
    }

    /// Another network over the same weights file with its own arena (for a worker
    /// thread), with the same kernels.
    pub fn duplicate(&self) -> Result<Self> {
        let mut net = CoreNet::new(self.bytes.as_slice())?;
        net.set_kernel(self.engine.kernel());
        Ok(net)
    }

    /// Selects the kernels.
    pub fn set_kernel(&mut self, k: Kernel) {
        self.engine.set_kernel(k);
    }

    /// The engine over the weights.
    pub fn engine(&self) -> &Engine<'_> {
        &self.engine
    }

    /// The precision.
    pub fn precision(&self) -> Precision {
        self.engine.precision()
    }

    /// Runs one inference; returns the depth (metres) and the run's stats.
    pub fn run(
        &mut self,
        input: &CoreInput<'_>,
        taps: &mut dyn Taps,
    ) -> Result<(Vec<f32>, RunStats)> {
        self.run_on(input, Some(taps))
    }

    /// [`CoreNet::run`] on two threads (`Engine::run_split`, [`crate::split`]):
    /// the same depth bit for bit, no taps.
    pub fn run_split(&mut self, input: &CoreInput<'_>) -> Result<(Vec<f32>, RunStats)> {
        if self.helper.is_none() {
            self.helper = Some(HelperArena::new(&self.engine)?);
        }
        self.run_on(input, None)
    }

    /// One inference: with `taps` on this thread, without on two.
    fn run_on(
        &mut self,
        input: &CoreInput<'_>,
        taps: Option<&mut dyn Taps>,
    ) -> Result<(Vec<f32>, RunStats)> {
        let e = &self.engine;
        let s = *e.spec();
        ensure!(
            input.images.len() == s.views as usize + 1,
            "the spec needs {} images, got {}",
            s.views as usize + 1,
            input.images.len()
        );
        let cams = crate::reference::cameras(&input.k, &input.poses)?;
        let mut depth = vec![0.0f32; s.width as usize * s.height as usize];
        let inp = Input {
            images: &input.images,
            cameras: &cams,
        };
        let stats = match (taps, self.helper.as_mut()) {
            (Some(taps), _) => e.run(&mut self.arena, &inp, &mut depth, taps),
            (None, Some(h)) => e.run_split(&mut self.arena, &mut h.helper(), &inp, &mut depth),
            (None, None) => e.run(&mut self.arena, &inp, &mut depth, &mut NoTaps),
        };
        Ok((depth, stats.map_err(|e| anyhow!("core engine: {e}"))?))
    }
}

/// RGB in `[0, 1]` to RGB8 (round to nearest), the core's input format.
pub fn to_rgb8(rgb: &[f32]) -> Vec<u8> {
    rgb.iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect()
}

/// A collected tensor (HWC, real values).
#[derive(Clone, Debug)]
pub struct Tensor {
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Channels.
    pub c: usize,
    /// Values.
    pub v: Vec<f32>,
}

/// Collects every tap (or only names in `only`) keyed by (name, view, iter).
#[derive(Default)]
pub struct Collect {
    /// Restrict to these names (empty: all, except per-pixel lookups).
    pub only: Vec<&'static str>,
    /// The tensors.
    pub map: BTreeMap<(String, u8, u8), Tensor>,
}

impl Taps for Collect {
    fn tap(&mut self, t: &Tap<'_>) {
        // Markers (`corr.pyramid`) carry no tensor.
        if t.data.is_empty() || (!self.only.is_empty() && !self.only.contains(&t.name)) {
            return;
        }
        if self.only.is_empty() && (t.name == "flow.corr" || t.name == "depth.corr") {
            return;
        }
        let v = (0..t.data.len()).map(|i| t.data.get(i)).collect();
        self.map.insert(
            (t.name.to_string(), t.view, t.iter),
            Tensor {
                h: t.h,
                w: t.w,
                c: t.c,
                v,
            },
        );
    }
}

/// Largest absolute value seen per tap name (calibration), and per channel for
/// the values before an instance normalisation (`{layer}.pre`), which q8
/// stores at a scale per channel.
#[derive(Default, Debug, Clone)]
pub struct AbsMax {
    /// name -> max |value|.
    pub max: BTreeMap<String, f32>,
    /// name -> max |value| per channel (`.pre` taps only).
    pub per_channel: BTreeMap<String, Vec<f32>>,
}

impl Taps for AbsMax {
    fn tap(&mut self, t: &Tap<'_>) {
        if t.data.is_empty() {
            return;
        }
        if t.name == "corr.scale" {
            // Per level: the float build's `max |C_l| / 127`.
            for l in 0..t.data.len() {
                let e = self.max.entry(format!("corr.scale.{l}")).or_insert(0.0);
                *e = e.max(t.data.get(l));
            }
            return;
        }
        if t.name.ends_with(".pre") && t.c > 0 {
            let e = self
                .per_channel
                .entry(t.name.to_string())
                .or_insert_with(|| vec![0.0; t.c]);
            if e.len() == t.c {
                for i in 0..t.data.len() {
                    let v = t.data.get(i).abs();
                    if v.is_finite() && v > e[i % t.c] {
                        e[i % t.c] = v;
                    }
                }
            }
        }
        let mut m = 0.0f32;
        for i in 0..t.data.len() {
            let v = t.data.get(i).abs();
            if v.is_finite() && v > m {
                m = v;
            }
        }
        let e = self.max.entry(t.name.to_string()).or_insert(0.0);
        if m > *e {
            *e = m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A valid spec whose arena is past the host's limit is an error, not an
    /// allocation abort (2048x2048 at f32: about 46 GB of correlation pyramids).
    #[test]
    fn arenas_past_the_limit_are_errors() {
        let spec = corrdepth_core::spec::Spec {
            width: 2048,
            height: 2048,
            ..corrdepth_core::spec::Spec::TINY
        };
        let w = crate::weights::Weights::init(&spec, 0).unwrap();
        let file = crate::export::export_float(&w, corrdepth_core::Precision::F32).unwrap();
        let err = CoreNet::new(&file)
            .err()
            .expect("a 46 GB arena was accepted");
        assert!(err.to_string().contains("above the host's limit"), "{err}");
        assert!(allocate_arena(1 << 20).is_ok());
        // The same check without a weights file (q8 export runs it before
        // rendering its calibration scenes).
        assert!(check_arena(&spec, corrdepth_core::Precision::F32).is_err());
        assert!(check_arena(
            &corrdepth_core::spec::Spec::TINY,
            corrdepth_core::Precision::F32
        )
        .is_ok());
    }
}

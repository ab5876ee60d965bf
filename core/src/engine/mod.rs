//! The whole network over one caller-owned arena: [`Engine`].
//!
//! ```text
//! images (RGB8, HWC) ─┬─ cnet ─ skips, context ─────────────────────────────────────┐
//!                     └─ fnet ─ features ─ pyramids ─┬─ flow init ─ triangulate ─ refine ─ upsample ─ depth
//! ```
//! One module per stage of the paper, in pipeline order: [`encoder`] (`fnet`,
//! `cnet`), [`pyramid`] (the correlation pyramids), [`flow_init`] (flow
//! iterations and closed-form triangulation), [`refine`] (depth iterations),
//! [`upsample`] (three learned 2x stages). Both iterative stages run the one
//! [`update`] block. Every tensor is HWC. Precision comes from the weights file
//! ([`Precision`]): each stage is written once over [`backend::Backend`].
//!
//! # Memory
//! Each stage declares its buffers once, in a `const fn` plan ([`plan`](mod@plan)); the
//! engine's [`Plan`] composes them, and [`Engine::arena_len`]`(spec, precision)`
//! is a `const fn` of it (firmware declares `static mut ARENA: [u8;
//! Engine::arena_len(&Spec::TINY, Precision::Q8)]`). [`RunStats::arena_used`]
//! reports how far into the arena the run reached, which equals the plan; tests
//! also check that no byte past it changes and that one byte less is refused
//! with the size needed.
//!
//! Stack: each stage's functions are `#[inline(never)]`, so the stages' frames
//! never add up (the stages run one after another); the peak is the deepest
//! single chain (the firmware paints and measures it).
//!
//! # q8 specifics
//! - Convolution inputs that are concatenations of tensors with different scales
//!   need no requantization: the exporter folds each part's scale into its weight
//!   columns before quantizing per output channel.
//! - Tensors produced outside convolutions are quantized with calibrated scales
//!   from the file: `act.flow.corr`, `act.flow.flow`, `act.depth.corr`,
//!   `act.depth.logd`, `act.up.s{1,2,3}.logd`; the pyramid uses `corr.scale`
//!   (per level) and `corr.requant`; the initial hidden states `tanh(x)` rescale
//!   int8 to Q3.12 with `cnet.hidden.requant` / `flow.hidden.requant`; residual
//!   blocks add with `{block}.conv2.add` (two multipliers, [`crate::nn::ops::add_relu_q8`]).
//!   How each layer's output is stored is the spec's layer table
//!   ([`crate::spec::Output`]).
//! - Flow, matches, log-depth and depth stay f32 (geometry is f32); they are
//!   computed with IEEE operations only, so q8 runs are bit-identical across
//!   targets. The q8 lookup samples in integers ([`crate::corr::accumulate_scalar`],
//!   [`crate::corr::LookupRescale`]), the same on every target and kernel.
//!
//! # Taps
//! [`Taps::tap`] sees every stage's tensor: each convolution output (named by its
//! layer), residual block outputs (`fnet.b1` ...), per-pixel lookups
//! (`flow.corr`, `depth.corr`, 1x1x196), `corr.scale` (per view, the 4 level scales
//! of a float build, only when [`Taps::wants`] data), `corr.pyramid` (per view,
//! after its pyramid is built: a marker with no data, for profiles), `flow` (per view and iteration, 2 channels x, y), `depth.init`
//! (metres), `logd.init` and `logd` (per refinement iteration), `up.sN.logd`
//! (upsampled log-depth entering stage N) and `up.sN.out` (log-depth after stage N).

pub mod backend;
mod backend_q8;
mod conv_scratch;
pub mod encoder;
pub mod flow_init;
pub mod fork;
pub mod interpreter;
pub mod layer;
pub mod plan;
pub mod pyramid;
pub mod refine;
pub mod stream;
pub mod taps;
pub mod update;
mod update_plan;
pub mod upsample;

use crate::arena::ALIGN;
use crate::error::Error;
use crate::geometry::{Cameras, TriangulationStats};
use crate::kernel::Kernel;
use crate::nn::conv::Part;
use crate::spec::{self, Spec};
use crate::weights::{Precision, WeightsFile};
use backend::{Backend, Float, QParams, Q8};
use fork::Helper;
use half::f16;
use layer::LayerRef;
use plan::{Buf, Memory, Stack};
use taps::{show, At};
pub use taps::{NoTaps, Tap, TapData, Taps};

/// One inference's input, at the spec's resolution.
pub struct Input<'a> {
    /// RGB8 images, HWC, reference first, then the spec's number of source views.
    pub images: &'a [&'a [u8]],
    /// Cameras at the input resolution (reference intrinsics, sources with
    /// relative poses; [`Cameras::new`] validates them).
    pub cameras: &'a Cameras,
}

/// What one run reads: the reference image, the cameras, and where the source
/// views' features come from.
pub(crate) struct Frames<'f> {
    /// RGB8, HWC, at the spec's size.
    pub reference: &'f [u8],
    /// Reference intrinsics and the sources' relative poses.
    pub cameras: &'f Cameras,
    /// Encoded from images or copied from a ring.
    pub sources: encoder::Sources<'f>,
}

/// What a run reports besides the depth.
#[derive(Clone, Copy, Debug)]
pub struct RunStats {
    /// One past the highest arena byte the run used, counted from the aligned
    /// start (equals [`Engine::plan_len`]).
    pub arena_used: usize,
    /// Triangulation of the flow initialisation at 1/8 resolution.
    pub triangulation: TriangulationStats,
}

/// Every buffer of one inference: the stages' plans and the state they share.
#[derive(Clone, Copy)]
pub struct Plan {
    /// Plan size in bytes (the arena needs this plus up to `ALIGN - 1`).
    pub total: usize,
    /// Convolution scratch (the gathered columns), at the bottom of the arena.
    pub scratch: Buf<u8>,
    /// The encoders'.
    pub encoder: encoder::EncoderPlan,
    /// The 1/8 log-depth: triangulated by the flow initialisation, refined, read
    /// by the first upsampling stage (high stack, below the pyramids).
    pub log_depth: Buf<f32>,
    /// The triangulation's validity flags per 1/8 pixel.
    pub valid: Buf<u8>,
    /// The pyramids'.
    pub pyramid: pyramid::PyramidPlan,
    /// The flow initialisation's.
    pub flow: flow_init::FlowPlan,
    /// The refinement's.
    pub refine: refine::RefinePlan,
    /// The upsampling's.
    pub upsample: upsample::UpsamplePlan,
}

/// The plan for `spec` at `precision`: the stages' plans in pipeline order.
pub const fn plan(s: &Spec, precision: Precision) -> Plan {
    let mut stack = Stack::new(precision);
    let scratch = stack.lo::<u8>(conv_scratch::conv_scratch_bytes(s, precision));
    let encoder = encoder::plan(s, &mut stack);
    let n = s.low_pixels();
    let log_depth = stack.hi::<f32>(n);
    let valid = stack.hi::<u8>(n);
    let pyramid = pyramid::plan(s, &mut stack);
    stack.pop_from(&encoder.features); // the pyramids hold what the features did
    let flow = flow_init::plan(s, &mut stack);
    stack.pop_from(&encoder.flow_context); // with the matches
    let refine = refine::plan(s, &mut stack);
    stack.pop_from(&pyramid.pyramids[0]); // and every later view's
    let upsample = upsample::plan(s, &encoder.skip_half, &mut stack);
    Plan {
        total: stack.peak(),
        scratch,
        encoder,
        log_depth,
        valid,
        pyramid,
        flow,
        refine,
        upsample,
    }
}

/// The network, ready to run: a parsed weights file plus its layer views.
pub struct Engine<'w> {
    file: WeightsFile<'w>,
    spec: Spec,
    precision: Precision,
    kernel: Kernel,
    q: QParams,
    plan: Plan,
}

impl<'w> Engine<'w> {
    /// Parses `bytes` (a weights file, 16-byte aligned) and checks that it holds
    /// every tensor of its spec at its precision. The layers' weight views are
    /// not kept: `Engine::layer` finds them again when a stage runs, which
    /// keeps the engine small (about 1.7 KB, on a microcontroller's stack).
    pub fn new(bytes: &'w [u8]) -> Result<Self, Error> {
        let file = WeightsFile::parse(bytes)?;
        let spec = file.spec();
        let precision = file.precision();
        let mut loaded = Ok(());
        spec::for_each_layer(&spec, &mut |l| {
            if loaded.is_ok() {
                loaded = match precision {
                    Precision::F32 => Float::<f32>::load(&file, &l).map(drop),
                    Precision::F16 => Float::<f16>::load(&file, &l).map(drop),
                    Precision::Q8 => Q8::load(&file, &l).map(drop),
                };
            }
        });
        loaded?;
        let q = match precision {
            Precision::Q8 => backend::read_qparams(&file)?,
            _ => QParams::default(),
        };
        Ok(Engine {
            file,
            spec,
            precision,
            kernel: Kernel::Simd,
            q,
            plan: plan(&spec, precision),
        })
    }

    /// [`Engine::new`], also requiring the file's spec to be `expected` (e.g.
    /// the spec a firmware's arena was sized for).
    pub fn with_spec(bytes: &'w [u8], expected: &Spec) -> Result<Self, Error> {
        if WeightsFile::parse(bytes)?.spec() != *expected {
            return Err(Error::BadWeights {
                tensor: "",
                what: "the file's spec differs from the expected one",
            });
        }
        Self::new(bytes)
    }

    /// Selects the kernels (default [`Kernel::Simd`]).
    pub fn set_kernel(&mut self, k: Kernel) {
        self.kernel = k;
    }

    /// The kernels selected.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// The spec.
    pub fn spec(&self) -> &Spec {
        &self.spec
    }

    /// The precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The weights file.
    pub fn file(&self) -> &WeightsFile<'w> {
        &self.file
    }

    /// Arena bytes a run needs for `spec` at `precision`, whatever the buffer's
    /// alignment: the plan plus `ALIGN - 1` bytes of lead-in.
    ///
    /// A spec too large for the target's address space
    /// ([`Spec::fits_address_space`]; e.g. 2048x2048 on 32-bit), or whose plan
    /// passes `usize` anywhere (every size is saturating, [`plan::mul`]), gives
    /// `usize::MAX`, never a wrapped size: a `static` of that length fails to compile, and a
    /// run-time arena can never be that large, so [`Engine::run`] refuses it.
    pub const fn arena_len(spec: &Spec, precision: Precision) -> usize {
        if !spec.fits_address_space() {
            return usize::MAX;
        }
        plan(spec, precision).total.saturating_add(ALIGN - 1)
    }

    /// The plan's size without the lead-in.
    /// `usize::MAX` for a spec past the address space, like [`Engine::arena_len`].
    pub const fn plan_len(spec: &Spec, precision: Precision) -> usize {
        if !spec.fits_address_space() {
            return usize::MAX;
        }
        plan(spec, precision).total
    }

    /// Runs one inference: writes the depth (metres, `height x width`, row-major)
    /// to `depth`.
    pub fn run(
        &self,
        arena: &mut [u8],
        input: &Input<'_>,
        depth: &mut [f32],
        taps: &mut dyn Taps,
    ) -> Result<RunStats, Error> {
        let frames = self.image_frames(input)?;
        self.run_frames(arena, frames, depth, taps, None)
    }

    /// [`Engine::run`] on two threads: `helper` runs part of the encoders and half
    /// of the source views' flow initialisation in its own arena ([`fork`] says
    /// what and how). The depth is bit-identical to [`Engine::run`]'s; there are
    /// no taps.
    pub fn run_split(
        &self,
        arena: &mut [u8],
        helper: &mut Helper<'_>,
        input: &Input<'_>,
        depth: &mut [f32],
    ) -> Result<RunStats, Error> {
        let frames = self.image_frames(input)?;
        self.run_frames(arena, frames, depth, &mut NoTaps, Some(helper))
    }

    /// The frames of `input`: every image encoded (the view count and the
    /// sources' sizes checked; [`Engine::check_input`] checks the rest).
    fn image_frames<'f>(&self, input: &Input<'f>) -> Result<Frames<'f>, Error> {
        let views = self.spec.views as usize;
        if input.images.len() != views + 1 {
            return Err(Error::ViewCount {
                got: input.images.len().saturating_sub(1),
                min: views,
                max: views,
            });
        }
        for image in &input.images[1..] {
            self.check_image(image)?;
        }
        let frames = Frames {
            reference: input.images[0],
            cameras: input.cameras,
            sources: encoder::Sources::Images(&input.images[1..]),
        };
        Ok(frames)
    }

    /// [`Engine::run`] on `frames` (sources encoded or cached), after checking
    /// the reference, cameras, depth and arena.
    pub(crate) fn run_frames(
        &self,
        arena: &mut [u8],
        frames: Frames<'_>,
        depth: &mut [f32],
        taps: &mut dyn Taps,
        helper: Option<&mut Helper<'_>>,
    ) -> Result<RunStats, Error> {
        self.check_input(arena, &frames, depth)?;
        if let Some(helper) = &helper {
            self.check_helper(helper)?;
        }
        match self.precision {
            Precision::F32 => self.run_with::<Float<f32>>(arena, frames, depth, taps, helper),
            Precision::F16 => self.run_with::<Float<f16>>(arena, frames, depth, taps, helper),
            Precision::Q8 => self.run_with::<Q8>(arena, frames, depth, taps, helper),
        }
    }

    /// The pipeline, stage after stage.
    fn run_with<B: Backend>(
        &self,
        arena: &mut [u8],
        frames: Frames<'_>,
        depth: &mut [f32],
        taps: &mut dyn Taps,
        helper: Option<&mut Helper<'_>>,
    ) -> Result<RunStats, Error> {
        let mut mem = self.memory(arena);
        // Geometry at the 1/8 grid of the network's iterations.
        let low = frames.cameras.scaled(8.0);
        let (reference, sources) = (frames.reference, frames.sources);
        let mut split = helper.map(|h| fork::Split {
            fork: h.fork,
            other: self.memory(&mut *h.arena),
        });
        match split.as_mut() {
            None => encoder::run::<B>(self, &mut mem, reference, sources, taps)?,
            Some(s) => encoder::run_split::<B>(self, &mut mem, reference, sources, s)?,
        }
        let scales = pyramid::run::<B>(self, &mut mem, taps)?;
        let triangulation = match split.as_mut() {
            None => flow_init::run::<B>(self, &scales, &low, &mut mem, taps)?,
            Some(s) => flow_init::run_split::<B>(self, &scales, &low, &mut mem, s)?,
        };
        refine::run::<B>(self, &scales, &low, &mut mem, taps)?;
        upsample::run::<B>(self, frames.reference, depth, &mut mem, taps)?;
        Ok(RunStats {
            arena_used: mem.high_water(),
            triangulation,
        })
    }

    /// The plan's memory in `arena` (checked to be large enough).
    fn memory<'a>(&self, arena: &'a mut [u8]) -> Memory<'a> {
        let lead = arena.as_ptr().align_offset(ALIGN).min(arena.len());
        Memory::new(&mut arena[lead..], self.plan.total)
    }

    /// `fnet` alone on `image` (RGB8 at the spec's size), its features written to
    /// the start of `slot` ([`stream::Stream`] keeps them).
    pub(crate) fn encode_features(
        &self,
        arena: &mut [u8],
        image: &[u8],
        slot: &mut [u8],
    ) -> Result<(), Error> {
        self.check_image(image)?;
        self.check_arena(arena)?;
        let mut mem = self.memory(arena);
        let taps = &mut NoTaps;
        match self.precision {
            Precision::F32 => {
                encoder::features_into::<Float<f32>>(self, &mut mem, image, slot, taps)
            }
            Precision::F16 => {
                encoder::features_into::<Float<f16>>(self, &mut mem, image, slot, taps)
            }
            Precision::Q8 => encoder::features_into::<Q8>(self, &mut mem, image, slot, taps),
        }
    }

    pub(crate) fn check_image(&self, image: &[u8]) -> Result<(), Error> {
        let expected = 3 * self.spec.width as usize * self.spec.height as usize;
        if image.len() != expected {
            return Err(Error::BufferSize {
                buffer: "image (RGB8 at the spec's size)",
                expected,
                got: image.len(),
            });
        }
        Ok(())
    }

    fn check_arena(&self, arena: &[u8]) -> Result<(), Error> {
        let lead = arena.as_ptr().align_offset(ALIGN).min(arena.len());
        if arena.len() - lead < self.plan.total {
            return Err(Error::ArenaTooSmall {
                buffer: "engine arena",
                needed: Self::arena_len(&self.spec, self.precision),
                available: arena.len(),
            });
        }
        Ok(())
    }

    fn check_helper(&self, helper: &Helper<'_>) -> Result<(), Error> {
        let lead = helper
            .arena
            .as_ptr()
            .align_offset(ALIGN)
            .min(helper.arena.len());
        if helper.arena.len() - lead < self.plan.total {
            return Err(Error::ArenaTooSmall {
                buffer: "helper arena (a split run's second arena)",
                needed: Helper::arena_len(&self.spec, self.precision),
                available: helper.arena.len(),
            });
        }
        Ok(())
    }

    pub(crate) fn check_input(
        &self,
        arena: &[u8],
        frames: &Frames<'_>,
        depth: &[f32],
    ) -> Result<(), Error> {
        let s = &self.spec;
        let views = s.views as usize;
        if frames.cameras.sources.len() != views {
            return Err(Error::ViewCount {
                got: frames.cameras.sources.len(),
                min: views,
                max: views,
            });
        }
        self.check_image(frames.reference)?;
        let px = s.width as usize * s.height as usize;
        if depth.len() != px {
            return Err(Error::BufferSize {
                buffer: "depth output",
                expected: px,
                got: depth.len(),
            });
        }
        self.check_arena(arena)
    }

    /// The weight views of layer `name` (found in the spec's table and the file;
    /// [`Engine::new`] checked that every layer is there).
    pub(crate) fn layer<B: Backend>(&self, name: &'static str) -> Result<LayerRef<'w>, Error> {
        let missing = Error::BadWeights {
            tensor: name,
            what: "layer missing",
        };
        B::load(&self.file, &spec::layer(&self.spec, name).ok_or(missing)?)
    }

    /// Layer `name` with ReLU over an `h x w` input made of `parts` (channels
    /// concatenated), into `out`; shows the output as the layer's tap.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn conv<B: Backend>(
        &self,
        name: &'static str,
        [h, w]: [usize; 2],
        parts: &[Part<'_, B::A>],
        out: &mut [B::A],
        col: &mut [u8],
        taps: &mut dyn Taps,
        at: At,
    ) -> Result<(), Error> {
        self.convolve::<B>(name, [h, w], parts, true, out, col, (taps, at))
    }

    /// [`Engine::conv`] without the ReLU.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn conv_linear<B: Backend>(
        &self,
        name: &'static str,
        [h, w]: [usize; 2],
        parts: &[Part<'_, B::A>],
        out: &mut [B::A],
        col: &mut [u8],
        taps: &mut dyn Taps,
        at: At,
    ) -> Result<(), Error> {
        self.convolve::<B>(name, [h, w], parts, false, out, col, (taps, at))
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn convolve<B: Backend>(
        &self,
        name: &'static str,
        [h, w]: [usize; 2],
        parts: &[Part<'_, B::A>],
        relu: bool,
        out: &mut [B::A],
        col: &mut [u8],
        (taps, at): (&mut dyn Taps, At),
    ) -> Result<(), Error> {
        let l = self.layer::<B>(name)?;
        B::conv(self.kernel, &l, &l.shape(h, w), parts, relu, out, col)?;
        let size = [h / l.stride, w / l.stride, l.cout];
        show(taps, l.name, at, size, B::tap_act(out, l.out_scale));
        Ok(())
    }
}

//! The whole network over one caller-owned arena: [`Engine`].
//!
//! ```text
//! images (RGB8, HWC) ─┬─ cnet ─ F1, F2, F3 ─────────────────────────────┐
//!                     └─ fnet ─ features ─ pyramids ─┬─ flow init ─ triangulate ─ refine ─ upsample ─ depth
//! ```
//! The stages and their order are DESIGN.md's and the float reference's
//! (`corrdepth_host::reference`); every tensor is HWC. Precision comes from the
//! weights file ([`Precision`]): the pipeline is written once over
//! [`backend::Backend`].
//!
//! # Memory
//! [`Engine::arena_len`]`(spec, precision)` is a `const fn` (firmware declares
//! `static mut ARENA: [u8; Engine::arena_len(&Spec::TINY, Precision::Q8)]`); the
//! plan is [`layout::layout`]. [`RunStats::arena_used`] reports how far into the
//! arena the run reached, which equals the plan; tests also check that no byte
//! past it changes and that one byte less is refused with the size needed.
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
//! - Flow, matches, log-depth and depth stay f32 (geometry is f32, DESIGN.md); they
//!   are computed with IEEE operations only, so q8 runs are bit-identical across
//!   targets. The lookup always samples with the scalar kernel for that reason.
//!
//! # Taps
//! [`Taps::tap`] sees every stage's tensor: each convolution output (named by its
//! layer), residual block outputs (`fnet.b1` ...), per-pixel lookups
//! (`flow.corr`, `depth.corr`, 1x1x196), `corr.scale` (per view, the 4 level scales
//! of a float build), `flow` (per view and iteration, 2 channels x, y), `depth.init`
//! (metres), `logd` (per refinement iteration), `up.sN.logd` (upsampled log-depth
//! entering stage N) and `up.sN.out` (log-depth after stage N).

pub mod backend;
pub mod layout;

use crate::arena::{cast_mut, Element, ALIGN};
use crate::corr::{lookup_pixel_with, CorrElem, CorrPyramid, Fusion, ViewLookup, CHANNELS, LEVELS};
use crate::error::Error;
use crate::geometry::{
    reproject, triangulate_map, Cameras, TriangulationConfig, TriangulationStats, MAX_SOURCE_VIEWS,
};
use crate::nn::conv::{ConvShape, FloatElem, Part};
use crate::spec::{layers, GruKind, Layer, Spec, MAX_LAYERS};
use crate::weights::{Precision, WeightsFile};
use crate::Kernel;
use backend::{Backend, Float, QParams, Quant, Q8};
use half::f16;
use layout::{corr_shape, layout, Layout, Reg};

/// A tap's data.
#[derive(Clone, Copy)]
pub enum TapData<'a> {
    /// f32 values.
    F32(&'a [f32]),
    /// IEEE half values.
    F16(&'a [f16]),
    /// int8 values and their scale (`value = q * scale`; 0 = unknown).
    I8(&'a [i8], f32),
    /// int16 values and their scale.
    I16(&'a [i16], f32),
}

impl TapData<'_> {
    /// Elements.
    pub fn len(&self) -> usize {
        match self {
            TapData::F32(v) => v.len(),
            TapData::F16(v) => v.len(),
            TapData::I8(v, _) => v.len(),
            TapData::I16(v, _) => v.len(),
        }
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` as a real value.
    pub fn get(&self, i: usize) -> f32 {
        match self {
            TapData::F32(v) => v[i],
            TapData::F16(v) => v[i].to_f32(),
            TapData::I8(v, s) => v[i] as f32 * s,
            TapData::I16(v, s) => v[i] as f32 * s,
        }
    }
}

/// One stage tensor shown to [`Taps`].
#[derive(Clone, Copy)]
pub struct Tap<'a> {
    /// Stage or layer name (module docs).
    pub name: &'static str,
    /// View (image index for encoders, 0 = reference; source view for flow).
    pub view: u8,
    /// Iteration (0 where there is none).
    pub iter: u8,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Channels (HWC).
    pub c: usize,
    /// The values.
    pub data: TapData<'a>,
}

/// Receives stage tensors during [`Engine::run`].
pub trait Taps {
    /// Called once per tensor (see the module docs for the names).
    fn tap(&mut self, t: &Tap<'_>);
    /// Whether taps are wanted at all (lets the engine skip work only taps need).
    fn wants(&self) -> bool {
        true
    }
}

/// No taps.
pub struct NoTaps;
impl Taps for NoTaps {
    fn tap(&mut self, _: &Tap<'_>) {}
    fn wants(&self) -> bool {
        false
    }
}

/// One inference's input, at the spec's resolution.
pub struct Input<'a> {
    /// RGB8 images, HWC, reference first, then the spec's number of source views.
    pub images: &'a [&'a [u8]],
    /// Cameras at the input resolution (reference intrinsics, sources with
    /// relative poses; [`Cameras::new`] validates them).
    pub cameras: &'a Cameras,
}

/// What a run reports besides the depth.
#[derive(Clone, Copy, Debug)]
pub struct RunStats {
    /// One past the highest arena byte the run used, counted from the aligned
    /// start (equals [`Engine::plan_len`]: the "hi" stack ends there).
    pub arena_used: usize,
    /// Triangulation of the flow initialisation at 1/8 resolution.
    pub triangulation: TriangulationStats,
}

/// Weight views of one layer (only the precision's fields are filled).
#[derive(Clone, Copy, Debug)]
pub struct LayerRef<'w> {
    /// Layer name.
    pub name: &'static str,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride.
    pub stride: usize,
    pub(crate) w32: &'w [f32],
    pub(crate) b32: &'w [f32],
    pub(crate) w16: &'w [f16],
    pub(crate) b16: &'w [f16],
    pub(crate) w8: &'w [i8],
    pub(crate) bi: &'w [i32],
    pub(crate) rq: &'w [crate::nn::Requant],
    pub(crate) scale: &'w [f32],
    pub(crate) out_scale: f32,
    pub(crate) add: [i32; 2],
    pub(crate) add_scale: f32,
}

impl LayerRef<'_> {
    fn new(l: &Layer) -> Self {
        LayerRef {
            name: l.name,
            cin: l.cin,
            cout: l.cout,
            kh: l.kh,
            kw: l.kw,
            stride: l.stride,
            w32: &[],
            b32: &[],
            w16: &[],
            b16: &[],
            w8: &[],
            bi: &[],
            rq: &[],
            scale: &[],
            out_scale: 0.0,
            add: [0; 2],
            add_scale: 0.0,
        }
    }

    fn shape(&self, h: usize, w: usize) -> ConvShape {
        ConvShape {
            h,
            w,
            cin: self.cin,
            cout: self.cout,
            kh: self.kh,
            kw: self.kw,
            stride: self.stride,
        }
    }
}

/// `name + suffix` in a stack string (tensor names are < 48 bytes).
pub(crate) fn tname(name: &str, suffix: &str) -> heapless::String<64> {
    let mut s = heapless::String::new();
    let _ = s.push_str(name);
    let _ = s.push_str(suffix);
    s
}

/// `&[E]` as `&[f32]` when `E` is f32.
pub(crate) fn as_f32<E: FloatElem>(v: &[E]) -> &[f32] {
    crate::nn::conv::as_f32(v).unwrap_or(&[])
}

/// The network, ready to run: a parsed weights file plus its layer views.
pub struct Engine<'w> {
    file: WeightsFile<'w>,
    spec: Spec,
    precision: Precision,
    kernel: Kernel,
    layers: heapless::Vec<LayerRef<'w>, MAX_LAYERS>,
    q: QParams,
}

/// The region allocator of one run: hands out the plan's regions (several at a
/// time, disjoint) and records the highest byte handed out.
struct Mem<'b> {
    buf: &'b mut [u8],
    total: usize,
    /// One past the highest byte handed out.
    hw: usize,
}

impl Mem<'_> {
    fn carve<const N: usize>(&mut self, regs: [Reg; N]) -> Result<[&mut [u8]; N], Error> {
        let internal = Error::BadParameter {
            what: "arena plan has overlapping live regions (internal error)",
        };
        let mut order = [0usize; N];
        let mut starts = [0usize; N];
        for i in 0..N {
            order[i] = i;
            starts[i] = regs[i].start(self.total);
            if regs[i].len > 0 {
                self.hw = self.hw.max(starts[i] + regs[i].len);
            }
        }
        order.sort_unstable_by_key(|&i| starts[i]);
        let mut out: [&mut [u8]; N] = core::array::from_fn(|_| Default::default());
        let mut rest: &mut [u8] = &mut *self.buf;
        let mut pos = 0usize;
        for &i in &order {
            let r = regs[i];
            if r.len == 0 {
                continue;
            }
            if starts[i] < pos || starts[i] + r.len > self.total {
                return Err(internal);
            }
            let (_, tail) = core::mem::take(&mut rest).split_at_mut(starts[i] - pos);
            let (head, tail) = tail.split_at_mut(r.len);
            out[i] = head;
            rest = tail;
            pos = starts[i] + r.len;
        }
        Ok(out)
    }
}

/// Typed view of exactly `n` elements of a carved region.
fn t<T: Element>(b: &mut [u8], n: usize) -> Result<&mut [T], Error> {
    cast_mut::<T>(b, n)
}

impl<'w> Engine<'w> {
    /// Parses `bytes` (a weights file, 16-byte aligned) and checks that it holds
    /// every tensor of its spec at its precision.
    pub fn new(bytes: &'w [u8]) -> Result<Self, Error> {
        let file = WeightsFile::parse(bytes)?;
        let spec = file.spec();
        let precision = file.precision();
        let mut ls = heapless::Vec::new();
        for l in layers(&spec).iter() {
            let r = match precision {
                Precision::F32 => Float::<f32>::load(&file, l)?,
                Precision::F16 => Float::<f16>::load(&file, l)?,
                Precision::Q8 => Q8::load(&file, l)?,
            };
            ls.push(r).map_err(|_| Error::BadWeights {
                tensor: "",
                what: "too many layers",
            })?;
        }
        let q = if precision == Precision::Q8 {
            backend::read_qparams(&file)?
        } else {
            QParams::default()
        };
        Ok(Engine {
            file,
            spec,
            precision,
            kernel: Kernel::Simd,
            layers: ls,
            q,
        })
    }

    /// [`Engine::new`], also requiring the file's spec to be `expected` (e.g.
    /// the spec a firmware's arena was sized for).
    pub fn with_spec(bytes: &'w [u8], expected: &Spec) -> Result<Self, Error> {
        let e = Self::new(bytes)?;
        if e.spec != *expected {
            return Err(Error::BadWeights {
                tensor: "",
                what: "the file's spec differs from the expected one",
            });
        }
        Ok(e)
    }

    /// Selects the kernels (default [`Kernel::Simd`]).
    pub fn set_kernel(&mut self, k: Kernel) {
        self.kernel = k;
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
    pub const fn arena_len(spec: &Spec, precision: Precision) -> usize {
        layout(spec, precision).total + ALIGN - 1
    }

    /// The plan's size without the lead-in.
    pub const fn plan_len(spec: &Spec, precision: Precision) -> usize {
        layout(spec, precision).total
    }

    fn layer(&self, name: &'static str) -> Result<&LayerRef<'w>, Error> {
        self.layers
            .iter()
            .find(|l| l.name == name)
            .ok_or(Error::BadWeights {
                tensor: name,
                what: "layer missing",
            })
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
        match self.precision {
            Precision::F32 => self.run_with::<Float<f32>>(arena, input, depth, taps),
            Precision::F16 => self.run_with::<Float<f16>>(arena, input, depth, taps),
            Precision::Q8 => self.run_with::<Q8>(arena, input, depth, taps),
        }
    }

    fn check_input(&self, arena: &[u8], input: &Input<'_>, depth: &[f32]) -> Result<(), Error> {
        let s = &self.spec;
        let views = s.views as usize;
        if input.images.len() != views + 1 {
            return Err(Error::ViewCount {
                got: input.images.len().saturating_sub(1),
                min: views,
                max: views,
            });
        }
        if input.cameras.sources.len() != views {
            return Err(Error::ViewCount {
                got: input.cameras.sources.len(),
                min: views,
                max: views,
            });
        }
        let px = s.width as usize * s.height as usize;
        for im in input.images {
            if im.len() != 3 * px {
                return Err(Error::BufferSize {
                    buffer: "image (RGB8 at the spec's size)",
                    expected: 3 * px,
                    got: im.len(),
                });
            }
        }
        if depth.len() != px {
            return Err(Error::BufferSize {
                buffer: "depth output",
                expected: px,
                got: depth.len(),
            });
        }
        let need = Self::arena_len(s, self.precision);
        if arena.len() < need {
            let lead = arena.as_ptr().align_offset(ALIGN).min(arena.len());
            if arena.len() - lead < layout(s, self.precision).total {
                return Err(Error::ArenaTooSmall {
                    buffer: "engine arena",
                    needed: need,
                    available: arena.len(),
                });
            }
        }
        Ok(())
    }

    #[allow(clippy::too_many_lines)]
    fn run_with<B: Backend>(
        &self,
        arena: &mut [u8],
        input: &Input<'_>,
        depth: &mut [f32],
        taps: &mut dyn Taps,
    ) -> Result<RunStats, Error> {
        self.check_input(arena, input, depth)?;
        let s = self.spec;
        let k = self.kernel;
        let q = &self.q;
        let lay: Layout = layout(&s, B::P);
        let lead = arena.as_ptr().align_offset(ALIGN).min(arena.len());
        let mut mem = Mem {
            buf: &mut arena[lead..],
            total: lay.total,
            hw: 0,
        };
        let (w1, h1) = (s.width as usize, s.height as usize);
        let (w2, h2, w4, h4) = (w1 / 2, h1 / 2, w1 / 4, h1 / 4);
        let (w, h) = (s.low_w(), s.low_h());
        let n = w * h;
        let views = s.views as usize;
        let [e0, e1, e2] = s.enc.map(|c| c as usize);
        let d = s.feat as usize;
        let (hd, cd) = (s.hidden as usize, s.context as usize);
        let (fh, fc) = (s.flow_hidden as usize, s.flow_context as usize);
        let [m0, m1, m2] = s.motion.map(|c| c as usize);
        let [c0, c1] = s.cenc.map(|c| c as usize);
        let [d0, d1] = s.denc.map(|c| c as usize);
        let [u0, u1, u2] = s.up.map(|c| c as usize);
        let shape = corr_shape(&s);
        let rl = shape.row_len();
        let low = input.cameras.scaled(8.0);

        macro_rules! tap {
            ($name:expr, $v:expr, $it:expr, $h:expr, $w:expr, $c:expr, $data:expr) => {
                taps.tap(&Tap {
                    name: $name,
                    view: $v as u8,
                    iter: $it as u8,
                    h: $h,
                    w: $w,
                    c: $c,
                    data: $data,
                })
            };
        }

        // ---- 1. Encoders ----
        const BLOCKS: [[&str; 3]; 2] = [
            ["cnet.b1", "cnet.b2", "cnet.b3"],
            ["fnet.b1", "fnet.b2", "fnet.b3"],
        ];
        // Encoder of image `img_i` with layers starting at `base` (fnet 0, cnet 10).
        // Writes block outputs via `sink(level, data)` and `out` via the last conv.
        for pass in 0..=views + 1 {
            // pass 0: cnet on the reference; pass 1 + v: fnet on image v.
            let (base, img_i, names) = if pass == 0 {
                (10usize, 0usize, BLOCKS[0])
            } else {
                (0usize, pass - 1, BLOCKS[1])
            };
            let ly = |i: usize| -> Result<&LayerRef<'w>, Error> {
                self.layers.get(base + i).ok_or(Error::BadWeights {
                    tensor: "",
                    what: "layer missing",
                })
            };
            // Level 1 (1/2).
            {
                let [img, x1, t1, u1v, f1, col] = mem.carve([
                    lay.img,
                    lay.enc[0][0],
                    lay.enc[0][1],
                    lay.enc[0][2],
                    lay.f1,
                    lay.col,
                ])?;
                let img = t::<B::A>(img, w1 * h1 * 3)?;
                for (o, &u) in img.iter_mut().zip(input.images[img_i]) {
                    *o = B::pixel(u);
                }
                let x1 = t::<B::A>(x1, w2 * h2 * e0)?;
                let t1 = t::<B::A>(t1, w2 * h2 * e0)?;
                let u1v = t::<B::A>(u1v, w2 * h2 * e0)?;
                let l = ly(0)?;
                B::conv(
                    k,
                    l,
                    &l.shape(h1, w1),
                    &[Part { data: img, c: 3 }],
                    true,
                    x1,
                    col,
                )?;
                tap!(l.name, img_i, 0, h2, w2, e0, B::tap_act(x1, l.out_scale));
                self.res_block::<B>(ly(1)?, ly(2)?, h2, w2, e0, x1, t1, u1v, col, taps, img_i)?;
                tap!(
                    names[0],
                    img_i,
                    0,
                    h2,
                    w2,
                    e0,
                    B::tap_act(u1v, ly(2)?.add_scale)
                );
                if pass == 0 {
                    t::<B::A>(f1, w2 * h2 * e0)?.copy_from_slice(u1v);
                }
                // u1v holds the block output; keep it in x1 for down2.
                x1.copy_from_slice(u1v);
            }
            {
                let [x1, x2, col] = mem.carve([lay.enc[0][0], lay.enc[1][0], lay.col])?;
                let x1 = t::<B::A>(x1, w2 * h2 * e0)?;
                let x2 = t::<B::A>(x2, w4 * h4 * e1)?;
                let l = ly(3)?;
                B::conv(
                    k,
                    l,
                    &l.shape(h2, w2),
                    &[Part { data: x1, c: e0 }],
                    true,
                    x2,
                    col,
                )?;
                tap!(l.name, img_i, 0, h4, w4, e1, B::tap_act(x2, l.out_scale));
            }
            {
                let [x2, t2, u2v, f2, col] =
                    mem.carve([lay.enc[1][0], lay.enc[1][1], lay.enc[1][2], lay.f2, lay.col])?;
                let x2 = t::<B::A>(x2, w4 * h4 * e1)?;
                let t2 = t::<B::A>(t2, w4 * h4 * e1)?;
                let u2v = t::<B::A>(u2v, w4 * h4 * e1)?;
                self.res_block::<B>(ly(4)?, ly(5)?, h4, w4, e1, x2, t2, u2v, col, taps, img_i)?;
                tap!(
                    names[1],
                    img_i,
                    0,
                    h4,
                    w4,
                    e1,
                    B::tap_act(u2v, ly(5)?.add_scale)
                );
                if pass == 0 {
                    t::<B::A>(f2, w4 * h4 * e1)?.copy_from_slice(u2v);
                }
                x2.copy_from_slice(u2v);
            }
            {
                let [x2, x3, col] = mem.carve([lay.enc[1][0], lay.enc[2][0], lay.col])?;
                let x2 = t::<B::A>(x2, w4 * h4 * e1)?;
                let x3 = t::<B::A>(x3, n * e2)?;
                let l = ly(6)?;
                B::conv(
                    k,
                    l,
                    &l.shape(h4, w4),
                    &[Part { data: x2, c: e1 }],
                    true,
                    x3,
                    col,
                )?;
                tap!(l.name, img_i, 0, h, w, e2, B::tap_act(x3, l.out_scale));
            }
            {
                let [x3, t3, u3v, f3, fctx, feats, col] = mem.carve([
                    lay.enc[2][0],
                    lay.enc[2][1],
                    lay.enc[2][2],
                    lay.f3,
                    lay.fctx,
                    lay.feats,
                    lay.col,
                ])?;
                let x3 = t::<B::A>(x3, n * e2)?;
                let t3 = t::<B::A>(t3, n * e2)?;
                let u3v = t::<B::A>(u3v, n * e2)?;
                self.res_block::<B>(ly(7)?, ly(8)?, h, w, e2, x3, t3, u3v, col, taps, img_i)?;
                tap!(
                    names[2],
                    img_i,
                    0,
                    h,
                    w,
                    e2,
                    B::tap_act(u3v, ly(8)?.add_scale)
                );
                let l = ly(9)?;
                let part = [Part { data: &*u3v, c: e2 }];
                if pass == 0 {
                    let f3 = t::<B::A>(f3, n * (hd + cd))?;
                    B::conv(k, l, &l.shape(h, w), &part, false, f3, col)?;
                    tap!(l.name, 0, 0, h, w, hd + cd, B::tap_act(f3, l.out_scale));
                    let lc = self.layer("flow.ctx")?;
                    let fctx = t::<B::A>(fctx, n * (fh + fc))?;
                    B::conv(k, lc, &lc.shape(h, w), &part, false, fctx, col)?;
                    tap!(lc.name, 0, 0, h, w, fh + fc, B::tap_act(fctx, lc.out_scale));
                } else {
                    let feats = t::<B::A>(feats, (views + 1) * n * d)?;
                    let fo = &mut feats[img_i * n * d..(img_i + 1) * n * d];
                    B::conv(k, l, &l.shape(h, w), &part, false, fo, col)?;
                    tap!(l.name, img_i, 0, h, w, d, B::tap_act(fo, l.out_scale));
                }
            }
        }

        // ---- 2. Pyramids ----
        let mut scales = [[1.0f32; LEVELS]; MAX_SOURCE_VIEWS];
        {
            let [feats, p0, p1, p2, p3, build, bref, bsrc] = mem.carve([
                lay.feats,
                lay.pyr[0],
                lay.pyr[1],
                lay.pyr[2],
                lay.pyr[3],
                lay.build,
                lay.build_ref,
                lay.build_src,
            ])?;
            let feats = t::<B::A>(feats, (views + 1) * n * d)?;
            let (fref, fsrc) = feats.split_at(n * d);
            let mut pyr_bytes = [p0, p1, p2, p3];
            for v in 0..views {
                let data = t::<B::C>(core::mem::take(&mut pyr_bytes[v]), n * rl)?;
                let mut pyr = CorrPyramid::new(shape, data)?;
                let src = &fsrc[v * n * d..(v + 1) * n * d];
                B::build(k, q, &mut pyr, fref, src, build, bref, bsrc)?;
                scales[v] = pyr.scales();
                if taps.wants() {
                    // Per-level max |C| / 127 (what a q8 build's scales should be).
                    let mut m = [0.0f32; LEVELS];
                    for p in 0..n {
                        for (l, ml) in m.iter_mut().enumerate() {
                            let a = p * rl + shape.level_offset(l);
                            let b = p * rl + shape.level_offset(l + 1);
                            for x in &pyr.data()[a..b] {
                                *ml = ml.max(libm::fabsf(CorrElem::dequantize(*x, scales[v][l])));
                            }
                        }
                    }
                    let m = m.map(|x| x / 127.0);
                    tap!("corr.scale", v, 0, 1, 1, LEVELS, TapData::F32(&m));
                }
            }
        }

        // ---- 3. Flow initialisation ----
        let gru_passes: &[(&'static str, &'static str, &'static str)] = match s.gru {
            GruKind::Conv => &[("flow.gru.convz1", "flow.gru.convr1", "flow.gru.convq1")],
            GruKind::SepConv => &[
                ("flow.gru.convz1", "flow.gru.convr1", "flow.gru.convq1"),
                ("flow.gru.convz2", "flow.gru.convr2", "flow.gru.convq2"),
            ],
        };
        let sampler = B::sampler(k);
        for v in 0..views {
            {
                let [fctx, hh, h8, inp, flow] =
                    mem.carve([lay.fctx, lay.fh, lay.fh8, lay.finp, lay.flow])?;
                let fctx = t::<B::A>(fctx, n * (fh + fc))?;
                let hh = t::<B::H>(hh, n * fh)?;
                let h8 = t::<B::A>(h8, n * fh)?;
                let inp = t::<B::A>(inp, n * fc)?;
                for p in 0..n {
                    let src = &fctx[p * (fh + fc)..(p + 1) * (fh + fc)];
                    for c in 0..fh {
                        let (a, b) = B::tanh_init(q, 1, src[c]);
                        hh[p * fh + c] = a;
                        h8[p * fh + c] = b;
                    }
                    for c in 0..fc {
                        inp[p * fc + c] = B::relu(src[fh + c]);
                    }
                }
                t::<f32>(flow, 2 * n)?.fill(0.0);
            }
            for it in 0..s.flow_iters as usize {
                {
                    let [pyr, flow, mc, mf, mo, fq, col] = mem.carve([
                        lay.pyr[v], lay.flow, lay.mc, lay.mf, lay.mo, lay.fq, lay.col,
                    ])?;
                    let pyr = CorrPyramid::from_parts(shape, t::<B::C>(pyr, n * rl)?, scales[v])?;
                    let flow = t::<f32>(flow, 2 * n)?;
                    let mc = t::<B::A>(mc, n * m0)?;
                    let mf = t::<B::A>(mf, n * m1)?;
                    let mo = t::<B::A>(mo, n * (m2 - 2))?;
                    let fq = t::<B::A>(fq, n * 2)?;
                    let lcorr = self.layer("flow.menc.corr")?;
                    let s1 = lcorr.shape(1, 1);
                    let mut vals = [0.0f32; CHANNELS];
                    let mut qv = [B::A::default(); CHANNELS];
                    for p in 0..n {
                        let x = (p % w) as f32 + flow[2 * p];
                        let y = (p / w) as f32 + flow[2 * p + 1];
                        sampler(&pyr, p, x, y, &mut vals);
                        tap!("flow.corr", v, it, 1, 1, CHANNELS, TapData::F32(&vals));
                        B::corr_values(q, Quant::FlowCorr, &vals, &mut qv);
                        let part = [Part {
                            data: &qv[..],
                            c: CHANNELS,
                        }];
                        B::conv(
                            k,
                            lcorr,
                            &s1,
                            &part,
                            true,
                            &mut mc[p * m0..(p + 1) * m0],
                            col,
                        )?;
                    }
                    tap!(lcorr.name, v, it, h, w, m0, B::tap_act(mc, lcorr.out_scale));
                    for (o, &f) in fq.iter_mut().zip(flow.iter()) {
                        *o = B::from_f32(q, Quant::Flow, f);
                    }
                    let lf = self.layer("flow.menc.flow")?;
                    B::conv(
                        k,
                        lf,
                        &lf.shape(h, w),
                        &[Part { data: fq, c: 2 }],
                        true,
                        mf,
                        col,
                    )?;
                    tap!(lf.name, v, it, h, w, m1, B::tap_act(mf, lf.out_scale));
                    let lo = self.layer("flow.menc.out")?;
                    let parts = [Part { data: &*mc, c: m0 }, Part { data: &*mf, c: m1 }];
                    B::conv(k, lo, &lo.shape(h, w), &parts, true, mo, col)?;
                    tap!(lo.name, v, it, h, w, m2 - 2, B::tap_act(mo, lo.out_scale));
                }
                for &(zn, rn, qn) in gru_passes {
                    let [hh, h8, mo, fq, inp, z, r, rh, col] = mem.carve([
                        lay.fh, lay.fh8, lay.mo, lay.fq, lay.finp, lay.fz, lay.fr, lay.frh, lay.col,
                    ])?;
                    let hh = t::<B::H>(hh, n * fh)?;
                    let h8 = t::<B::A>(h8, n * fh)?;
                    let mo = t::<B::A>(mo, n * (m2 - 2))?;
                    let fq = t::<B::A>(fq, n * 2)?;
                    let inp = t::<B::A>(inp, n * fc)?;
                    let z = t::<B::H>(z, n * fh)?;
                    let r = t::<B::H>(r, n * fh)?;
                    let rh = t::<B::A>(rh, n * fh)?;
                    let x = [
                        Part {
                            data: &*mo,
                            c: m2 - 2,
                        },
                        Part { data: &*fq, c: 2 },
                        Part { data: &*inp, c: fc },
                    ];
                    self.gru::<B>(
                        (zn, rn, qn),
                        h,
                        w,
                        fh,
                        hh,
                        h8,
                        &x,
                        z,
                        r,
                        rh,
                        col,
                        taps,
                        v,
                        it,
                    )?;
                }
                {
                    let [h8, hd1, flow, col] = mem.carve([lay.fh8, lay.fhd, lay.flow, lay.col])?;
                    let h8 = t::<B::A>(h8, n * fh)?;
                    let hd1 = t::<B::A>(hd1, n * fh)?;
                    let flow = t::<f32>(flow, 2 * n)?;
                    let l1 = self.layer("flow.head.conv1")?;
                    B::conv(
                        k,
                        l1,
                        &l1.shape(h, w),
                        &[Part { data: h8, c: fh }],
                        true,
                        hd1,
                        col,
                    )?;
                    tap!(l1.name, v, it, h, w, fh, B::tap_act(hd1, l1.out_scale));
                    let l2 = self.layer("flow.head.conv2")?;
                    B::conv_add_f32(
                        k,
                        l2,
                        &l2.shape(h, w),
                        &[Part { data: hd1, c: fh }],
                        flow,
                        col,
                    )?;
                    tap!("flow", v, it, h, w, 2, TapData::F32(flow));
                }
            }
            let [flow, m] = mem.carve([lay.flow, lay.matches[v]])?;
            let flow = t::<f32>(flow, 2 * n)?;
            let m = t::<f32>(m, 2 * n)?;
            for p in 0..n {
                m[2 * p] = (p % w) as f32 + flow[2 * p];
                m[2 * p + 1] = (p / w) as f32 + flow[2 * p + 1];
            }
        }
        let tri = {
            let [m0b, m1b, m2b, m3b, logd, flags] = mem.carve([
                lay.matches[0],
                lay.matches[1],
                lay.matches[2],
                lay.matches[3],
                lay.logd,
                lay.flags,
            ])?;
            let mut mb = [m0b, m1b, m2b, m3b];
            let mut ms: heapless::Vec<&[f32], MAX_SOURCE_VIEWS> = heapless::Vec::new();
            for b in mb.iter_mut().take(views) {
                let _ = ms.push(&*t::<f32>(core::mem::take(b), 2 * n)?);
            }
            let logd = t::<f32>(logd, n)?;
            let flags = t::<u8>(flags, n)?;
            let st = triangulate_map(
                k,
                w,
                h,
                &low.k_ref,
                &low.sources,
                &ms,
                &TriangulationConfig::default(),
                logd,
                flags,
            )?;
            tap!("depth.init", 0, 0, h, w, 1, TapData::F32(logd));
            for v in logd.iter_mut() {
                *v = libm::logf(v.max(1e-3));
            }
            st
        };

        // ---- 4. Depth refinement ----
        {
            let [f3, hh, h8, ctx] = mem.carve([lay.f3, lay.dh, lay.dh8, lay.dctx])?;
            let f3 = t::<B::A>(f3, n * (hd + cd))?;
            let hh = t::<B::H>(hh, n * hd)?;
            let h8 = t::<B::A>(h8, n * hd)?;
            let ctx = t::<B::A>(ctx, n * cd)?;
            for p in 0..n {
                let src = &f3[p * (hd + cd)..(p + 1) * (hd + cd)];
                for c in 0..hd {
                    let (a, b) = B::tanh_init(q, 0, src[c]);
                    hh[p * hd + c] = a;
                    h8[p * hd + c] = b;
                }
                for c in 0..cd {
                    ctx[p * cd + c] = B::relu(src[hd + c]);
                }
            }
        }
        let dpasses: &[(&'static str, &'static str, &'static str)] = match s.gru {
            GruKind::Conv => &[("depth.gru.convz1", "depth.gru.convr1", "depth.gru.convq1")],
            GruKind::SepConv => &[
                ("depth.gru.convz1", "depth.gru.convr1", "depth.gru.convq1"),
                ("depth.gru.convz2", "depth.gru.convr2", "depth.gru.convq2"),
            ],
        };
        for it in 0..s.depth_iters as usize {
            {
                let [logd, dv, c0b, c1b, c2b, c3b, f0, f1b, f2b, f3b] = mem.carve([
                    lay.logd,
                    lay.dvals,
                    lay.coords[0],
                    lay.coords[1],
                    lay.coords[2],
                    lay.coords[3],
                    lay.front[0],
                    lay.front[1],
                    lay.front[2],
                    lay.front[3],
                ])?;
                let logd = t::<f32>(logd, n)?;
                let dv = t::<f32>(dv, n)?;
                if it == 0 {
                    tap!("logd.init", 0, 0, h, w, 1, TapData::F32(logd));
                }
                for (o, l) in dv.iter_mut().zip(logd.iter()) {
                    *o = libm::expf(*l);
                }
                let cs = [c0b, c1b, c2b, c3b];
                let fs = [f0, f1b, f2b, f3b];
                for (vi, (cb, fb)) in cs.into_iter().zip(fs).enumerate().take(views) {
                    let xy = t::<f32>(cb, 2 * n)?;
                    let fr = t::<u8>(fb, n)?;
                    reproject(k, dv, w, h, &low.k_ref, &low.sources[vi], xy, fr)?;
                }
            }
            {
                let [p0, p1, p2, p3, c0b, c1b, c2b, c3b, f0, f1b, f2b, f3b, c1o, col] =
                    mem.carve([
                        lay.pyr[0],
                        lay.pyr[1],
                        lay.pyr[2],
                        lay.pyr[3],
                        lay.coords[0],
                        lay.coords[1],
                        lay.coords[2],
                        lay.coords[3],
                        lay.front[0],
                        lay.front[1],
                        lay.front[2],
                        lay.front[3],
                        lay.c1,
                        lay.col,
                    ])?;
                let mut pyrs: heapless::Vec<CorrPyramid<'_, B::C>, MAX_SOURCE_VIEWS> =
                    heapless::Vec::new();
                let mut crd: heapless::Vec<&[f32], MAX_SOURCE_VIEWS> = heapless::Vec::new();
                let mut frn: heapless::Vec<&[u8], MAX_SOURCE_VIEWS> = heapless::Vec::new();
                for (vi, ((pb, cb), fb)) in [p0, p1, p2, p3]
                    .into_iter()
                    .zip([c0b, c1b, c2b, c3b])
                    .zip([f0, f1b, f2b, f3b])
                    .enumerate()
                    .take(views)
                {
                    let py = CorrPyramid::from_parts(shape, t::<B::C>(pb, n * rl)?, scales[vi])?;
                    let _ = pyrs.push(py);
                    let _ = crd.push(&*t::<f32>(cb, 2 * n)?);
                    let _ = frn.push(&*t::<u8>(fb, n)?);
                }
                let mut vl: heapless::Vec<ViewLookup<'_, '_, B::C>, MAX_SOURCE_VIEWS> =
                    heapless::Vec::new();
                for vi in 0..views {
                    let _ = vl.push(ViewLookup {
                        pyramid: &pyrs[vi],
                        coords: crd[vi],
                        front: frn[vi],
                    });
                }
                let c1o = t::<B::A>(c1o, n * c0)?;
                let lc = self.layer("depth.cenc.conv1")?;
                let s1 = lc.shape(1, 1);
                let mut vals = [0.0f32; CHANNELS];
                let mut qv = [B::A::default(); CHANNELS];
                for p in 0..n {
                    lookup_pixel_with(sampler, &vl, Fusion::Mean, p, &mut vals);
                    tap!("depth.corr", 0, it, 1, 1, CHANNELS, TapData::F32(&vals));
                    B::corr_values(q, Quant::DepthCorr, &vals, &mut qv);
                    let part = [Part {
                        data: &qv[..],
                        c: CHANNELS,
                    }];
                    B::conv(k, lc, &s1, &part, true, &mut c1o[p * c0..(p + 1) * c0], col)?;
                }
                tap!(lc.name, 0, it, h, w, c0, B::tap_act(c1o, lc.out_scale));
            }
            {
                let [c1b, c2b, logd, lq, d1b, d2b, col] =
                    mem.carve([lay.c1, lay.c2, lay.logd, lay.lq, lay.d1, lay.d2, lay.col])?;
                let c1v = t::<B::A>(c1b, n * c0)?;
                let c2v = t::<B::A>(c2b, n * c1)?;
                let logd = t::<f32>(logd, n)?;
                let lq = t::<B::A>(lq, n)?;
                let d1v = t::<B::A>(d1b, n * d0)?;
                let d2v = t::<B::A>(d2b, n * d1)?;
                let l = self.layer("depth.cenc.conv2")?;
                B::conv(
                    k,
                    l,
                    &l.shape(h, w),
                    &[Part { data: c1v, c: c0 }],
                    true,
                    c2v,
                    col,
                )?;
                tap!(l.name, 0, it, h, w, c1, B::tap_act(c2v, l.out_scale));
                for (o, &x) in lq.iter_mut().zip(logd.iter()) {
                    *o = B::from_f32(q, Quant::DepthLogd, x);
                }
                let l = self.layer("depth.denc.conv1")?;
                B::conv(
                    k,
                    l,
                    &l.shape(h, w),
                    &[Part { data: lq, c: 1 }],
                    true,
                    d1v,
                    col,
                )?;
                tap!(l.name, 0, it, h, w, d0, B::tap_act(d1v, l.out_scale));
                let l = self.layer("depth.denc.conv2")?;
                B::conv(
                    k,
                    l,
                    &l.shape(h, w),
                    &[Part { data: d1v, c: d0 }],
                    true,
                    d2v,
                    col,
                )?;
                tap!(l.name, 0, it, h, w, d1, B::tap_act(d2v, l.out_scale));
            }
            for &(zn, rn, qn) in dpasses {
                let [hh, h8, c2b, d2b, ctx, z, r, rh, col] = mem.carve([
                    lay.dh, lay.dh8, lay.c2, lay.d2, lay.dctx, lay.dz, lay.dr, lay.drh, lay.col,
                ])?;
                let hh = t::<B::H>(hh, n * hd)?;
                let h8 = t::<B::A>(h8, n * hd)?;
                let c2v = t::<B::A>(c2b, n * c1)?;
                let d2v = t::<B::A>(d2b, n * d1)?;
                let ctx = t::<B::A>(ctx, n * cd)?;
                let z = t::<B::H>(z, n * hd)?;
                let r = t::<B::H>(r, n * hd)?;
                let rh = t::<B::A>(rh, n * hd)?;
                let x = [
                    Part { data: &*c2v, c: c1 },
                    Part { data: &*d2v, c: d1 },
                    Part { data: &*ctx, c: cd },
                ];
                self.gru::<B>(
                    (zn, rn, qn),
                    h,
                    w,
                    hd,
                    hh,
                    h8,
                    &x,
                    z,
                    r,
                    rh,
                    col,
                    taps,
                    0,
                    it,
                )?;
            }
            {
                let [h8, hd1, logd, col] = mem.carve([lay.dh8, lay.dhd, lay.logd, lay.col])?;
                let h8 = t::<B::A>(h8, n * hd)?;
                let hd1 = t::<B::A>(hd1, n * hd)?;
                let logd = t::<f32>(logd, n)?;
                let l1 = self.layer("depth.head.conv1")?;
                B::conv(
                    k,
                    l1,
                    &l1.shape(h, w),
                    &[Part { data: h8, c: hd }],
                    true,
                    hd1,
                    col,
                )?;
                tap!(l1.name, 0, it, h, w, hd, B::tap_act(hd1, l1.out_scale));
                let l2 = self.layer("depth.head.conv2")?;
                B::conv_add_f32(
                    k,
                    l2,
                    &l2.shape(h, w),
                    &[Part { data: hd1, c: hd }],
                    logd,
                    col,
                )?;
                tap!("logd", 0, it, h, w, 1, TapData::F32(logd));
            }
        }

        // ---- 5. Upsampling ----
        const UP: [[&str; 6]; 3] = [
            [
                "up.s1.fuse1",
                "up.s1.fuse2",
                "up.s1.head1",
                "up.s1.head2",
                "up.s1.logd",
                "up.s1.out",
            ],
            [
                "up.s2.fuse1",
                "up.s2.fuse2",
                "up.s2.head1",
                "up.s2.head2",
                "up.s2.logd",
                "up.s2.out",
            ],
            [
                "up.s3.fuse1",
                "up.s3.fuse2",
                "up.s3.head1",
                "up.s3.head2",
                "up.s3.logd",
                "up.s3.out",
            ],
        ];
        // Stage 1 (1/8 -> 1/4) and stage 2 (1/4 -> 1/2).
        for st in 0..2 {
            let nm = UP[st];
            let (hi_, wi_) = if st == 0 { (h, w) } else { (h4, w4) };
            let (ho, wo) = (2 * hi_, 2 * wi_);
            let po = ho * wo;
            let (cin_feat, cskip, cu) = if st == 0 {
                (hd + cd, e1, u0)
            } else {
                (u0, e0, u1)
            };
            {
                // log-depth and feature upsampled.
                let (prev_logd, prev_feat) = if st == 0 {
                    (lay.logd, lay.f3)
                } else {
                    (lay.up_logd[0], lay.up_feat[0])
                };
                let [pl, pf, lo, fu] =
                    mem.carve([prev_logd, prev_feat, lay.up_logd[st], lay.up_fu[st]])?;
                let pl = t::<f32>(pl, hi_ * wi_)?;
                let pf = t::<B::A>(pf, hi_ * wi_ * cin_feat)?;
                let lo = t::<f32>(lo, po)?;
                let fu = t::<B::A>(fu, po * cin_feat)?;
                crate::nn::ops::up2_float(hi_, wi_, 1, pl, lo)?;
                B::up2(hi_, wi_, cin_feat, pf, fu)?;
                tap!(nm[4], 0, 0, ho, wo, 1, TapData::F32(lo));
            }
            {
                let skip = if st == 0 { lay.f2 } else { lay.f1 };
                let [lo, luq, fu, sk, a, col] = mem.carve([
                    lay.up_logd[st],
                    lay.up_luq[st],
                    lay.up_fu[st],
                    skip,
                    lay.up_a[st],
                    lay.col,
                ])?;
                let lo = t::<f32>(lo, po)?;
                let luq = t::<B::A>(luq, po)?;
                for (o, &x) in luq.iter_mut().zip(lo.iter()) {
                    *o = B::from_f32(q, Quant::UpLogd(st), x);
                }
                let fu = t::<B::A>(fu, po * cin_feat)?;
                let sk = t::<B::A>(sk, po * cskip)?;
                let a = t::<B::A>(a, po * cu)?;
                let l = self.layer(nm[0])?;
                let parts = [
                    Part { data: &*luq, c: 1 },
                    Part {
                        data: &*fu,
                        c: cin_feat,
                    },
                    Part {
                        data: &*sk,
                        c: cskip,
                    },
                ];
                B::conv(k, l, &l.shape(ho, wo), &parts, true, a, col)?;
                tap!(l.name, 0, 0, ho, wo, cu, B::tap_act(a, l.out_scale));
            }
            {
                let [a, feat, hh, lo, col] = mem.carve([
                    lay.up_a[st],
                    lay.up_feat[st],
                    lay.up_hh[st],
                    lay.up_logd[st],
                    lay.col,
                ])?;
                let a = t::<B::A>(a, po * cu)?;
                let feat = t::<B::A>(feat, po * cu)?;
                let hh = t::<B::A>(hh, po * (cu / 2))?;
                let lo = t::<f32>(lo, po)?;
                self.fuse_head::<B>(nm, ho, wo, cu, a, feat, hh, lo, col, taps)?;
            }
        }
        // Stage 3 (1/2 -> 1/1): the log-depth lives in `depth`.
        {
            let nm = UP[2];
            let (hi_, wi_) = (h2, w2);
            let p1 = w1 * h1;
            {
                let [pl, pf, fu] = mem.carve([lay.up_logd[1], lay.up_feat[1], lay.up_fu[2]])?;
                let pl = t::<f32>(pl, hi_ * wi_)?;
                let pf = t::<B::A>(pf, hi_ * wi_ * u1)?;
                let fu = t::<B::A>(fu, p1 * u1)?;
                crate::nn::ops::up2_float(hi_, wi_, 1, pl, depth)?;
                B::up2(hi_, wi_, u1, pf, fu)?;
                tap!(nm[4], 0, 0, h1, w1, 1, TapData::F32(depth));
            }
            {
                let [luq, img, fu, a, col] = mem.carve([
                    lay.up_luq[2],
                    lay.up_img,
                    lay.up_fu[2],
                    lay.up_a[2],
                    lay.col,
                ])?;
                let luq = t::<B::A>(luq, p1)?;
                for (o, &x) in luq.iter_mut().zip(depth.iter()) {
                    *o = B::from_f32(q, Quant::UpLogd(2), x);
                }
                let img = t::<B::A>(img, p1 * 3)?;
                for (o, &u) in img.iter_mut().zip(input.images[0]) {
                    *o = B::pixel(u);
                }
                let fu = t::<B::A>(fu, p1 * u1)?;
                let a = t::<B::A>(a, p1 * u2)?;
                let l = self.layer(nm[0])?;
                let parts = [
                    Part { data: &*luq, c: 1 },
                    Part { data: &*fu, c: u1 },
                    Part { data: &*img, c: 3 },
                ];
                B::conv(k, l, &l.shape(h1, w1), &parts, true, a, col)?;
                tap!(l.name, 0, 0, h1, w1, u2, B::tap_act(a, l.out_scale));
            }
            {
                let [a, b, col] = mem.carve([lay.up_a[2], lay.up_b, lay.col])?;
                let a = t::<B::A>(a, p1 * u2)?;
                let b = t::<B::A>(b, p1 * u2)?;
                let l = self.layer(nm[1])?;
                B::conv(
                    k,
                    l,
                    &l.shape(h1, w1),
                    &[Part { data: a, c: u2 }],
                    true,
                    b,
                    col,
                )?;
                tap!(l.name, 0, 0, h1, w1, u2, B::tap_act(b, l.out_scale));
            }
            {
                let [b, hh, col] = mem.carve([lay.up_b, lay.up_hh[2], lay.col])?;
                let b = t::<B::A>(b, p1 * u2)?;
                let hh = t::<B::A>(hh, p1 * (u2 / 2))?;
                let l = self.layer(nm[2])?;
                B::conv(
                    k,
                    l,
                    &l.shape(h1, w1),
                    &[Part { data: b, c: u2 }],
                    true,
                    hh,
                    col,
                )?;
                tap!(l.name, 0, 0, h1, w1, u2 / 2, B::tap_act(hh, l.out_scale));
                let l = self.layer(nm[3])?;
                B::conv_add_f32(
                    k,
                    l,
                    &l.shape(h1, w1),
                    &[Part {
                        data: hh,
                        c: u2 / 2,
                    }],
                    depth,
                    col,
                )?;
                tap!(nm[5], 0, 0, h1, w1, 1, TapData::F32(depth));
            }
            for v in depth.iter_mut() {
                *v = libm::expf(*v);
            }
        }
        Ok(RunStats {
            arena_used: mem.hw,
            triangulation: tri,
        })
    }

    /// `fuse2`, `head1`, `head2` of an upsampling stage: `feat = relu(fuse2(a))`,
    /// `logd += head2(relu(head1(feat)))`.
    #[allow(clippy::too_many_arguments)]
    fn fuse_head<B: Backend>(
        &self,
        nm: [&'static str; 6],
        ho: usize,
        wo: usize,
        cu: usize,
        a: &[B::A],
        feat: &mut [B::A],
        hh: &mut [B::A],
        logd: &mut [f32],
        col: &mut [u8],
        taps: &mut dyn Taps,
    ) -> Result<(), Error> {
        let k = self.kernel;
        let l = self.layer(nm[1])?;
        B::conv(
            k,
            l,
            &l.shape(ho, wo),
            &[Part { data: a, c: cu }],
            true,
            feat,
            col,
        )?;
        taps.tap(&Tap {
            name: l.name,
            view: 0,
            iter: 0,
            h: ho,
            w: wo,
            c: cu,
            data: B::tap_act(feat, l.out_scale),
        });
        let l = self.layer(nm[2])?;
        B::conv(
            k,
            l,
            &l.shape(ho, wo),
            &[Part { data: feat, c: cu }],
            true,
            hh,
            col,
        )?;
        taps.tap(&Tap {
            name: l.name,
            view: 0,
            iter: 0,
            h: ho,
            w: wo,
            c: cu / 2,
            data: B::tap_act(hh, l.out_scale),
        });
        let l = self.layer(nm[3])?;
        B::conv_add_f32(
            k,
            l,
            &l.shape(ho, wo),
            &[Part {
                data: hh,
                c: cu / 2,
            }],
            logd,
            col,
        )?;
        taps.tap(&Tap {
            name: nm[5],
            view: 0,
            iter: 0,
            h: ho,
            w: wo,
            c: 1,
            data: TapData::F32(logd),
        });
        Ok(())
    }

    /// A residual block: `t = relu(conv1(x))`, `u = relu(conv2(t))`, `u = relu(x + u)`.
    #[allow(clippy::too_many_arguments)]
    fn res_block<B: Backend>(
        &self,
        l1: &LayerRef<'_>,
        l2: &LayerRef<'_>,
        h: usize,
        w: usize,
        c: usize,
        x: &[B::A],
        tb: &mut [B::A],
        ub: &mut [B::A],
        col: &mut [u8],
        taps: &mut dyn Taps,
        view: usize,
    ) -> Result<(), Error> {
        let k = self.kernel;
        B::conv(
            k,
            l1,
            &l1.shape(h, w),
            &[Part { data: x, c }],
            true,
            tb,
            col,
        )?;
        taps.tap(&Tap {
            name: l1.name,
            view: view as u8,
            iter: 0,
            h,
            w,
            c,
            data: B::tap_act(tb, l1.out_scale),
        });
        B::conv(
            k,
            l2,
            &l2.shape(h, w),
            &[Part { data: tb, c }],
            true,
            ub,
            col,
        )?;
        taps.tap(&Tap {
            name: l2.name,
            view: view as u8,
            iter: 0,
            h,
            w,
            c,
            data: B::tap_act(ub, l2.out_scale),
        });
        B::residual(l2, x, ub)
    }

    /// One GRU pass over `[h, x...]` (module docs of [`crate::nn::ops`]).
    #[allow(clippy::too_many_arguments)]
    fn gru<B: Backend>(
        &self,
        names: (&'static str, &'static str, &'static str),
        h: usize,
        w: usize,
        c: usize,
        hh: &mut [B::H],
        h8: &mut [B::A],
        x: &[Part<'_, B::A>; 3],
        z: &mut [B::H],
        r: &mut [B::H],
        rh: &mut [B::A],
        col: &mut [u8],
        taps: &mut dyn Taps,
        view: usize,
        it: usize,
    ) -> Result<(), Error> {
        let k = self.kernel;
        let (lz, lr, lq) = (
            self.layer(names.0)?,
            self.layer(names.1)?,
            self.layer(names.2)?,
        );
        {
            let parts = [Part { data: &*h8, c }, x[0], x[1], x[2]];
            B::conv_gate(k, lz, &lz.shape(h, w), &parts, z, col)?;
            B::conv_gate(k, lr, &lr.shape(h, w), &parts, r, col)?;
        }
        B::gates(hh, z, r, rh)?;
        {
            let parts = [Part { data: &*rh, c }, x[0], x[1], x[2]];
            // q pre-activation goes into r (dead after rh).
            B::conv_gate(k, lq, &lq.shape(h, w), &parts, r, col)?;
        }
        B::update(hh, z, r, h8)?;
        taps.tap(&Tap {
            name: names.2,
            view: view as u8,
            iter: it as u8,
            h,
            w,
            c,
            data: B::tap_hidden(hh),
        });
        Ok(())
    }
}

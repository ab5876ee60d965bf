//! The correlation pyramids: one per source view, the all-pairs correlation of the
//! reference's 1/8 features with the source's, pooled over the source axes into
//! [`crate::corr::LEVELS`] levels ([`crate::corr`] holds the kernels).

use super::backend::Backend;
use super::plan::{mul, Buf, Corr, Memory, Stack};
use super::taps::{show, At, TapData, Taps};
use super::Engine;
use crate::corr::{build_q8_scratch_len, build_scratch_len, CorrElem, CorrPyramid, Shape, LEVELS};
use crate::error::Error;
use crate::geometry::MAX_SOURCE_VIEWS;
use crate::spec::Spec;
use crate::weights::Precision;

/// Rows per block of the float pyramid build.
pub const BUILD_ROWS: usize = 16;

/// Per source view, the scale of each level (1 for float pyramids).
pub type Scales = [[f32; LEVELS]; MAX_SOURCE_VIEWS];

/// The correlation shape of `spec` (1/8 resolution, `feat` channels).
pub const fn corr_shape(s: &Spec) -> Shape {
    Shape {
        h: s.low_h(),
        w: s.low_w(),
        d: s.feat as usize,
    }
}

/// The pyramids' buffers.
#[derive(Clone, Copy)]
pub struct PyramidPlan {
    /// One pyramid per source view (high stack, alive through the refinement).
    pub pyramids: [Buf<Corr>; MAX_SOURCE_VIEWS],
    /// Build scratch: four rows of the volume and their gathered columns (q8) or
    /// blocks of rows (float).
    build: Buf<u8>,
    /// The reference's and the source's features widened to f32 (f16 only).
    widened: [Buf<u8>; 2],
}

/// Bytes of `elems` f32 values.
const fn f32_bytes(elems: usize) -> usize {
    crate::arena::bytes_for(elems, 4)
}

/// Pushes the pyramids (kept) and the build scratch (popped).
pub const fn plan(s: &Spec, stack: &mut Stack) -> PyramidPlan {
    let shape = corr_shape(s);
    let n = shape.h * shape.w;
    let mut pyramids = [Buf::EMPTY; MAX_SOURCE_VIEWS];
    let mut v = 0;
    while v < s.views as usize {
        pyramids[v] = stack.hi::<Corr>(mul(n, shape.row_len()));
        v += 1;
    }
    let start = stack.mark();
    let (build, widened) = match stack.precision() {
        Precision::Q8 => (
            stack.lo::<u8>(f32_bytes(build_q8_scratch_len(shape))),
            [Buf::EMPTY; 2],
        ),
        Precision::F32 => (
            stack.lo::<u8>(f32_bytes(build_scratch_len(shape, BUILD_ROWS))),
            [Buf::EMPTY; 2],
        ),
        Precision::F16 => {
            let build = stack.lo::<u8>(f32_bytes(build_scratch_len(shape, BUILD_ROWS)));
            let features = f32_bytes(mul(n, shape.d));
            (build, [stack.lo::<u8>(features), stack.lo::<u8>(features)])
        }
    };
    stack.release_lo(start);
    PyramidPlan {
        pyramids,
        build,
        widened,
    }
}

/// Builds every source view's pyramid from the encoder's features; returns the
/// level scales.
#[inline(never)]
pub fn run<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    taps: &mut dyn Taps,
) -> Result<Scales, Error> {
    let plan = &engine.plan.pyramid;
    let shape = corr_shape(&engine.spec);
    let n = shape.h * shape.w;
    let mut scales = [[1.0f32; LEVELS]; MAX_SOURCE_VIEWS];
    let (features, pyramids, build, [ref32, src32]) = mem.take::<B, _>((
        engine.plan.encoder.features,
        plan.pyramids,
        plan.build,
        plan.widened,
    ))?;
    let (reference, sources) = features.split_at(n * shape.d);
    for (v, (storage, source)) in pyramids
        .into_iter()
        .zip(sources.chunks_exact(n * shape.d))
        .enumerate()
        .take(engine.spec.views as usize)
    {
        let mut pyramid = CorrPyramid::new(shape, storage)?;
        let (q, k) = (&engine.q, engine.kernel);
        B::build(k, q, &mut pyramid, reference, source, build, ref32, src32)?;
        scales[v] = pyramid.scales();
        if taps.wants() {
            show_level_maxima(&pyramid, v, taps);
        }
        // A marker without data: profiles charge the build to it, not to the
        // first lookup.
        show(
            taps,
            "corr.pyramid",
            At::view(v),
            [0, 0, 0],
            TapData::F32(&[]),
        );
    }
    Ok(scales)
}

/// Shows each level's max |C| / 127 (what a q8 build's scales should be) as
/// `corr.scale`, for calibration.
fn show_level_maxima<T: CorrElem>(pyramid: &CorrPyramid<'_, T>, view: usize, taps: &mut dyn Taps) {
    let shape = pyramid.shape();
    let row = shape.row_len();
    let scales = pyramid.scales();
    let mut maxima = [0.0f32; LEVELS];
    for pixel in pyramid.data().chunks_exact(row) {
        for (level, max) in maxima.iter_mut().enumerate() {
            let values = &pixel[shape.level_offset(level)..shape.level_offset(level + 1)];
            for x in values {
                *max = max.max(libm::fabsf(T::dequantize(*x, scales[level])));
            }
        }
    }
    let maxima = maxima.map(|x| x / 127.0);
    show(
        taps,
        "corr.scale",
        At::view(view),
        [1, 1, LEVELS],
        TapData::F32(&maxima),
    );
}

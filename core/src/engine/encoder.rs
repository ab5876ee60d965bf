//! The feature and context encoders (the paper's `fnet` and `cnet`, RAFT's
//! extractor): a strided stem and three levels of one residual block each, at
//! 1/2, 1/4 and 1/8 of the input, then a 1x1 output convolution.
//!
//! - `fnet` runs on every image and writes its 1/8 features (`feat` channels
//!   each) into [`EncoderPlan::features`], reference first.
//! - `cnet` runs on the reference only. Its 1/8 output (`hidden + context`
//!   channels) is the refinement's initial state and the first upsampling input
//!   ([`EncoderPlan::context`]); `flow.ctx` turns its last block into the flow
//!   stage's state ([`EncoderPlan::flow_context`]); its 1/2 and 1/4 block outputs
//!   are the upsampling stages' skip features.

use super::backend::Backend;
use super::fork::{copy, Split};
use super::interpreter::{self, SLOTS};
use super::plan::{mul, Act, Buf, Mark, Memory, Stack};
use super::taps::{show, At, NoTaps, Taps};
use super::Engine;
use crate::error::Error;
use crate::nn::conv::Part;
use crate::spec::{Arch, Spec};

/// The layer names of one encoder.
struct Names {
    /// The strided convolution entering each level (`stem`, `down2`, `down3`).
    entry: [&'static str; 3],
    /// Each level's residual block: its name and its two convolutions.
    block: [[&'static str; 3]; 3],
    /// The 1x1 output convolution.
    out: &'static str,
}

const FEATURES: Names = Names {
    entry: ["fnet.stem", "fnet.down2", "fnet.down3"],
    block: [
        ["fnet.b1", "fnet.b1.conv1", "fnet.b1.conv2"],
        ["fnet.b2", "fnet.b2.conv1", "fnet.b2.conv2"],
        ["fnet.b3", "fnet.b3.conv1", "fnet.b3.conv2"],
    ],
    out: "fnet.out",
};

const CONTEXT: Names = Names {
    entry: ["cnet.stem", "cnet.down2", "cnet.down3"],
    block: [
        ["cnet.b1", "cnet.b1.conv1", "cnet.b1.conv2"],
        ["cnet.b2", "cnet.b2.conv1", "cnet.b2.conv2"],
        ["cnet.b3", "cnet.b3.conv1", "cnet.b3.conv2"],
    ],
    out: "cnet.out",
};

/// The encoders' buffers.
#[derive(Clone, Copy)]
pub struct EncoderPlan {
    /// `cnet`'s 1/2 block output (`enc[0]` channels; high stack, read by the last
    /// upsampling stage but one).
    pub skip_half: Buf<Act>,
    /// `cnet`'s 1/4 block output (`enc[1]` channels; high stack).
    pub skip_quarter: Buf<Act>,
    /// `cnet.out` at 1/8: `hidden` state channels, then `context` (high stack).
    pub context: Buf<Act>,
    /// `flow.ctx` at 1/8: `flow_hidden` state channels, then `flow_context`.
    pub flow_context: Buf<Act>,
    /// `fnet.out` of every image at 1/8, image after image (`feat` channels).
    pub features: Buf<Act>,
    /// The input image as activations (read by the stem only).
    image: Buf<Act>,
    /// Per level: the level's input (the entry conv's output, later the copy of
    /// the block output that feeds the next level), the block's first conv, the
    /// block output (plain encoders).
    levels: [[Buf<Act>; 3]; 3],
    /// The value slots of an interpreted encoder ([`interpreter`]; bottleneck
    /// encoders), each as large as the largest value.
    slots: [Buf<Act>; SLOTS],
}

/// Pushes the encoders' buffers; their scratch is popped before returning.
pub const fn plan(s: &Spec, stack: &mut Stack) -> EncoderPlan {
    let (w, h) = (s.width as usize, s.height as usize);
    let n = s.low_w() * s.low_h();
    let sizes = [
        mul((w / 2) * (h / 2), s.enc[0] as usize),
        mul((w / 4) * (h / 4), s.enc[1] as usize),
        mul(n, s.enc[2] as usize),
    ];
    let skip_half = stack.hi::<Act>(sizes[0]);
    let skip_quarter = stack.hi::<Act>(mul(mul(w / 4, h / 4), s.enc[1] as usize));
    let context = stack.hi::<Act>(mul(n, s.hidden as usize + s.context as usize));
    let flow_context = stack.lo::<Act>(mul(n, s.flow_hidden as usize + s.flow_context as usize));
    let features = stack.lo::<Act>(mul(mul(s.views as usize + 1, n), s.feat as usize));
    let outputs = stack.mark();
    let image = stack.hi::<Act>(mul(mul(w, h), 3));
    let (levels, slots) = match s.arch {
        Arch::Plain => (plain_levels(s, stack, outputs), [Buf::EMPTY; SLOTS]),
        Arch::RaftSmall => {
            let mut slots = [Buf::EMPTY; SLOTS];
            let mut i = 0;
            while i < SLOTS {
                slots[i] = stack.lo::<Act>(slot_elems(s));
                i += 1;
            }
            ([[Buf::EMPTY; 3]; 3], slots)
        }
    };
    stack.release(outputs);
    EncoderPlan {
        skip_half,
        skip_quarter,
        context,
        flow_context,
        features,
        image,
        levels,
        slots,
    }
}

/// Elements of an interpreted encoder's slot: its largest value (1/2 with
/// `enc[0]` channels, 1/4 with `enc[1]`, 1/8 with the widest of the level-3
/// features, the output and the context convolutions).
const fn slot_elems(s: &Spec) -> usize {
    let (w, h) = (s.width as usize, s.height as usize);
    let n = s.low_w() * s.low_h();
    let widest = max(
        max(s.enc[2] as usize, s.feat as usize),
        max(
            s.flow_hidden as usize + s.flow_context as usize,
            s.hidden as usize + s.context as usize,
        ),
    );
    max(
        max(
            mul((w / 2) * (h / 2), s.enc[0] as usize),
            mul((w / 4) * (h / 4), s.enc[1] as usize),
        ),
        mul(n, widest),
    )
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

/// The plain encoder's level buffers (the image is on the high stack above
/// `outputs`).
const fn plain_levels(s: &Spec, stack: &mut Stack, outputs: Mark) -> [[Buf<Act>; 3]; 3] {
    let (w, h) = (s.width as usize, s.height as usize);
    let n = s.low_w() * s.low_h();
    let sizes = [
        mul((w / 2) * (h / 2), s.enc[0] as usize),
        mul((w / 4) * (h / 4), s.enc[1] as usize),
        mul(n, s.enc[2] as usize),
    ];
    let mut levels = [[Buf::EMPTY; 3]; 3];
    // Level 2's input before level 1's scratch; level 3's input before level 2's rest.
    levels[1][0] = stack.lo::<Act>(sizes[1]);
    let level_1 = stack.mark();
    levels[0][0] = stack.lo::<Act>(sizes[0]);
    levels[0][1] = stack.lo::<Act>(sizes[0]);
    levels[0][2] = stack.lo::<Act>(sizes[0]);
    stack.release_lo(level_1);
    stack.release_hi(outputs); // the image is only read by the stem
    levels[2][0] = stack.lo::<Act>(sizes[2]);
    levels[1][1] = stack.lo::<Act>(sizes[1]);
    levels[1][2] = stack.lo::<Act>(sizes[1]);
    levels[2][1] = stack.lo::<Act>(sizes[2]);
    levels[2][2] = stack.lo::<Act>(sizes[2]);
    levels
}

/// Where a run's source-view features come from.
pub enum Sources<'s> {
    /// Encoded from these RGB8 images, one per source view (a one-shot run).
    Images(&'s [&'s [u8]]),
    /// Copied from a ring of encoded frames ([`super::stream`]).
    Ring(RingCopy<'s>),
}

/// The cached side of a streaming run: the ring's bytes (slot after slot of
/// `slot_bytes`, each one image's `fnet` features as the backend stores them),
/// the slots of the source views in view order, and the slot the reference's
/// own features go to afterwards, if any.
pub struct RingCopy<'s> {
    /// The ring, `slot_bytes` per slot.
    pub ring: &'s mut [u8],
    /// Bytes per slot (at least one image's features).
    pub slot_bytes: usize,
    /// Slot of each source view.
    pub sources: &'s [usize],
    /// Slot that receives the reference's features (after the sources are read).
    pub keep: Option<usize>,
}

/// Runs `cnet` on the reference, then `fnet` on the reference and on every
/// source image, or copies the sources' features from a ring.
#[inline(never)]
pub fn run<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    reference: &[u8],
    sources: Sources<'_>,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    encode_with::<B>(engine, mem, reference, &CONTEXT, 0, taps)?;
    encode_with::<B>(engine, mem, reference, &FEATURES, 0, taps)?;
    match sources {
        Sources::Images(images) => {
            for (index, image) in images.iter().enumerate() {
                encode_with::<B>(engine, mem, image, &FEATURES, index + 1, taps)?;
            }
            Ok(())
        }
        Sources::Ring(copy) => copy_ring::<B>(engine, mem, copy),
    }
}

/// [`run`] on two threads ([`super::fork`]): the helper runs `fnet` on the
/// reference and on sources 2, 4, ... in its arena while this thread runs `cnet`
/// and `fnet` on sources 1, 3, ...; the helper's features are then copied into
/// this arena (and a ring's sources copied as [`run`] copies them). No taps.
#[inline(never)]
pub(crate) fn run_split<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    reference: &[u8],
    sources: Sources<'_>,
    split: &mut Split<'_, '_>,
) -> Result<(), Error> {
    let images: &[&[u8]] = match &sources {
        Sources::Images(images) => images,
        Sources::Ring(_) => &[],
    };
    // Image i of the features (0: the reference, i: source i) runs on the
    // helper when i is even.
    let image = |index: usize| match index {
        0 => Some(reference),
        _ => images.get(index - 1).copied(),
    };
    let count = 1 + images.len();
    let missing = Error::BadParameter {
        what: "a split encoder's image index past the images (internal error)",
    };
    let other = &mut split.other;
    let (mut here, mut there) = (Ok(()), Ok(()));
    split.fork.join(
        &mut || {
            here =
                encode_with::<B>(engine, mem, reference, &CONTEXT, 0, &mut NoTaps).and_then(|()| {
                    (1..count).step_by(2).try_for_each(|i| {
                        let pixels = image(i).ok_or(missing)?;
                        encode_with::<B>(engine, mem, pixels, &FEATURES, i, &mut NoTaps)
                    })
                })
        },
        &mut || {
            there = (0..count).step_by(2).try_for_each(|i| {
                let pixels = image(i).ok_or(missing)?;
                encode_with::<B>(engine, other, pixels, &FEATURES, i, &mut NoTaps)
            })
        },
    );
    here?;
    there?;
    let per_image = image_feature_bytes(&engine.spec, B::P);
    for i in (0..count).step_by(2) {
        let range = i * per_image..(i + 1) * per_image;
        copy::<B, _>(other, mem, engine.plan.encoder.features, range)?;
    }
    match sources {
        Sources::Images(_) => Ok(()),
        Sources::Ring(ring) => copy_ring::<B>(engine, mem, ring),
    }
}

/// `fnet` alone on `image`, its features copied into `slot` (the first
/// [`image_feature_bytes`] bytes).
#[inline(never)]
pub fn features_into<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    image: &[u8],
    slot: &mut [u8],
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    encode_with::<B>(engine, mem, image, &FEATURES, 0, taps)?;
    let per_image = image_feature_bytes(&engine.spec, B::P);
    let all = mem.take::<B, _>(engine.plan.encoder.features.as_bytes(B::P))?;
    let to = slot.get_mut(..per_image).ok_or(RING_SLOT)?;
    to.copy_from_slice(all.get(..per_image).ok_or(RING_SLOT)?);
    Ok(())
}

const RING_SLOT: Error = Error::BadParameter {
    what: "frame ring slot out of range or smaller than one image's features (internal error)",
};

/// Bytes of one image's `fnet` features at `precision` (1/8 resolution, `feat`
/// channels, HWC).
pub const fn image_feature_bytes(s: &Spec, precision: crate::weights::Precision) -> usize {
    super::plan::mul(
        super::plan::mul(s.low_w() * s.low_h(), s.feat as usize),
        super::plan::elem_size(super::plan::Kind::Act, precision),
    )
}

/// Copies the sources' cached features behind the reference's, then the
/// reference's into its ring slot (in that order, so the slot may be a source's).
fn copy_ring<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    copy: RingCopy<'_>,
) -> Result<(), Error> {
    let per_image = image_feature_bytes(&engine.spec, B::P);
    let all = mem.take::<B, _>(engine.plan.encoder.features.as_bytes(B::P))?;
    let slot = |index: usize| {
        index
            .checked_mul(copy.slot_bytes)
            .and_then(|start| start.checked_add(per_image).map(|end| start..end))
    };
    if copy.sources.len() + 1 != all.len() / per_image.max(1) || copy.slot_bytes < per_image {
        return Err(RING_SLOT);
    }
    for (view, &index) in copy.sources.iter().enumerate() {
        let from = slot(index)
            .and_then(|r| copy.ring.get(r))
            .ok_or(RING_SLOT)?;
        let start = (view + 1) * per_image;
        all[start..start + per_image].copy_from_slice(from);
    }
    if let Some(index) = copy.keep {
        let to = slot(index)
            .and_then(|r| copy.ring.get_mut(r))
            .ok_or(RING_SLOT)?;
        to.copy_from_slice(&all[..per_image]);
    }
    Ok(())
}

/// One encoder over image `index` (its RGB8 bytes are `image`): the plain
/// encoder's hand-written stage, or the layer table interpreted.
fn encode_with<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    image: &[u8],
    names: &Names,
    index: usize,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    match engine.spec.arch {
        Arch::Plain => encode::<B>(engine, mem, image, names, index, taps),
        Arch::RaftSmall => interpret::<B>(engine, mem, image, names, index, taps),
    }
}

/// [`interpreter::run`] of `fnet` (into image `index`'s features) or `cnet` (into
/// the skips, the flow stage's state and, by `depth.ctx`, the depth stage's).
#[inline(never)]
fn interpret<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    image: &[u8],
    names: &Names,
    index: usize,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    let plan = &engine.plan.encoder;
    let s = engine.spec;
    let bufs = (
        plan.skip_half,
        plan.skip_quarter,
        plan.context,
        plan.flow_context,
    );
    let (pixels, slots, col, features, (skip_half, skip_quarter, context, flow_context)) = mem
        .take::<B, _>((
            plan.image,
            plan.slots,
            engine.plan.scratch,
            plan.features,
            bufs,
        ))?;
    for (o, &u) in pixels.iter_mut().zip(image) {
        *o = B::pixel(u);
    }
    let mut slots = slots;
    let at = At::view(index);
    if core::ptr::eq(names, &CONTEXT) {
        let [half, quarter, _, out] = s.context_taps();
        let outputs = &mut [
            (half, skip_half),
            (quarter, skip_quarter),
            (out, flow_context),
            ("depth.ctx", context),
        ];
        interpreter::run::<B>(engine, "cnet", pixels, &mut slots, col, outputs, (at, taps))
    } else {
        let one = image_features(&s, features, index)?;
        let outputs = &mut [(s.feature_output(), one)];
        interpreter::run::<B>(engine, "fnet", pixels, &mut slots, col, outputs, (at, taps))
    }
}

/// Image `index`'s part of the features of every image (reference first).
fn image_features<'f, A>(
    s: &Spec,
    features: &'f mut [A],
    index: usize,
) -> Result<&'f mut [A], Error> {
    let per_image = features.len() / (s.views as usize + 1);
    features
        .get_mut(index * per_image..(index + 1) * per_image)
        .ok_or(Error::BadParameter {
            what: "image index past the spec's views (internal error)",
        })
}

/// One plain encoder over image `index` (its RGB8 bytes are `image`).
#[inline(never)]
fn encode<B: Backend>(
    engine: &Engine<'_>,
    mem: &mut Memory<'_>,
    image: &[u8],
    names: &Names,
    index: usize,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    let plan = &engine.plan.encoder;
    let scratch = engine.plan.scratch;
    let s = engine.spec;
    let at = At::view(index);
    let (w, h) = (s.width as usize, s.height as usize);
    let is_context = core::ptr::eq(names, &CONTEXT);
    {
        let (pixels, out, col) = mem.take::<B, _>((plan.image, plan.levels[0][0], scratch))?;
        for (o, &u) in pixels.iter_mut().zip(image) {
            *o = B::pixel(u);
        }
        engine.conv::<B>(
            names.entry[0],
            [h, w],
            &[Part { data: pixels, c: 3 }],
            out,
            col,
            taps,
            at,
        )?;
    }
    for level in 0..3 {
        let (lh, lw) = (h >> (level + 1), w >> (level + 1));
        if level > 0 {
            let (x, out, col) =
                mem.take::<B, _>((plan.levels[level - 1][0], plan.levels[level][0], scratch))?;
            let c = s.enc[level - 1] as usize;
            let parts = [Part { data: &*x, c }];
            engine.conv::<B>(
                names.entry[level],
                [2 * lh, 2 * lw],
                &parts,
                out,
                col,
                taps,
                at,
            )?;
        }
        let skip = match (is_context, level) {
            (true, 0) => plan.skip_half,
            (true, 1) => plan.skip_quarter,
            _ => Buf::EMPTY,
        };
        let [x, mid, out] = plan.levels[level];
        let (x, mid, out, skip, col) = mem.take::<B, _>((x, mid, out, skip, scratch))?;
        let [block, conv1, conv2] = names.block[level];
        let c = s.enc[level] as usize;
        engine.conv::<B>(
            conv1,
            [lh, lw],
            &[Part { data: &*x, c }],
            mid,
            col,
            taps,
            at,
        )?;
        engine.conv::<B>(
            conv2,
            [lh, lw],
            &[Part { data: &*mid, c }],
            out,
            col,
            taps,
            at,
        )?;
        let l2 = engine.layer::<B>(conv2)?;
        B::residual(&l2, x, out)?;
        show(taps, block, at, [lh, lw, c], B::tap_act(out, l2.add_scale));
        if !skip.is_empty() {
            skip.copy_from_slice(out);
        }
        if level < 2 {
            // The next level's entry conv reads the block output from here.
            x.copy_from_slice(out);
        }
    }
    let (x, out, flow_out, col) = if is_context {
        let (x, context, flow_context, col) =
            mem.take::<B, _>((plan.levels[2][2], plan.context, plan.flow_context, scratch))?;
        (x, context, flow_context, col)
    } else {
        let (x, features, col) = mem.take::<B, _>((plan.levels[2][2], plan.features, scratch))?;
        (x, image_features(&s, features, index)?, &mut [][..], col)
    };
    let low = [s.low_h(), s.low_w()];
    let parts = [Part {
        data: &*x,
        c: s.enc[2] as usize,
    }];
    engine.conv_linear::<B>(names.out, low, &parts, out, col, taps, at)?;
    if is_context {
        engine.conv_linear::<B>("flow.ctx", low, &parts, flow_out, col, taps, at)?;
    }
    Ok(())
}

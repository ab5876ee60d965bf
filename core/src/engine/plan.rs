//! The arena plan: every buffer of one inference declared once, as `const` data.
//!
//! The arena is used as two stacks, one growing up from offset 0 ("lo", the
//! current stage's short-lived buffers) and one growing down from the end ("hi",
//! long-lived: the skip features, the pyramids). Each stage's `plan` function
//! pushes the buffers it needs on a [`Stack`] and pops its scratch before it
//! returns (a [`Mark`]), so the plan's size is the largest sum of the two stacks
//! at any point ([`Stack::peak`]).
//!
//! A buffer is a [`Buf`]: where it lives, how many elements, and what it holds
//! ([`Act`], [`Hidden`], [`Corr`], `f32`, `u8`); the element type follows from the
//! precision's [`Backend`]. The code that runs a stage takes its buffers from that
//! declaration with [`Memory::take`], which checks that the buffers taken together
//! are disjoint, types them and records the highest byte handed out (a test holds
//! it equal to the plan).

use super::backend::Backend;
use crate::arena::{bytes_for, cast_mut, Element};
use crate::error::Error;
use crate::weights::Precision;
use core::marker::PhantomData;

/// What a buffer holds; the element size depends on the precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Activations ([`Backend::A`]: f32, f16 or int8).
    Act,
    /// GRU hidden state and gates ([`Backend::H`]: f32, f16 or int16).
    Hidden,
    /// Correlation pyramid entries ([`Backend::C`]).
    Corr,
    /// f32 (flow, log-depth, coordinates: geometry is f32 at every precision).
    F32,
    /// Bytes (flags, convolution scratch).
    U8,
}

/// Bytes per element of `kind` at `precision`.
pub const fn elem_size(kind: Kind, precision: Precision) -> usize {
    match (kind, precision) {
        (Kind::U8, _) => 1,
        (Kind::F32, _) | (_, Precision::F32) => 4,
        (Kind::Act | Kind::Corr, Precision::Q8) => 1,
        _ => 2,
    }
}

/// Marker of a buffer's contents: activations.
pub struct Act;
/// Marker of a buffer's contents: GRU hidden state or gates.
pub struct Hidden;
/// Marker of a buffer's contents: correlation pyramid entries.
pub struct Corr;

/// A buffer content marker: [`Act`], [`Hidden`], [`Corr`], `f32` or `u8`.
pub trait Slot {
    /// The kind it stands for.
    const KIND: Kind;
}
impl Slot for Act {
    const KIND: Kind = Kind::Act;
}
impl Slot for Hidden {
    const KIND: Kind = Kind::Hidden;
}
impl Slot for Corr {
    const KIND: Kind = Kind::Corr;
}
impl Slot for f32 {
    const KIND: Kind = Kind::F32;
}
impl Slot for u8 {
    const KIND: Kind = Kind::U8;
}

/// The element type a marker stands for under backend `B`.
pub trait Typed<B: Backend>: Slot {
    /// The element type.
    type T: Element;
}
impl<B: Backend> Typed<B> for Act {
    type T = B::A;
}
impl<B: Backend> Typed<B> for Hidden {
    type T = B::H;
}
impl<B: Backend> Typed<B> for Corr {
    type T = B::C;
}
impl<B: Backend> Typed<B> for f32 {
    type T = f32;
}
impl<B: Backend> Typed<B> for u8 {
    type T = u8;
}

/// Where a buffer lives: `bytes` at `offset` from the start ("lo") or starting
/// `offset` bytes before the end ("hi").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Region {
    /// Offset (see above).
    pub offset: usize,
    /// Length in bytes (a multiple of [`crate::arena::ALIGN`]).
    pub bytes: usize,
    /// Counted from the high end.
    pub high: bool,
}

impl Region {
    /// Absolute start in a plan of `total` bytes.
    pub const fn start(&self, total: usize) -> usize {
        if self.high {
            total - self.offset
        } else {
            self.offset
        }
    }
}

/// One buffer of the plan: a region holding `elems` elements of kind `K`.
pub struct Buf<K> {
    /// Where it lives.
    pub region: Region,
    /// Elements.
    pub elems: usize,
    marker: PhantomData<K>,
}

impl<K> Clone for Buf<K> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<K> Copy for Buf<K> {}

impl<K> Buf<K> {
    /// A buffer of no elements (a stage that does not need it at this precision).
    pub const EMPTY: Buf<K> = Buf {
        region: Region {
            offset: 0,
            bytes: 0,
            high: false,
        },
        elems: 0,
        marker: PhantomData,
    };
}

impl<K: Slot> Buf<K> {
    /// The same buffer seen as its bytes at `precision` (to copy it whole).
    pub const fn as_bytes(&self, precision: Precision) -> Buf<u8> {
        Buf {
            region: self.region,
            elems: mul(self.elems, elem_size(K::KIND, precision)),
            marker: PhantomData,
        }
    }
}

/// A position of both stacks, to pop back to.
#[derive(Clone, Copy, Debug)]
pub struct Mark {
    lo: usize,
    hi: usize,
}

/// `a b`, saturated at `usize::MAX`: every size of a plan is made with it and
/// the stacks add with saturation, so a plan too large for the target's
/// `usize` comes out as `usize::MAX` bytes (refused), never as a wrapped small
/// number. (Pixel counts alone stay below 2^23 for sides up to
/// [`crate::spec::MAX_SIDE`]; their products with channel counts are what can
/// pass 2^32.)
pub const fn mul(a: usize, b: usize) -> usize {
    a.saturating_mul(b)
}

/// The two stacks while a plan is being made.
#[derive(Clone, Copy, Debug)]
pub struct Stack {
    lo: usize,
    hi: usize,
    peak: usize,
    precision: Precision,
}

impl Stack {
    /// Empty stacks for `precision`.
    pub const fn new(precision: Precision) -> Self {
        Stack {
            lo: 0,
            hi: 0,
            peak: 0,
            precision,
        }
    }

    /// The precision the plan is for.
    pub const fn precision(&self) -> Precision {
        self.precision
    }

    /// The largest sum of both stacks so far: the plan's size in bytes.
    pub const fn peak(&self) -> usize {
        self.peak
    }

    const fn bump(&mut self) {
        let both = self.lo.saturating_add(self.hi);
        if both > self.peak {
            self.peak = both;
        }
    }

    const fn region_bytes<K: Slot>(&self, elems: usize) -> usize {
        bytes_for(elems, elem_size(K::KIND, self.precision))
    }

    /// Pushes `elems` elements of `K` on the low stack.
    pub const fn lo<K: Slot>(&mut self, elems: usize) -> Buf<K> {
        let bytes = self.region_bytes::<K>(elems);
        let region = Region {
            offset: self.lo,
            bytes,
            high: false,
        };
        self.lo = self.lo.saturating_add(bytes);
        self.bump();
        Buf {
            region,
            elems,
            marker: PhantomData,
        }
    }

    /// Pushes `elems` elements of `K` on the high stack.
    pub const fn hi<K: Slot>(&mut self, elems: usize) -> Buf<K> {
        self.hi = self.hi.saturating_add(self.region_bytes::<K>(elems));
        self.bump();
        Buf {
            region: Region {
                offset: self.hi,
                bytes: self.region_bytes::<K>(elems),
                high: true,
            },
            elems,
            marker: PhantomData,
        }
    }

    /// Both stacks' positions now.
    pub const fn mark(&self) -> Mark {
        Mark {
            lo: self.lo,
            hi: self.hi,
        }
    }

    /// Pops both stacks back to `mark` (what was pushed since is dead).
    pub const fn release(&mut self, mark: Mark) {
        self.lo = mark.lo;
        self.hi = mark.hi;
    }

    /// Pops the low stack back to `mark`, leaving the high one.
    pub const fn release_lo(&mut self, mark: Mark) {
        self.lo = mark.lo;
    }

    /// Pops the high stack back to `mark`, leaving the low one.
    pub const fn release_hi(&mut self, mark: Mark) {
        self.hi = mark.hi;
    }

    /// Pops everything pushed after `buf` on its stack (`buf` stays).
    pub const fn pop_above<K>(&mut self, buf: &Buf<K>) {
        if buf.region.high {
            self.hi = buf.region.offset;
        } else {
            self.lo = buf.region.offset.saturating_add(buf.region.bytes);
        }
    }

    /// Pops `buf` and everything pushed after it on its stack.
    pub const fn pop_from<K>(&mut self, buf: &Buf<K>) {
        if buf.region.high {
            self.hi = buf.region.offset.saturating_sub(buf.region.bytes);
        } else {
            self.lo = buf.region.offset;
        }
    }
}

/// Most buffers one [`Memory::take`] hands out at once.
pub const MAX_TAKEN: usize = 24;

/// The regions of one [`Memory::take`], in the order the set lists them.
pub struct Regions {
    list: heapless::Vec<(Region, usize), MAX_TAKEN>,
}

impl Regions {
    fn push(&mut self, region: Region, elems: usize) -> Result<(), Error> {
        self.list
            .push((region, elems))
            .map_err(|_| Error::BadParameter {
                what: "more buffers taken at once than MAX_TAKEN (internal error)",
            })
    }
}

/// The byte regions of one [`Memory::take`], handed out in listing order.
pub struct Pieces<'a> {
    pieces: heapless::Vec<&'a mut [u8], MAX_TAKEN>,
    elems: heapless::Vec<usize, MAX_TAKEN>,
    next: usize,
}

impl<'a> Pieces<'a> {
    fn next<T: Element>(&mut self) -> Result<&'a mut [T], Error> {
        let i = self.next;
        self.next += 1;
        let internal = Error::BadParameter {
            what: "buffer set assembled out of order (internal error)",
        };
        let piece = self.pieces.get_mut(i).ok_or(internal)?;
        let elems = *self.elems.get(i).ok_or(internal)?;
        if elems == 0 {
            return Ok(&mut []);
        }
        cast_mut::<T>(core::mem::take(piece), elems)
    }
}

/// Buffers that can be taken together: a [`Buf`], or a tuple of sets.
pub trait BufSet<B: Backend> {
    /// The typed slices.
    type Out<'a>;
    /// Lists the regions, in order.
    fn list(&self, regions: &mut Regions) -> Result<(), Error>;
    /// Types the pieces, in the same order.
    fn assemble<'a>(&self, pieces: &mut Pieces<'a>) -> Result<Self::Out<'a>, Error>;
}

impl<B: Backend, K: Typed<B>> BufSet<B> for Buf<K> {
    type Out<'a> = &'a mut [K::T];
    fn list(&self, regions: &mut Regions) -> Result<(), Error> {
        regions.push(self.region, self.elems)
    }
    fn assemble<'a>(&self, pieces: &mut Pieces<'a>) -> Result<Self::Out<'a>, Error> {
        pieces.next::<K::T>()
    }
}

macro_rules! tuple_set {
    ($($name:ident $index:tt),+) => {
        impl<B: Backend, $($name: BufSet<B>),+> BufSet<B> for ($($name,)+) {
            type Out<'a> = ($($name::Out<'a>,)+);
            fn list(&self, regions: &mut Regions) -> Result<(), Error> {
                $(self.$index.list(regions)?;)+
                Ok(())
            }
            fn assemble<'a>(&self, pieces: &mut Pieces<'a>) -> Result<Self::Out<'a>, Error> {
                Ok(($(self.$index.assemble(pieces)?,)+))
            }
        }
    };
}
tuple_set!(S0 0);
tuple_set!(S0 0, S1 1);
tuple_set!(S0 0, S1 1, S2 2);
tuple_set!(S0 0, S1 1, S2 2, S3 3);
tuple_set!(S0 0, S1 1, S2 2, S3 3, S4 4);
tuple_set!(S0 0, S1 1, S2 2, S3 3, S4 4, S5 5);
tuple_set!(S0 0, S1 1, S2 2, S3 3, S4 4, S5 5, S6 6);
tuple_set!(S0 0, S1 1, S2 2, S3 3, S4 4, S5 5, S6 6, S7 7);
tuple_set!(S0 0, S1 1, S2 2, S3 3, S4 4, S5 5, S6 6, S7 7, S8 8);
tuple_set!(S0 0, S1 1, S2 2, S3 3, S4 4, S5 5, S6 6, S7 7, S8 8, S9 9);

/// A fixed number of buffers of one kind (one per source view, say).
impl<B: Backend, K: Typed<B>, const N: usize> BufSet<B> for [Buf<K>; N] {
    type Out<'a> = [&'a mut [K::T]; N];
    fn list(&self, regions: &mut Regions) -> Result<(), Error> {
        for b in self {
            b.list(regions)?;
        }
        Ok(())
    }
    fn assemble<'a>(&self, pieces: &mut Pieces<'a>) -> Result<Self::Out<'a>, Error> {
        let mut out: [&'a mut [K::T]; N] = core::array::from_fn(|_| Default::default());
        for o in &mut out {
            *o = pieces.next::<K::T>()?;
        }
        Ok(out)
    }
}

/// The arena of one run, handing out the plan's buffers.
pub struct Memory<'b> {
    bytes: &'b mut [u8],
    total: usize,
    high_water: usize,
}

impl<'b> Memory<'b> {
    /// Wraps the aligned arena of a plan of `total` bytes (`bytes.len() >= total`).
    pub fn new(bytes: &'b mut [u8], total: usize) -> Self {
        Memory {
            bytes,
            total,
            high_water: 0,
        }
    }

    /// One past the highest byte handed out so far.
    pub fn high_water(&self) -> usize {
        self.high_water
    }

    /// The typed slices of the buffers of `set`, which must be disjoint (the
    /// plan makes buffers that are live at the same time disjoint; a violation
    /// is an internal error, returned, never undefined behaviour).
    pub fn take<B: Backend, S: BufSet<B>>(&mut self, set: S) -> Result<S::Out<'_>, Error> {
        let mut regions = Regions {
            list: heapless::Vec::new(),
        };
        set.list(&mut regions)?;
        let mut pieces = self.split(&regions)?;
        set.assemble(&mut pieces)
    }

    #[inline(never)]
    fn split(&mut self, regions: &Regions) -> Result<Pieces<'_>, Error> {
        let overlap = Error::BadParameter {
            what: "arena plan has overlapping live buffers (internal error)",
        };
        let n = regions.list.len();
        let mut starts = [0usize; MAX_TAKEN];
        let mut order = [0usize; MAX_TAKEN];
        for (i, (region, _)) in regions.list.iter().enumerate() {
            starts[i] = region.start(self.total);
            order[i] = i;
            if region.bytes > 0 {
                self.high_water = self.high_water.max(starts[i] + region.bytes);
            }
        }
        order[..n].sort_unstable_by_key(|&i| starts[i]);
        let mut pieces = Pieces {
            pieces: heapless::Vec::new(),
            elems: heapless::Vec::new(),
            next: 0,
        };
        let full = Error::BadParameter {
            what: "more buffers taken at once than MAX_TAKEN (internal error)",
        };
        for (_, elems) in regions.list.iter() {
            pieces.pieces.push(Default::default()).map_err(|_| full)?;
            pieces.elems.push(*elems).map_err(|_| full)?;
        }
        let mut rest: &mut [u8] = &mut *self.bytes;
        let mut position = 0usize;
        for &i in &order[..n] {
            let region = regions.list[i].0;
            if region.bytes == 0 {
                continue;
            }
            if starts[i] < position
                || starts[i] + region.bytes > self.total
                || starts[i] - position + region.bytes > rest.len()
            {
                return Err(overlap);
            }
            let (_, tail) = core::mem::take(&mut rest).split_at_mut(starts[i] - position);
            let (head, tail) = tail.split_at_mut(region.bytes);
            pieces.pieces[i] = head;
            rest = tail;
            position = starts[i] + region.bytes;
        }
        Ok(pieces)
    }
}

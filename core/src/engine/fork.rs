//! One inference on two threads, driven by the caller: [`Fork`] and [`Helper`].
//!
//! The core has no threads. A host (or a dual-core firmware) that has a second
//! core implements [`Fork::join`] with it and hands the engine a [`Helper`]: the
//! fork and a second arena, the helper's own memory, laid out by the same plan
//! as the engine's arena ([`Helper::arena_len`] equals [`Engine::arena_len`]).
//!
//! What runs on the helper, in two forks:
//! 1. the encoders: `fnet` of the reference while this thread runs `cnet` on
//!    it, and of every other source image (sources 2, 4, ...) while this thread
//!    encodes sources 1, 3, ...; the helper's features are copied back;
//! 2. the flow initialisation of the second half of the source views (views
//!    `ceil(views / 2)..views`), the stage where each view's work is
//!    independent of the others' and most of a `small` inference's time goes
//!    (RAFT-small's ConvGRU, iterated per view). Before the fork the engine
//!    copies what those views read, the flow context and their correlation
//!    pyramids, into the helper's arena at the plan's offsets; after it, it
//!    copies their matches back.
//!
//! Every other stage (pyramids, triangulation, refinement, upsampling) runs on
//! the calling thread.
//!
//! Each view's flow iterations compute the same values whichever arena holds
//! them, so the depth is bit-identical to [`Engine::run`]'s (tested with a
//! sequential fork in the core and with threads in the host). A split run has no
//! taps: the views on the helper could not show theirs in order.

use super::backend::Backend;
use super::plan::{Buf, Memory, Slot};
use super::Engine;
use crate::error::Error;
use crate::spec::Spec;
use crate::weights::Precision;

/// Runs two jobs, at once where the implementation has a second thread.
///
/// `here` runs on the calling thread; `there` may run on another (hence
/// `Send`). `join` returns when both have returned; each job reports its own
/// result through what it captured, so an implementation only runs them.
pub trait Fork {
    /// Runs `here` and `there`, returning once both are done.
    fn join(&self, here: &mut dyn FnMut(), there: &mut (dyn FnMut() + Send));
}

/// A [`Fork`] that runs `here`, then `there`, on the calling thread: the split
/// run's arithmetic without a second thread (tests, single-core targets).
pub struct Sequential;

impl Fork for Sequential {
    fn join(&self, here: &mut dyn FnMut(), there: &mut (dyn FnMut() + Send)) {
        here();
        there();
    }
}

/// A second thread and the arena it works in (module docs).
pub struct Helper<'h> {
    pub(crate) fork: &'h dyn Fork,
    pub(crate) arena: &'h mut [u8],
}

impl<'h> Helper<'h> {
    /// The helper of `fork` over `arena` ([`Helper::arena_len`] bytes or more;
    /// a split run checks it and refuses a smaller one).
    pub fn new(fork: &'h dyn Fork, arena: &'h mut [u8]) -> Self {
        Helper { fork, arena }
    }

    /// Arena bytes the helper needs for `spec` at `precision`: the engine's plan,
    /// whose offsets it shares (saturates like [`Engine::arena_len`]).
    pub const fn arena_len(spec: &Spec, precision: Precision) -> usize {
        Engine::arena_len(spec, precision)
    }
}

/// A split run's second thread and its memory (the helper's arena, laid out by
/// the same plan as this thread's), as the stages that split see it.
pub(crate) struct Split<'s, 'm> {
    /// Runs the helper's jobs beside this thread's.
    pub fork: &'s dyn Fork,
    /// The helper's arena.
    pub other: Memory<'m>,
}

/// Copies the bytes `range` of buffer `buf` from `from` to `to` (two arenas of
/// the same plan; the whole buffer for `..`).
pub(crate) fn copy<B: Backend, K: Slot>(
    from: &mut Memory<'_>,
    to: &mut Memory<'_>,
    buf: Buf<K>,
    range: impl core::slice::SliceIndex<[u8], Output = [u8]> + Clone,
) -> Result<(), Error> {
    let bytes = buf.as_bytes(B::P);
    let outside = Error::BadParameter {
        what: "a split run's copy is outside its buffer (internal error)",
    };
    let source = from.take::<B, _>(bytes)?;
    let source = source.get(range.clone()).ok_or(outside)?;
    let target = to.take::<B, _>(bytes)?.get_mut(range).ok_or(outside)?;
    target.copy_from_slice(source);
    Ok(())
}

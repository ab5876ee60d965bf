//! Streaming depth for a moving camera: each frame is encoded once.
//!
//! A [`Stream`] keeps a ring of up to `keyframes` encoded frames (each frame's
//! `fnet` features at 1/8 resolution, the only part of a source view the network
//! reads) in the caller's arena, beside the engine's own arena. Estimating the
//! depth of a new frame encodes that frame only (`cnet` and `fnet`), copies its
//! sources' cached features into place and runs the rest of the network; the
//! output is bit-identical to [`Engine::run`] on the same images and cameras,
//! since every image's features come from the same `fnet` run either way.
//!
//! # Memory
//! [`Stream::arena_len`]`(spec, precision, keyframes)` is a `const fn`: a
//! firmware declares `static mut ARENA: [u8; Stream::arena_len(&Spec::TINY,
//! Precision::Q8, 4)]` and streams without a heap. Layout, from the first
//! 16-byte boundary: `keyframes` slots of [`Stream::slot_bytes`] each (the ring),
//! then the engine's plan.
//!
//! # Frames
//! The caller names frames with its own ids ([`FrameId`], e.g. frame numbers).
//! When the ring is full, adding a frame replaces the one added longest ago.

use super::encoder::{image_feature_bytes, RingCopy, Sources};
use super::fork::Helper;
use super::{Engine, Frames, NoTaps, RunStats, Taps};
use crate::arena::ALIGN;
use crate::error::Error;
use crate::geometry::Cameras;
use crate::spec::Spec;
use crate::weights::Precision;

/// What one estimate reads: the frame, its cameras, its sources in the ring
/// and whether the frame joins the ring ([`Stream::estimate`]).
struct Request<'r> {
    image: &'r [u8],
    cameras: &'r Cameras,
    sources: &'r [FrameId],
    keep: Option<FrameId>,
}

/// The caller's name for a cached frame.
pub type FrameId = u32;

/// The most frames one ring holds.
pub const MAX_KEYFRAMES: usize = 16;

/// A ring of encoded frames and the arena the engine runs in (module docs).
pub struct Stream<'e, 'w, 'a> {
    engine: &'e Engine<'w>,
    /// `slots * slot_bytes` bytes, slot after slot.
    ring: &'a mut [u8],
    /// The engine's arena.
    work: &'a mut [u8],
    /// The frame in each slot (`None`: empty).
    frames: [Option<FrameId>; MAX_KEYFRAMES],
    /// Slots in the ring.
    slots: usize,
    /// The slot the next added frame goes to (oldest first).
    next: usize,
}

impl<'e, 'w, 'a> Stream<'e, 'w, 'a> {
    /// Bytes of one ring slot for `spec` at `precision`: one image's features,
    /// rounded up to the arena alignment.
    pub const fn slot_bytes(spec: &Spec, precision: Precision) -> usize {
        let bytes = image_feature_bytes(spec, precision);
        if bytes > usize::MAX - ALIGN {
            return usize::MAX;
        }
        bytes.next_multiple_of(ALIGN)
    }

    /// Arena bytes for a stream of `keyframes` frames, whatever the buffer's
    /// alignment: the ring, the engine's plan and `ALIGN - 1` bytes of lead-in.
    /// Saturates at `usize::MAX` like [`Engine::arena_len`].
    pub const fn arena_len(spec: &Spec, precision: Precision, keyframes: usize) -> usize {
        if !spec.fits_address_space() {
            return usize::MAX;
        }
        keyframes
            .saturating_mul(Self::slot_bytes(spec, precision))
            .saturating_add(Engine::arena_len(spec, precision))
    }

    /// A stream over `arena` holding up to `keyframes` (1 ..= [`MAX_KEYFRAMES`])
    /// encoded frames; the arena must be [`Stream::arena_len`] bytes or more.
    pub fn new(
        engine: &'e Engine<'w>,
        arena: &'a mut [u8],
        keyframes: usize,
    ) -> Result<Self, Error> {
        if keyframes == 0 || keyframes > MAX_KEYFRAMES {
            return Err(Error::BadParameter {
                what: "a stream holds 1 to MAX_KEYFRAMES (16) keyframes",
            });
        }
        let (spec, precision) = (engine.spec(), engine.precision());
        let needed = Self::arena_len(spec, precision, keyframes);
        let lead = arena.as_ptr().align_offset(ALIGN).min(arena.len());
        let ring_bytes = keyframes * Self::slot_bytes(spec, precision);
        if arena.len() < needed || arena.len() - lead < ring_bytes {
            return Err(Error::ArenaTooSmall {
                buffer: "stream arena (frame ring and engine arena)",
                needed,
                available: arena.len(),
            });
        }
        let (ring, work) = arena[lead..].split_at_mut(ring_bytes);
        Ok(Stream {
            engine,
            ring,
            work,
            frames: [None; MAX_KEYFRAMES],
            slots: keyframes,
            next: 0,
        })
    }

    /// Whether frame `id` is in the ring.
    pub fn contains(&self, id: FrameId) -> bool {
        self.slot_of(id).is_some()
    }

    /// The cached frames, oldest first.
    pub fn frames(&self) -> impl Iterator<Item = FrameId> + '_ {
        (0..self.slots).filter_map(move |i| self.frames[(self.next + i) % self.slots])
    }

    /// Encodes `image` (RGB8, HWC, at the spec's size) into the ring as frame `id`
    /// without estimating its depth (e.g. the first frame of a sequence).
    pub fn add(&mut self, id: FrameId, image: &[u8]) -> Result<(), Error> {
        self.engine.check_image(image)?;
        let slot = self.slot_for(id);
        let bytes = Self::slot_bytes(self.engine.spec(), self.engine.precision());
        let ring =
            self.ring
                .get_mut(slot * bytes..(slot + 1) * bytes)
                .ok_or(Error::BadParameter {
                    what: "stream slot past the ring (internal error)",
                })?;
        // (encode_features checks the image and arena before writing the slot.)
        let result = self.engine.encode_features(self.work, image, ring);
        self.settle(slot, id, result.is_ok());
        result
    }

    /// The depth of `image` (RGB8 at the spec's size; metres into `depth`, `height
    /// x width`) against the cached frames `sources`, in the order of
    /// `cameras.sources`. With `keep = Some(id)` the image's features then join
    /// the ring as frame `id` (replacing the oldest when full), at no extra cost.
    pub fn estimate(
        &mut self,
        image: &[u8],
        cameras: &Cameras,
        sources: &[FrameId],
        keep: Option<FrameId>,
        depth: &mut [f32],
        taps: &mut dyn Taps,
    ) -> Result<RunStats, Error> {
        let request = Request {
            image,
            cameras,
            sources,
            keep,
        };
        self.estimate_with(request, depth, taps, None)
    }

    /// [`Stream::estimate`] on two threads, as [`Engine::run_split`] runs: the
    /// same depth bit for bit, no taps.
    pub fn estimate_split(
        &mut self,
        helper: &mut Helper<'_>,
        image: &[u8],
        cameras: &Cameras,
        sources: &[FrameId],
        keep: Option<FrameId>,
        depth: &mut [f32],
    ) -> Result<RunStats, Error> {
        let request = Request {
            image,
            cameras,
            sources,
            keep,
        };
        self.estimate_with(request, depth, &mut NoTaps, Some(helper))
    }

    fn estimate_with(
        &mut self,
        request: Request<'_>,
        depth: &mut [f32],
        taps: &mut dyn Taps,
        helper: Option<&mut Helper<'_>>,
    ) -> Result<RunStats, Error> {
        let Request {
            image,
            cameras,
            sources,
            keep,
        } = request;
        let views = self.engine.spec().views as usize;
        if sources.len() != views {
            return Err(Error::ViewCount {
                got: sources.len(),
                min: views,
                max: views,
            });
        }
        let mut slots = [0usize; MAX_KEYFRAMES];
        for (slot, &id) in slots.iter_mut().zip(sources) {
            *slot = self.slot_of(id).ok_or(Error::BadParameter {
                what: "a source frame is not in the stream's ring",
            })?;
        }
        let keep_slot = keep.map(|id| self.slot_for(id));
        let frames = Frames {
            reference: image,
            cameras,
            sources: Sources::Ring(RingCopy {
                ring: self.ring,
                slot_bytes: Self::slot_bytes(self.engine.spec(), self.engine.precision()),
                sources: &slots[..views],
                keep: keep_slot,
            }),
        };
        // Bad input is refused before the keep slot is touched.
        self.engine.check_input(self.work, &frames, depth)?;
        let result = self
            .engine
            .run_frames(self.work, frames, depth, taps, helper);
        if let (Some(slot), Some(id)) = (keep_slot, keep) {
            self.settle(slot, id, result.is_ok());
        }
        result
    }

    fn slot_of(&self, id: FrameId) -> Option<usize> {
        self.frames[..self.slots]
            .iter()
            .position(|&f| f == Some(id))
    }

    /// The slot frame `id` will occupy: its own if cached, else the oldest.
    fn slot_for(&self, id: FrameId) -> usize {
        self.slot_of(id).unwrap_or(self.next)
    }

    /// After frame `id`'s features were written to `slot`: records it there, or,
    /// when the call failed (the slot may hold part of them), empties the slot.
    fn settle(&mut self, slot: usize, id: FrameId, written: bool) {
        if !written {
            self.frames[slot] = None;
        } else if self.frames[slot] != Some(id) {
            self.frames[slot] = Some(id);
            self.next = (slot + 1) % self.slots;
        }
    }
}

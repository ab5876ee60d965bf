//! One inference on two threads ([`corrdepth_core::engine::fork`]): [`Threads`],
//! the host's [`Fork`], and [`HelperArena`], the second arena a split run works
//! in.

use crate::corenet::allocate_arena;
use anyhow::Result;
use corrdepth_core::engine::fork::{Fork, Helper};
use corrdepth_core::Engine;
use std::sync::OnceLock;

/// A [`Fork`] that runs the second job on a pool of one persistent thread of
/// its own while the calling thread runs the first.
///
/// Measured on the 2-core VM (2026-12-24, `small` q8): a thread spawned per
/// call gave 1.22x over one thread, a fresh thread on every inference; rayon's
/// global pool (two workers, the second spinning for work beside the two busy
/// threads) as little as 1.1x and `tiny` 0.8x; one dedicated thread, this one,
/// is the figure in `scripts/video-speed`.
pub struct Threads;

/// The helper's thread, started on the first split run.
fn pool() -> &'static rayon::ThreadPool {
    static POOL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "corrdepth-helper".into())
            .build()
            .expect("starting the split run's helper thread")
    })
}

impl Fork for Threads {
    fn join(&self, here: &mut dyn FnMut(), there: &mut (dyn FnMut() + Send)) {
        // The scope returns once the spawned job has; a panic in it (a bug: the
        // core returns errors) carries on out of the scope.
        pool().in_place_scope(|scope| {
            scope.spawn(|_| there());
            here();
        });
    }
}

/// The helper's arena for one engine, allocated once and reused by every split
/// run.
pub struct HelperArena {
    bytes: Vec<u8>,
}

impl HelperArena {
    /// An arena of [`Helper::arena_len`] bytes for `engine`'s spec and precision.
    pub fn new(engine: &Engine<'_>) -> Result<Self> {
        let len = Helper::arena_len(engine.spec(), engine.precision());
        Ok(HelperArena {
            bytes: allocate_arena(len)?,
        })
    }

    /// The [`Helper`] of [`Threads`] over this arena.
    pub fn helper(&mut self) -> Helper<'_> {
        Helper::new(&Threads, &mut self.bytes)
    }
}

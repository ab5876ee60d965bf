//! A core [`Stream`] that owns its weights, engine and arena, for callers that
//! keep one across calls (the Python package's `Stream`): the core's `Stream`
//! borrows all three, which a struct handed to another language cannot.
//!
//! Each frame's camera is kept beside its features, so that an estimate names
//! its sources by id alone.

use crate::corenet::{fastest_kernel, AlignedBytes};
use crate::reference::cameras;
use anyhow::{anyhow, ensure, Result};
use corrdepth_core::engine::stream::{FrameId, Stream, MAX_KEYFRAMES};
use corrdepth_core::engine::NoTaps;
use corrdepth_core::spec::Spec;
use corrdepth_core::{Engine, Precision};
use std::collections::BTreeMap;

/// A frame's camera: intrinsics `[fx, fy, cx, cy]` (pixels, at the spec's size)
/// and its camera-to-world pose.
pub type Camera = ([f64; 4], [[f64; 4]; 4]);

/// A frame ring of up to `keyframes` encoded frames over one core weights file.
pub struct StreamNet {
    /// Borrows `engine` and `arena` (see [`StreamNet::new`]); declared first so
    /// that it is dropped before them.
    stream: Stream<'static, 'static, 'static>,
    /// The cameras of the frames in the ring, by id.
    cameras: BTreeMap<FrameId, Camera>,
    /// Borrows `bytes`; dropped after `stream`, before `bytes`.
    engine: Box<Engine<'static>>,
    /// The stream's arena: only ever touched through `stream`.
    arena: Box<[u8]>,
    /// The weights file `engine` reads; only kept alive, never read here.
    _bytes: AlignedBytes,
}

// SAFETY: every field is owned by the struct (the stream's borrows point into
// its own heap buffers), nothing is shared with another value, and the core
// keeps no thread-local state: moving the whole to another thread is sound.
unsafe impl Send for StreamNet {}

impl StreamNet {
    /// A stream over core weights `file` keeping up to `keyframes` (1 ..= 16)
    /// encoded frames.
    pub fn new(file: &[u8], keyframes: usize) -> Result<Self> {
        ensure!(
            (1..=MAX_KEYFRAMES).contains(&keyframes),
            "a stream holds 1 to {MAX_KEYFRAMES} keyframes, not {keyframes}"
        );
        let bytes = AlignedBytes::new(file);
        // SAFETY: as in `CoreNet::new`: the slice points into `bytes`' heap
        // buffer, which keeps its address while the struct moves and is never
        // written or freed before `engine` and `stream` are dropped (field
        // order). No method hands out a borrow that outlives `&self`.
        let view: &'static [u8] = unsafe { &*(bytes.as_slice() as *const [u8]) };
        let mut engine = Box::new(Engine::new(view).map_err(|e| anyhow!("core weights: {e}"))?);
        engine.set_kernel(fastest_kernel());
        let len = Stream::arena_len(engine.spec(), engine.precision(), keyframes);
        crate::corenet::check_arena_len(len)?;
        let mut arena = vec![0u8; len].into_boxed_slice();
        // SAFETY: `engine` and `arena` are boxed: their contents keep their
        // addresses when the boxes move into the struct, and they are dropped
        // after `stream`. `arena` is reached only through `stream` from here on.
        let engine_ref: &'static Engine<'static> = unsafe { &*(&*engine as *const Engine) };
        let arena_ref: &'static mut [u8] = unsafe { &mut *(&mut *arena as *mut [u8]) };
        let stream = Stream::new(engine_ref, arena_ref, keyframes)
            .map_err(|e| anyhow!("core stream: {e}"))?;
        Ok(StreamNet {
            stream,
            cameras: BTreeMap::new(),
            engine,
            arena,
            _bytes: bytes,
        })
    }

    /// The network's spec.
    pub fn spec(&self) -> &Spec {
        self.engine.spec()
    }

    /// The precision of the weights.
    pub fn precision(&self) -> Precision {
        self.engine.precision()
    }

    /// Bytes of the stream's arena (frame ring and engine arena).
    pub fn arena_bytes(&self) -> usize {
        self.arena.len()
    }

    /// The cached frames, oldest first.
    pub fn frames(&self) -> Vec<FrameId> {
        self.stream.frames().collect()
    }

    /// Encodes `image` (RGB8 HWC at the spec's size) into the ring as frame `id`
    /// seen with `camera`, replacing the oldest frame when the ring is full.
    pub fn add(&mut self, id: FrameId, image: &[u8], camera: Camera) -> Result<()> {
        check_camera(&camera)?;
        let result = self.stream.add(id, image).map_err(|e| anyhow!("core: {e}"));
        self.forget_dropped();
        result?;
        self.cameras.insert(id, camera);
        Ok(())
    }

    /// The depth (metres, `height x width` of the spec) of `image` seen with
    /// `camera`, against the cached frames `sources`; with `keep = Some(id)` the
    /// image joins the ring as frame `id`.
    pub fn estimate(
        &mut self,
        image: &[u8],
        camera: Camera,
        sources: &[FrameId],
        keep: Option<FrameId>,
    ) -> Result<Vec<f32>> {
        let mut k = vec![camera.0];
        let mut poses = vec![camera.1];
        for id in sources {
            let (source_k, source_pose) = self
                .cameras
                .get(id)
                .ok_or_else(|| anyhow!("frame {id} is not in the stream (add it first)"))?;
            k.push(*source_k);
            poses.push(*source_pose);
        }
        let cams = cameras(&k, &poses)?;
        let spec = self.engine.spec();
        let mut depth = vec![0.0f32; spec.width as usize * spec.height as usize];
        let result = self
            .stream
            .estimate(image, &cams, sources, keep, &mut depth, &mut NoTaps)
            .map_err(|e| anyhow!("core: {e}"));
        self.forget_dropped();
        result?;
        if let Some(id) = keep {
            self.cameras.insert(id, camera);
        }
        crate::pipeline::check_depth(&depth)?;
        Ok(depth)
    }

    /// Drops the cameras of frames the ring no longer holds.
    fn forget_dropped(&mut self) {
        let held: Vec<FrameId> = self.stream.frames().collect();
        self.cameras.retain(|id, _| held.contains(id));
    }
}

/// Errors unless the camera's numbers are finite (the core checks the rest).
fn check_camera(camera: &Camera) -> Result<()> {
    ensure!(
        camera
            .0
            .iter()
            .chain(camera.1.iter().flatten())
            .all(|v| v.is_finite()),
        "the camera has a value that is not finite: intrinsics {:?}, pose {:?}",
        camera.0,
        camera.1
    );
    Ok(())
}

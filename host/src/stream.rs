//! A core [`Stream`] that owns its weights, engine and arena, for callers that
//! keep one across calls (the Python package's `Stream`): the core's `Stream`
//! borrows all three, which a struct handed to another language cannot.
//!
//! Each frame's camera is kept beside its features, so that an estimate names
//! its sources by id alone.

use crate::corenet::{allocate_arena, fastest_kernel, AlignedBytes};
use crate::reference::cameras;
use anyhow::{anyhow, bail, ensure, Result};
use corrdepth_core::engine::stream::{FrameId, Stream, MAX_KEYFRAMES};
use corrdepth_core::engine::NoTaps;
use corrdepth_core::geometry::{Intrinsics, Pose};
use corrdepth_core::spec::Spec;
use corrdepth_core::{Engine, Precision};
use std::collections::BTreeMap;
use std::mem::ManuallyDrop;
use std::ptr::NonNull;

/// A frame's camera: intrinsics `[fx, fy, cx, cy]` (pixels, at the spec's size)
/// and its camera-to-world pose.
pub type Camera = ([f64; 4], [[f64; 4]; 4]);

/// A frame ring of up to `keyframes` encoded frames over one core weights file.
///
/// The core's [`Stream`] borrows the engine (which borrows the weights file)
/// and the arena. Here the engine and the arena are leaked boxes, held as raw
/// pointers and freed in [`Drop`] after the stream, so that no owning `Box`
/// asserts uniqueness over them while the stream's borrows live (moving a
/// `Box` would). The weights file's bytes live in a `Vec` (a move does not
/// touch its heap buffer) that outlives the engine.
pub struct StreamNet {
    /// Borrows `*engine` and `*arena`; dropped by hand before them.
    stream: ManuallyDrop<Stream<'static, 'static, 'static>>,
    /// The cameras of the frames in the ring, by id.
    cameras: BTreeMap<FrameId, Camera>,
    /// `Box::into_raw` of the engine; read only through shared references.
    engine: NonNull<Engine<'static>>,
    /// `Box::into_raw` of the arena; reached only through `stream`.
    arena: NonNull<[u8]>,
    arena_len: usize,
    /// The weights file `engine` reads; only kept alive, never read here.
    _bytes: AlignedBytes,
}

// SAFETY: the struct owns everything its pointers and the stream's borrows
// reach (none of it is shared with another value), the engine is only read,
// the arena is only written through `&mut self`, and the core keeps no
// thread-local state: moving the struct to another thread, or sharing `&self`
// (which reads the spec, the precision and the ring's ids), is sound.
unsafe impl Send for StreamNet {}
unsafe impl Sync for StreamNet {}

impl Drop for StreamNet {
    fn drop(&mut self) {
        // SAFETY: the stream goes first, ending its borrows; the two boxes were
        // made by `Box::into_raw` in `new` and are freed exactly once, here.
        unsafe {
            ManuallyDrop::drop(&mut self.stream);
            drop(Box::from_raw(self.engine.as_ptr()));
            drop(Box::from_raw(self.arena.as_ptr()));
        }
    }
}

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
        // buffer (a `Vec`'s), which keeps its address while the struct moves and
        // is neither written nor freed before the engine (dropped in `drop`,
        // before the fields).
        let view: &'static [u8] = unsafe { &*(bytes.as_slice() as *const [u8]) };
        let mut engine = Engine::new(view).map_err(|e| anyhow!("core weights: {e}"))?;
        engine.set_kernel(fastest_kernel());
        let arena_len = Stream::arena_len(engine.spec(), engine.precision(), keyframes);
        let arena = allocate_arena(arena_len)?.into_boxed_slice();
        let engine = NonNull::from(Box::leak(Box::new(engine)));
        let arena = NonNull::from(Box::leak(arena));
        // SAFETY: both pointers come from leaked boxes that `drop` frees after
        // the stream; nothing else reads or writes the arena, and the engine is
        // only read.
        let (engine_ref, arena_ref): (&'static Engine<'static>, &'static mut [u8]) =
            unsafe { (&*engine.as_ptr(), &mut *arena.as_ptr()) };
        let stream = match Stream::new(engine_ref, arena_ref, keyframes) {
            Ok(stream) => stream,
            Err(e) => {
                // SAFETY: no borrow of the boxes is left (the stream was not made).
                unsafe {
                    drop(Box::from_raw(engine.as_ptr()));
                    drop(Box::from_raw(arena.as_ptr()));
                }
                bail!("core stream: {e}");
            }
        };
        Ok(StreamNet {
            stream: ManuallyDrop::new(stream),
            cameras: BTreeMap::new(),
            engine,
            arena,
            arena_len,
            _bytes: bytes,
        })
    }

    /// The engine (shared: the stream holds a shared borrow too).
    fn engine(&self) -> &Engine<'static> {
        // SAFETY: the engine lives until `drop` and is never written.
        unsafe { self.engine.as_ref() }
    }

    /// The network's spec.
    pub fn spec(&self) -> &Spec {
        self.engine().spec()
    }

    /// The precision of the weights.
    pub fn precision(&self) -> Precision {
        self.engine().precision()
    }

    /// Bytes of the stream's arena (frame ring and engine arena).
    pub fn arena_bytes(&self) -> usize {
        self.arena_len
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
    /// image joins the ring as frame `id`. As in the core, a call that fails
    /// after the network started leaves the keep slot empty (the frame that
    /// held it is gone from the ring); a depth refused afterwards (not finite
    /// and positive) is an error, but the frame is kept.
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
        let spec = *self.engine().spec();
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

/// Errors unless the camera is one the core takes: intrinsics with positive
/// focal lengths, a finite rigid pose (what `Cameras` checks of each view).
fn check_camera(camera: &Camera) -> Result<()> {
    let [fx, fy, cx, cy] = camera.0.map(|v| v as f32);
    Intrinsics::new(fx, fy, cx, cy)
        .map_err(|e| anyhow!("the frame's intrinsics {:?}: {e}", camera.0))?;
    Pose::from_matrix(&camera.1.map(|row| row.map(|v| v as f32)), 0)
        .map_err(|e| anyhow!("the frame's pose: {e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corenet::{CoreInput, CoreNet};
    use crate::export::calibration_inputs;

    /// Moved after every call (into a box, a vector and back), the stream's
    /// depth equals the one-shot engine's bit for bit, and it drops cleanly.
    #[test]
    fn a_moved_stream_estimates_as_the_engine_does() {
        let file = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../fixtures/weights/tiny-q8.cdw"
        ))
        .unwrap();
        let (images, k, poses) = calibration_inputs(&Spec::TINY, 1, 4242).remove(0);
        let mut net = CoreNet::new(&file).unwrap();
        let input = CoreInput {
            images: images.iter().map(|v| v.as_slice()).collect(),
            k: k.clone(),
            poses: poses.clone(),
        };
        let (expected, _) = net.run(&input, &mut NoTaps).unwrap();
        let mut stream = Box::new(StreamNet::new(&file, 2).unwrap());
        stream.add(1, &images[1], (k[1], poses[1])).unwrap();
        let mut moved = vec![*stream];
        moved[0].add(2, &images[2], (k[2], poses[2])).unwrap();
        let mut stream = moved.pop().unwrap();
        assert_eq!(stream.frames(), vec![1, 2]);
        let depth = stream
            .estimate(&images[0], (k[0], poses[0]), &[1, 2], Some(3))
            .unwrap();
        assert!(depth == expected);
        assert_eq!(stream.frames(), vec![2, 3]);
        let error = stream.estimate(&images[0], (k[0], poses[0]), &[1, 2], None);
        assert!(error
            .unwrap_err()
            .to_string()
            .contains("frame 1 is not in the stream"));
        assert!(stream.arena_bytes() >= Stream::arena_len(&Spec::TINY, Precision::Q8, 2));
    }
}

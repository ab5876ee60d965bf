//! `corrdepth.Stream`: depth for a moving camera, each frame encoded once
//! (the core's frame ring).

use crate::arrays::{depth_array, one_intrinsics, one_pose, Convention, Image};
use crate::errors::OrRaise;
use crate::views;
use crate::weights::{check_loaded, core_file, precision_name, spec_name};
use corrdepth_host::stream::StreamNet;
use numpy::PyArray2;
use pyo3::prelude::*;
use std::path::PathBuf;

/// A ring of up to `keyframes` encoded frames for video: `add` a frame once,
/// then estimate each new frame against frames in the ring by their ids. The
/// depth equals `Estimator.estimate` on the same images and cameras bit for
/// bit; only the encoding of the sources is saved.
///
/// Stream(weights=None, spec="tiny", precision="q8", keyframes=4): the
/// weights as for `Estimator`; keyframes 1 to 16. When the ring is full,
/// adding a frame replaces the one added longest ago.
#[pyclass(module = "corrdepth._native")]
pub struct Stream {
    net: StreamNet,
}

#[pymethods]
impl Stream {
    #[new]
    #[pyo3(signature = (weights=None, spec="tiny", precision="q8", keyframes=4))]
    fn new(
        weights: Option<PathBuf>,
        spec: &str,
        precision: &str,
        keyframes: usize,
    ) -> PyResult<Self> {
        let file = core_file(weights.as_deref(), spec, precision)?;
        let net = StreamNet::new(&file, keyframes).or_raise()?;
        check_loaded(
            (net.spec(), net.precision()),
            spec,
            precision,
            weights.as_deref(),
        )?;
        Ok(Stream { net })
    }

    /// The spec's name.
    #[getter]
    fn spec(&self) -> &'static str {
        spec_name(self.net.spec())
    }

    /// "q8", "f16" or "f32".
    #[getter]
    fn precision(&self) -> &'static str {
        precision_name(self.net.precision())
    }

    /// The ids of the frames in the ring, oldest first.
    #[getter]
    fn frames(&self) -> Vec<u32> {
        self.net.frames()
    }

    /// Bytes of the ring and the engine's arena together.
    #[getter]
    fn arena_bytes(&self) -> usize {
        self.net.arena_bytes()
    }

    /// Encodes `image` (uint8 RGB, any size: fitted as `Estimator.fit` does)
    /// seen with `K` (3x3) from `pose` (4x4) into the ring as frame `frame_id`.
    #[pyo3(signature = (frame_id, image, K, pose, convention="camera_to_world"))]
    #[allow(non_snake_case)]
    fn add(
        &mut self,
        py: Python<'_>,
        frame_id: u32,
        image: &Bound<'_, PyAny>,
        K: &Bound<'_, PyAny>,
        pose: &Bound<'_, PyAny>,
        convention: &str,
    ) -> PyResult<()> {
        let image = Image::from_object(image, "image")?;
        let pose = one_pose(pose, Convention::parse(convention)?)?;
        let (pixels, k) = views::fit(&image, one_intrinsics(K)?, self.net.spec());
        let net = &mut self.net;
        py.detach(|| net.add(frame_id, &pixels, (k, pose)))
            .or_raise()
    }

    /// The depth of `image` (float32 metres, the network's size) seen with `K`
    /// from `pose`, against the ring's frames `sources` (as many as the spec
    /// has source views). With `keep=ID` the image joins the ring as frame ID
    /// at no extra cost.
    #[pyo3(signature = (image, K, pose, sources, keep=None, convention="camera_to_world"))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn estimate<'py>(
        &mut self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        K: &Bound<'py, PyAny>,
        pose: &Bound<'py, PyAny>,
        sources: Vec<u32>,
        keep: Option<u32>,
        convention: &str,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let image = Image::from_object(image, "image")?;
        let pose = one_pose(pose, Convention::parse(convention)?)?;
        let spec = *self.net.spec();
        let (pixels, k) = views::fit(&image, one_intrinsics(K)?, &spec);
        let net = &mut self.net;
        let depth = py
            .detach(|| net.estimate(&pixels, (k, pose), &sources, keep))
            .or_raise()?;
        depth_array(py, spec.width as usize, spec.height as usize, depth)
    }

    fn __repr__(&self) -> String {
        format!(
            "Stream(spec=\"{}\", precision=\"{}\", frames={:?})",
            self.spec(),
            self.precision(),
            self.net.frames()
        )
    }
}

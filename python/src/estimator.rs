//! `corrdepth.Estimator`: the depth of a reference image from a few source
//! images, their intrinsics and poses, on the core engine.

use crate::arrays::metrics_dict;
use crate::arrays::{depth_array, intrinsics, k_matrix, poses, Convention, Image};
use crate::errors::{CorrdepthError, OrRaise};
use crate::sequence::Sequence;
use crate::views;
use crate::weights::{check_loaded, core_file, precision_name, spec_name};
use corrdepth_host::corenet::{CoreInput, CoreNet};
use corrdepth_host::pipeline::{check_depth, estimate, Net, MIN_BASELINE};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray2, PyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// Multi-view depth on the corrdepth core engine.
///
/// Estimator(weights=None, spec="tiny", precision="q8", threads=1)
///
/// weights: None for the shipped weights of `spec`; else a path to a core
///     weights file (`.cdw`, from `corrdepth export`) or to float weights
///     (`.safetensors`, exported here at `precision`; q8 calibrates first).
/// spec: "tiny" or "small"; a weights file of another spec is refused.
/// precision: "q8", "f16" or "f32"; a core file of another precision is refused.
/// threads: 1, or 2 to split each `estimate` over two threads (part of the
///     encoders and half of the source views' flow stage on a second thread);
///     the depth is the same bit for bit.
#[pyclass(module = "corrdepth._native")]
pub struct Estimator {
    net: CoreNet,
    /// Whether `estimate` runs on two threads.
    split: bool,
}

#[pymethods]
impl Estimator {
    #[new]
    #[pyo3(signature = (weights=None, spec="tiny", precision="q8", threads=1))]
    fn new(
        weights: Option<PathBuf>,
        spec: &str,
        precision: &str,
        threads: usize,
    ) -> PyResult<Self> {
        if !(1..=2).contains(&threads) {
            return Err(CorrdepthError::new_err(format!(
                "threads must be 1 or 2, got {threads}"
            )));
        }
        let file = core_file(weights.as_deref(), spec, precision)?;
        let net = CoreNet::new(&file).or_raise()?;
        let engine = net.engine();
        check_loaded(
            (engine.spec(), engine.precision()),
            spec,
            precision,
            weights.as_deref(),
        )?;
        Ok(Estimator {
            net,
            split: threads == 2,
        })
    }

    /// The spec's name ("tiny", "small", ...).
    #[getter]
    fn spec(&self) -> &'static str {
        spec_name(self.net.engine().spec())
    }

    /// "q8", "f16" or "f32".
    #[getter]
    fn precision(&self) -> &'static str {
        precision_name(self.net.precision())
    }

    /// Width of the network's input and depth, pixels.
    #[getter]
    fn width(&self) -> usize {
        self.net.engine().spec().width as usize
    }

    /// Height of the network's input and depth, pixels.
    #[getter]
    fn height(&self) -> usize {
        self.net.engine().spec().height as usize
    }

    /// Source images per estimate.
    #[getter]
    fn views(&self) -> usize {
        self.net.engine().spec().views as usize
    }

    /// Threads per `estimate` (1 or 2).
    #[getter]
    fn threads(&self) -> usize {
        1 + self.split as usize
    }

    /// The depth of `reference` (float32 metres along the camera's z, height x
    /// width of the network, see `fit`).
    ///
    /// reference, sources: uint8 RGB images, height x width x 3; exactly
    ///     `views` sources.
    /// K: 3x3 intrinsics in pixels shared by every image, or one per image
    ///     (reference first, (1 + views) x 3 x 3).
    /// poses: (1 + views) x 4 x 4, reference first; camera-to-world (x right,
    ///     y down, z forward) unless convention="world_to_camera".
    ///
    /// Images at the network's size are read in place (do not write them from
    /// another thread during the call); others are scaled to cover it and
    /// centre-cropped first, with K adjusted (`fit`). The GIL is released
    /// while the network runs (fitting runs before, with it held).
    #[pyo3(signature = (reference, sources, K, poses, convention="camera_to_world"))]
    #[allow(non_snake_case)]
    fn estimate<'py>(
        &mut self,
        py: Python<'py>,
        reference: &Bound<'py, PyAny>,
        sources: Vec<Bound<'py, PyAny>>,
        K: &Bound<'py, PyAny>,
        poses: &Bound<'py, PyAny>,
        convention: &str,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let spec = *self.net.engine().spec();
        if sources.len() != spec.views as usize {
            return Err(CorrdepthError::new_err(format!(
                "spec {} takes {} source image(s), got {}",
                spec_name(&spec),
                spec.views,
                sources.len()
            )));
        }
        let mut images = vec![Image::from_object(reference, "reference")?];
        for (i, source) in sources.iter().enumerate() {
            images.push(Image::from_object(source, &format!("source {i}"))?);
        }
        let convention = Convention::parse(convention)?;
        let k = intrinsics(K, images.len())?;
        let poses = self::poses(poses, images.len(), convention)?;
        warn_about_baselines(py, &poses)?;
        let fitted: Vec<views::Fitted> = images
            .iter()
            .zip(&k)
            .map(|(image, &k)| views::fit(image, k, &spec))
            .collect();
        let input = CoreInput {
            images: fitted.iter().map(|(pixels, _)| pixels.as_ref()).collect(),
            k: fitted.iter().map(|(_, k)| *k).collect(),
            poses,
        };
        let (net, split) = (&mut self.net, self.split);
        let depth = py
            .detach(|| {
                let (depth, _) = match split {
                    true => net.run_split(&input)?,
                    false => net.run(&input, &mut corrdepth_core::engine::NoTaps)?,
                };
                check_depth(&depth)?;
                Ok(depth)
            })
            .or_raise()?;
        depth_array(py, spec.width as usize, spec.height as usize, depth)
    }

    /// `image` and its `K` as the network sees them: scaled to cover the
    /// network's size and centre-cropped, K adjusted. Returns (image, K): a
    /// height x width x 3 uint8 array and a 3x3 float64 matrix, the camera of
    /// the depth that `estimate` returns for this reference image.
    #[pyo3(signature = (image, K))]
    #[allow(non_snake_case)]
    fn fit<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        K: &Bound<'py, PyAny>,
    ) -> PyResult<FittedArrays<'py>> {
        let image = Image::from_object(image, "image")?;
        let k = intrinsics(K, 1)?[0];
        let spec = self.net.engine().spec();
        let (width, height) = (spec.width as usize, spec.height as usize);
        let view = views::fitted_view(&image, k, width, height);
        let pixels = corrdepth_host::corenet::to_rgb8(&view.rgb);
        let array = Array3::from_shape_vec((height, width, 3), pixels)
            .map_err(|e| CorrdepthError::new_err(format!("fitted image: {e}")))?;
        Ok((array.into_pyarray(py), k_matrix(py, view.k)))
    }

    /// Tuple `index` of a `Sequence`, estimated as `corrdepth eval` does it
    /// (same loading, fitting and metrics). Returns a dict: "depth" (float32
    /// metres, the network's size), "metrics" (a dict, or None without ground
    /// truth), "reference_frame" (the frame's index) and "warnings" (a list of
    /// strings about the tuple's geometry).
    fn estimate_tuple<'py>(
        &mut self,
        py: Python<'py>,
        sequence: &Sequence,
        index: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (manifest, folder) = sequence.manifest();
        let net = &mut self.net;
        let result = py
            .detach(|| estimate(manifest, folder, index, &mut Net::Core(net)))
            .or_raise()?;
        let out = PyDict::new(py);
        let view = &result.view;
        out.set_item(
            "depth",
            depth_array(py, view.width, view.height, result.depth)?,
        )?;
        let metrics = match &result.metrics {
            Some(m) => Some(metrics_dict(py, &m.final_depth)?),
            None => None,
        };
        out.set_item("metrics", metrics)?;
        out.set_item("reference_frame", manifest.tuples[index].reference)?;
        out.set_item("warnings", result.warnings)?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        format!(
            "Estimator(spec=\"{}\", precision=\"{}\", input {}x{}, {} source views, {} thread(s))",
            self.spec(),
            self.precision(),
            self.width(),
            self.height(),
            self.views(),
            self.threads()
        )
    }
}

/// A Python `UserWarning` for each source camera within
/// [`MIN_BASELINE`] of the reference's: the network runs, but there is no
/// parallax to measure depth from (the command line warns the same).
fn warn_about_baselines(py: Python<'_>, poses: &[crate::arrays::Pose]) -> PyResult<()> {
    for (i, pose) in poses.iter().enumerate().skip(1) {
        let baseline = corrdepth_host::video::baseline(&poses[0], pose);
        if baseline < MIN_BASELINE {
            let message = format!(
                "source {} is {:.2} mm from the reference camera: no baseline, so no \
                 parallax to measure depth from",
                i - 1,
                baseline * 1e3
            );
            let category = py.get_type::<pyo3::exceptions::PyUserWarning>();
            PyErr::warn(py, &category, &std::ffi::CString::new(message)?, 1)?;
        }
    }
    Ok(())
}

/// A fitted image and its K, as `Estimator.fit` returns them.
type FittedArrays<'py> = (Bound<'py, PyArray3<u8>>, Bound<'py, PyArray2<f64>>);

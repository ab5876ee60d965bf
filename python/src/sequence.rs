//! `corrdepth.import_sequence` and `corrdepth.Sequence`: a dataset's frames and
//! tuples, loaded as the command line loads them.

use crate::arrays::depth_array;
use crate::arrays::k_matrix;
use crate::errors::{CorrdepthError, OrRaise};
use corrdepth_host::corenet::to_rgb8;
use corrdepth_host::datasets::{import, open_scene, tuples::Selection, Format};
use corrdepth_host::io::{load_view, Manifest};
use numpy::ndarray::{arr2, Array3};
use numpy::IntoPyArray;
use pyo3::exceptions::{PyIndexError, PyStopIteration};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// A dataset's frames and the tuples chosen from them (a reference frame and
/// its source frames), as `corrdepth import` selects them.
///
/// `len(seq)` frames; `seq[i]` (and iteration) gives a frame as a dict:
/// "image" (uint8 height x width x 3), "depth" (float32 metres, or None),
/// "K" (3x3), "pose" (4x4 camera-to-world). `seq.tuples` lists the tuples as
/// (reference, [sources]) frame indices.
#[pyclass(module = "corrdepth._native")]
pub struct Sequence {
    manifest: Manifest,
    folder: PathBuf,
}

impl Sequence {
    /// The manifest and the folder its paths start from.
    pub fn manifest(&self) -> (&Manifest, &Path) {
        (&self.manifest, &self.folder)
    }
}

/// Opens a dataset folder or scene.
///
/// path: a scene folder with manifest.json (or the manifest file), or a
///     dataset folder of a known layout (7scenes, tum, scannet, redwood/icl,
///     slambook, middlebury/eth3d, demon).
/// format: the layout's name; None to recognise it from the files.
#[pyfunction]
#[pyo3(signature = (path, format=None))]
pub fn import_sequence(path: PathBuf, format: Option<&str>) -> PyResult<Sequence> {
    let (manifest, folder) = match format {
        None => open_scene(&path).or_raise()?,
        Some(name) => {
            let format = Format::from_str(name).or_raise()?;
            let manifest = import(format, &path, &Selection::default()).or_raise()?;
            (manifest, path)
        }
    };
    Ok(Sequence { manifest, folder })
}

#[pymethods]
impl Sequence {
    fn __len__(&self) -> usize {
        self.manifest.frames.len()
    }

    fn __getitem__<'py>(&self, py: Python<'py>, index: isize) -> PyResult<Bound<'py, PyDict>> {
        let count = self.manifest.frames.len() as isize;
        let i = if index < 0 { index + count } else { index };
        if !(0..count).contains(&i) {
            return Err(PyIndexError::new_err(format!(
                "frame {index} of a sequence of {count} frames"
            )));
        }
        self.frame(py, i as usize)
    }

    fn __iter__(slf: PyRef<'_, Self>) -> Frames {
        Frames {
            sequence: slf.into(),
            next: 0,
        }
    }

    /// The tuples: (reference frame, [source frames]).
    #[getter]
    fn tuples(&self) -> Vec<(usize, Vec<usize>)> {
        self.manifest
            .tuples
            .iter()
            .map(|t| (t.reference, t.sources.clone()))
            .collect()
    }

    /// Width of the frames' images, pixels.
    #[getter]
    fn width(&self) -> usize {
        self.manifest.width
    }

    /// Height of the frames' images, pixels.
    #[getter]
    fn height(&self) -> usize {
        self.manifest.height
    }

    fn __repr__(&self) -> String {
        format!(
            "Sequence({} frames of {}x{}, {} tuples, from {})",
            self.manifest.frames.len(),
            self.manifest.width,
            self.manifest.height,
            self.manifest.tuples.len(),
            self.folder.display()
        )
    }
}

impl Sequence {
    /// Frame `i` as a dict (class docs).
    fn frame<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let view = py
            .detach(|| load_view(&self.manifest, &self.folder, i))
            .or_raise()?;
        let out = PyDict::new(py);
        let image = Array3::from_shape_vec((view.height, view.width, 3), to_rgb8(&view.rgb))
            .map_err(|e| CorrdepthError::new_err(format!("frame {i}: {e}")))?;
        out.set_item("image", image.into_pyarray(py))?;
        let depth = match view.depth {
            Some(depth) => Some(depth_array(py, view.width, view.height, depth)?),
            None => None,
        };
        out.set_item("depth", depth)?;
        out.set_item("K", k_matrix(py, view.k))?;
        out.set_item("pose", arr2(&view.pose).into_pyarray(py))?;
        Ok(out)
    }
}

/// Iterator over a sequence's frames.
#[pyclass(module = "corrdepth._native")]
pub struct Frames {
    sequence: Py<Sequence>,
    next: usize,
}

#[pymethods]
impl Frames {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let sequence = self.sequence.borrow(py);
        if self.next >= sequence.manifest.frames.len() {
            return Err(PyStopIteration::new_err(()));
        }
        self.next += 1;
        sequence.frame(py, self.next - 1)
    }
}

//! `corrdepth.metrics`, `corrdepth.fuse` and `corrdepth.write_depth_png`.

use crate::arrays::metrics_dict;
use crate::arrays::{depth_map, one_intrinsics, one_pose, Convention, Image};
use crate::errors::{CorrdepthError, OrRaise};
use corrdepth_host::fusion::surface::extract_surface;
use corrdepth_host::fusion::tsdf::{TsdfParams, TsdfVolume};
use corrdepth_host::io::{png_gray16, write_atomic};
use corrdepth_host::metrics::{compute, Metrics};
use corrdepth_host::pipeline::millimetres;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyIterator};
use std::path::PathBuf;

/// The depth metrics of `pred` against `gt` (both height x width, metres;
/// ground truth 0 or non-finite where there is none), as `corrdepth eval`
/// computes them. A dict (see `Estimator.estimate_tuple`), or None when `gt`
/// has no valid pixel.
#[pyfunction]
pub fn metrics<'py>(
    py: Python<'py>,
    pred: &Bound<'py, PyAny>,
    gt: &Bound<'py, PyAny>,
) -> PyResult<Option<Bound<'py, PyDict>>> {
    let (pw, ph, pred) = depth_map(pred, "pred")?;
    let (gw, gh, gt) = depth_map(gt, "gt")?;
    if (pw, ph) != (gw, gh) {
        return Err(CorrdepthError::new_err(format!(
            "pred is {ph}x{pw} but gt is {gh}x{gw}"
        )));
    }
    compute(&pred, &gt)
        .map(|m| metrics_dict(py, &m))
        .transpose()
}

/// The mean of per-image metrics dicts (as `metrics` returns them), as
/// `corrdepth eval` averages its tuples: each field over the images where it
/// is finite, `valid` summed. None for an empty list.
#[pyfunction]
pub fn mean_metrics<'py>(
    py: Python<'py>,
    rows: Vec<Bound<'py, PyDict>>,
) -> PyResult<Option<Bound<'py, PyDict>>> {
    let all = rows
        .iter()
        .map(|row| {
            let field = |name: &str| -> PyResult<f64> {
                row.get_item(name)?
                    .ok_or_else(|| {
                        CorrdepthError::new_err(format!("a metrics dict without {name}"))
                    })?
                    .extract()
            };
            Ok(Metrics {
                abs_rel: field("abs_rel")?,
                abs: field("abs")?,
                sq_rel: field("sq_rel")?,
                rmse: field("rmse")?,
                delta1: field("delta1")?,
                delta2: field("delta2")?,
                delta3: field("delta3")?,
                valid: field("valid")? as usize,
                coverage: field("coverage")?,
            })
        })
        .collect::<PyResult<Vec<_>>>()?;
    Metrics::mean(&all)
        .map(|m| metrics_dict(py, &m))
        .transpose()
}

/// A 16-bit PNG of `depth` in millimetres (0 = none, saturating at 65.535 m),
/// as `corrdepth estimate` writes depth.png; written atomically.
#[pyfunction]
pub fn write_depth_png(path: PathBuf, depth: &Bound<'_, PyAny>) -> PyResult<()> {
    let (width, height, depth) = depth_map(depth, "depth")?;
    let png = png_gray16(width, height, &millimetres(&depth)).or_raise()?;
    write_atomic(&path, &png).or_raise()
}

/// A triangle mesh from depth maps by TSDF fusion (as `corrdepth fuse`).
///
/// frames: an iterable of dicts with "depth" (height x width metres), "K"
///     (3x3), "pose" (4x4, camera-to-world unless convention says otherwise)
///     and optionally "image" (uint8 RGB of the depth's size), such as the
///     frames of a `Sequence`; frames whose depth is None are skipped.
/// voxel, truncation: metres. near, far: depths outside are ignored.
/// threads: of each frame's integration (1 to 64); None for every core (the
///     mesh is the same whatever the count).
///
/// Returns (vertices, faces, colors): N x 3 float32 metres, M x 3 uint32
/// vertex indices (counter-clockwise seen from outside), N x 3 uint8.
#[pyfunction]
#[pyo3(signature = (frames, voxel=0.02, truncation=0.08, near=0.1, far=4.0,
    max_weight=64.0, memory_limit_gib=2.0, convention="camera_to_world", threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn fuse<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyAny>,
    voxel: f64,
    truncation: f64,
    near: f64,
    far: f64,
    max_weight: f32,
    memory_limit_gib: f64,
    convention: &str,
    threads: Option<usize>,
) -> PyResult<FusedMesh<'py>> {
    let convention = Convention::parse(convention)?;
    if !(memory_limit_gib.is_finite() && memory_limit_gib > 0.0) {
        return Err(CorrdepthError::new_err(format!(
            "memory_limit_gib {memory_limit_gib}: give a positive number"
        )));
    }
    let params = TsdfParams {
        voxel_size: voxel,
        truncation,
        near,
        far,
        max_weight,
    };
    let mut volume = TsdfVolume::new(params)
        .or_raise()?
        .with_memory_limit((memory_limit_gib * (1u64 << 30) as f64) as usize)
        .with_threads(
            threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        );
    for (index, frame) in PyIterator::from_object(frames)?.enumerate() {
        integrate_frame(py, &mut volume, &frame?, convention)
            .map_err(|e| with_frame(py, e, index))?;
    }
    let mesh = py.detach(|| extract_surface(&volume));
    mesh_arrays(py, mesh)
}

/// A frame's error with its index in the message: a `ValueError` (ours
/// included) becomes a `CorrdepthError` saying which frame; any other
/// exception (a `TypeError`, a missing key, an interrupt) stays as it is.
fn with_frame(py: Python<'_>, e: PyErr, index: usize) -> PyErr {
    if e.is_instance_of::<pyo3::exceptions::PyValueError>(py) {
        CorrdepthError::new_err(format!("frame {index}: {}", e.value(py)))
    } else {
        e
    }
}

/// (vertices, faces, colors) as `fuse` returns them.
type FusedMesh<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<u32>>,
    Bound<'py, PyArray2<u8>>,
);

/// Fuses one frame dict into `volume`.
fn integrate_frame(
    py: Python<'_>,
    volume: &mut TsdfVolume,
    frame: &Bound<'_, PyAny>,
    convention: Convention,
) -> PyResult<()> {
    let depth = frame.get_item("depth")?;
    if depth.is_none() {
        return Ok(());
    }
    let (width, height, depth) = depth_map(&depth, "depth")?;
    let k = one_intrinsics(&frame.get_item("K")?)?;
    let pose = one_pose(&frame.get_item("pose")?, convention)?;
    let image = match frame.get_item("image") {
        Ok(image) if !image.is_none() => Some(Image::from_object(&image, "image")?),
        _ => None,
    };
    let colour = image.as_ref().map(|image| image.pixels());
    let colour = colour.as_deref();
    py.detach(|| volume.integrate(&depth, width, height, k, &pose, colour))
        .or_raise()?;
    Ok(())
}

/// A mesh as NumPy arrays.
fn mesh_arrays(
    py: Python<'_>,
    mesh: corrdepth_host::fusion::mesh::Mesh,
) -> PyResult<FusedMesh<'_>> {
    let shape = |rows: usize, cols: usize| (rows, cols);
    let n = mesh.vertices.len();
    let vertices = Array2::from_shape_vec(shape(n, 3), mesh.vertices.concat());
    let faces = Array2::from_shape_vec(shape(mesh.triangles.len(), 3), mesh.triangles.concat());
    let colours = if mesh.colours.is_empty() {
        vec![200u8; n * 3]
    } else {
        mesh.colours.concat()
    };
    let colours = Array2::from_shape_vec(shape(n, 3), colours);
    let bad = |e: numpy::ndarray::ShapeError| CorrdepthError::new_err(format!("mesh: {e}"));
    Ok((
        vertices.map_err(bad)?.into_pyarray(py),
        faces.map_err(bad)?.into_pyarray(py),
        colours.map_err(bad)?.into_pyarray(py),
    ))
}

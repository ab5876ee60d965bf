//! NumPy arrays in and out: images, intrinsics, poses and depth maps, checked
//! with messages that name the argument.

use crate::errors::CorrdepthError;
use corrdepth_host::datasets::camera::check_intrinsics_matrix;
use corrdepth_host::datasets::demon::invert_rigid;
use corrdepth_host::metrics::Metrics;
use numpy::ndarray::{arr2, Array2};
use numpy::prelude::*;
use numpy::{AllowTypeChange, PyArray2, PyArrayLikeDyn, PyReadonlyArray3};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::borrow::Cow;

/// A camera-to-world (or world-to-camera) 4x4 pose, row-major.
pub type Pose = [[f64; 4]; 4];

/// An RGB8 image borrowed from NumPy: `height x width x 3`, `uint8`.
pub struct Image<'py> {
    array: PyReadonlyArray3<'py, u8>,
}

impl<'py> Image<'py> {
    /// `obj` as an image, or an error naming `what` with the dtype and shape found.
    pub fn from_object(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Self> {
        let Ok(array) = obj.extract::<PyReadonlyArray3<'py, u8>>() else {
            return Err(PyTypeError::new_err(format!(
                "{what}: expected a height x width x 3 uint8 array (RGB), got {}",
                describe(obj)
            )));
        };
        let shape = array.shape();
        if shape[2] != 3 || shape[0] == 0 || shape[1] == 0 {
            return Err(CorrdepthError::new_err(format!(
                "{what}: expected a height x width x 3 uint8 array (RGB), got shape {shape:?}"
            )));
        }
        Ok(Image { array })
    }

    /// `(width, height)`, pixels.
    pub fn size(&self) -> (usize, usize) {
        let shape = self.array.shape();
        (shape[1], shape[0])
    }

    /// The pixels, row-major HWC: borrowed when the array is C-contiguous,
    /// copied otherwise.
    pub fn pixels(&self) -> Cow<'_, [u8]> {
        // (`as_slice` also takes Fortran-ordered arrays, in their memory order.)
        match self.array.as_slice() {
            Ok(slice) if self.array.is_c_contiguous() => Cow::Borrowed(slice),
            _ => Cow::Owned(self.array.as_array().iter().copied().collect()),
        }
    }
}

/// `obj` as an array of `f64` (lists and other dtypes converted), or an error
/// naming `what`.
fn floats<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let Ok(array) = obj.extract::<PyArrayLikeDyn<'py, f64, AllowTypeChange>>() else {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an array of numbers, got {}",
            describe(obj)
        )));
    };
    let values = array.as_array().iter().copied().collect();
    Ok((array.shape().to_vec(), values))
}

/// Intrinsics `[fx, fy, cx, cy]` for `views` views from one 3x3 `K` shared by
/// all, or a `views x 3 x 3` stack (reference first).
pub fn intrinsics(obj: &Bound<'_, PyAny>, views: usize) -> PyResult<Vec<[f64; 4]>> {
    let (shape, values) = floats(obj, "K")?;
    let matrices = per_view(&shape, &values, 3, views, true).ok_or_else(|| {
        CorrdepthError::new_err(format!(
            "K: expected a 3x3 matrix or one per view ({views} x 3 x 3), got shape {shape:?}"
        ))
    })?;
    matrices
        .into_iter()
        .enumerate()
        .map(|(view, m)| {
            check_intrinsics_matrix(m)
                .map_err(|e| CorrdepthError::new_err(format!("K of view {view}: {e}")))?;
            Ok([m[0], m[4], m[2], m[5]])
        })
        .collect()
}

/// The `side x side` matrix of each of `views` views, row-major, from a
/// `views x side x side` stack, or from one `side x side` matrix when `shared`
/// (or there is one view); `None` for any other shape.
fn per_view<'a>(
    shape: &[usize],
    values: &'a [f64],
    side: usize,
    views: usize,
    shared: bool,
) -> Option<Vec<&'a [f64]>> {
    match *shape {
        [rows, cols] if rows == side && cols == side && (shared || views == 1) => {
            Some(vec![values; views])
        }
        [n, rows, cols] if n == views && rows == side && cols == side => {
            Some(values.chunks(side * side).collect())
        }
        _ => None,
    }
}

/// One 3x3 `K` as `[fx, fy, cx, cy]`.
pub fn one_intrinsics(obj: &Bound<'_, PyAny>) -> PyResult<[f64; 4]> {
    Ok(intrinsics(obj, 1)?[0])
}

/// How the caller's poses map points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Convention {
    /// Camera to world (the project's convention).
    CameraToWorld,
    /// World to camera (OpenCV's extrinsics, COLMAP's images.txt).
    WorldToCamera,
}

impl Convention {
    /// `"camera_to_world"` or `"world_to_camera"`.
    pub fn parse(name: &str) -> PyResult<Self> {
        match name {
            "camera_to_world" => Ok(Convention::CameraToWorld),
            "world_to_camera" => Ok(Convention::WorldToCamera),
            other => Err(CorrdepthError::new_err(format!(
                "convention `{other}`: use \"camera_to_world\" or \"world_to_camera\""
            ))),
        }
    }
}

/// `views` rigid 4x4 poses (a `views x 4 x 4` array or a list of 4x4 arrays),
/// returned camera-to-world.
pub fn poses(obj: &Bound<'_, PyAny>, views: usize, convention: Convention) -> PyResult<Vec<Pose>> {
    let (shape, values) = floats(obj, "poses")?;
    let matrices = per_view(&shape, &values, 4, views, false).ok_or_else(|| {
        CorrdepthError::new_err(format!(
            "poses: expected {views} 4x4 matrices (reference first), got shape {shape:?}"
        ))
    })?;
    matrices
        .into_iter()
        .enumerate()
        .map(|(view, m)| pose_of(m, view, convention))
        .collect()
}

/// One 4x4 pose, returned camera-to-world.
pub fn one_pose(obj: &Bound<'_, PyAny>, convention: Convention) -> PyResult<Pose> {
    Ok(poses(obj, 1, convention)?[0])
}

/// A row-major 4x4 as a camera-to-world pose; its last row must be `0 0 0 1`.
fn pose_of(m: &[f64], view: usize, convention: Convention) -> PyResult<Pose> {
    if let Some(bad) = m.iter().find(|v| !v.is_finite()) {
        return Err(CorrdepthError::new_err(format!(
            "pose of view {view} has a value that is not finite ({bad}): {m:?}"
        )));
    }
    if m[12..16] != [0.0, 0.0, 0.0, 1.0] {
        return Err(CorrdepthError::new_err(format!(
            "pose of view {view}: the last row must be 0 0 0 1, got {:?}",
            &m[12..16]
        )));
    }
    let mut pose = [[0.0; 4]; 4];
    for (row, values) in pose.iter_mut().zip(m.chunks(4)) {
        row.copy_from_slice(values);
    }
    Ok(match convention {
        Convention::CameraToWorld => pose,
        Convention::WorldToCamera => invert_rigid(&pose),
    })
}

/// A depth map (`height x width`, any real dtype, converted to `f32`) and its size.
pub fn depth_map(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(usize, usize, Vec<f32>)> {
    let (shape, values) = floats(obj, what)?;
    match shape.as_slice() {
        [h, w] if *h > 0 && *w > 0 => Ok((*w, *h, values.iter().map(|&v| v as f32).collect())),
        _ => Err(CorrdepthError::new_err(format!(
            "{what}: expected a height x width depth map, got shape {shape:?}"
        ))),
    }
}

/// `depth` (`height x width`, row-major) as a NumPy array, without a copy.
pub fn depth_array(
    py: Python<'_>,
    width: usize,
    height: usize,
    depth: Vec<f32>,
) -> PyResult<Bound<'_, PyArray2<f32>>> {
    let array = Array2::from_shape_vec((height, width), depth)
        .map_err(|e| CorrdepthError::new_err(format!("depth map: {e}")))?;
    Ok(array.into_pyarray(py))
}

/// The type, and for arrays the dtype and shape, of `obj`, for error messages.
fn describe(obj: &Bound<'_, PyAny>) -> String {
    let type_name = obj
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into());
    match (obj.getattr("dtype"), obj.getattr("shape")) {
        (Ok(dtype), Ok(shape)) => format!("{type_name} of dtype {dtype} and shape {shape}"),
        _ => type_name,
    }
}

/// `[fx, fy, cx, cy]` as a 3x3 matrix.
pub fn k_matrix(py: Python<'_>, k: [f64; 4]) -> Bound<'_, PyArray2<f64>> {
    let [fx, fy, cx, cy] = k;
    arr2(&[[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]).into_pyarray(py)
}

/// The metrics as a dict: abs_rel, abs, sq_rel, rmse (metres), delta1..3,
/// valid (pixels with ground truth), coverage (fraction of those predicted).
pub fn metrics_dict<'py>(py: Python<'py>, m: &Metrics) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("abs_rel", m.abs_rel)?;
    out.set_item("abs", m.abs)?;
    out.set_item("sq_rel", m.sq_rel)?;
    out.set_item("rmse", m.rmse)?;
    out.set_item("delta1", m.delta1)?;
    out.set_item("delta2", m.delta2)?;
    out.set_item("delta3", m.delta3)?;
    out.set_item("valid", m.valid)?;
    out.set_item("coverage", m.coverage)?;
    Ok(out)
}

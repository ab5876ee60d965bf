//! `corrdepth._native`: the extension module of the `corrdepth` Python package.
//!
//! It wraps the host crate (`corrdepth-host`) and, through it, the `no_std` core:
//! [`Estimator`](estimator::Estimator) and [`Stream`](stream::Stream) run the
//! core engine, [`Sequence`](sequence::Sequence) loads datasets, and the free
//! functions compute metrics, fuse depth maps into a mesh and write depth
//! pictures. Arrays cross as NumPy arrays; every error of the host or the core
//! becomes a `corrdepth.CorrdepthError` (a `ValueError`) carrying its message,
//! an argument of the wrong type a `TypeError`, and a panic (a bug) pyo3's
//! `PanicException`.
//!
//! Images are read in place while the GIL is released: another Python thread
//! must not write them during a call (the results would mix old and new
//! pixels).
//!
//! Conventions (the project's, as in `docs/`): images RGB8 `height x width x 3`;
//! intrinsics a 3x3 `K` in pixels with pixel centres at integer coordinates;
//! poses camera-to-world 4x4 (x right, y down, z forward) unless a call says
//! otherwise; depth `float32` metres along z, 0 where there is none.

mod arrays;
mod errors;
mod estimator;
mod fusion;
mod sequence;
mod shipped;
mod stream;
mod views;
mod weights;

use errors::CorrdepthError;
use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("CorrdepthError", m.py().get_type::<CorrdepthError>())?;
    m.add_class::<estimator::Estimator>()?;
    m.add_class::<stream::Stream>()?;
    m.add_class::<sequence::Sequence>()?;
    m.add_function(wrap_pyfunction!(sequence::import_sequence, m)?)?;
    m.add_function(wrap_pyfunction!(fusion::metrics, m)?)?;
    m.add_function(wrap_pyfunction!(fusion::mean_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(fusion::fuse, m)?)?;
    m.add_function(wrap_pyfunction!(fusion::write_depth_png, m)?)?;
    Ok(())
}

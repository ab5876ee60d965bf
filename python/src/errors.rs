//! The one exception type of the package, and host or core errors turned into it.

use pyo3::prelude::*;

pyo3::create_exception!(
    _native,
    CorrdepthError,
    pyo3::exceptions::PyValueError,
    "An error of corrdepth: bad inputs (shapes, NaN poses, degenerate geometry), \
     a weights file of the wrong spec or precision, an unreadable dataset. The \
     message says what is wrong."
);

/// A host or core error as a Python exception (the whole chain of causes).
pub(crate) fn error(e: anyhow::Error) -> PyErr {
    CorrdepthError::new_err(format!("{e:#}"))
}

/// `Result` with the error turned into [`CorrdepthError`].
pub(crate) trait OrRaise<T> {
    fn or_raise(self) -> PyResult<T>;
}

impl<T> OrRaise<T> for anyhow::Result<T> {
    fn or_raise(self) -> PyResult<T> {
        self.map_err(error)
    }
}

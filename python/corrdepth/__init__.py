"""corrdepth: multi-view depth from all-pairs correlations, from Python.

The corrdepth engine (a ``no_std`` Rust core, in q8, f16 or f32) with the
project's shipped weights built in, the dataset loaders, the depth metrics and
TSDF fusion, all on NumPy arrays:

>>> import corrdepth
>>> estimator = corrdepth.Estimator()              # shipped tiny weights, q8
>>> depth = estimator.estimate(reference, [source1, source2], K, poses)

Conventions: images are ``uint8`` RGB, height x width x 3; ``K`` is a 3x3
matrix in pixels (pixel centres at integer coordinates); poses are 4x4
camera-to-world (x right, y down, z forward) unless ``convention=
"world_to_camera"``; depth is ``float32`` metres along z, 0 where there is none.
Every error is a :class:`CorrdepthError` (a ``ValueError``) or a ``TypeError``
for an argument of the wrong type, with a message that says what is wrong.

``corrdepth.ray`` maps an estimator over a whole dataset with Ray Data
(``pip install "./python[ray]"``).
"""

from ._native import (
    CorrdepthError,
    Estimator,
    Sequence,
    Stream,
    fuse,
    import_sequence,
    mean_metrics,
    metrics,
    write_depth_png,
)

__all__ = [
    "CorrdepthError",
    "Estimator",
    "Sequence",
    "Stream",
    "fuse",
    "import_sequence",
    "mean_metrics",
    "metrics",
    "write_depth_png",
]

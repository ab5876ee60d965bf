"""Types of the extension module ``corrdepth._native`` (re-exported by ``corrdepth``)."""

from collections.abc import Iterable, Iterator, Mapping, Sequence as SequenceABC
from os import PathLike
from typing import Any, Literal, Optional, Union

import numpy as np
import numpy.typing as npt

StrPath = Union[str, PathLike[str]]
Spec = Literal["tiny", "small"]
Precision = Literal["q8", "f16", "f32"]
Convention = Literal["camera_to_world", "world_to_camera"]
Image = npt.NDArray[np.uint8]
"""uint8 RGB, height x width x 3."""
Depth = npt.NDArray[np.float32]
"""float32 metres along the camera's z, height x width; 0 where there is none."""
Metrics = dict[str, float]
"""abs_rel, abs, sq_rel, rmse (metres), delta1, delta2, delta3, valid, coverage."""

class CorrdepthError(ValueError):
    """Bad inputs, a weights file of the wrong spec or precision, an unreadable dataset."""

class Estimator:
    """Multi-view depth on the corrdepth core engine."""

    def __init__(
        self,
        weights: Optional[StrPath] = None,
        spec: Spec = "tiny",
        precision: Precision = "q8",
        threads: int = 1,
    ) -> None: ...
    @property
    def spec(self) -> str: ...
    @property
    def precision(self) -> str: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def views(self) -> int:
        """Source images per estimate."""
    @property
    def threads(self) -> int:
        """Threads per estimate: 1, or 2 (encoders and flow stage split over two threads)."""
    def estimate(
        self,
        reference: Image,
        sources: SequenceABC[Image],
        K: npt.ArrayLike,
        poses: npt.ArrayLike,
        convention: Convention = "camera_to_world",
    ) -> Depth:
        """The reference image's depth at the network's size (height x width)."""
    def fit(self, image: Image, K: npt.ArrayLike) -> tuple[Image, npt.NDArray[np.float64]]:
        """The image and K as the network sees them (scaled to cover, centre-cropped)."""
    def estimate_tuple(self, sequence: Sequence, index: int) -> dict[str, Any]:
        """Tuple ``index`` as ``corrdepth eval`` estimates it: depth, metrics,
        reference_frame, warnings."""

class Stream:
    """A ring of encoded frames for video; depth bit-identical to ``Estimator``."""

    def __init__(
        self,
        weights: Optional[StrPath] = None,
        spec: Spec = "tiny",
        precision: Precision = "q8",
        keyframes: int = 4,
    ) -> None: ...
    @property
    def spec(self) -> str: ...
    @property
    def precision(self) -> str: ...
    @property
    def frames(self) -> list[int]:
        """Ids of the frames in the ring, oldest first."""
    @property
    def arena_bytes(self) -> int: ...
    def add(
        self,
        frame_id: int,
        image: Image,
        K: npt.ArrayLike,
        pose: npt.ArrayLike,
        convention: Convention = "camera_to_world",
    ) -> None: ...
    def estimate(
        self,
        image: Image,
        K: npt.ArrayLike,
        pose: npt.ArrayLike,
        sources: SequenceABC[int],
        keep: Optional[int] = None,
        convention: Convention = "camera_to_world",
    ) -> Depth: ...

class Sequence:
    """A dataset's frames and tuples; frames are dicts of image, depth, K, pose."""

    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> dict[str, Any]: ...
    def __iter__(self) -> Iterator[dict[str, Any]]: ...
    @property
    def tuples(self) -> list[tuple[int, list[int]]]:
        """(reference frame, [source frames]) of each tuple."""
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...

def import_sequence(path: StrPath, format: Optional[str] = None) -> Sequence:
    """A scene folder (manifest.json) or a dataset folder (7scenes, tum, scannet,
    redwood/icl, slambook, middlebury/eth3d, demon)."""

def metrics(pred: npt.ArrayLike, gt: npt.ArrayLike) -> Optional[Metrics]:
    """The depth metrics of ``pred`` against ``gt``; None without valid ground truth."""

def mean_metrics(rows: Iterable[Metrics]) -> Optional[Metrics]:
    """The mean over images as ``corrdepth eval`` takes it (``valid`` summed)."""

def fuse(
    frames: Iterable[Mapping[str, Any]],
    voxel: float = 0.02,
    truncation: float = 0.08,
    near: float = 0.1,
    far: float = 4.0,
    max_weight: float = 64.0,
    memory_limit_gib: float = 2.0,
    convention: Convention = "camera_to_world",
    threads: Optional[int] = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32], npt.NDArray[np.uint8]]:
    """(vertices N x 3, faces M x 3, colors N x 3) of the TSDF-fused surface."""

def write_depth_png(path: StrPath, depth: npt.ArrayLike) -> None:
    """A 16-bit PNG of the depth in millimetres, written atomically."""

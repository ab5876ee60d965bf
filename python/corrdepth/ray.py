"""Batch depth over a whole dataset with Ray Data: one estimator per worker.

>>> from corrdepth.ray import estimate_dataset
>>> rows = estimate_dataset("scenes/", "out/", workers=2)

The dataset is a scene folder, a dataset folder of a known layout (as for
:func:`corrdepth.import_sequence`), or a folder of such folders (as
``corrdepth eval --scenes`` takes). Every tuple of every scene is one item of a
Ray Dataset; ``map_batches`` runs them on a pool of ``workers`` actors, each
holding one :class:`corrdepth.Estimator` (one CPU each). Per tuple it writes
``OUT/depth/SCENE-TUPLE.png`` (16-bit millimetres, as ``corrdepth estimate``
writes depth.png) and, once all are done, ``OUT/metrics.csv`` and
``OUT/metrics.json`` (per tuple and their mean, as ``corrdepth eval --json``).

Without ``address``, Ray starts locally on this machine with ``workers`` CPUs
and no dashboard. On a cluster, start Ray on each machine (``ray start --head``
on one, ``ray start --address=HEAD:6379`` on the others), make the dataset
readable at the same path on every machine (a shared file system), and pass
``address="auto"`` (on a cluster machine) or ``address="ray://HEAD:10001"``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Optional, Union

from . import CorrdepthError, Estimator, Sequence, import_sequence, mean_metrics, write_depth_png

StrPath = Union[str, "os.PathLike[str]"]

METRIC_NAMES = ("abs_rel", "abs", "sq_rel", "rmse", "delta1", "delta2", "delta3", "valid", "coverage")


def scenes(dataset_path: StrPath, format: Optional[str] = None) -> list[tuple[Path, Sequence]]:
    """The scenes of ``dataset_path``, each opened once: itself when it is a
    scene or a dataset folder, else its sub-folders that are (sorted), as
    ``corrdepth eval`` finds them."""
    root = Path(dataset_path)
    try:
        return [(root, import_sequence(root, format))]
    except CorrdepthError:
        pass
    found = []
    for child in sorted(p for p in root.iterdir() if p.is_dir()):
        try:
            found.append((child, import_sequence(child, format)))
        except CorrdepthError:
            continue
    if not found:
        raise FileNotFoundError(f"no scene or dataset folders in {root}")
    return found


class _DepthWorker:
    """One Ray actor: an estimator and the sequences it has opened."""

    def __init__(self, out: str, weights: Optional[str], spec: str, precision: str, format: Optional[str]):
        self.estimator = Estimator(weights, spec, precision)
        self.out = Path(out)
        self.format = format
        self.sequences: dict[str, Any] = {}

    def __call__(self, batch: dict[str, Any]) -> dict[str, list[Any]]:
        rows: dict[str, list[Any]] = {"scene": [], "tuple": [], "reference_frame": [], "depth_png": []}
        for name in METRIC_NAMES:
            rows[name] = []
        for folder, scene, index in zip(batch["folder"], batch["scene"], batch["tuple"]):
            folder, index = str(folder), int(index)
            if folder not in self.sequences:
                self.sequences[folder] = import_sequence(folder, self.format)
            result = self.estimator.estimate_tuple(self.sequences[folder], index)
            png = self.out / "depth" / f"{scene}-{index:05d}.png"
            write_depth_png(png, result["depth"])
            rows["scene"].append(str(scene))
            rows["tuple"].append(index)
            rows["reference_frame"].append(result["reference_frame"])
            rows["depth_png"].append(str(png.relative_to(self.out)))
            metrics = result["metrics"] or {}
            for name in METRIC_NAMES:
                rows[name].append(metrics.get(name, float("nan")))
        return rows


def estimate_dataset(
    dataset_path: StrPath,
    out: StrPath,
    *,
    weights: Optional[StrPath] = None,
    spec: str = "tiny",
    precision: str = "q8",
    format: Optional[str] = None,
    workers: int = 2,
    address: Optional[str] = None,
    batch_size: int = 8,
) -> list[dict[str, Any]]:
    """Estimates every tuple of a dataset on Ray; returns the per-tuple rows
    (scene, tuple, reference_frame, depth_png and the metrics), in order.

    weights, spec, precision: as for :class:`corrdepth.Estimator`.
    format: the dataset layout, None to recognise it.
    workers: actors, one estimator and one CPU each.
    address: a running Ray cluster; None starts a local Ray with ``workers`` CPUs.
    batch_size: tuples per call of a worker.
    """
    import ray

    if workers < 1:
        raise ValueError(f"workers must be 1 or more, not {workers}")
    out = Path(out)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    items = []
    for folder, sequence in scenes(dataset_path, format):
        for index in range(len(sequence.tuples)):
            items.append({"folder": str(folder.resolve()), "scene": folder.name, "tuple": index})
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address)
    try:
        # A few blocks per worker, several tuples per batch: Ray's cost per task
        # (tens of milliseconds) is above a tiny q8 inference (about 16 ms).
        blocks = max(1, min(len(items), 4 * workers))
        dataset = ray.data.from_items(items, override_num_blocks=blocks)
        results = dataset.map_batches(
            _DepthWorker,
            fn_constructor_kwargs={
                "out": str(out.resolve()),
                "weights": None if weights is None else str(weights),
                "spec": spec,
                "precision": precision,
                "format": format,
            },
            batch_size=batch_size,
            compute=ray.data.ActorPoolStrategy(size=workers),
            num_cpus=1,
        ).take_all()
    finally:
        if started_here:
            ray.shutdown()
    rows = sorted((_plain(row) for row in results), key=lambda row: (row["scene"], row["tuple"]))
    _write_tables(out, rows)
    return rows


def _plain(row: dict[str, Any]) -> dict[str, Any]:
    """A result row with NumPy scalars as Python numbers."""
    return {key: value.item() if hasattr(value, "item") else value for key, value in row.items()}


def _write_tables(out: Path, rows: list[dict[str, Any]]) -> None:
    """metrics.csv (a row per tuple) and metrics.json (the rows and their mean)."""
    columns = ["scene", "tuple", "reference_frame", "depth_png", *METRIC_NAMES]
    with _atomic(out / "metrics.csv") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    measured = [row for row in rows if not math.isnan(float(row["abs_rel"]))]
    metrics = [{name: row[name] for name in METRIC_NAMES} for row in measured]
    document = {
        "tuples": [
            {
                "scene": row["scene"],
                "tuple": row["tuple"],
                "reference_frame": row["reference_frame"],
                "depth_png": row["depth_png"],
                "metrics": {name: row[name] for name in METRIC_NAMES},
            }
            for row in rows
        ],
        "mean": mean_metrics(metrics),
    }
    with _atomic(out / "metrics.json") as f:
        json.dump(document, f, indent=2)
        f.write("\n")


class _atomic:
    """A text file written to a temporary name and renamed into place on success."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        fd, self.temporary = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.")
        self.file = os.fdopen(fd, "w", newline="")
        return self.file

    def __exit__(self, kind, value, traceback):
        self.file.close()
        if kind is None:
            os.replace(self.temporary, self.path)
        else:
            os.unlink(self.temporary)
        return False

"""The Ray path on a local two-worker Ray: the same per-tuple metrics and
depth pictures as the command line."""

import json

import pytest

from conftest import run

import ray  # noqa: F401  (the test needs the [ray] extra)


def test_estimate_dataset_equals_corrdepth_eval(cli, synthetic_scenes, tmp_path):
    from corrdepth.ray import estimate_dataset

    rows = estimate_dataset(synthetic_scenes, tmp_path / "out", workers=2)
    run(cli, "eval", "--scenes", str(synthetic_scenes), "--json", str(tmp_path / "eval.json"))
    expected = json.loads((tmp_path / "eval.json").read_text())["tuples"]
    assert [(r["scene"], r["tuple"]) for r in rows] == [(t["scene"], t["tuple"]) for t in expected]
    for row, tuple_ in zip(rows, expected):
        assert row["reference_frame"] == tuple_["reference_frame"]
        for name, value in tuple_["metrics"].items():
            assert row[name] == value, (row["scene"], name)
    document = json.loads((tmp_path / "out/metrics.json").read_text())
    assert document["mean"] == json.loads((tmp_path / "eval.json").read_text())["mean"]
    first = synthetic_scenes / rows[0]["scene"]
    run(cli, "estimate", "--scene", str(first), "--out", str(tmp_path / "est"))
    assert (tmp_path / "out" / rows[0]["depth_png"]).read_bytes() == (tmp_path / "est/depth.png").read_bytes()
    assert (tmp_path / "out/metrics.csv").read_text().count("\n") == len(rows) + 1

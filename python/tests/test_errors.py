"""Bad inputs raise an exception that says what is wrong; nothing crashes."""

import numpy as np
import pytest

import corrdepth
from corrdepth import CorrdepthError


@pytest.fixture(scope="module")
def inputs(repository):
    sequence = corrdepth.import_sequence(repository / "fixtures/scenes/scene_000042")
    reference, sources = sequence.tuples[0]
    frames = [sequence[i] for i in (reference, *sources)]
    images = [f["image"] for f in frames]
    return images[0], images[1:], frames[0]["K"], np.stack([f["pose"] for f in frames])


@pytest.fixture(scope="module")
def estimator():
    return corrdepth.Estimator()


def test_wrong_number_of_sources(estimator, inputs):
    reference, sources, K, poses = inputs
    with pytest.raises(CorrdepthError, match="takes 2 source image"):
        estimator.estimate(reference, sources[:1], K, poses[:2])


def test_image_of_the_wrong_dtype_or_shape(estimator, inputs):
    reference, sources, K, poses = inputs
    with pytest.raises(TypeError, match="reference: expected a height x width x 3 uint8 array.*float64"):
        estimator.estimate(reference.astype(np.float64), sources, K, poses)
    with pytest.raises(CorrdepthError, match=r"source 1: .*shape \[128, 160, 4\]"):
        estimator.estimate(reference, [sources[0], np.zeros((128, 160, 4), np.uint8)], K, poses)
    with pytest.raises(TypeError, match="reference"):
        estimator.estimate(reference[:, :, 0], sources, K, poses)


def test_nan_pose(estimator, inputs):
    reference, sources, K, poses = inputs
    bad = poses.copy()
    bad[1, 0, 3] = np.nan
    with pytest.raises(CorrdepthError, match="pose of view 1 has a value that is not finite"):
        estimator.estimate(reference, sources, K, bad)


def test_pose_that_is_not_rigid(estimator, inputs):
    reference, sources, K, poses = inputs
    bad = poses.copy()
    bad[2, :3, :3] *= 2.0
    with pytest.raises(CorrdepthError, match="view 2"):
        estimator.estimate(reference, sources, K, bad)


def test_degenerate_geometry_every_camera_in_one_place(estimator, inputs):
    reference, sources, K, poses = inputs
    same = np.stack([poses[0]] * 3)
    with pytest.warns(UserWarning, match="mm from the reference camera: no baseline") as caught:
        depth = estimator.estimate(reference, sources, K, same)
    assert [str(w.message)[:8] for w in caught] == ["source 0", "source 1"]
    assert np.isfinite(depth).all() and (depth > 0).all()


def test_bad_intrinsics(estimator, inputs):
    reference, sources, K, poses = inputs
    with pytest.raises(CorrdepthError, match="K: expected a 3x3 matrix"):
        estimator.estimate(reference, sources, K[:2], poses)
    skewed = K.copy()
    skewed[0, 1] = 0.5
    with pytest.raises(CorrdepthError, match="skew"):
        estimator.estimate(reference, sources, skewed, poses)
    with pytest.raises(CorrdepthError, match="pose"):
        estimator.estimate(reference, sources, K, poses[:2])
    with pytest.raises(CorrdepthError, match="convention"):
        estimator.estimate(reference, sources, K, poses, convention="opengl")


def test_weights_of_the_wrong_spec_or_precision(repository):
    with pytest.raises(CorrdepthError, match='holds spec tiny, not small: pass spec="tiny"'):
        corrdepth.Estimator(repository / "fixtures/weights/tiny-q8.cdw", spec="small")
    with pytest.raises(CorrdepthError, match='is f16, not q8: pass precision="f16"'):
        corrdepth.Estimator(repository / "fixtures/weights/tiny-f16.cdw")
    with pytest.raises(CorrdepthError, match="holds spec small, not tiny"):
        corrdepth.Estimator(repository / "fixtures/weights/small.safetensors", precision="f32")
    with pytest.raises(CorrdepthError, match="no shipped weights for spec `huge`"):
        corrdepth.Estimator(spec="huge")
    with pytest.raises(CorrdepthError, match="precision `int4`"):
        corrdepth.Estimator(precision="int4")


def test_weights_that_are_not_a_weights_file(tmp_path):
    garbage = tmp_path / "garbage.cdw"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(CorrdepthError, match="core weights"):
        corrdepth.Estimator(garbage)
    with pytest.raises(CorrdepthError, match="cannot read the weights file"):
        corrdepth.Estimator(tmp_path / "missing.cdw")


def test_stream_errors(inputs):
    reference, sources, K, poses = inputs
    stream = corrdepth.Stream()
    with pytest.raises(CorrdepthError, match="frame 7 is not in the stream"):
        stream.estimate(reference, K, poses[0], sources=[7, 8])
    stream.add(7, sources[0], K, poses[1])
    with pytest.raises(CorrdepthError):
        stream.estimate(reference, K, poses[0], sources=[7])
    with pytest.raises(CorrdepthError, match="1 to 16 keyframes"):
        corrdepth.Stream(keyframes=0)
    scaled = poses[1].copy()
    scaled[:3, :3] *= 2.0
    with pytest.raises(CorrdepthError, match="the frame's pose"):
        stream.add(8, sources[1], K, scaled)
    assert stream.frames == [7]


def test_datasets_and_functions(tmp_path):
    with pytest.raises(CorrdepthError, match="does not exist"):
        corrdepth.import_sequence(tmp_path / "nothing")
    with pytest.raises(CorrdepthError, match="unknown format `kitti`"):
        corrdepth.import_sequence(tmp_path, format="kitti")
    with pytest.raises(CorrdepthError, match="pred is 2x3 but gt is 3x2"):
        corrdepth.metrics(np.ones((2, 3)), np.ones((3, 2)))
    with pytest.raises(CorrdepthError, match="truncation"):
        corrdepth.fuse([], voxel=0.02, truncation=0.001)
    with pytest.raises(CorrdepthError, match="frame 0: .*depth"):
        corrdepth.fuse([{"depth": np.ones(5), "K": np.eye(3), "pose": np.eye(4)}])


BAD_VALUES = [None, "text", 3, 2.5, [], [[1, 2], [3]], {"a": 1}, np.zeros(0), np.zeros((0, 0, 3), np.uint8),
              np.full((3, 3), np.nan), np.zeros((2, 2, 2, 2)), object()]


@pytest.mark.parametrize("bad", BAD_VALUES, ids=lambda v: type(v).__name__)
def test_any_bad_argument_raises_and_never_crashes(estimator, inputs, bad, tmp_path):
    """Each argument of each function in turn replaced by a bad value: an
    exception every time (no crash, no silent result)."""
    reference, sources, K, poses = inputs
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    calls = [
        lambda: estimator.estimate(bad, sources, K, poses),
        lambda: estimator.estimate(reference, bad, K, poses),
        lambda: estimator.estimate(reference, [bad, sources[1]], K, poses),
        lambda: estimator.estimate(reference, sources, bad, poses),
        lambda: estimator.estimate(reference, sources, K, bad),
        lambda: estimator.fit(bad, K),
        lambda: corrdepth.metrics(bad, np.ones((4, 4))),
        lambda: corrdepth.fuse([{"depth": np.ones((4, 4)), "K": bad, "pose": np.eye(4)}]),
        lambda: corrdepth.fuse(bad) if bad is not None and not isinstance(bad, (list, dict, np.ndarray, str)) else corrdepth.fuse([bad]),
        # (under a file, not a folder: an error whatever the depth)
        lambda: corrdepth.write_depth_png(blocker / "x.png", bad),
    ]
    for call in calls:
        with pytest.raises((CorrdepthError, TypeError, ValueError, KeyError, IndexError, OSError)):
            call()

"""The package's depth against the command line's, bit for bit, and its
streaming, conventions and fitting."""

import numpy as np
import pytest

import corrdepth
from conftest import run


def tuple_inputs(sequence, index=0):
    """(reference image, source images, K per view, poses, ground truth) of a tuple."""
    reference, sources = sequence.tuples[index]
    frames = [sequence[i] for i in (reference, *sources)]
    images = [f["image"] for f in frames]
    return images[0], images[1:], np.stack([f["K"] for f in frames]), np.stack([f["pose"] for f in frames]), frames[0]["depth"]


def cli_depth(cli, scene, out, *args):
    """depth.npy of `corrdepth estimate` on tuple 0 of `scene`."""
    run(cli, "estimate", "--scene", str(scene), "--out", str(out), *args)
    return np.load(out / "depth.npy")


@pytest.mark.parametrize(
    "spec, precision",
    [("tiny", "q8"), ("tiny", "f16"), ("small", "q8")],
)
@pytest.mark.parametrize("scene", ["scene_000007", "scene_000042"])
def test_bundled_scenes_equal_the_command_line(cli, repository, tmp_path, spec, precision, scene):
    path = repository / "fixtures/scenes" / scene
    expected = cli_depth(cli, path, tmp_path, "--spec", spec, "--precision", precision)
    estimator = corrdepth.Estimator(spec=spec, precision=precision)
    reference, sources, K, poses, _ = tuple_inputs(corrdepth.import_sequence(path))
    depth = estimator.estimate(reference, sources, K, poses)
    assert depth.dtype == np.float32 and depth.shape == (estimator.height, estimator.width)
    np.testing.assert_array_equal(depth, expected)


def test_images_of_another_size_are_fitted_as_the_command_line_fits_them(cli, tmp_path):
    """A 320x256 scene: the package's fit (scale, crop, K) is the loaders' fit."""
    run(cli, "synth", "--out", str(tmp_path / "big"), "--seed", "920", "--width", "320", "--height", "256", "--sources", "2")
    scene = tmp_path / "big" / "scene_000920"
    expected = cli_depth(cli, scene, tmp_path / "est")
    reference, sources, K, poses, _ = tuple_inputs(corrdepth.import_sequence(scene))
    assert reference.shape == (256, 320, 3)
    depth = corrdepth.Estimator().estimate(reference, sources, K, poses)
    np.testing.assert_array_equal(depth, expected)


def test_a_tuple_estimated_from_a_sequence_equals_the_arrays_path(repository):
    sequence = corrdepth.import_sequence(repository / "fixtures/scenes/scene_000042")
    estimator = corrdepth.Estimator()
    reference, sources, K, poses, truth = tuple_inputs(sequence)
    result = estimator.estimate_tuple(sequence, 0)
    np.testing.assert_array_equal(result["depth"], estimator.estimate(reference, sources, K, poses))
    assert result["metrics"] == corrdepth.metrics(result["depth"], truth)
    assert result["reference_frame"] == 0 and result["warnings"] == []


@pytest.mark.parametrize("spec", ["tiny", "small"])
def test_two_threads_give_the_command_line_depth(cli, repository, tmp_path, spec):
    """threads=2 splits each estimate over two threads; the depth is the same bit for bit."""
    path = repository / "fixtures/scenes/scene_000042"
    expected = cli_depth(cli, path, tmp_path, "--spec", spec)
    estimator = corrdepth.Estimator(spec=spec, threads=2)
    assert estimator.threads == 2 and "2 thread(s)" in repr(estimator)
    reference, sources, K, poses, _ = tuple_inputs(corrdepth.import_sequence(path))
    for _ in range(2):  # the helper thread and its arena are reused
        np.testing.assert_array_equal(estimator.estimate(reference, sources, K, poses), expected)


@pytest.mark.parametrize("threads", [0, 3])
def test_a_thread_count_other_than_one_or_two_is_refused(threads):
    with pytest.raises(corrdepth.CorrdepthError, match="threads must be 1 or 2"):
        corrdepth.Estimator(threads=threads)


def test_world_to_camera_poses_give_the_same_depth(repository):
    reference, sources, K, poses, _ = tuple_inputs(corrdepth.import_sequence(repository / "fixtures/scenes/scene_000007"))
    estimator = corrdepth.Estimator()
    inverted = np.linalg.inv(poses)
    np.testing.assert_array_equal(
        estimator.estimate(reference, sources, K, inverted, convention="world_to_camera"),
        estimator.estimate(reference, sources, K, poses),
    )


def test_one_shared_K_and_non_contiguous_images(repository):
    """One 3x3 K for all views; a Fortran-ordered copy (read through a copy)
    and a list of poses give the same depth."""
    reference, sources, K, poses, _ = tuple_inputs(corrdepth.import_sequence(repository / "fixtures/scenes/scene_000042"))
    assert all(np.array_equal(k, K[0]) for k in K)
    estimator = corrdepth.Estimator()
    expected = estimator.estimate(reference, sources, K, poses)
    fortran = [np.asfortranarray(s) for s in sources]
    np.testing.assert_array_equal(estimator.estimate(reference, fortran, K[0], list(poses)), expected)


def test_the_stream_equals_the_estimator(repository):
    reference, sources, K, poses, _ = tuple_inputs(corrdepth.import_sequence(repository / "fixtures/scenes/scene_000042"))
    stream = corrdepth.Stream(keyframes=2)
    for frame_id, (image, k, pose) in enumerate(zip(sources, K[1:], poses[1:]), start=10):
        stream.add(frame_id, image, k, pose)
    assert stream.frames == [10, 11]
    depth = stream.estimate(reference, K[0], poses[0], sources=[10, 11], keep=12)
    np.testing.assert_array_equal(depth, corrdepth.Estimator().estimate(reference, sources, K, poses))
    assert stream.frames == [11, 12]


def test_fit_returns_the_network_input_and_its_camera(repository):
    estimator = corrdepth.Estimator()
    image = np.zeros((256, 320, 3), np.uint8)
    image[:, 160:] = 255
    K = np.array([[200.0, 0, 159.5], [0, 200.0, 127.5], [0, 0, 1]])
    fitted, k = estimator.fit(image, K)
    assert fitted.shape == (128, 160, 3)
    # Half size: focal lengths halve; the centre stays the centre ((x + 0.5) / 2 - 0.5).
    np.testing.assert_allclose(k, [[100.0, 0, 79.5], [0, 100.0, 63.5], [0, 0, 1]])
    assert fitted[:, :79].max() == 0 and fitted[:, 81:].min() == 255

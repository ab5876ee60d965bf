"""Metrics against their formulas in NumPy, and fusion against a known surface."""

import numpy as np

import corrdepth


def test_metrics_equal_their_formulas():
    rng = np.random.default_rng(1)
    gt = rng.uniform(0.5, 5.0, (48, 64)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.2] = 0.0  # holes: no ground truth
    pred = (gt * rng.uniform(0.7, 1.4, gt.shape)).astype(np.float32)
    pred[5, 5] = np.nan if gt[5, 5] > 0 else pred[5, 5]
    m = corrdepth.metrics(pred, gt)
    valid = gt > 0
    used = valid & np.isfinite(pred) & (pred > 0)
    d, g = pred[used].astype(np.float64), gt[used].astype(np.float64)
    ratio = np.maximum(d / g, g / d)
    assert m["valid"] == valid.sum()
    np.testing.assert_allclose(m["abs_rel"], np.mean(np.abs(d - g) / g), rtol=1e-12)
    np.testing.assert_allclose(m["abs"], np.mean(np.abs(d - g)), rtol=1e-12)
    np.testing.assert_allclose(m["sq_rel"], np.mean((d - g) ** 2 / g), rtol=1e-12)
    np.testing.assert_allclose(m["rmse"], np.sqrt(np.mean((d - g) ** 2)), rtol=1e-12)
    for k in (1, 2, 3):
        # A missing prediction counts against the thresholds.
        np.testing.assert_allclose(m[f"delta{k}"], np.sum(ratio < 1.25**k) / valid.sum(), rtol=1e-12)
    np.testing.assert_allclose(m["coverage"], used.sum() / valid.sum(), rtol=1e-12)
    assert corrdepth.metrics(pred, np.zeros_like(gt)) is None
    mean = corrdepth.mean_metrics([m, corrdepth.metrics(gt, np.where(gt > 0, gt, 0))])
    np.testing.assert_allclose(mean["abs_rel"], m["abs_rel"] / 2, rtol=1e-12)
    assert mean["valid"] == 2 * m["valid"]


def sphere_depth(centre, radius, pose, K, width, height):
    """Ray-cast depth (camera z) of a sphere seen from camera-to-world `pose`."""
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    world = rays @ pose[:3, :3].T
    origin = pose[:3, 3]
    oc = origin - centre
    a = np.sum(world * world, -1)
    b = 2 * world @ oc
    c = oc @ oc - radius**2
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where(disc > 0, t, 0.0).astype(np.float32)


def look_at(eye, target):
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    pose[:3, 3] = eye
    return pose


def test_fusing_views_of_a_sphere_gives_its_surface():
    centre, radius = np.array([0.0, 0.0, 2.0]), 0.5
    K = np.array([[120.0, 0, 79.5], [0, 120.0, 59.5], [0, 0, 1]])
    frames = []
    for angle in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        eye = centre + 1.5 * np.array([np.sin(angle), 0.3, -np.cos(angle)])
        pose = look_at(eye, centre)
        frames.append({"depth": sphere_depth(centre, radius, pose, K, 160, 120), "K": K, "pose": pose})
    vertices, faces, colors = corrdepth.fuse(frames, voxel=0.01, truncation=0.04)
    one_thread = corrdepth.fuse(frames, voxel=0.01, truncation=0.04, threads=1)
    for every_core, one in zip((vertices, faces, colors), one_thread):
        np.testing.assert_array_equal(every_core, one)
    assert vertices.dtype == np.float32 and faces.dtype == np.uint32 and colors.dtype == np.uint8
    assert len(faces) > 1000 and faces.max() < len(vertices) and colors.shape == vertices.shape
    distance = np.linalg.norm(vertices - centre, axis=1)
    # The zero crossing is interpolated between voxel centres: within a voxel.
    assert np.abs(distance - radius).max() < 0.01

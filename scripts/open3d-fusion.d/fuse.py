"""Open3D's TSDF fusion (VoxelBlockGrid, CPU) of a 7-Scenes sequence folder,
at corrdepth fuse's parameters; run by scripts/open3d-fusion.

    python fuse.py SEQUENCE OUT.ply [--voxel 0.02] [--truncation 0.08] [--far 4.0]

Prints one line: frames fused, seconds of integration, frames per second,
peak resident memory. Poses are camera-to-world (7-Scenes' pose.txt);
Open3D takes world-to-camera extrinsics.
"""

import argparse
import resource
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("sequence", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--voxel", type=float, default=0.02)
    parser.add_argument("--truncation", type=float, default=0.08)
    parser.add_argument("--far", type=float, default=4.0)
    args = parser.parse_args()
    K = np.loadtxt(args.sequence / "camera-intrinsics.txt")
    intrinsic = o3c.Tensor(K, o3c.float64)
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)),
        voxel_size=args.voxel,
        block_resolution=8,
        block_count=100000,
        device=o3c.Device("CPU:0"),
    )
    frames = sorted(args.sequence.glob("frame-*.color.jpg"))
    started = time.perf_counter()
    for colour_path in frames:
        stem = colour_path.name[: -len(".color.jpg")]
        depth = o3d.t.io.read_image(str(args.sequence / f"{stem}.depth.png"))
        colour = o3d.t.io.read_image(str(colour_path))
        pose = np.loadtxt(args.sequence / f"{stem}.pose.txt")
        extrinsic = o3c.Tensor(np.linalg.inv(pose), o3c.float64)
        blocks = grid.compute_unique_block_coordinates(
            depth, intrinsic, extrinsic, depth_scale=1000.0, depth_max=args.far,
            trunc_voxel_multiplier=args.truncation / args.voxel,
        )
        grid.integrate(
            blocks, depth, colour, intrinsic, extrinsic,
            depth_scale=1000.0, depth_max=args.far,
            trunc_voxel_multiplier=args.truncation / args.voxel,
        )
    seconds = time.perf_counter() - started
    mesh = grid.extract_triangle_mesh().to_legacy()
    o3d.io.write_triangle_mesh(str(args.out), mesh, write_ascii=False)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"open3d: fused {len(frames)} frames in {seconds:.1f} s ({len(frames) / seconds:.1f} frames/s), "
          f"peak RSS {peak:.0f} MB, {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles")


if __name__ == "__main__":
    main()

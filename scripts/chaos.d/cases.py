#!/usr/bin/env python3
"""The damaged inputs of scripts/chaos, made from one synthetic scene (standard
library only: PNG, .npy, PLY and safetensors are written by hand).

    cases.py SCENE_DIR OUT_DIR

Writes into OUT_DIR:
  clean/            a 7-Scenes folder (frame-NNNNNN.{color.png,depth.png,pose.txt})
                    of the scene's frames, 16-bit millimetre depth
  no-pose/          frame 1's pose file missing
  nan-pose/         frame 1's pose with a NaN
  scaled-pose/      frame 1's rotation scaled by 1.5
  loop-pose/        frame 1's pose file a symbolic link to itself
  skew-k/           a camera-intrinsics.txt with a skew term
  wrong-size/       frame 1's colour image 8 pixels narrower
  depth8/           frame 1's depth as 8-bit grey
  cut-png/          frame 1's colour PNG cut short
  zero-depth/       every depth value 0
  jump/             frame 2 and later 100 m away (a video whose camera jumps)
  still/            every pose the same (zero baselines)
  far/              every pose moved 1,000 km from the origin
  nan-vertex.ply, face0.ply, cut.ply, far.ply, mesh.ply
                    meshes: a NaN vertex, a face of 0 indices, a truncated
                    file, a cloud 1 km away, and a clean one
  huge.safetensors  tiny.safetensors (argv 3) relabelled as a 2048x2048 spec
"""

import json
import os
import shutil
import struct
import sys
import zlib


def png(path, width, height, rows, grey16=False, grey8=False):
    """A PNG of `rows` (bytes per row, no filter byte)."""
    colour, depth = (0, 16) if grey16 else (0, 8) if grey8 else (2, 8)
    raw = b"".join(b"\0" + r for r in rows)

    def chunk(kind, data):
        c = struct.pack(">I", len(data)) + kind + data
        return c + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    body = chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + body)


def read_png_rgb(path):
    """The RGB8 rows of an unfiltered-or-filtered 8-bit RGB PNG (as synth writes)."""
    data = open(path, "rb").read()
    pos, idat, width, height = 8, b"", 0, 0
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            width, height, depth, colour = struct.unpack(">IIBB", body[:10])
            assert depth == 8 and colour == 2, "synth writes RGB8 PNGs"
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw, stride, rows, prev = zlib.decompress(idat), width * 3, [], bytearray(width * 3)
    for y in range(height):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - 3] if i >= 3 else 0
            b, c = prev[i], prev[i - 3] if i >= 3 else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line))
        prev = line
    return width, height, rows


def read_npy(path):
    data = open(path, "rb").read()
    (hlen,) = struct.unpack("<H", data[8:10])
    header = data[10 : 10 + hlen].decode()
    assert "'<f4'" in header, header
    body = data[10 + hlen :]
    return list(struct.unpack("<%df" % (len(body) // 4), body))


def write_seven_scenes(out, frames, k, change=None):
    """`frames`: (rgb rows, width, height, depth list, pose); `change(i, files)`
    may edit frame i's files dict before writing."""
    os.makedirs(out, exist_ok=True)
    for i, (rows, w, h, depth, pose) in enumerate(frames):
        files = {"rows": rows, "w": w, "h": h, "depth": depth, "pose": pose, "depth8": False}
        if change:
            change(i, files)
        stem = os.path.join(out, "frame-%06d" % i)
        w, h = files["w"], files["h"]
        png(stem + ".color.png", w, h, files["rows"])
        mm = [min(65535, max(0, int(round(d * 1000)))) for d in files["depth"]]
        if files["depth8"]:
            drows = [bytes(min(255, v // 20) for v in mm[y * w : (y + 1) * w]) for y in range(h)]
            png(stem + ".depth.png", w, h, drows, grey8=True)
        else:
            drows = [struct.pack(">%dH" % w, *mm[y * w : (y + 1) * w]) for y in range(h)]
            png(stem + ".depth.png", w, h, drows, grey16=True)
        if files["pose"] is not None:
            with open(stem + ".pose.txt", "w") as f:
                for row in files["pose"]:
                    f.write(" ".join(repr(v) for v in row) + "\n")
    with open(os.path.join(out, "camera-intrinsics.txt"), "w") as f:
        f.write("%r 0 %r\n0 %r %r\n0 0 1\n" % (k[0], k[2], k[1], k[3]))


def ply(path, vertices, faces=(), cut=0):
    header = "ply\nformat binary_little_endian 1.0\nelement vertex %d\n" % len(vertices)
    header += "property float x\nproperty float y\nproperty float z\n"
    header += "element face %d\nproperty list uchar int vertex_indices\nend_header\n" % len(faces)
    body = b"".join(struct.pack("<3f", *v) for v in vertices)
    body += b"".join(struct.pack("<B", len(f)) + struct.pack("<%di" % len(f), *f) for f in faces)
    data = header.encode() + body
    with open(path, "wb") as f:
        f.write(data[: len(data) - cut] if cut else data)


def relabel(weights, out, width, height):
    """A safetensors file with the spec in its metadata changed."""
    data = open(weights, "rb").read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    record = json.loads(header["__metadata__"]["corrdepth"])
    record["spec"]["width"], record["spec"]["height"] = width, height
    header["__metadata__"]["corrdepth"] = json.dumps(record)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    with open(out, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + data[8 + n :])


def main():
    scene, out, tiny = sys.argv[1], sys.argv[2], sys.argv[3]
    m = json.load(open(os.path.join(scene, "manifest.json")))
    frames = []
    for f in m["frames"]:
        w, h, rows = read_png_rgb(os.path.join(scene, f["image"]))
        depth = read_npy(os.path.join(scene, f["depth"]))
        frames.append((rows, w, h, depth, f["pose"]))
    k = m["frames"][0]["k"]
    nan = float("nan")

    def at(index, fn):
        return lambda i, files: fn(files) if i == index else None

    def set_pose(files, pose):
        files["pose"] = pose

    def scaled(files):
        files["pose"] = [[v * 1.5 if c < 3 and r < 3 else v for c, v in enumerate(row)] for r, row in enumerate(files["pose"])]

    def narrow(files):
        files["rows"], files["w"] = [r[: (files["w"] - 8) * 3] for r in files["rows"]], files["w"] - 8
        files["depth"] = [d for i, d in enumerate(files["depth"]) if i % (files["w"] + 8) < files["w"]]

    def jump(i, files):
        if i >= 2:
            files["pose"] = [[v + (100.0 if c == 3 and r == 0 else 0.0) for c, v in enumerate(row)] for r, row in enumerate(files["pose"])]

    cases = {
        "clean": None,
        "no-pose": at(1, lambda f: set_pose(f, None)),
        "nan-pose": at(1, lambda f: set_pose(f, [[nan] * 4] + f["pose"][1:])),
        "scaled-pose": at(1, scaled),
        "wrong-size": at(1, narrow),
        "depth8": at(1, lambda f: f.update(depth8=True)),
        "zero-depth": lambda i, f: f.update(depth=[0.0] * len(f["depth"])),
        "jump": jump,
        "still": lambda i, f: set_pose(f, frames[0][4]),
        "far": lambda i, f: set_pose(f, [[v + (1e6 if c == 3 and r < 3 else 0.0) for c, v in enumerate(row)] for r, row in enumerate(f["pose"])]),
    }
    for name, change in cases.items():
        write_seven_scenes(os.path.join(out, name), frames, k, change)
    shutil.copytree(os.path.join(out, "clean"), os.path.join(out, "loop-pose"))
    loop = os.path.join(out, "loop-pose", "frame-000001.pose.txt")
    os.remove(loop)
    os.symlink(loop, loop)
    shutil.copytree(os.path.join(out, "clean"), os.path.join(out, "skew-k"))
    with open(os.path.join(out, "skew-k", "camera-intrinsics.txt"), "w") as f:
        f.write("%r 3.0 %r\n0 %r %r\n0 0 1\n" % (k[0], k[2], k[1], k[3]))
    shutil.copytree(os.path.join(out, "clean"), os.path.join(out, "cut-png"))
    cut = os.path.join(out, "cut-png", "frame-000001.color.png")
    data = open(cut, "rb").read()
    open(cut, "wb").write(data[: len(data) // 2])
    square = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
    ply(os.path.join(out, "mesh.ply"), square, [(0, 1, 2), (0, 2, 3)])
    ply(os.path.join(out, "nan-vertex.ply"), square[:3] + [(nan, 0, 0)], [(0, 1, 2)])
    ply(os.path.join(out, "face0.ply"), square, [()])
    ply(os.path.join(out, "cut.ply"), square, [(0, 1, 2), (0, 2, 3)], cut=7)
    ply(os.path.join(out, "far.ply"), [(x + 1000.0, y, z) for x, y, z in square], [(0, 1, 2), (0, 2, 3)])
    relabel(tiny, os.path.join(out, "huge.safetensors"), 2048, 2048)


if __name__ == "__main__":
    main()

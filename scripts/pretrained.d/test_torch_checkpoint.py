"""Tests of torch_checkpoint.py on checkpoints the tests write themselves.

The legacy and zip files are written with Python's own pickle and a stand-in
`torch` module (so no torch is needed), byte for byte in the layout torch uses;
where torch itself can be imported, `torch.save` writes both formats too and the
reader must return torch's own values.

    python3 -m unittest discover -s scripts/pretrained.d -p 'test_*.py'
"""

import collections
import contextlib
import io
import json
import os
import pickle
import struct
import sys
import tempfile
import types
import unittest
import zipfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_checkpoint as tc  # noqa: E402


class _Storage:
    """A storage to pickle: its stand-in torch class, key and element values."""

    def __init__(self, cls, key, values, fmt, claim=None):
        self.cls, self.key, self.values, self.fmt = cls, key, values, fmt
        self.claim = len(values) if claim is None else claim  # the count its id states

    def raw(self):
        return struct.pack(f"<{len(self.values)}{self.fmt}", *self.values)


class _Tensor:
    def __init__(self, storage, offset, size, stride, build=None):
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride
        self.build = build  # a state for pickle's BUILD opcode after the rebuild

    def __reduce__(self):
        rebuild = sys.modules["torch._utils"]._rebuild_tensor_v2
        args = (self.storage, self.offset, self.size, self.stride, False,
                collections.OrderedDict())
        return (rebuild, args) if self.build is None else (rebuild, args, self.build)


@contextlib.contextmanager
def fake_torch():
    """Stand-in modules `torch` and `torch._utils`, so pickle names their globals."""
    saved = {name: sys.modules.get(name) for name in ("torch", "torch._utils")}
    torch, utils = types.ModuleType("torch"), types.ModuleType("torch._utils")
    for name in ("FloatStorage", "LongStorage"):
        setattr(torch, name, type(name, (), {"__module__": "torch"}))

    def _rebuild_tensor_v2(*args):
        raise AssertionError("never called while writing")

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    torch._utils = utils
    sys.modules.update({"torch": torch, "torch._utils": utils})
    try:
        yield torch
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module


class _Pickler(pickle.Pickler):
    def __init__(self, file, legacy):
        super().__init__(file, protocol=2)
        self.legacy = legacy

    def persistent_id(self, obj):
        if isinstance(obj, _Storage):
            pid = ("storage", obj.cls, obj.key, "cpu", obj.claim)
            return pid + (None,) if self.legacy else pid
        return None


def _dumps(obj, legacy):
    buffer = io.BytesIO()
    _Pickler(buffer, legacy).dump(obj)
    return buffer.getvalue()


def write_legacy(path, state, storages, *, magic=tc.MAGIC, counts=None, tail=b""):
    """A legacy file: five pickles, then per storage its count and raw bytes."""
    with open(path, "wb") as f:
        for obj in (magic, tc.PROTOCOL,
                    {"protocol_version": 1001, "little_endian": True,
                     "type_sizes": {"short": 2, "int": 4, "long": 4}}):
            f.write(pickle.dumps(obj, protocol=2))
        f.write(_dumps(state, legacy=True))
        f.write(pickle.dumps([s.key for s in storages], protocol=2))
        for i, s in enumerate(storages):
            count = len(s.values) if counts is None else counts[i]
            f.write(struct.pack("<q", count) + s.raw())
        f.write(tail)


def write_zip(path, state, storages):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", _dumps(state, legacy=False))
        z.writestr("archive/byteorder", "little")
        for s in storages:
            z.writestr(f"archive/data/{s.key}", s.raw())


def example(torch):
    """Two f32 views of one storage (the second at an offset) and one i64 scalar."""
    weights = _Storage(torch.FloatStorage, "7", [0.5, -1.25, 3.0, 1e-30, 2.0, -0.0, 7.5], "f")
    count = _Storage(torch.LongStorage, "9", [123456789012], "q")
    state = collections.OrderedDict([
        ("module.conv.weight", _Tensor(weights, 0, (2, 1, 1, 2), (2, 2, 2, 1))),
        ("module.conv.bias", _Tensor(weights, 4, (3,), (1,))),
        ("module.norm.num_batches_tracked", _Tensor(count, 0, (), ())),
    ])
    expected = {
        "module.conv.weight": ("F32", [2, 1, 1, 2], struct.pack("<4f", 0.5, -1.25, 3.0, 1e-30)),
        "module.conv.bias": ("F32", [3], struct.pack("<3f", 2.0, -0.0, 7.5)),
        "module.norm.num_batches_tracked": ("I64", [], struct.pack("<q", 123456789012)),
    }
    return state, [weights, count], expected


class Evil:
    """Unpickling this would run a shell command."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class ReaderTest(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()
        self.path = os.path.join(self.dir.name, "checkpoint.pth")

    def tearDown(self):
        self.dir.cleanup()

    def test_legacy_file_reads_exact_values(self):
        with fake_torch() as torch:
            state, storages, expected = example(torch)
            write_legacy(self.path, state, storages)
        self.assertEqual(dict(tc.read(self.path)), expected)

    def test_zip_file_reads_exact_values(self):
        with fake_torch() as torch:
            state, storages, expected = example(torch)
            write_zip(self.path, state, storages)
        self.assertEqual(dict(tc.read(self.path)), expected)

    def test_code_in_the_file_is_refused_not_run(self):
        marker = os.path.join(self.dir.name, "ran")
        with fake_torch() as torch:
            state, storages, _ = example(torch)
            state["module.evil"] = Evil(marker)
            write_legacy(self.path, state, storages)
        with self.assertRaisesRegex(tc.CheckpointError, r"asks for (posix|os|nt)\.system: refused"):
            tc.read(self.path)
        self.assertFalse(os.path.exists(marker))

    def test_damaged_files_are_refused(self):
        cases = {
            "the magic number differs": dict(magic=12345),
            "holds 6 elements, its id says 7": dict(counts=[6, 1]),
            "bytes after the last storage": dict(tail=b"\0"),
        }
        for message, damage in cases.items():
            with self.subTest(message), fake_torch() as torch:
                state, storages, _ = example(torch)
                write_legacy(self.path, state, storages, **damage)
                with self.assertRaisesRegex(tc.CheckpointError, message):
                    tc.read(self.path)
        with open(self.path, "rb") as f:
            data = f.read()
        with open(self.path, "wb") as f:
            f.write(data[:-4])  # the tail byte and 3 of the last storage's 8
        with self.assertRaisesRegex(tc.CheckpointError, "ends inside storage"):
            tc.read(self.path)

    def test_views_past_the_storage_or_strided_are_refused(self):
        for size, stride, message in [((8,), (1,), "8 elements at offset 0 in a storage of 7"),
                                      ((2, 2), (1, 2), "not contiguous")]:
            with self.subTest(message), fake_torch() as torch:
                state, storages, _ = example(torch)
                state["module.conv.weight"] = _Tensor(storages[0], 0, size, stride)
                write_legacy(self.path, state, storages)
                with self.assertRaisesRegex(tc.CheckpointError, message):
                    tc.read(self.path)

    def test_checked_objects_cannot_be_changed_afterwards(self):
        # BUILD after the rebuild: a dict state (into __dict__) and a slot state
        # (setattr), each trying to move the checked view past its storage.
        for build in ({"offset": 100}, (None, {"offset": 100})):
            with self.subTest(build=build), fake_torch() as torch:
                state, storages, _ = example(torch)
                state["module.conv.bias"] = _Tensor(storages[0], 4, (3,), (1,), build=build)
                write_legacy(self.path, state, storages)
                with self.assertRaisesRegex(tc.CheckpointError, "unreadable pickle"):
                    tc.read(self.path)

    def test_sizes_are_checked_before_reading(self):
        with fake_torch() as torch:
            state, storages, _ = example(torch)
            storages[0].claim = 1 << 62
            write_legacy(self.path, state, storages, counts=[1 << 62, 1])
        with self.assertRaisesRegex(tc.CheckpointError, "a storage id with key '7', count"):
            tc.read(self.path)
        with fake_torch() as torch:
            state, storages, _ = example(torch)
            storages[0].claim = 1 << 30  # within the cap, but not in the file
            write_legacy(self.path, state, storages, counts=[1 << 30, 1])
        with self.assertRaisesRegex(tc.CheckpointError, "ends inside storage 7"):
            tc.read(self.path)
        with fake_torch() as torch:
            state, storages, _ = example(torch)
            storages[0].claim = 1 << 30
            write_zip(self.path, state, storages)
        with self.assertRaisesRegex(tc.CheckpointError, "storage 7 holds 28 bytes"):
            tc.read(self.path)

    def test_safetensors_layout(self):
        with fake_torch() as torch:
            state, storages, expected = example(torch)
        out = os.path.join(self.dir.name, "out.safetensors")
        tensors = tc.strip_prefix(expected, "module.")
        tc.write_safetensors(out, tensors, {"source": "test"})
        with open(out, "rb") as f:
            data = f.read()
        (length,) = struct.unpack("<Q", data[:8])
        self.assertEqual(length % 8, 0)
        header = json.loads(data[8:8 + length])
        self.assertEqual(header.pop("__metadata__"), {"source": "test"})
        body = data[8 + length:]
        self.assertEqual(len(body), sum(len(raw) for _, _, raw in expected.values()))
        for name, (dtype, shape, raw) in expected.items():
            entry = header[name[len("module."):]]
            begin, end = entry["data_offsets"]
            self.assertEqual((entry["dtype"], entry["shape"], body[begin:end]), (dtype, shape, raw))
        with self.assertRaisesRegex(tc.CheckpointError, "lack the prefix"):
            tc.strip_prefix(expected, "cnet.")

    def test_command_line_fails_with_one_message(self):
        with open(self.path, "wb") as f:
            f.write(b"not a checkpoint")
        out = os.path.join(self.dir.name, "out.safetensors")
        with contextlib.redirect_stderr(io.StringIO()) as err:
            self.assertEqual(tc.main([self.path, out]), 1)
        self.assertIn("error:", err.getvalue())
        self.assertFalse(os.path.exists(out))


def _import_torch():
    try:
        import torch
        return torch
    except Exception:  # not installed, or installed without its dependencies
        return None


TORCH = _import_torch()


@unittest.skipIf(TORCH is None, "torch cannot be imported here")
class TorchWrittenTest(unittest.TestCase):
    """Files written by torch.save itself, both formats, read back to torch's values."""

    def test_both_formats(self):
        torch = TORCH
        generator = torch.Generator().manual_seed(5)
        state = collections.OrderedDict([
            ("module.a.weight", torch.randn(4, 3, 3, 3, generator=generator)),
            ("module.a.bias", torch.randn(4, generator=generator)),
            ("module.bn.num_batches_tracked", torch.tensor(17)),
        ])
        state["module.a.half"] = state["module.a.weight"][2:]  # a view at an offset
        with tempfile.TemporaryDirectory() as tmp:
            for legacy in (True, False):
                path = os.path.join(tmp, f"legacy-{legacy}.pth")
                torch.save(state, path, _use_new_zipfile_serialization=not legacy)
                got = tc.read(path)
                for name, tensor in state.items():
                    dtype, shape, raw = got[name]
                    fmt = {"F32": "f", "I64": "q"}[dtype]
                    values = list(struct.unpack(f"<{len(raw) // struct.calcsize(fmt)}{fmt}", raw))
                    self.assertEqual(shape, list(tensor.shape))
                    self.assertEqual(values, tensor.flatten().tolist())


if __name__ == "__main__":
    unittest.main()

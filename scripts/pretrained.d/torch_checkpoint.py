#!/usr/bin/env python3
"""Reads a PyTorch checkpoint without running any of its code, and writes its
tensors as safetensors.

Two formats are read. The zip format of torch >= 1.6 (RAFT's large checkpoints)
holds one pickle, PREFIX/data.pkl, whose storages are persistent ids
``('storage', torch.FloatStorage, key, location, element_count)`` with their raw
little-endian bytes in PREFIX/data/KEY. The legacy format (pre-1.6, RAFT-small's
checkpoint; ``torch.load(weights_only=True)`` refuses it) is five pickles and then
the raw storages:

1. the magic number 0x1950a86a20f9469cfc6c (a pickled int);
2. the protocol version, 1001;
3. the system info, a dict: ``little_endian`` (must be True here), ``type_sizes``;
4. the object, here a state dict: an ``OrderedDict`` of name -> tensor, each tensor
   pickled as ``torch._utils._rebuild_tensor_v2(storage, offset, size, stride,
   requires_grad, backward_hooks)`` whose storage is a *persistent id*, the tuple
   ``('storage', torch.FloatStorage, key, location, element_count, None)``;
5. the list of storage keys, in the order the storages follow;

then, per key, an 8-byte little-endian element count and the elements, raw
little-endian (f32 for FloatStorage).

Unpickling runs whatever callables the stream names, so ``torch.load`` on a file
from elsewhere can execute code. This reader cannot: ``find_class`` answers only an
allow-list of eleven names (``OrderedDict``, ``_rebuild_tensor_v2`` and the nine
storage types below), each mapped to a stand-in of this file that only records
(and checks) its arguments; any other global, including every builtin, is refused
with ``CheckpointError`` naming it. The stand-ins are immutable, so the BUILD
opcode cannot alter one after its check; sizes are checked against the bytes the
file holds before anything is read, and every tensor again before its bytes are
cut. Persistent ids must have the shape above. The
tensors must be contiguous (row-major strides), which every RAFT checkpoint is.

Output: safetensors (an 8-byte little-endian header length, a JSON header of
``{name: {dtype, shape, data_offsets}}`` padded with spaces to a multiple of 8,
then the data), tensors in name order, optionally with a name prefix removed
(``module.`` for checkpoints saved from ``nn.DataParallel``).

    python3 torch_checkpoint.py IN.pth OUT.safetensors [--strip-prefix module.]
    python3 torch_checkpoint.py IN.pth --list
"""

import argparse
import collections
import hashlib
import io
import json
import os
import pickle
import struct
import sys
import zipfile

MAGIC = 0x1950A86A20F9469CFC6C
PROTOCOL = 1001


class CheckpointError(Exception):
    """The file is not a torch checkpoint this reader accepts."""


# The stand-ins are immutable tuples (no `__dict__`, read-only fields), so the
# pickle's BUILD opcode cannot change one after it was checked: BUILD on them
# fails, and the reader reports an unreadable file.


class StorageType(collections.namedtuple("StorageType", "name dtype size")):
    """Stand-in for a torch storage class: its safetensors dtype and element size."""

    __slots__ = ()

    def __repr__(self):
        return f"torch.{self.name}"


STORAGE_TYPES = {
    name: StorageType(name, dtype, size)
    for name, dtype, size in [
        ("FloatStorage", "F32", 4),
        ("DoubleStorage", "F64", 8),
        ("HalfStorage", "F16", 2),
        ("LongStorage", "I64", 8),
        ("IntStorage", "I32", 4),
        ("ShortStorage", "I16", 2),
        ("CharStorage", "I8", 1),
        ("ByteStorage", "U8", 1),
        ("BoolStorage", "BOOL", 1),
    ]
}

# Largest rank and element count a tensor may claim (caps the work on a crafted file).
MAX_RANK = 8
MAX_ELEMENTS = 1 << 36


class StorageRef(collections.namedtuple("StorageRef", "key type count")):
    """A storage named by a persistent id: key, element type, element count."""

    __slots__ = ()


class TensorRef(collections.namedtuple("TensorRef", "storage offset size stride")):
    """A tensor as `_rebuild_tensor_v2` describes it: a view of a storage."""

    __slots__ = ()

    @property
    def count(self):
        n = 1
        for s in self.size:
            n *= s
        return n


def check_tensor(t):
    """Raises CheckpointError unless `t` is a contiguous view inside its storage."""
    if not isinstance(t, TensorRef) or not isinstance(t.storage, StorageRef):
        raise CheckpointError("a tensor whose storage is not a persistent storage id")
    size, stride, offset = t.size, t.stride, t.offset
    ints = lambda v: isinstance(v, tuple) and all(type(x) is int and 0 <= x < MAX_ELEMENTS for x in v)
    if not (type(offset) is int and 0 <= offset < MAX_ELEMENTS and ints(size) and ints(stride)):
        raise CheckpointError(f"a tensor with offset {offset!r}, size {size!r}, stride {stride!r}")
    if len(size) != len(stride) or len(size) > MAX_RANK:
        raise CheckpointError(f"a tensor of {len(size)} dimensions with {len(stride)} strides")
    if t.count > MAX_ELEMENTS:
        raise CheckpointError(f"a tensor of {t.count} elements (at most {MAX_ELEMENTS} are read)")
    expected, step = [], 1
    for s in reversed(size):
        expected.insert(0, step)
        step *= s
    if t.count > 1 and any(s != e for s, e, n in zip(stride, expected, size) if n > 1):
        raise CheckpointError(f"a tensor of size {size} with strides {stride}: not contiguous")
    if offset + t.count > t.storage.count:
        raise CheckpointError(
            f"a tensor of {t.count} elements at offset {offset} in a storage of {t.storage.count}"
        )


class _Rebuild(tuple):
    """Stand-in for torch._utils._rebuild_tensor_v2: checks and records its arguments."""

    __slots__ = ()

    def __call__(self, storage, offset, size, stride, requires_grad=False, hooks=None,
                 metadata=None):
        tensor = TensorRef(storage, offset, tuple(size) if isinstance(size, tuple) else size,
                           tuple(stride) if isinstance(stride, tuple) else stride)
        check_tensor(tensor)
        return tensor


# The allow-list: eleven names, each mapped to a stand-in of this file (the
# ordered dict is Python's own; the state dict is copied out of it by class
# methods, so attributes a BUILD plants on the instance are never used).
ALLOWED = {("collections", "OrderedDict"): collections.OrderedDict,
           ("torch._utils", "_rebuild_tensor_v2"): _Rebuild()}
ALLOWED.update({("torch", name): t for name, t in STORAGE_TYPES.items()})


class _Unpickler(pickle.Unpickler):
    """An unpickler that resolves only the allow-list and storage persistent ids."""

    def __init__(self, file):
        super().__init__(file)
        self.storages = {}

    def find_class(self, module, name):
        try:
            return ALLOWED[(module, name)]
        except KeyError:
            raise CheckpointError(
                f"the file asks for {module}.{name}: refused (only tensors, storages and "
                "ordered dicts are read)"
            ) from None

    def persistent_load(self, pid):
        # legacy: (..., count, view_metadata); zip format: (..., count)
        if not (isinstance(pid, tuple) and len(pid) in (5, 6) and pid[0] == "storage"):
            raise CheckpointError(f"a persistent id that is not a storage: {pid!r}")
        _, storage_type, key, _location, count = pid[:5]
        view = pid[5] if len(pid) == 6 else None
        if not any(storage_type is t for t in STORAGE_TYPES.values()):
            raise CheckpointError(f"a storage of unknown type {storage_type!r}")
        if not (type(key) is str and type(count) is int and 0 <= count <= MAX_ELEMENTS
                and view is None):
            raise CheckpointError(f"a storage id with key {key!r}, count {count!r}, view {view!r}")
        ref = self.storages.get(key)
        if ref is None:
            ref = self.storages[key] = StorageRef(key, storage_type, count)
        elif ref.type is not storage_type or ref.count != count:
            raise CheckpointError(f"storage {key} named twice with different types or sizes")
        return ref


def read(path):
    """Reads a checkpoint, legacy or zip format: OrderedDict name -> (dtype, shape, bytes).
    Raises CheckpointError (or OSError when the file cannot be opened)."""
    try:
        if zipfile.is_zipfile(path):
            return _read_zip(path)
        with open(path, "rb") as f:
            return _read_legacy(f)
    except (zipfile.BadZipFile, NotImplementedError, RuntimeError, ValueError) as error:
        raise CheckpointError(f"unreadable archive: {error}") from None


def _tensors(state, data):
    """name -> (dtype, shape, bytes) from the unpickled state dict and storage bytes,
    every tensor checked again (nothing in the pickle can change what was checked,
    but the check is cheap and this is the one place the bytes are cut)."""
    if type(state) not in (dict, collections.OrderedDict):
        raise CheckpointError("the object is not a state dict of name -> tensor")
    out = collections.OrderedDict()
    for name, t in dict.items(state):
        if type(name) is not str:
            raise CheckpointError(f"a state dict entry named {name!r}")
        check_tensor(t)
        size = t.storage.type.size
        raw = data.get(t.storage.key)
        if raw is None or len(raw) != t.storage.count * size:
            raise CheckpointError(f"tensor {name}: its storage {t.storage.key!r} was not read")
        out[name] = (t.storage.type.dtype, list(t.size), raw[t.offset * size:(t.offset + t.count) * size])
    return out


def _read_zip(path):
    """The zip format of torch >= 1.6: PREFIX/data.pkl, storages in PREFIX/data/KEY."""
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        pickles = [n for n in names if n.endswith("/data.pkl") and n.count("/") == 1]
        if len(pickles) != 1:
            raise CheckpointError("a zip file without exactly one PREFIX/data.pkl")
        prefix = pickles[0][: -len("data.pkl")]
        if prefix + "byteorder" in names and archive.read(prefix + "byteorder") != b"little":
            raise CheckpointError("only little-endian files are read")
        unpickler = _Unpickler(io.BytesIO(archive.read(pickles[0])))
        try:
            state = unpickler.load()
        except CheckpointError:
            raise
        except Exception as error:
            raise CheckpointError(f"unreadable data.pkl: {error}") from None
        data = {}
        for key, ref in unpickler.storages.items():
            entry = prefix + "data/" + key
            if entry not in names:
                raise CheckpointError(f"storage {key} is missing from the archive")
            if archive.getinfo(entry).file_size != ref.count * ref.type.size:
                raise CheckpointError(f"storage {key} holds {archive.getinfo(entry).file_size} "
                                      f"bytes, its id says {ref.count} elements of {ref.type.size}")
            raw = archive.read(entry)
            if len(raw) != ref.count * ref.type.size:
                raise CheckpointError(f"storage {key} holds {len(raw)} bytes, its id says "
                                        f"{ref.count} elements of {ref.type.size}")
            data[key] = raw
    return _tensors(state, data)


def _read_legacy(f):
    def load():
        try:
            return unpickler.load()
        except CheckpointError:
            raise
        except Exception as error:  # truncated or corrupt pickle
            raise CheckpointError(f"unreadable pickle near byte {f.tell()}: {error}") from None

    unpickler = _Unpickler(f)
    if load() != MAGIC:
        raise CheckpointError("not a legacy torch file (the magic number differs)")
    if load() != PROTOCOL:
        raise CheckpointError(f"legacy protocol version other than {PROTOCOL}")
    info = load()
    if not (isinstance(info, dict) and info.get("little_endian") is True):
        raise CheckpointError(f"system info {info!r}: only little-endian files are read")
    state = load()
    keys = load()
    if not (isinstance(keys, list) and sorted(keys) == sorted(unpickler.storages)):
        raise CheckpointError("the storage key list does not match the storages the tensors use")
    data = {}
    for key in keys:
        ref = unpickler.storages[key]
        header = f.read(8)
        if len(header) != 8:
            raise CheckpointError(f"the file ends before storage {key}")
        (count,) = struct.unpack("<q", header)
        if count != ref.count:
            raise CheckpointError(f"storage {key} holds {count} elements, its id says {ref.count}")
        left = os.fstat(f.fileno()).st_size - f.tell()
        if count * ref.type.size > left:
            raise CheckpointError(f"the file ends inside storage {key}")
        raw = f.read(count * ref.type.size)
        if len(raw) != count * ref.type.size:
            raise CheckpointError(f"the file ends inside storage {key}")
        data[key] = raw
    if f.read(1):
        raise CheckpointError("bytes after the last storage")
    return _tensors(state, data)


def write_safetensors(path, tensors, metadata=None):
    """Writes name -> (dtype, shape, bytes) as a safetensors file, names in order."""
    header, offset = {}, 0
    for name in sorted(tensors):
        dtype, shape, raw = tensors[name]
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + len(raw)]}
        offset += len(raw)
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    tmp = path + ".partial"
    try:
        with open(tmp, "wb") as f:
            f.write(struct.pack("<Q", len(text)))
            f.write(text)
            for name in sorted(tensors):
                f.write(tensors[name][2])
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def strip_prefix(tensors, prefix):
    """Removes `prefix` from every name; every name must carry it."""
    if not prefix:
        return tensors
    missing = [n for n in tensors if not n.startswith(prefix)]
    if missing:
        raise CheckpointError(f"{len(missing)} names lack the prefix {prefix!r}, e.g. {missing[0]}")
    return collections.OrderedDict((n[len(prefix):], v) for n, v in tensors.items())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input")
    parser.add_argument("output", nargs="?")
    parser.add_argument("--strip-prefix", default="")
    parser.add_argument("--list", action="store_true", help="print names, dtypes and shapes")
    args = parser.parse_args(argv)
    try:
        tensors = strip_prefix(read(args.input), args.strip_prefix)
    except (CheckpointError, OSError) as error:
        print(f"error: {args.input}: {error}", file=sys.stderr)
        return 1
    sizes = {t.dtype: t.size for t in STORAGE_TYPES.values()}
    count = sum(len(raw) // sizes[dtype] for dtype, _, raw in tensors.values())
    if args.list or not args.output:
        for name, (dtype, shape, _) in tensors.items():
            print(f"{name}\t{dtype}\t{shape}")
    if args.output:
        try:
            with open(args.input, "rb") as f:
                digest = hashlib.sha256(f.read()).hexdigest()
            write_safetensors(args.output, tensors, {
                "source_sha256": digest,
                "converted_by": "corrdepth scripts/pretrained.d/torch_checkpoint.py"})
        except OSError as error:
            print(f"error: cannot write {args.output}: {error}", file=sys.stderr)
            return 1
    print(f"{len(tensors)} tensors, {count} elements", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

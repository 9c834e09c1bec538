#!/usr/bin/env python3
"""Build a PyTorch-format MADiff checkpoint fixture from the golden safetensors file.

torch is not available here, so this script writes the zip + pickle layout that ``torch.save``
has used by default since PyTorch 1.6, using only the Python standard library:

* a zip archive with stored (uncompressed) entries, each entry's data 64-byte aligned via a
  padding extra field (as PyTorch's writer does);
* ``archive/data.pkl``: the checkpoint dict pickled with protocol 2, tensors reduced as
  ``torch._utils._rebuild_tensor_v2(storage, storage_offset, size, stride, False,
  OrderedDict())`` with persistent ids ``('storage', torch.FloatStorage, key, 'cpu', numel)``;
* ``archive/byteorder`` = ``little``, ``archive/data/<key>`` the raw little-endian storages, and
  ``archive/version`` = ``3\\n``.

The checkpoint dict mimics an official MADiff ``.pth.tar``: keys ``epoch``,
``<module>_state_dict`` for the six modules and ``optimizer``. State dicts are OrderedDicts
carrying a ``_metadata`` attribute, like ``nn.Module.state_dict()``. Half of the modules get
DDP-style ``module.`` prefixes, and ``model_denoise_state_dict`` also holds the int64 buffer
``module.position_ids`` of shape (1, 1000).

Usage: python3 scripts/make_pth_fixture.py [GOLDEN.safetensors] [OUT.pth.tar]
The defaults are the repository's ``golden/madiff_small.safetensors`` and
``crates/madiff-model/tests/fixtures/madiff_small.pth.tar``. Two small broken variants are
written beside OUT for the loader's error tests: ``<stem>_missing_module.pth.tar`` (only
``epoch``, ``pre_encoder_state_dict`` and ``optimizer``) and ``<stem>_short_storage.pth.tar``
(the same, with the storage of ``feat_embed.0.bias`` cut to half its elements). It also writes
``crates/madiff-data/tests/fixtures/legacy_small.pth``, a small file in the legacy (pre-1.6)
``torch.save`` format with strided views and half, long and float storages. The output is
deterministic.
"""

import collections
import io
import json
import os
import pickle
import struct
import sys
import types
import zipfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_GOLDEN = os.path.join(REPO, "golden", "madiff_small.safetensors")
DEFAULT_OUT = os.path.join(REPO, "crates", "madiff-model", "tests", "fixtures", "madiff_small.pth.tar")

# Checkpoint modules in the order of the official checkpoint dict, and whether each one's
# state-dict names carry the DDP `module.` prefix in the fixture.
MODULES = [
    ("pre_encoder", True),
    ("model_denoise", True),
    ("post_encoder", False),
    ("motion_encoder", True),
    ("loc_encoder", False),
    ("glip_encoder", False),
]
ARCHIVE = "archive"
ALIGN = 64


# --- fake torch objects, just enough for pickle to emit torch's globals -----------------------

def _make_fake_torch():
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad, backward_hooks):
        raise RuntimeError("fake torch: never called")

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2

    classes = {}
    for name in ("FloatStorage", "LongStorage", "HalfStorage"):
        cls = type(name, (), {"__module__": "torch", "__qualname__": name})
        setattr(torch, name, cls)
        classes[name] = cls
    torch._utils = utils
    sys.modules.setdefault("torch", torch)
    sys.modules.setdefault("torch._utils", utils)
    if sys.modules["torch"] is not torch:
        raise SystemExit("a real `torch` module is already imported; run without torch")
    return torch, utils


TORCH, TORCH_UTILS = _make_fake_torch()


class FakeStorage:
    """A typed storage: pickled only through its persistent id."""

    def __init__(self, key, storage_cls, numel, data):
        self.key = key
        self.storage_cls = storage_cls
        self.numel = numel
        self.data = data


class FakeTensor:
    """A tensor over a storage (contiguous unless `stride` is given), reduced the way
    torch.Tensor is."""

    def __init__(self, storage, shape, offset=0, stride=None):
        self.storage = storage
        self.shape = tuple(shape)
        self.offset = offset
        self.stride = stride

    def __reduce_ex__(self, protocol):
        stride = []
        acc = 1
        for d in reversed(self.shape):
            stride.append(acc)
            acc *= d
        stride = tuple(self.stride) if self.stride is not None else tuple(reversed(stride))
        return (
            TORCH_UTILS._rebuild_tensor_v2,
            (self.storage, self.offset, self.shape, stride, False, collections.OrderedDict()),
        )


class TorchLikePickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, FakeStorage):
            return ("storage", obj.storage_cls, obj.key, "cpu", obj.numel)
        return None


# --- golden file ---------------------------------------------------------------------------------

def read_safetensors(path):
    with open(path, "rb") as f:
        raw = f.read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n].decode("utf-8"))
    data = raw[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        begin, end = info["data_offsets"]
        out[name] = (info["dtype"], info["shape"], data[begin:end])
    return out


# --- checkpoint ---------------------------------------------------------------------------------

def build_checkpoint(golden, modules=MODULES, short_storage=None):
    """The checkpoint dict and its storages, for `modules` (name, DDP prefix?) in order.

    `short_storage` names one golden tensor whose storage is cut to half its elements (a broken
    file whose tensor reaches past the end of its storage).
    """
    counter = [0]
    storages = []

    def new_tensor(storage_cls, shape, data):
        numel = 1
        for d in shape:
            numel *= d
        key = str(counter[0])
        counter[0] += 1
        st = FakeStorage(key, storage_cls, numel, data)
        storages.append(st)
        return FakeTensor(st, shape)

    # torch.save(dict(...)) in the official training script: a plain dict at the top level.
    ckpt = {}
    ckpt["epoch"] = 100
    n_params = 0
    for module, ddp in modules:
        prefix = module + "."
        names = sorted(n for n in golden if n.startswith(prefix))
        if not names:
            raise SystemExit(f"golden file has no tensors for module {module}")
        sd = collections.OrderedDict()
        lead = "module." if ddp else ""
        if module == "model_denoise":
            ids = b"".join(struct.pack("<q", i) for i in range(1000))
            sd[lead + "position_ids"] = new_tensor(TORCH.LongStorage, (1, 1000), ids)
        submodules = {""}
        for name in names:
            dtype, shape, data = golden[name]
            if dtype != "F32":
                raise SystemExit(f"{name}: dtype {dtype}, expected F32")
            local = lead + name[len(prefix) :]
            if name == short_storage:
                # Storage of half the elements, tensor still of the full shape.
                tensor = new_tensor(TORCH.FloatStorage, shape, data[: len(data) // 2])
                tensor.storage.numel //= 2
                sd[local] = tensor
            else:
                sd[local] = new_tensor(TORCH.FloatStorage, shape, data)
            parts = local.split(".")[:-1]
            for i in range(1, len(parts) + 1):
                submodules.add(".".join(parts[:i]))
            n_params += 1
        meta = collections.OrderedDict((s, {"version": 1}) for s in sorted(submodules))
        sd._metadata = meta
        ckpt[module + "_state_dict"] = sd
    ckpt["optimizer"] = {
        "state": {},
        "param_groups": [
            {
                "lr": 0.0001,
                "betas": (0.9, 0.999),
                "eps": 1e-08,
                "weight_decay": 0,
                "amsgrad": False,
                "foreach": None,
                "maximize": False,
                "capturable": False,
                "differentiable": False,
                "fused": None,
                "params": list(range(n_params)),
            }
        ],
    }
    return ckpt, storages


def zip_entry(zf, name, data):
    """Writes a stored entry whose data starts at a 64-byte boundary (like PyTorch's writer)."""
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_STORED
    info.create_system = 0
    info.external_attr = 0o600 << 16
    offset = zf.fp.tell()
    header = 30 + len(name.encode("utf-8"))
    pad = (-(offset + header + 4)) % ALIGN
    info.extra = b"FB" + struct.pack("<H", pad) + b"Z" * pad
    zf.writestr(info, data)


def write_pth(out_path, ckpt, storages):
    """Writes `ckpt` in torch.save's zip format (atomically: temp file, fsync, rename)."""
    buf = io.BytesIO()
    TorchLikePickler(buf, protocol=2).dump(ckpt)
    pkl = buf.getvalue()

    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    tmp = out_path + ".tmp"
    with open(tmp, "wb") as f:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED, allowZip64=False) as zf:
            zip_entry(zf, f"{ARCHIVE}/data.pkl", pkl)
            zip_entry(zf, f"{ARCHIVE}/byteorder", b"little")
            for st in storages:
                zip_entry(zf, f"{ARCHIVE}/data/{st.key}", st.data)
            zip_entry(zf, f"{ARCHIVE}/version", b"3\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out_path)
    print(f"wrote {out_path}: {len(storages)} storages, {os.path.getsize(out_path)} bytes")


def write_legacy_pth(out_path):
    """A small checkpoint in torch.save's legacy (pre-1.6) format: the magic number, protocol
    1001 and system info pickles, the object with persistent storage ids, the storage keys, then
    each storage as an i64 element count and its raw little-endian elements. The state dict holds
    a contiguous (2, 3) float tensor `w` (0..5), its transpose `wt` (a strided view of the same
    storage), `tail` (offset 4, two elements), a long `n` = [7] and a half `h` = [1, -2]."""
    floats = FakeStorage("140001", TORCH.FloatStorage, 6, struct.pack("<6f", *range(6)))
    longs = FakeStorage("140002", TORCH.LongStorage, 1, struct.pack("<q", 7))
    halves = FakeStorage("140003", TORCH.HalfStorage, 2, bytes.fromhex("003c00c0"))
    sd = collections.OrderedDict()
    sd["w"] = FakeTensor(floats, (2, 3))
    sd["wt"] = FakeTensor(floats, (3, 2), stride=(1, 3))
    sd["tail"] = FakeTensor(floats, (2,), offset=4)
    sd["n"] = FakeTensor(longs, (1,))
    sd["h"] = FakeTensor(halves, (2,))
    buf = io.BytesIO()
    for obj in (0x1950A86A20F9469CFC6C, 1001, {"protocol_version": 1001, "little_endian": True,
                                               "type_sizes": {"short": 2, "int": 4, "long": 4}}):
        pickle.dump(obj, buf, protocol=2)
    TorchLikePickler(buf, protocol=2).dump({"epoch": 3, "state_dict": sd})
    keys = [floats, longs, halves]
    pickle.dump([st.key for st in keys], buf, protocol=2)
    for st in keys:
        buf.write(struct.pack("<q", st.numel))
        buf.write(st.data)
    tmp = out_path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(buf.getvalue())
    os.replace(tmp, out_path)
    print(f"wrote {out_path}: legacy format, {len(keys)} storages")


def main(argv):
    golden_path = argv[1] if len(argv) > 1 else DEFAULT_GOLDEN
    out_path = argv[2] if len(argv) > 2 else DEFAULT_OUT
    golden = read_safetensors(golden_path)
    write_pth(out_path, *build_checkpoint(golden))

    # Two small broken variants beside it, for the loader's error tests: only the pre_encoder
    # state dict (the other five keys missing), and the same with a storage cut short.
    stem = out_path[: -len(".pth.tar")] if out_path.endswith(".pth.tar") else out_path
    only_pre = [("pre_encoder", True)]
    write_pth(stem + "_missing_module.pth.tar", *build_checkpoint(golden, only_pre))
    write_pth(
        stem + "_short_storage.pth.tar",
        *build_checkpoint(golden, only_pre, short_storage="pre_encoder.feat_embed.0.bias"),
    )
    write_legacy_pth(os.path.join(REPO, "crates", "madiff-data", "tests", "fixtures", "legacy_small.pth"))


if __name__ == "__main__":
    main(sys.argv)

#!/usr/bin/env python3
"""Moves weights between an official MADiff checkpoint (``checkpoint_N.pth.tar``, the dict the
official TrainLoop saves: ``epoch``, ``<module>_state_dict`` for six modules, ``optimizer``)
and a madiff checkpoint (safetensors; tensors named ``<module>.<state-dict name>``, the
experiment in the metadata).

    official-to-madiff PTH TEMPLATE OUT  # OUT: PTH's weights with TEMPLATE's configuration
    madiff-to-official SAFETENSORS OUT   # OUT: a .pth.tar the official TrainLoop resumes from

TEMPLATE is a madiff checkpoint of the same experiment (the same sizes); every tensor name and
shape must agree, or nothing is written. Needs torch (the yardstick's venv).
"""

import json
import os
import struct
import sys

import numpy as np

MODULES = ["pre_encoder", "model_denoise", "post_encoder", "motion_encoder", "loc_encoder", "glip_encoder"]
# The official denoiser's non-learned buffer (arange(1000)), not a parameter of madiff's.
BUFFERS = {"model_denoise.position_ids"}


def read_safetensors(path):
    """(tensors as float32 arrays by name, metadata dict)."""
    with open(path, "rb") as f:
        raw = f.read()
    if len(raw) < 8:
        raise ValueError(f"{path}: not a safetensors file (too short)")
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {}) or {}
    data = raw[8 + n :]
    out = {}
    for name, h in header.items():
        if h["dtype"] != "F32":
            raise ValueError(f"{path}: {name}: dtype {h['dtype']}, expected F32")
        a, b = h["data_offsets"]
        out[name] = np.frombuffer(data[a:b], dtype="<f4").reshape(h["shape"]).copy()
    return out, meta


def write_safetensors(path, tensors, meta):
    """Writes `tensors` (name → float32 array) with `meta`, through a temporary file."""
    header, blobs, off = {}, [], 0
    for name in sorted(tensors):
        b = np.ascontiguousarray(tensors[name], dtype="<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(tensors[name].shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    header["__metadata__"] = meta
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)
    os.replace(tmp, path)


def official_tensors(pth):
    """The six modules' weights of an official checkpoint, named `<module>.<name>` (DDP's
    `module.` dropped), and its epoch."""
    import torch

    ck = torch.load(pth, map_location="cpu", weights_only=False)
    out = {}
    for m in MODULES:
        key = f"{m}_state_dict"
        if key not in ck:
            raise ValueError(f"{pth}: no {key}: not an official MADiff checkpoint")
        for k, v in ck[key].items():
            name = f"{m}.{k[len('module.'):] if k.startswith('module.') else k}"
            if name in BUFFERS:
                continue
            out[name] = v.detach().to(torch.float32).numpy()
    return out, ck.get("epoch")


def official_to_madiff(pth, template, out_path):
    theirs, epoch = official_tensors(pth)
    ours, meta = read_safetensors(template)
    only_theirs, only_ours = sorted(set(theirs) - set(ours)), sorted(set(ours) - set(theirs))
    if only_theirs or only_ours:
        raise ValueError(
            f"{pth} and {template} name different tensors: only in the official file {only_theirs[:5]}, "
            f"only in the madiff file {only_ours[:5]}"
        )
    bad = [(n, theirs[n].shape, ours[n].shape) for n in ours if theirs[n].shape != ours[n].shape]
    if bad:
        raise ValueError(f"{pth}: shapes differ from {template}: {bad[:5]}")
    meta = dict(meta)
    meta["epoch"] = str(epoch)
    meta["source"] = os.path.abspath(pth)
    write_safetensors(out_path, theirs, meta)
    return len(theirs)


def madiff_to_official(safetensors, out_path):
    import torch

    ours, meta = read_safetensors(safetensors)
    ck = {"epoch": int(meta.get("epoch", 0))}
    for m in MODULES:
        sd = {}
        for name, a in ours.items():
            if name.startswith(m + "."):
                sd["module." + name[len(m) + 1 :]] = torch.from_numpy(a.copy())
        if not sd:
            raise ValueError(f"{safetensors}: no {m}.* tensors: not a madiff MADiff checkpoint")
        if m == "model_denoise":
            sd["module.position_ids"] = torch.arange(1000).expand((1, -1)).clone()
        ck[f"{m}_state_dict"] = sd
    unused = [n for n in ours if not any(n.startswith(m + ".") for m in MODULES)]
    if unused:
        raise ValueError(f"{safetensors}: tensors the official modules do not have: {unused[:5]}")
    tmp = out_path + ".tmp"
    torch.save(ck, tmp)
    os.replace(tmp, out_path)
    return sum(len(ck[f"{m}_state_dict"]) for m in MODULES)


def main(argv):
    if len(argv) == 4 and argv[0] == "official-to-madiff":
        n = official_to_madiff(*argv[1:])
    elif len(argv) == 3 and argv[0] == "madiff-to-official":
        n = madiff_to_official(*argv[1:])
    else:
        sys.stderr.write(__doc__)
        return 2
    sys.stderr.write(f"{argv[-1]}: {n} tensors\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

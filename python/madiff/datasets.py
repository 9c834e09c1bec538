"""Dataset splits through madiff's adapters (EgoPAT3D-DT, H2O-PT, EK55, EK100, EGTEA, the
synthetic worlds of ``madiff synth``, a user's clip folder), each clip a dict of NumPy arrays.

A clip dict holds:

===================  =========================================================
``id``               str
``points``           (n, 2) float32, normalised ``[0, 1]`` waypoints, past then future
``point_valid``      (n,) bool, which points carry ground truth
``n_obs``            int, observed points
``past``/``future``  (n_obs, 2) / (n − n_obs, 2) float32
``future_valid``     (n − n_obs,) bool
``frame_ids``        (n,) uint32
``homographies``     (n, 3, 3) float64, frame → canvas (pixels), or None
``frame_size``       (w, h)
``canvas``           ``"first"``, ``"last"`` or ``"local"``
``hand``             ``"left"``, ``"right"`` or None
``affordance``       (m, 2) float32 contact points
``verb``             str or None
``frames``           list of image paths, ``{"video", "frames"}`` or None
``features``         ``{"path", "rows"}`` of a ``.npy`` of maps, or None
===================  =========================================================

A PyTorch ``Dataset`` wraps a split in three lines::

    class Clips(torch.utils.data.Dataset):
        def __init__(self, root, split): self.clips = madiff.datasets.load("synth", root, split)
        def __len__(self): return len(self.clips)
        def __getitem__(self, i): return self.clips[i]
"""

from __future__ import annotations

import os
from typing import Any, Dict, Iterator, Union, overload

from . import _madiff

__all__ = ["Split", "load"]


class Split:
    """The clips of one split: a sequence (``len``, indexing, iteration) of clip dicts, each
    converted from the loaded split when it is accessed."""

    def __init__(self, inner: Any, format: str, root: str, split: str) -> None:
        self._inner = inner
        self.format = format
        self.root = root
        self.split = split

    def __len__(self) -> int:
        return len(self._inner)

    @overload
    def __getitem__(self, index: int) -> Dict[str, Any]: ...
    @overload
    def __getitem__(self, index: slice) -> list: ...
    def __getitem__(self, index: Union[int, slice]) -> Any:
        if isinstance(index, slice):
            return [self._inner[i] for i in range(*index.indices(len(self)))]
        return self._inner[int(index)]

    def __iter__(self) -> Iterator[Dict[str, Any]]:
        for i in range(len(self)):
            yield self._inner[i]

    def __repr__(self) -> str:
        return f"Split(format={self.format!r}, root={self.root!r}, split={self.split!r}, clips={len(self)})"


def load(format: str, root: Union[str, "os.PathLike[str]"], split: str = "test") -> Split:
    """The clips of ``split`` (``train``, ``val``, ``test``, ``test_unseen``) of the dataset at
    ``root`` in ``format`` (``egopat3d``, ``h2o``, ``ek100``, ``ek55``, ``egtea``, ``synth``,
    ``user``, or ``auto``: ``synth`` where ``root/synth_manifest.json`` exists, else
    ``egopat3d``), as ``madiff eval --format --split`` reads them."""
    r = os.fspath(root)
    return Split(_madiff.load_split(format, r, split), format, r, split)

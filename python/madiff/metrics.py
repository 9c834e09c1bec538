"""The metrics of ``madiff eval`` on NumPy arrays.

Displacement metrics score each trajectory set with the very function ``madiff eval`` uses,
so the protocol, the reduction over samples and the compat flags give the same values:

- ``protocol="usst"`` (EgoPAT3D-DT, H2O-PT, MADiff): per-clip ADE over the future waypoints
  and FDE at the last one, in normalised coordinates, averaged over clips.
- ``protocol="ek"`` (EK55, EK100, EGTEA): a future point counts when its ground truth lies in
  ``[0, 1)²`` (and ``valid`` marks it); WDE is defined here only.
- ``reduction``: ``"mean"`` over the K samples (the peers' convention) or ``"best_of_k"``.
- ``compat``: ``"oct-swap"`` (OCT's swapped ADE/FDE, EK protocol), ``"usst-concat"`` (USST's
  concatenated ADE and single-point FDE, USST protocol).

Hotspot metrics take 32×32 maps, or points that make them: predicted points (each sample's
interaction point) are splatted with σ = 3, ground-truth contact points with OpenCV's default σ.

Shapes: ``pred`` (F, 2) or (K, F, 2) for one clip against ``truth`` (F, 2); (N, F, 2) or
(N, K, F, 2) for N clips against ``truth`` (N, F, 2).
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np

from . import _madiff
from . import InvalidInputError, _array

__all__ = ["ade_fde", "wde", "sim", "auc_j", "nss", "hotspot_scores", "heatmap"]


def _shaped(pred: Any, truth: Any, valid: Any) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    p = _array("pred", pred, np.float32)
    t = _array("truth", truth, np.float32)
    if t.ndim == 2:
        if p.ndim == 2:
            p = p[None, None]
        elif p.ndim == 3:
            p = p[None]
        else:
            raise InvalidInputError(f"pred: shape {list(p.shape)}, expected (F, 2) or (K, F, 2) for a (F, 2) truth")
        t = t[None]
    elif t.ndim == 3:
        if p.ndim == 3:
            p = p[:, None]
        elif p.ndim != 4:
            raise InvalidInputError(f"pred: shape {list(p.shape)}, expected (N, F, 2) or (N, K, F, 2) for a (N, F, 2) truth")
    else:
        raise InvalidInputError(f"truth: shape {list(t.shape)}, expected (F, 2) or (N, F, 2)")
    v = None
    if valid is not None:
        v = np.ascontiguousarray(valid, dtype=bool).reshape(-1)
    return np.ascontiguousarray(p), np.ascontiguousarray(t), v


def _reduction(reduction: str) -> str:
    if reduction not in ("mean", "best_of_k"):
        raise InvalidInputError(f"reduction: {reduction!r}: expected \"mean\" or \"best_of_k\"")
    return reduction


def ade_fde(
    pred: Any,
    truth: Any,
    reduction: str = "mean",
    protocol: str = "usst",
    compat: Sequence[str] = (),
    valid: Any = None,
) -> Tuple[float, float]:
    """(ADE, FDE) of ``pred`` against ``truth`` as ``madiff eval`` reports them (see the module
    docstring for shapes, protocols, reductions and compat flags). ``valid`` (F,) or (N, F)
    marks the future points that carry ground truth (default: all)."""
    if isinstance(compat, str):
        compat = [compat]
    p, t, v = _shaped(pred, truth, valid)
    ade, fde, _ = _madiff.displacement(p, t, v, protocol, _reduction(reduction), list(compat))
    return float(ade), float(fde)


def wde(pred: Any, truth: Any, reduction: str = "mean", valid: Any = None) -> float:
    """Diff-IP2D's weighted displacement error (EK protocol), as ``madiff eval`` reports it."""
    p, t, v = _shaped(pred, truth, valid)
    _, _, w = _madiff.displacement(p, t, v, "ek", _reduction(reduction), [])
    return float(w)


def hotspot_scores(pred: Any, truth: Any, jitter_seed: Optional[int] = None) -> Dict[str, float]:
    """``{"SIM", "AUC_J", "NSS"}`` of a predicted hotspot against the ground truth, each a
    (32, 32) map or (M, 2) normalised points. ``jitter_seed`` turns on AUC-Judd's U(0, 1e-7)
    tie-breaking jitter (as ``madiff eval`` scores); ``None`` leaves it off."""
    p = _array("pred", pred, np.float32)
    t = _array("truth", truth, np.float32)
    if jitter_seed is not None and (isinstance(jitter_seed, bool) or int(jitter_seed) < 0):
        raise InvalidInputError(f"jitter_seed: must be a non-negative integer, got {jitter_seed!r}")
    s, a, n = _madiff.hotspot(p, t, None if jitter_seed is None else int(jitter_seed))
    return {"SIM": float(s), "AUC_J": float(a), "NSS": float(n)}


def sim(pred: Any, truth: Any) -> float:
    """Similarity (histogram intersection) of the normalised maps."""
    return hotspot_scores(pred, truth)["SIM"]


def auc_j(pred: Any, truth: Any, jitter_seed: Optional[int] = None) -> float:
    """AUC-Judd of the predicted map at the ground truth's fixations."""
    return hotspot_scores(pred, truth, jitter_seed)["AUC_J"]


def nss(pred: Any, truth: Any, jitter_seed: Optional[int] = None) -> float:
    """Normalised scanpath saliency of the predicted map at the ground truth's fixations."""
    return hotspot_scores(pred, truth, jitter_seed)["NSS"]


def heatmap(points: Any, sigma: float = 3.0) -> np.ndarray:
    """The (32, 32) float32 heatmap of (M, 2) normalised points: splatted, blurred with σ
    (3 for predictions; 0 picks OpenCV's default, the ground truth's) and scaled to max 1."""
    return _madiff.heatmap(_array("points", points, np.float32), float(sigma))

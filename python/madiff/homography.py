"""Camera egomotion on NumPy images: SIFT keypoints, Lowe's ratio test and a RANSAC homography
per frame pair (madiff-geometry, the pipeline of ``madiff homography``).

Images are (H, W) grey or (H, W, 3) RGB, uint8 or float on the 0..255 scale (RGB is converted
with OpenCV's weights).
"""

from __future__ import annotations

import os
from typing import Any, Dict, List, NamedTuple, Union

import numpy as np

from . import _madiff
from . import _array

__all__ = ["ClipHomographies", "clip", "pair"]


class ClipHomographies(NamedTuple):
    """What :func:`clip` returns: ``homographies`` (N, 3, 3) float64, each frame's pixels into
    the canvas frame's, and ``pairs``, one report per consecutive pair (``frame``,
    ``keypoints``, ``matches``, ``inliers``, ``ok``, ``failure``; a failed pair is the identity)."""

    homographies: np.ndarray
    pairs: List[Dict[str, Any]]


def pair(a: Any, b: Any, downscale: float = 1.0, threshold: float = 4.0, seed: int = 0x5EED) -> Dict[str, Any]:
    """The homography mapping image ``b``'s pixels into image ``a``'s (``a`` the earlier frame).

    Returns ``{"h": (3, 3) float64, "inliers", "matches", "ok", "failure"}``; ``ok`` is False
    (and ``h`` the identity) where no homography could be fitted. ``downscale`` ≥ 1 detects on
    smaller images, ``threshold`` is RANSAC's reprojection threshold in pixels and ``seed`` its seed (the
    defaults of ``madiff homography``)."""
    return _madiff.homography_pair(
        _array("a", a, np.float32), _array("b", b, np.float32), float(downscale), float(threshold), int(seed)
    )


def clip(
    video: Union[Any, str, "os.PathLike[str]"],
    canvas: str = "first",
    downscale: float = 1.0,
    threshold: float = 4.0,
    seed: int = 0x5EED,
) -> ClipHomographies:
    """Each frame's homography into the ``canvas`` frame (``"first"`` or ``"last"``) of a clip:
    ``video`` is (N, H, W) or (N, H, W, 3) frames, or the path of a video file (ffmpeg), a
    folder of frames or an image."""
    if isinstance(video, (str, os.PathLike)):
        h, pairs = _madiff.homography_clip_file(os.fspath(video), canvas, float(downscale), float(threshold), int(seed))
    else:
        h, pairs = _madiff.homography_clip_frames(
            _array("video", video, np.float32), canvas, float(downscale), float(threshold), int(seed)
        )
    return ClipHomographies(h, list(pairs))

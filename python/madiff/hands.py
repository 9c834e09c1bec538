"""MediaPipe's two-stage hand tracker (palm detector + landmark model) on ONNX Runtime,
through madiff-vision, as ``madiff hands`` runs it.

It needs the two hand models and the ONNX Runtime library that ``scripts/setup-assets.sh``
downloads (``.assets/hands`` and ``.assets/onnxruntime`` of a clone, or the assets folder named
by ``$MADIFF_ASSETS``, or the files named by ``$MADIFF_PALM_MODEL``, ``$MADIFF_LANDMARK_MODEL`` and
``$MADIFF_ONNXRUNTIME``); without them :func:`track` raises :class:`madiff.AssetError`.
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, Optional, Union

import numpy as np

from . import _madiff
from . import InvalidInputError

__all__ = ["track"]


def track(
    video_or_frames: Union[Any, str, "os.PathLike[str]"],
    models: Optional[Union[str, "os.PathLike[str]"]] = None,
    max_hands: int = 2,
    min_detection: float = 0.5,
    min_presence: float = 0.5,
    static_images: bool = False,
    device: str = "cpu",
    threads: int = 1,
) -> Dict[str, Any]:
    """Tracks hands over a video file, a folder of frames, one image, or (N, H, W, 3) uint8 RGB
    frames. Returns the ``hands.json`` structure: ``{"source", "frame_size": [w, h], "frames":
    [{"frame", "hands": [{"id", "handedness", "score", "bbox", "box_centre", "landmarks", …}]}]}``
    (pixels of each frame)."""
    m = None if models is None else os.fspath(models)
    args = (m, int(max_hands), float(min_detection), float(min_presence), bool(static_images), device, int(threads))
    if isinstance(video_or_frames, (str, os.PathLike)):
        text = _madiff.hands_track_file(os.fspath(video_or_frames), *args)
    else:
        frames = np.asarray(video_or_frames)
        if frames.dtype != np.uint8:
            raise InvalidInputError(f"frames: dtype {frames.dtype}, expected uint8 RGB")
        if frames.ndim == 3:
            frames = frames[None]
        text = _madiff.hands_track_frames(np.ascontiguousarray(frames), *args)
    return json.loads(text)

"""madiff.hands: MediaPipe's tracker on ONNX Runtime (needs scripts/setup-assets.sh's assets)."""

from __future__ import annotations

import numpy as np
import pytest

import madiff
from conftest import asset


def test_track_finds_the_hand_of_the_reference_photo() -> None:
    asset("hands/palm_detection_full.onnx")
    asset("onnxruntime/libonnxruntime.so")
    photo = asset("opencv-doc/handSrc.jpg")
    out = madiff.hands.track(photo, static_images=True)
    assert out["source"].endswith("handSrc.jpg") and len(out["frame_size"]) == 2
    assert len(out["frames"]) == 1
    hands = out["frames"][0]["hands"]
    assert len(hands) >= 1
    h = hands[0]
    assert len(h["landmarks"]) == 21 and h["handedness"] in ("left", "right")
    w, hgt = out["frame_size"]
    x, y = h["box_centre"]
    assert 0 <= x <= w and 0 <= y <= hgt


def test_track_on_frames_without_hands() -> None:
    asset("hands/palm_detection_full.onnx")
    asset("onnxruntime/libonnxruntime.so")
    frames = np.full((2, 96, 128, 3), 90, np.uint8)
    out = madiff.hands.track(frames)
    assert out["frame_size"] == [128, 96]
    assert [f["frame"] for f in out["frames"]] == [0, 1]
    assert all(f["hands"] == [] for f in out["frames"])


def test_bad_input_and_missing_models_raise(tmp_path) -> None:
    with pytest.raises(madiff.InvalidInputError, match="uint8"):
        madiff.hands.track(np.zeros((1, 8, 8, 3), np.float32))
    with pytest.raises(madiff.InvalidInputError, match="min_detection"):
        madiff.hands.track(np.zeros((1, 8, 8, 3), np.uint8), min_detection=2.0)
    with pytest.raises(madiff.AssetError, match="palm_detection_full.onnx"):
        madiff.hands.track(np.zeros((1, 8, 8, 3), np.uint8), models=tmp_path)

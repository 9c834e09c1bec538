"""madiff.homography: pair and clip homographies on NumPy images and on frame folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import madiff


def texture(dx: float = 0.0, w: int = 160, h: int = 120) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    x = x - dx
    img = 127 + 60 * np.sin(x * 0.21) * np.cos(y * 0.17) + 50 * (np.sin(x * 0.05 + y * 0.09) > 0.3)
    return np.round(img).astype(np.uint8)


def test_a_shift_is_recovered() -> None:
    r = madiff.homography.pair(texture(0), texture(4))
    assert r["ok"] and r["failure"] is None and r["inliers"] >= 4
    assert r["h"].shape == (3, 3) and r["h"].dtype == np.float64
    assert r["h"][0, 2] == pytest.approx(-4.0, abs=0.5)
    rgb = np.repeat(texture(0)[..., None], 3, axis=2)
    r2 = madiff.homography.pair(rgb, np.repeat(texture(4)[..., None], 3, axis=2))
    np.testing.assert_allclose(r2["h"], r["h"], atol=1e-9)


def test_a_featureless_pair_fails_softly() -> None:
    flat = np.full((60, 80), 100, np.uint8)
    r = madiff.homography.pair(flat, flat)
    assert not r["ok"] and r["failure"] == "too_few_keypoints"
    np.testing.assert_array_equal(r["h"], np.eye(3))


def test_clip_on_frames_and_on_a_folder(world: Path) -> None:
    frames = np.stack([texture(2 * k) for k in range(4)])
    out = madiff.homography.clip(frames)
    assert out.homographies.shape == (4, 3, 3) and len(out.pairs) == 3
    np.testing.assert_array_equal(out.homographies[0], np.eye(3))
    assert out.homographies[3][0, 2] == pytest.approx(-6.0, abs=1.0)
    assert {"frame", "keypoints", "matches", "inliers", "ok", "failure"} <= set(out.pairs[0])
    last = madiff.homography.clip(frames, canvas="last")
    np.testing.assert_array_equal(last.homographies[3], np.eye(3))
    clip = madiff.datasets.load("synth", world, "train")[0]
    folder = Path(clip["frames"][0]).parent
    from_folder = madiff.homography.clip(folder)
    assert from_folder.homographies.shape[0] == len(list(folder.iterdir()))


def test_bad_images_raise() -> None:
    with pytest.raises(madiff.InvalidInputError, match=r"a: shape \[2, 3, 4\]"):
        madiff.homography.pair(np.zeros((2, 3, 4)), np.zeros((2, 3)))
    with pytest.raises(madiff.InvalidInputError, match="b:"):
        madiff.homography.pair(texture(0), texture(0, w=80))
    with pytest.raises(madiff.InvalidInputError, match="downscale"):
        madiff.homography.pair(texture(0), texture(0), downscale=0.5)
    with pytest.raises(madiff.InvalidInputError, match="canvas"):
        madiff.homography.clip(np.stack([texture(0)] * 2), canvas="middle")
    with pytest.raises(madiff.InvalidInputError, match="video"):
        madiff.homography.clip(np.zeros((2, 3)))
    with pytest.raises(madiff.MadiffError, match="no/such/video"):
        madiff.homography.clip("/no/such/video.mp4")

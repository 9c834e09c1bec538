"""madiff.datasets: splits of a synthetic world as clip dicts of NumPy arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import madiff


def test_a_split_is_a_sequence_of_clip_dicts(world: Path) -> None:
    splits = {s: madiff.datasets.load("auto", world, s) for s in ("train", "val", "test", "test_unseen")}
    assert sum(len(s) for s in splits.values()) == 24
    train = splits["train"]
    assert len(train) > 0 and "clips=" in repr(train)
    c = train[0]
    n = len(c["points"])
    assert isinstance(c["id"], str) and c["id"]
    assert c["points"].shape == (n, 2) and c["points"].dtype == np.float32
    assert c["point_valid"].shape == (n,) and c["point_valid"].dtype == np.bool_
    assert 0 < c["n_obs"] < n
    assert c["past"].shape == (c["n_obs"], 2) and c["future"].shape == (n - c["n_obs"], 2)
    np.testing.assert_array_equal(np.concatenate([c["past"], c["future"]]), c["points"])
    assert c["future_valid"].dtype == np.bool_ and c["frame_ids"].dtype == np.uint32
    assert c["homographies"].shape == (n, 3, 3) and c["homographies"].dtype == np.float64
    assert c["frame_size"] == (96, 54) and c["canvas"] in ("first", "last", "local")
    assert c["affordance"].ndim == 2 and c["affordance"].shape[1] == 2
    assert isinstance(c["frames"], list) and len(c["frames"]) == n and Path(c["frames"][0]).is_file()
    assert c["features"] is None
    assert train[-1]["id"] == list(train)[-1]["id"]
    assert [d["id"] for d in train[:2]] == [train[0]["id"], train[1]["id"]]
    with pytest.raises(IndexError):
        train[len(train)]


def test_the_pytorch_wrapper_of_the_docs_works_without_torch(world: Path) -> None:
    class Clips:  # torch.utils.data.Dataset's protocol: __len__ and __getitem__
        def __init__(self, root: Path, split: str) -> None:
            self.clips = madiff.datasets.load("synth", root, split)

        def __len__(self) -> int:
            return len(self.clips)

        def __getitem__(self, i: int) -> dict:
            return self.clips[i]

    ds = Clips(world, "train")
    assert len(ds) > 0 and ds[0]["points"].dtype == np.float32


def test_bad_names_and_roots_raise(world: Path, tmp_path: Path) -> None:
    with pytest.raises(madiff.InvalidInputError, match="format"):
        madiff.datasets.load("nope", world, "train")
    with pytest.raises(madiff.InvalidInputError, match="split"):
        madiff.datasets.load("synth", world, "holdout")
    with pytest.raises(madiff.MadiffError, match=str(tmp_path)):
        madiff.datasets.load("synth", tmp_path, "train")

"""madiff.Forecaster: loading runs and official checkpoints, shapes and dtypes, determinism,
the same predictions and scores as ``madiff eval``, the GIL released, bad input raising."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

import madiff
from conftest import tiny_config


def walk(t: int) -> np.ndarray:
    return np.stack([0.3 + 0.01 * np.arange(t), np.full(t, 0.4)], axis=1)


def test_a_run_forecasts_a_clip_with_the_documented_shapes(tiny_run: Path) -> None:
    f = madiff.Forecaster.load(tiny_run)
    assert f.visual_input == "none" and f.observed == 7
    assert f.source.endswith(".safetensors") and f.config["run"]["max_len"] == 12
    out = f.forecast(walk(7), np.tile(np.eye(3), (7, 1, 1)), samples=4, seed=1, frame_size=(96, 54))
    # max_len 12, 7 observed: ⌈2/3·7⌉ = 5 future waypoints.
    assert out.samples.shape == (4, 5, 2) and out.samples.dtype == np.float32
    assert out.mean.shape == (5, 2) and out.mean.dtype == np.float32
    assert out.hotspot.shape == (32, 32) and out.hotspot.dtype == np.float32
    np.testing.assert_allclose(out.mean, out.samples.mean(axis=0), atol=1e-6)
    assert np.isfinite(out.samples).all() and out.hotspot.max() == pytest.approx(1.0)
    # float64 input and no homographies (identities) give the same forecast.
    again = f.forecast(walk(7).astype(np.float64), None, samples=4, seed=1, frame_size=(96, 54))
    np.testing.assert_array_equal(again.samples, out.samples)
    other = f.forecast(walk(7), None, samples=4, seed=2, frame_size=(96, 54))
    assert not np.array_equal(other.samples, out.samples)


def test_a_batch_has_a_leading_axis(tiny_run: Path) -> None:
    f = madiff.Forecaster.load(tiny_run)
    w = np.stack([walk(7), walk(7)[::-1].copy()])
    out = f.forecast(w, None, samples=3)
    assert out.samples.shape == (2, 3, 5, 2) and out.mean.shape == (2, 5, 2) and out.hotspot.shape == (2, 32, 32)
    # A longer past keeps its last `observed` waypoints.
    longer = f.forecast(np.concatenate([walk(3), walk(7)]), None, samples=2)
    assert longer.samples.shape == (2, 5, 2)


def test_forecasts_and_metrics_reproduce_madiff_eval(tiny_run: Path, world: Path) -> None:
    clips = list(madiff.datasets.load("synth", world, "train"))
    assert 0 < len(clips) <= 64
    n_obs = clips[0]["n_obs"]
    past = np.stack([c["past"] for c in clips])
    homs = np.stack([c["homographies"][:n_obs] for c in clips])
    truth = np.stack([c["future"] for c in clips])
    report = madiff.evaluate(tiny_run, world, split="train", samples=3, seed=0, progress=False)
    f = madiff.Forecaster.load(tiny_run)
    out = f.forecast(past, homs, samples=3, seed=0, frame_size=clips[0]["frame_size"])
    protocol = "ek" if clips[0]["canvas"] == "last" else "usst"
    ade, fde = madiff.metrics.ade_fde(out.samples, truth, protocol=protocol)
    want = report["methods"]["madiff"]["overall"]
    assert ade == pytest.approx(want["ADE"], abs=1e-6) and fde == pytest.approx(want["FDE"], abs=1e-6)


def test_the_official_checkpoint_takes_feature_maps(official_fixture: Path) -> None:
    f = madiff.Forecaster.load(official_fixture)
    # Sizes inferred from the tensors; the official run length (40: 24 observed, 16 future).
    assert f.visual_input == "maps" and f.map_channels == 8 and f.observed == 24
    assert f.config["model"]["hidden"] == 32
    rng = np.random.default_rng(0)
    maps = rng.standard_normal((24, 8, 7, 12)).astype(np.float32)
    out = f.forecast(walk(24), None, features=maps, samples=2, seed=0)
    assert out.samples.shape == (2, 16, 2) and np.isfinite(out.samples).all()
    with pytest.raises(madiff.InvalidInputError, match=r"features.*\(T, 8, 7, 12\)"):
        f.forecast(walk(24), None, samples=2)
    with pytest.raises(madiff.InvalidInputError, match="3 channels"):
        f.forecast(walk(24), None, features=maps[:, :3], samples=2)


def test_a_backbone_run_takes_the_last_frame_as_an_image(tmp_path: Path) -> None:
    f = madiff.Forecaster.from_config(tiny_config(tmp_path, "backbone"))
    assert f.visual_input == "images" and f.source is None
    img = np.full((54, 96, 3), 128, np.uint8)
    out = f.forecast(walk(7), None, features=img, samples=2)
    assert out.samples.shape == (2, 5, 2)
    with pytest.raises(madiff.InvalidInputError, match="uint8"):
        f.forecast(walk(7), None, features=img.astype(np.float32), samples=2)
    with pytest.raises(madiff.InvalidInputError, match="image"):
        f.forecast(walk(7), None, samples=2)


def test_bad_input_raises_named_errors(tiny_run: Path) -> None:
    f = madiff.Forecaster.load(tiny_run)
    bad = walk(7)
    bad[2, 1] = np.nan
    with pytest.raises(madiff.InvalidInputError, match="waypoints.*non-finite"):
        f.forecast(bad, None)
    with pytest.raises(madiff.InvalidInputError, match=r"waypoints: shape \[7, 3\]"):
        f.forecast(np.zeros((7, 3)), None)
    with pytest.raises(madiff.InvalidInputError, match="waypoints"):
        f.forecast(np.zeros(7), None)
    with pytest.raises(madiff.InvalidInputError, match="homographies"):
        f.forecast(walk(7), np.zeros((6, 3, 3)))
    with pytest.raises(madiff.InvalidInputError, match="samples"):
        f.forecast(walk(7), None, samples=0)
    with pytest.raises(madiff.InvalidInputError, match="features"):
        f.forecast(walk(7), None, features=np.zeros((7, 12, 7, 12), np.float32))
    with pytest.raises(madiff.InvalidInputError, match="waypoints"):
        f.forecast([["a", "b"]], None)
    with pytest.raises(madiff.MadiffError, match="no/such/run"):
        madiff.Forecaster.load("/no/such/run")
    with pytest.raises(madiff.MadiffError):
        madiff.Forecaster.load(tiny_run, device="tpu")


def test_a_corrupt_checkpoint_is_an_error_not_a_crash(tmp_path: Path) -> None:
    broken = tmp_path / "broken.pth.tar"
    broken.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(madiff.MadiffError, match="broken.pth.tar"):
        madiff.Forecaster.load(broken)
    truncated = tmp_path / "run"
    truncated.mkdir()
    (truncated / "last.safetensors").write_bytes(b"\x10\x00\x00\x00")
    with pytest.raises(madiff.MadiffError, match="last.safetensors"):
        madiff.Forecaster.load(truncated)


def test_the_gil_is_released_while_rust_computes(tmp_path: Path) -> None:
    cfg = tiny_config(tmp_path, "none").read_text().replace("hidden = 16", "hidden = 64").replace("n_layers = 1", "n_layers = 2")
    path = tmp_path / "wider.toml"
    path.write_text(cfg)
    f = madiff.Forecaster.from_config(path)
    w = np.stack([walk(7)] * 64)
    f.forecast(w[:1], None, samples=1)  # warm-up
    done = threading.Event()
    ticks = 0

    def work() -> None:
        f.forecast(w, None, samples=10)
        done.set()

    t = threading.Thread(target=work)
    start = time.perf_counter()
    t.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    t.join()
    elapsed = time.perf_counter() - start
    # One Rust call: with the GIL held throughout, this loop could not tick while it runs.
    assert elapsed > 0.05, f"forecast too quick to tell ({elapsed:.3f} s)"
    assert ticks >= 20, f"{ticks} ticks in {elapsed:.3f} s"

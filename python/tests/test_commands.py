"""madiff.train, madiff.evaluate, madiff.synth and the error hierarchy."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import madiff
from conftest import tiny_config


def test_train_writes_a_run_and_evaluate_scores_it(tiny_run: Path, world: Path) -> None:
    for f in ("last.safetensors", "metrics.jsonl", "config.toml"):
        assert (tiny_run / f).exists(), f
    r = madiff.evaluate(tiny_run, world, split="val", samples=2, progress=False)
    assert r["split"] == "val" and set(r["methods"]) == {"madiff", "cvh"}
    ade = r["methods"]["madiff"]["overall"]["ADE"]
    assert isinstance(ade, float) and ade > 0
    assert json.loads((tiny_run / "eval-val.json").read_text())["methods"]["madiff"]["overall"]["ADE"] == ade
    best = madiff.evaluate(tiny_run, world, split="val", samples=2, reduction="best_of_k", progress=False)
    assert best["methods"]["madiff"]["overall"]["ADE"] <= ade
    # Resuming a finished run is a no-op.
    madiff.train(tiny_run / "config.toml", world, tiny_run, resume=True, progress=False)
    assert len((tiny_run / "metrics.jsonl").read_text().splitlines()) == 2


def test_errors_carry_the_cli_messages(tmp_path: Path, world: Path, tiny_run: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[optim]\nlearning_rate = 1\n")
    with pytest.raises(madiff.ConfigError, match="learning_rate") as e:
        madiff.train(bad, world, tmp_path / "run")
    assert "bad.toml" in str(e.value)
    assert isinstance(e.value, madiff.InvalidInputError) and isinstance(e.value, madiff.MadiffError)
    assert not (tmp_path / "run" / "last.safetensors").exists()
    with pytest.raises(madiff.MadiffError, match="no/such"):
        madiff.train(tiny_config(tmp_path), "/no/such/data", tmp_path / "run2")
    with pytest.raises(madiff.InvalidInputError, match="compat: x: expected oct-swap or usst-concat"):
        madiff.evaluate(tiny_run, world, split="val", compat=["x"], progress=False)
    with pytest.raises(madiff.InvalidInputError, match="reduction"):
        madiff.evaluate(tiny_run, world, reduction="median")
    with pytest.raises(madiff.InvalidInputError, match="sampler"):
        madiff.evaluate(tiny_run, world, split="val", sampler="euler", progress=False)


def test_synth_writes_a_world_and_refuses_bad_sizes(tmp_path: Path) -> None:
    assert madiff.synth(tmp_path / "w", clips=3, size=(64, 36), frames=6) == 3
    assert (tmp_path / "w" / "synth_manifest.json").is_file()
    with pytest.raises(madiff.InvalidInputError, match="size"):
        madiff.synth(tmp_path / "w2", clips=3, size=(0, 36))
    with pytest.raises(madiff.InvalidInputError, match="clips"):
        madiff.synth(tmp_path / "w3", clips=0)


def test_a_panic_is_an_exception_not_a_crash() -> None:
    with pytest.raises(madiff.InternalError, match="deliberate panic"):
        madiff._madiff._panic_for_tests()


def test_the_hierarchy() -> None:
    for cls in (madiff.InvalidInputError, madiff.MadiffIOError, madiff.ModelError, madiff.TrainingError, madiff.AssetError, madiff.InternalError):
        assert issubclass(cls, madiff.MadiffError)
    assert issubclass(madiff.ConfigError, madiff.InvalidInputError)
    assert issubclass(madiff.MadiffError, Exception)
    assert madiff.__version__

"""Shared fixtures: a tiny synthetic world and a tiny trained run, made once per test session
with madiff itself (``madiff.synth``, ``madiff.train``) under pytest's temporary folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import madiff

REPO = Path(__file__).resolve().parents[2]
ASSETS = REPO / ".assets"

# A MADiff small enough to train two epochs in seconds on two cores (the CLI tests' run).
TINY_CONFIG = """
preset = "small"
seed = 2
[model]
hidden = 16
n_layers = 1
visual_channels = 12
loc_mid = 8
post_h1 = 16
post_h2 = 8
[features]
source = "{source}"
[optim]
lr = 2e-3
batch_size = 8
epochs = 2
[run]
max_len = 12
"""


def tiny_config(tmp: Path, source: str = "none", extra: str = "") -> Path:
    """Writes the tiny experiment file with feature source ``source`` (and ``extra`` TOML)."""
    path = tmp / f"tiny-{source}.toml"
    text = TINY_CONFIG.format(source=source)
    if source == "backbone":
        text = text.replace('source = "backbone"', 'source = "backbone"\ninput_size = [24, 14]\nblocks = 1')
    path.write_text(text + extra)
    return path


def asset(relative: str) -> Path:
    """``.assets/<relative>``, or a skip naming what is missing (``scripts/setup-assets.sh``)."""
    p = ASSETS / relative
    if not p.exists():
        pytest.skip(f"skipped: {p} missing (run scripts/setup-assets.sh)")
    return p


@pytest.fixture(scope="session")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """24 synthetic clips of 12 frames at 96×54 (the CLI tests' world)."""
    out = tmp_path_factory.mktemp("world") / "data"
    n = madiff.synth(out, clips=24, seed=5, size=(96, 54), frames=12)
    assert n == 24
    return out


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory, world: Path) -> Path:
    """A run folder of the tiny MADiff without visual features, trained for two epochs."""
    tmp = tmp_path_factory.mktemp("run")
    run = tmp / "run"
    summary = madiff.train(tiny_config(tmp), world, run, progress=False)
    assert len(summary["epochs"]) == 2
    return run


@pytest.fixture(scope="session")
def official_fixture() -> Path:
    """The repository's scaled-down official-format checkpoint (8 map channels, L = 12)."""
    return REPO / "crates" / "madiff-model" / "tests" / "fixtures" / "madiff_small.pth.tar"


@pytest.fixture(autouse=True)
def _repo_cwd(monkeypatch: pytest.MonkeyPatch) -> None:
    # The asset lookup walks up from the working directory to the repository's .assets.
    monkeypatch.chdir(REPO)
    os.environ.setdefault("MADIFF_TEST", "1")

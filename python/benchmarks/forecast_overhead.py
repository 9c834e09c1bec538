#!/usr/bin/env python3
"""The cost of the Python layer: ``madiff.Forecaster.forecast`` on one clip against
``madiff bench forecast`` on the same machine in the same run, interleaved over several
repetitions; with ``--official``, the official PyTorch forecast of the same clip shape too
(``official_forecast.py`` in the yardstick's venv).

The clip: the official preset (hidden 512, 6 Mamba layers, 256 GLIP channels), 40 frames of
which 24 observed, 10 samples, 4 denoising steps (gap 333), freshly initialised weights as
``madiff bench forecast`` samples them. Run it in a venv with the madiff wheel installed:

    python python/benchmarks/forecast_overhead.py --madiff target/release/madiff --reps 5 \
        [--official .yardstick/MADiff --official-python .yardstick/venv/bin/python]

Prints one JSON object: per repetition the median of each side, and the median ratio.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

import madiff

HERE = os.path.dirname(os.path.abspath(__file__))

CONFIG = """
preset = "official"
[features]
source = "npy"
[sampling]
gap = 333
"""


def bench_forecast(binary: str, iters: int) -> float:
    out = subprocess.run(
        [binary, "bench", "forecast", "--preset", "official", "--samples", "10", "--steps", "4", "--len", "40", "--iters", str(iters)],
        check=True, capture_output=True, text=True,
    ).stdout
    r = json.loads(out)
    assert r["steps"] == [999, 666, 333, 0], r["steps"]
    return r["median"]["ms"]


def python_forecast(f: madiff.Forecaster, inputs: dict, iters: int) -> float:
    f.forecast(**inputs)  # warm-up, as the bench warms up
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        out = f.forecast(**inputs)
        times.append(time.perf_counter() - t0)
    assert out.samples.shape == (10, 16, 2), out.samples.shape
    return statistics.median(times) * 1e3


def official(python: str, checkout: str, iters: int) -> float:
    out = subprocess.run(
        [python, os.path.join(HERE, "official_forecast.py"), "--official", checkout, "--iters", str(iters)],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])["median_ms"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--madiff", default="target/release/madiff", help="the madiff binary (a release build)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--iters", type=int, default=5, help="timed calls per side and repetition")
    ap.add_argument("--official", help="checkout of the MADiff code release (optional)")
    ap.add_argument("--official-python", default=".yardstick/venv/bin/python")
    ap.add_argument("--official-iters", type=int, default=1)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = os.path.join(tmp, "official-npy.toml")
        with open(cfg, "w") as fh:
            fh.write(CONFIG)
        f = madiff.Forecaster.from_config(cfg)
    assert f.observed == 24 and f.map_channels == 256
    rng = np.random.default_rng(1)
    inputs = dict(
        waypoints=(rng.random((24, 2)) * 0.2 + 0.4).astype(np.float32),
        homographies=np.tile(np.eye(3), (24, 1, 1)) + 0.05 * rng.standard_normal((24, 3, 3)),
        features=rng.standard_normal((24, 256, 7, 12)).astype(np.float32),
        samples=10,
        seed=4,
    )
    reps = []
    for _ in range(a.reps):
        rep = {"bench_ms": bench_forecast(a.madiff, a.iters), "python_ms": python_forecast(f, inputs, a.iters)}
        if a.official:
            rep["official_ms"] = official(a.official_python, a.official, a.official_iters)
        rep["ratio"] = rep["python_ms"] / rep["bench_ms"]
        reps.append(rep)
        print(json.dumps(rep), file=sys.stderr)
    summary = {
        "clip": "official preset, 40 frames (24 observed), 10 samples, 4 steps",
        "threads": os.cpu_count(),
        "reps": reps,
        "median_bench_ms": statistics.median(r["bench_ms"] for r in reps),
        "median_python_ms": statistics.median(r["python_ms"] for r in reps),
        "median_ratio": statistics.median(r["ratio"] for r in reps),
    }
    if a.official:
        summary["median_official_ms"] = statistics.median(r["official_ms"] for r in reps)
        summary["official_over_python"] = summary["median_official_ms"] / summary["median_python_ms"]
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()

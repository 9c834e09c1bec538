"""madiff: MADiff hand trajectory forecasting from Python.

The Rust crates of madiff behind a thin layer: every call runs the same code as the ``madiff``
command line, with the GIL released while Rust computes. Arrays go in and come out as NumPy
arrays; errors are :class:`MadiffError` subclasses carrying the command line's messages.

Modules:

- :class:`Forecaster` — load a run, a checkpoint or an official ``.pth.tar`` and forecast clips.
- :mod:`madiff.metrics` — ADE/FDE/WDE and the hotspot metrics SIM, AUC-Judd, NSS of ``madiff eval``.
- :mod:`madiff.datasets` — dataset splits as clips (dicts of NumPy arrays).
- :mod:`madiff.homography` — egomotion (SIFT + RANSAC homographies) on images or videos.
- :mod:`madiff.hands` — MediaPipe's hand tracker on ONNX Runtime (``hands.json`` structure).
- :func:`train`, :func:`evaluate`, :func:`synth` — ``madiff train``, ``madiff eval``, ``madiff synth``.
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from . import _madiff
from ._madiff import (
    AssetError,
    ConfigError,
    InternalError,
    InvalidInputError,
    MadiffError,
    MadiffIOError,
    ModelError,
    TrainingError,
)

__version__: str = _madiff.__version__

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "AssetError",
    "ConfigError",
    "Forecast",
    "Forecaster",
    "InternalError",
    "InvalidInputError",
    "MadiffError",
    "MadiffIOError",
    "ModelError",
    "TrainingError",
    "datasets",
    "evaluate",
    "hands",
    "homography",
    "metrics",
    "synth",
    "train",
]


def _count(name: str, value: Any, least: int = 1) -> int:
    """``value`` as an int of at least ``least``, else :class:`InvalidInputError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidInputError(f"{name}: expected an integer, got {type(value).__name__}")
    if value < least:
        raise InvalidInputError(f"{name}: must be at least {least}, got {value}")
    return int(value)


def _array(name: str, value: Any, dtype: Any) -> np.ndarray:
    """``value`` as a C-contiguous array of ``dtype``; non-numeric input raises :class:`InvalidInputError`."""
    try:
        return np.ascontiguousarray(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise InvalidInputError(f"{name}: not an array of numbers: {e}") from None


class Forecast(NamedTuple):
    """What :meth:`Forecaster.forecast` returns.

    For a single clip: ``samples`` (K, F, 2), ``mean`` (F, 2), ``hotspot`` (32, 32); for a batch
    of B clips a leading B axis on each. Waypoints are float32, normalised ``[0, 1]`` coordinates
    of the clip's first frame; the hotspot is the 32×32 heatmap of the samples' end points.
    """

    samples: np.ndarray
    mean: np.ndarray
    hotspot: np.ndarray


class Forecaster:
    """A model ready to forecast: a run of ``madiff train``, or an official MADiff checkpoint.

    Build one with :meth:`load` (trained weights) or :meth:`from_config` (a fresh, untrained
    model of an experiment file, e.g. for timing or tests).
    """

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    @classmethod
    def load(cls, run_or_checkpoint: PathLike, device: str = "cpu") -> "Forecaster":
        """Loads a run folder (its ``best.safetensors``, else ``last.safetensors``), a checkpoint
        file of ``madiff train``, or an official MADiff ``.pth.tar`` (configuration inferred from
        its tensor shapes; it takes precomputed (C, 7, 12) feature maps) onto ``device``
        (``cpu``, or ``cuda``/``cuda:N`` in a CUDA build)."""
        return cls(_madiff.Forecaster.load(os.fspath(run_or_checkpoint), device))

    @classmethod
    def from_config(cls, config_path: PathLike, device: str = "cpu") -> "Forecaster":
        """A freshly initialised model of the experiment file ``config_path`` (TOML, as
        ``madiff train --config`` takes)."""
        return cls(_madiff.Forecaster.from_config(os.fspath(config_path), device))

    @property
    def observed(self) -> int:
        """How many observed waypoints the model takes; a longer past keeps its last ones."""
        return int(self._inner.observed)

    @property
    def visual_input(self) -> str:
        """What ``features`` must be: ``"none"``, ``"maps"`` ((T, C, 7, 12) float maps per clip)
        or ``"images"`` (the last observed frame, (H, W, 3) uint8)."""
        return str(self._inner.visual_input)

    @property
    def map_channels(self) -> int:
        """C of the feature maps (``visual_input == "maps"``)."""
        return int(self._inner.map_channels)

    @property
    def config(self) -> Dict[str, Any]:
        """The experiment configuration (method, model sizes, features, sampler, run)."""
        return json.loads(self._inner.config_json)

    @property
    def source(self) -> Optional[str]:
        """The file the weights were read from (``None`` for :meth:`from_config`)."""
        return self._inner.source

    def forecast(
        self,
        waypoints: Any,
        homographies: Any = None,
        features: Any = None,
        samples: int = 10,
        seed: int = 0,
        frame_size: Optional[Tuple[int, int]] = None,
    ) -> Forecast:
        """Forecasts the future of one clip, or of a batch of clips of the same length.

        Args:
            waypoints: (T, 2) observed waypoints, or (B, T, 2) for a batch: normalised ``[0, 1]``
                coordinates in the clip's first frame (as :mod:`madiff.datasets` gives them).
                The model keeps the last :attr:`observed` of them.
            homographies: (T, 3, 3) (or (B, T, 3, 3)) homographies of each frame into the clip's
                first frame, in pixels (:func:`madiff.homography.clip` computes them);
                ``None`` for a still camera (identities).
            features: what :attr:`visual_input` says: ``None``; (T, C, 7, 12) float feature maps;
                or the last observed frame as an (H, W, 3) uint8 image (with a leading B axis
                for a batch).
            samples: K, samples per clip (deterministic methods give one).
            seed: sampling seed: the same clip and seed give the same samples.
            frame_size: ``(w, h)`` in pixels, the units of ``homographies``; default the images'
                size, else 960×540.

        Returns:
            A :class:`Forecast` of float32 arrays.

        Raises:
            InvalidInputError: wrong shape, dtype or value (NaN), or features the model does
                not take.
        """
        samples = _count("samples", samples)
        seed = _count("seed", seed, 0)
        w = _array("waypoints", waypoints, np.float32)
        if w.ndim not in (2, 3) or w.shape[-1] != 2:
            raise InvalidInputError(f"waypoints: shape {list(w.shape)}, expected (T, 2) or (B, T, 2)")
        single = w.ndim == 2
        lift = (lambda a: a[None]) if single else (lambda a: a)
        h = None if homographies is None else lift(_array("homographies", homographies, np.float64))
        maps = images = None
        if features is not None:
            f = np.asarray(features)
            if self.visual_input == "images":
                if f.dtype != np.uint8:
                    raise InvalidInputError(f"features: images must be uint8 RGB, got {f.dtype}")
                images = lift(np.ascontiguousarray(f))
            else:
                maps = lift(_array("features", f, np.float32))
        if frame_size is None:
            frame_size = (int(images.shape[2]), int(images.shape[1])) if images is not None and images.ndim == 4 else (960, 540)
        fw, fh = (_count("frame_size", int(v)) for v in frame_size)
        s, m, hot = self._inner.forecast(lift(w), h, maps, images, samples, seed, (fw, fh))
        if single:
            return Forecast(s[0], m[0], hot[0])
        return Forecast(s, m, hot)

    def __repr__(self) -> str:
        cfg = self.config
        return (
            f"Forecaster(method={cfg.get('method')!r}, preset={cfg.get('preset')!r}, "
            f"visual_input={self.visual_input!r}, observed={self.observed}, source={self.source!r})"
        )


def train(
    config_path: PathLike,
    data: PathLike,
    out: PathLike,
    format: str = "auto",
    resume: bool = False,
    device: str = "cpu",
    progress: bool = True,
) -> Dict[str, Any]:
    """``madiff train``: trains the experiment of ``config_path`` on the dataset ``data`` (its
    train split, validating on val) into the run folder ``out``, showing the command line's
    progress bar on a terminal. ``resume`` continues the run in ``out`` where it stopped.
    Returns the run's summary (per-epoch losses, best epoch, timings)."""
    text = _madiff.train(os.fspath(config_path), os.fspath(data), os.fspath(out), format, bool(resume), bool(progress), device)
    return json.loads(text)


def evaluate(
    checkpoint: PathLike,
    data: PathLike,
    split: str = "test",
    format: str = "auto",
    samples: int = 10,
    reduction: str = "mean",
    compat: Sequence[str] = (),
    seed: int = 0,
    sampler: Optional[str] = None,
    gap: Optional[int] = None,
    temperature: Optional[float] = None,
    device: str = "cpu",
    progress: bool = True,
) -> Dict[str, Any]:
    """``madiff eval``: scores a run folder or checkpoint (and the CVH baseline) on one split.

    ``reduction`` is ``"mean"`` over samples or ``"best_of_k"``; ``compat`` reproduces peers'
    bugs (``"oct-swap"``, ``"usst-concat"``); ``sampler``/``gap``/``temperature`` override the
    run's sampler. Returns the report ``madiff eval --json`` prints (``report["methods"]["madiff"]
    ["overall"]["ADE"]`` …); a run folder also gets ``eval-<split>.json``."""
    if reduction not in ("mean", "best_of_k"):
        raise InvalidInputError(f"reduction: {reduction!r}: expected \"mean\" or \"best_of_k\"")
    if isinstance(compat, str):
        compat = [compat]
    text = _madiff.evaluate(
        os.fspath(checkpoint),
        os.fspath(data),
        split,
        format,
        _count("samples", samples),
        reduction == "best_of_k",
        list(compat),
        _count("seed", seed, 0),
        sampler,
        None if gap is None else _count("gap", gap),
        None if temperature is None else float(temperature),
        device,
        bool(progress),
    )
    return json.loads(text)


def synth(
    out: PathLike,
    clips: int = 100,
    seed: int = 0,
    size: Tuple[int, int] = (320, 180),
    fps: float = 30.0,
    frames: int = 40,
    split_mix: str = "0.7,0.1,0.1,0.1",
    photos: Optional[PathLike] = None,
) -> int:
    """``madiff synth``: writes a synthetic egocentric dataset (EgoPAT3D-DT layout, with a
    ``synth_manifest.json``) of ``clips`` clips of ``frames`` frames at ``size`` = (w, h) into
    ``out``. The same seed writes the same bytes. Returns the number of clips written."""
    w, h = (_count("size", int(v)) for v in size)
    return int(
        _madiff.synth(
            os.fspath(out),
            _count("clips", clips),
            _count("seed", seed, 0),
            f"{w}x{h}",
            float(fps),
            _count("frames", frames),
            split_mix,
            None if photos is None else os.fspath(photos),
        )
    )


from . import datasets, hands, homography, metrics  # noqa: E402  (they import the names above)

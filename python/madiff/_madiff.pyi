"""Type stubs of the extension module ``madiff._madiff`` (crates/madiff-py). Use the public
API in ``madiff`` rather than these functions directly."""

from typing import Any, Dict, List, Optional, Tuple

import numpy as np

__version__: str

class MadiffError(Exception): ...
class InvalidInputError(MadiffError): ...
class ConfigError(InvalidInputError): ...
class MadiffIOError(MadiffError): ...
class ModelError(MadiffError): ...
class TrainingError(MadiffError): ...
class AssetError(MadiffError): ...
class InternalError(MadiffError): ...

class Forecaster:
    @staticmethod
    def load(path: str, device: str) -> "Forecaster": ...
    @staticmethod
    def from_config(path: str, device: str) -> "Forecaster": ...
    @property
    def observed(self) -> int: ...
    @property
    def visual_input(self) -> str: ...
    @property
    def map_channels(self) -> int: ...
    @property
    def config_json(self) -> str: ...
    @property
    def source(self) -> Optional[str]: ...
    def forecast(
        self,
        waypoints: np.ndarray,
        homographies: Optional[np.ndarray],
        maps: Optional[np.ndarray],
        images: Optional[np.ndarray],
        samples: int,
        seed: int,
        frame_size: Tuple[int, int],
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]: ...

class ClipList:
    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> Dict[str, Any]: ...

def displacement(
    pred: np.ndarray,
    truth: np.ndarray,
    valid: Optional[np.ndarray],
    protocol: str,
    reduction: str,
    compat: List[str],
) -> Tuple[float, float, Optional[float]]: ...
def hotspot(pred: np.ndarray, truth: np.ndarray, jitter_seed: Optional[int]) -> Tuple[float, float, float]: ...
def heatmap(points: np.ndarray, sigma: float) -> np.ndarray: ...
def load_split(format: str, root: str, split: str) -> ClipList: ...
def homography_pair(a: np.ndarray, b: np.ndarray, downscale: float, threshold: float, seed: int) -> Dict[str, Any]: ...
def homography_clip_frames(
    frames: np.ndarray, canvas: str, downscale: float, threshold: float, seed: int
) -> Tuple[np.ndarray, List[Dict[str, Any]]]: ...
def homography_clip_file(
    path: str, canvas: str, downscale: float, threshold: float, seed: int
) -> Tuple[np.ndarray, List[Dict[str, Any]]]: ...
def hands_track_file(
    path: str,
    models: Optional[str],
    max_hands: int,
    min_detection: float,
    min_presence: float,
    static_images: bool,
    device: str,
    threads: int,
) -> str: ...
def hands_track_frames(
    frames: np.ndarray,
    models: Optional[str],
    max_hands: int,
    min_detection: float,
    min_presence: float,
    static_images: bool,
    device: str,
    threads: int,
) -> str: ...
def train(config: str, data: str, out: str, format: str, resume: bool, progress: bool, device: str) -> str: ...
def evaluate(
    checkpoint: str,
    data: str,
    split: str,
    format: str,
    samples: int,
    best_of_k: bool,
    compat: List[str],
    seed: int,
    sampler: Optional[str],
    gap: Optional[int],
    temperature: Optional[float],
    device: str,
    progress: bool,
) -> str: ...
def synth(
    out: str, clips: int, seed: int, size: str, fps: float, frames: int, split_mix: str, photos: Optional[str]
) -> int: ...
def _panic_for_tests() -> None: ...

"""Small helpers shared by the streamed annotation and the training data path: the camera check
that names the available cameras, and a timing proxy around a vision encoder (benchmarks split the
time of the embedding stream into decoding and encoding with it)."""

from __future__ import annotations

import time
from collections import defaultdict

from kisa_lerobot.data.dataset_io import CameraKeyError, camera_keys, local_camera_keys
from kisa_lerobot.encoders.embed import split_camera_key


def check_camera(dataset, camera_key: str) -> None:
    """``CameraKeyError`` listing the dataset's cameras when a camera of ``camera_key`` (one key, or
    several joined with ``+``) is not one of them."""
    check_camera_keys(camera_keys(dataset), camera_key, f"dataset {dataset.repo_id}")


def check_local_camera(root, camera_key: str) -> None:
    """``check_camera`` on a local dataset folder, from its ``meta/info.json`` alone (no LeRobot import):
    commands call it before loading their encoders."""
    check_camera_keys(local_camera_keys(root), camera_key, f"dataset {root}")


def check_camera_keys(keys: list[str], camera_key: str, where: str) -> None:
    for cam in split_camera_key(camera_key):
        if cam not in keys:
            raise CameraKeyError(
                f"Camera {cam!r} is not in {where}; available camera keys: {keys}. "
                "Pass one of them, or several joined with '+' (e.g. --camera_key="
                + ("+".join(keys) if keys else "<none>")
                + ")."
            )


class PhaseTimes(defaultdict):
    """Seconds per named phase (``decode``, ``encoder``, ``temporal_peaks``, ``write``, ...)."""

    def __init__(self):
        super().__init__(float)

    def add(self, phase: str, seconds: float) -> None:
        self[phase] += seconds


class TimedVisionEncoder:
    """Delegates to a vision encoder and adds the time spent in ``encode_frames`` to ``times``."""

    def __init__(self, encoder, times: PhaseTimes, phase: str = "encoder"):
        self._encoder = encoder
        self._times = times
        self._phase = phase
        self.frames = 0

    def __getattr__(self, name):
        return getattr(self._encoder, name)

    def encode_frames(self, frames, batch_size: int = 64):
        t0 = time.perf_counter()
        try:
            return self._encoder.encode_frames(frames, batch_size=batch_size)
        finally:
            self._times.add(self._phase, time.perf_counter() - t0)
            self.frames += int(frames.shape[0])

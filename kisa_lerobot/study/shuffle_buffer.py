"""A larger shuffle buffer for LeRobot's streaming dataset, for the study's CPU training runs.

Why: ``StreamingLeRobotDataset`` reads a one-shard dataset in file order and yields a random frame
of a 1000-frame buffer; ``lerobot-train`` builds it without a ``buffer_size`` and has no flag for
one. With ~230-frame episodes a batch then comes from the last four or five episodes read, and a
run shorter than an epoch ends fitted to the end of the file, which costs the policies much of
their success (docs/results.md). A buffer holding every frame makes each pass a full random
permutation, at the same per-frame read cost; the first batch waits for one full read of the dataset.

A buffer that held every frame of a camera-less dataset also keeps them for the next pass: LeRobot
re-reads and re-assembles every frame (state / action history windows) at each pass, a wait of
seconds per pass and per run even on the small presets' datasets. The later
passes are fresh permutations of the same frames, drawn with the dataset's own rng, so what a run
sees is distributed as before. Datasets with cameras are never kept (memory; image transforms).

Applied in the warm training server's forked children only (``kisa_lerobot.study.warm_train``),
just before they call LeRobot's ``lerobot_train.main()``; the process then exits.
"""

from __future__ import annotations

import functools

import numpy as np


def use_streaming_shuffle_buffer(frames: int) -> None:
    """Every ``StreamingLeRobotDataset`` built afterwards in this process shuffles through a buffer of
    ``frames`` frames unless its caller passes ``buffer_size`` (``lerobot-train`` does not)."""
    if int(frames) < 1:
        raise ValueError(f"The streaming shuffle buffer must hold at least 1 frame, got {frames}.")
    from lerobot.datasets import streaming_dataset

    cls = streaming_dataset.StreamingLeRobotDataset
    original = getattr(cls.__init__, "__wrapped__", cls.__init__)

    @functools.wraps(original)
    def __init__(self, *args, buffer_size: int = int(frames), **kwargs):
        original(self, *args, buffer_size=buffer_size, **kwargs)

    cls.__init__ = __init__
    iterate = getattr(cls.__iter__, "__wrapped__", cls.__iter__)

    @functools.wraps(iterate)
    def __iter__(self):
        kept = getattr(self, "_kisa_kept_frames", None)
        if kept is not None:
            rng = self.rng if self.shuffle else np.random.default_rng(self.seed)
            for i in rng.permutation(len(kept)):
                yield kept[i]
            return
        frames = []
        for frame in iterate(self):
            frames.append(frame)
            yield frame
        if not self.meta.camera_keys and len(frames) <= self.buffer_size:
            self._kisa_kept_frames = frames

    cls.__iter__ = __iter__

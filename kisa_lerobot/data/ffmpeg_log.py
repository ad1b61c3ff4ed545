"""FFmpeg's own log level for a block of PyAV work.

PyAV ignores FFmpeg's messages until someone reinstates FFmpeg's default callback, which LeRobot does
while it writes datasets; from then on every muxed video prints an INFO line and every damaged packet
its decoder's complaints, straight to the terminal. The level, unlike the callback, stays ours.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def ffmpeg_log_level(level: int) -> Iterator[None]:
    """FFmpeg prints only messages at ``level`` (``av.logging.ERROR``, ...) or worse in the block;
    FFmpeg's default (INFO) is put back afterwards."""
    import av

    av.logging.set_libav_level(level)
    try:
        yield
    finally:
        av.logging.set_libav_level(av.logging.INFO)

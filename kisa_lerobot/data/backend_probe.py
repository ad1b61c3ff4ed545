"""LeRobot's torchcodec probe, kept off the console.

We always decode with PyAV (``dataset_io.VIDEO_BACKEND``) and pass that backend wherever we open a
dataset. LeRobot's own tools (``dataset_tools``' edits, ``merge_datasets``) reopen their outputs
without a backend, so LeRobot probes torchcodec each time; where FFmpeg's shared libraries are
missing, the probe logs torchcodec's loading traceback (a screenful, once per call) before falling
back to PyAV, which is the backend we would have chosen anyway. Around those calls this filter drops
exactly that one record of that one logger; any other warning of LeRobot still shows.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

PROBE_LOGGER = "lerobot.utils.import_utils"


class _PyavFallbackFilter(logging.Filter):
    """Drops the probe's "... falling back to 'pyav' as a default decoder" record."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "back to 'pyav' as a default decoder" not in record.getMessage()


_FILTER = _PyavFallbackFilter()
_depth = 0  # nested uses share the one filter; the outermost removes it


@contextmanager
def quiet_backend_probe() -> Iterator[None]:
    """While LeRobot reopens datasets itself, its fallback-to-PyAV notice is not printed."""
    global _depth
    logger = logging.getLogger(PROBE_LOGGER)
    logger.addFilter(_FILTER)
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0:
            logger.removeFilter(_FILTER)

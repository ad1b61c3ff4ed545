"""The one datatrove ``PipelineStep`` kisa-lerobot needs: call a picklable ``fn(rank, world_size)``.

Kept in its own module so that importing ``kisa_lerobot.sharding.jobs`` does not import datatrove (an
optional dependency), while the step class stays importable by name in every worker process.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from datatrove.pipeline.base import PipelineStep
from datatrove.utils.logging import logger

from kisa_lerobot.cli import DEBUG_ENV, UserError, one_line


class CallStep(PipelineStep):
    """Runs ``fn(rank, world_size)`` for its rank; ``fn`` writes that rank's shard (or the merge).

    A user error (a malformed input file, ...) is logged as one line; the executor would log it
    again with its traceback, so the rank's log sinks are closed first, unless ``KISA_DEBUG`` is
    set. The command that ran the executor then reports the error as one line."""

    type = "kisa"

    def __init__(self, fn: Callable[[int, int], None], name: str):
        super().__init__()
        self.fn = fn
        self.name = name

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        try:
            self.fn(rank, world_size)
        except UserError as e:
            logger.error(f"rank {rank}: {one_line(str(e))}")
            if os.environ.get(DEBUG_ENV, "").strip().lower() in ("", "0", "false", "no"):
                logger.remove()
            raise

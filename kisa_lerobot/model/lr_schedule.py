"""The learning-rate schedules shared by KISA's loop and the policies' LeRobot scheduler.

A pure function of the step, so a resumed run continues the same curve with no scheduler state
to save: a checkpoint's step is enough.
"""

from __future__ import annotations

import math

LR_SCHEDULES = ("constant", "cosine")


def lr_factor(
    schedule: str, step: int, total_steps: int, warmup_steps: int = 0, final_ratio: float = 0.0
) -> float:
    """Multiplier of the base lr at ``step`` (0-based) of a ``total_steps`` run: ``constant`` is 1;
    ``cosine`` warms up linearly for ``warmup_steps``, then decays to ``final_ratio`` at the last step."""
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ValueError(f"lr schedule {schedule!r} is not one of {LR_SCHEDULES}.")
    if step < warmup_steps:
        return (step + 1) / (warmup_steps + 1)
    done = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return final_ratio + (1.0 - final_ratio) * 0.5 * (1.0 + math.cos(math.pi * done))

"""A floor under the dataset standard deviations the policies normalise with.

LeRobot's MEAN_STD normaliser divides by ``std + 1e-8``. Playtable has features that are constant
up to simulator noise in the demonstrations — the hand's roll and pitch (std ~1.5e-4 rad), block
tilts (~4e-12 rad), the roll / pitch actions (~3e-3) — so in closed loop a drift of a thousandth of
a radian becomes a 9-sigma input, and in training the
near-constant action dimensions get normalised targets tens of sigmas wide. Flooring the std at a
physically negligible value (default 0.01: 1 cm, 0.01 rad, 1 % of the action range) keeps such
features from dominating, and leaves every feature that really varies untouched.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def floor_std(stats: dict[str, dict[str, Any]] | None, min_std: float) -> dict[str, dict[str, Any]] | None:
    """A copy of LeRobot dataset stats with every ``std`` raised to at least ``min_std``."""
    if stats is None or min_std <= 0:
        return stats
    out = {}
    for key, feature_stats in stats.items():
        feature_stats = dict(feature_stats)
        if "std" in feature_stats:
            std = feature_stats["std"]
            if isinstance(std, torch.Tensor):
                feature_stats["std"] = std.clamp(min=min_std)
            else:
                feature_stats["std"] = np.maximum(np.asarray(std, dtype=np.float64), min_std)
        out[key] = feature_stats
    return out

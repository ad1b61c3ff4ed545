"""LCBC's processors: LeRobot's default rename -> batch -> device -> normalise pipeline, with the
dataset stds floored at ``normalization_min_std`` (see ``kisa_lerobot.policy_common.stats``).

The instruction needs no processor step: ``task`` travels as complementary data and is
embedded (and cached) inside the policy by the frozen MiniLM.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from kisa_lerobot.policy_common.stats import floor_std

from .configuration_lcbc import LCBCConfig


def make_lcbc_pre_post_processors(
    config: LCBCConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, floor_std(dataset_stats, config.normalization_min_std))

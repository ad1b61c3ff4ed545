"""LCBC's processors: LeRobot's default rename -> batch -> device -> normalise pipeline, with the
dataset stds floored at ``normalization_min_std`` (see ``kisa_lerobot.policy_common.stats``) and,
with ``--policy.window_loading=memory`` (default), the step that gathers the history windows from
the dataset's columns held in memory (``kisa_lerobot.policy_common.windows``).

The instruction needs no processor step: ``task`` travels as complementary data and is
embedded (and cached) inside the policy by the frozen MiniLM.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from kisa_lerobot.policy_common.processors import make_state_policy_processors

from .configuration_lcbc import LCBCConfig


def make_lcbc_pre_post_processors(
    config: LCBCConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    dataset_meta: Any | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_state_policy_processors(config, dataset_stats, dataset_meta)

"""LISA's processors: the pipeline LCBC uses (``kisa_lerobot.policy_common.processors``: LeRobot's
default steps, dataset stds floored at ``normalization_min_std``, the in-memory history windows of
``--policy.window_loading=memory``), plus (annotations mode) the step that carries the dataset's
``skill_index`` column to ``forward`` (see ``kisa_lerobot.policy_common.annotations``).

The lookup step sits after batching and before the device move; its table is saved with the
preprocessor (safetensors), so a resumed run gets the same skills without the raw column.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from kisa_lerobot.policy_common.annotations import SkillAnnotationLookupStep, require_annotated
from kisa_lerobot.policy_common.processors import make_state_policy_processors, training_dataset_meta

from .configuration_lisa import LISAConfig


def make_lisa_pre_post_processors(
    config: LISAConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    dataset_meta: Any | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    extra = []
    if config.skill_source == "annotations":
        meta = training_dataset_meta(config, dataset_meta)
        if meta is not None:
            require_annotated(meta)
            extra.append(SkillAnnotationLookupStep.from_dataset(meta, config.window_offsets))
        else:  # rollout-only pipeline: there is no dataset index to look up
            extra.append(SkillAnnotationLookupStep(offsets=config.window_offsets, num_frames=0))
    return make_state_policy_processors(config, dataset_stats, dataset_meta, extra)

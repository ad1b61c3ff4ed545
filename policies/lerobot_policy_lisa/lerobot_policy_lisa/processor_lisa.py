"""LISA's processors: LeRobot's default pipeline (dataset stds floored at ``normalization_min_std``,
see ``kisa_lerobot.policy_common.stats``), plus (annotations mode) the step that carries
the dataset's ``skill_index`` column to ``forward`` (see ``kisa_lerobot.policy_common.annotations``).

The lookup step sits after batching and before the device move; its table is saved with the
preprocessor (safetensors), so a resumed run gets the same skills without the raw column.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from kisa_lerobot.policy_common.annotations import SkillAnnotationLookupStep, require_annotated
from kisa_lerobot.policy_common.stats import floor_std

from .configuration_lisa import LISAConfig


def make_lisa_pre_post_processors(
    config: LISAConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    dataset_meta: Any | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    s = make_default_policy_processor_steps(config, floor_std(dataset_stats, config.normalization_min_std))
    input_steps = [s.rename_observations, s.add_batch_dim]
    if config.skill_source == "annotations":
        # lerobot-train passes no dataset_meta to policy processor factories; make_policy leaves it on the config.
        meta = dataset_meta if dataset_meta is not None else getattr(config, "_runtime_dataset_meta", None)
        if meta is not None:
            require_annotated(meta)
            input_steps.append(SkillAnnotationLookupStep.from_dataset(meta, config.observation_delta_indices))
        else:  # rollout-only pipeline: there is no dataset index to look up
            input_steps.append(
                SkillAnnotationLookupStep(offsets=config.observation_delta_indices, num_frames=0)
            )
    input_steps += [s.to_device, s.normalize]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=[s.unnormalize, s.to_cpu])

"""The pre / post-processor pipelines LCBC and LISA share.

LeRobot's default steps (rename -> batch -> device -> normalise; unnormalise -> cpu) with the
dataset stds floored at ``normalization_min_std`` (``kisa_lerobot.policy_common.stats``), plus, before
the device move, the policy's own steps over the raw batch: with ``--policy.window_loading=memory``
the ``HistoryWindowStep`` that gathers the (state, action) windows by frame index
(``kisa_lerobot.policy_common.windows``), and whatever the policy adds (LISA: its skill lookup).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from lerobot.processor import ProcessorStep
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.utils.constants import ACTION

from kisa_lerobot.policy_common.features import state_keys
from kisa_lerobot.policy_common.stats import floor_std
from kisa_lerobot.policy_common.windows import HistoryWindowStep


def training_dataset_meta(config, dataset_meta: Any | None) -> Any | None:
    """The dataset a fresh pipeline is built for: the argument, or what ``make_policy`` left on the
    config (``lerobot-train`` passes no ``dataset_meta`` to policy processor factories)."""
    return dataset_meta if dataset_meta is not None else getattr(config, "_runtime_dataset_meta", None)


def history_window_step(config, dataset_meta: Any | None) -> HistoryWindowStep | None:
    """The window step of ``window_loading=memory`` (None otherwise); without a dataset (a rollout-only
    pipeline) it has no table and passes batches through."""
    if config.window_loading != "memory":
        return None
    keys = [*state_keys(config), ACTION]
    # the actions reach past the current frame only with chunks (older checkpoints: no action_offsets)
    action_offsets = config.action_window_offsets if config.chunk_size > 1 else None
    if dataset_meta is None:
        return HistoryWindowStep(
            dataset_root=None, keys=keys, offsets=config.window_offsets, action_offsets=action_offsets
        )
    return HistoryWindowStep.from_dataset(dataset_meta, keys, config.window_offsets, action_offsets)


def make_state_policy_processors(
    config,
    dataset_stats: dict | None = None,
    dataset_meta: Any | None = None,
    extra_steps: Sequence[ProcessorStep] = (),
):
    """(preprocessor, postprocessor) for a state-based policy of this package."""
    s = make_default_policy_processor_steps(config, floor_std(dataset_stats, config.normalization_min_std))
    steps: list[ProcessorStep] = [s.rename_observations, s.add_batch_dim, *extra_steps]
    window = history_window_step(config, training_dataset_meta(config, dataset_meta))
    if window is not None:
        steps.append(window)
    steps += [s.to_device, s.normalize]
    return make_policy_processor_pipelines(input_steps=steps, output_steps=[s.unnormalize, s.to_cpu])

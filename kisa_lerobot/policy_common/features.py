"""How the state-based policies read a batch: one state vector per step.

``observation.state`` (robot) and ``observation.environment_state`` (scene) are concatenated in
that order, whichever of the two the config declares. Works on a single step [B, D] and on a
history window [B, T, D]; ``<key>_is_pad`` masks from ``delta_timestamps`` become ``valid``.
"""

from __future__ import annotations

import torch
from lerobot.configs import FeatureType, PreTrainedConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

STATE_KEYS = (OBS_STATE, OBS_ENV_STATE)


def state_keys(config: PreTrainedConfig) -> list[str]:
    keys = [k for k in STATE_KEYS if k in (config.input_features or {})]
    if not keys:
        raise ValueError(
            f"This policy is state-based: its input features must include {OBS_STATE!r} and/or "
            f"{OBS_ENV_STATE!r}, got {sorted(config.input_features or {})}. Train it on a dataset with those columns."
        )
    return keys


def state_dim(config: PreTrainedConfig) -> int:
    return sum(int(config.input_features[k].shape[0]) for k in state_keys(config))


def action_dim(config: PreTrainedConfig) -> int:
    ft = (config.output_features or {}).get(ACTION)
    if ft is None or ft.type is not FeatureType.ACTION:
        raise ValueError(
            f"The policy needs an {ACTION!r} output feature; got {sorted(config.output_features or {})}."
        )
    return int(ft.shape[0])


def gather_states(batch: dict, config: PreTrainedConfig) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Concatenated states ([B, D] or [B, T, D]) and a valid mask ([B, T] bool) when the batch is a window."""
    keys = state_keys(config)
    missing = [k for k in keys if k not in batch]
    if missing:
        raise KeyError(f"Batch lacks {missing}; the policy was configured with inputs {keys}.")
    states = torch.cat([batch[k].float() for k in keys], dim=-1)
    if states.ndim == 2:
        return states, None
    valid = torch.ones(states.shape[:2], dtype=torch.bool, device=states.device)
    for k in keys:
        pad = batch.get(f"{k}_is_pad")
        if pad is not None:
            valid &= ~pad.bool()
    return states, valid


def tasks_of(batch: dict, batch_size: int) -> list[str]:
    """The instruction per sample (``task`` is list[str] in LeRobot batches); a clear error when absent."""
    task = batch.get("task")
    if task is None:
        raise KeyError(
            "Batch has no 'task': LCBC/LISA are instruction-conditioned. Datasets provide it per frame; "
            "envs must expose task_description so lerobot-eval adds it."
        )
    if isinstance(task, str):
        task = [task] * batch_size
    task = list(task)
    if len(task) != batch_size:
        raise ValueError(f"Batch has {len(task)} instructions for {batch_size} samples.")
    return task

"""LCBC: a decision transformer over (state, action) tokens, conditioned on the instruction.

Prefix token = projected MiniLM sentence embedding of ``task``; the window is the last
``context_length`` frames from ``delta_timestamps``. Loss: MSE between predicted and dataset
actions (normalised space) at every non-padded position of the window. At rollout
``select_action`` keeps the same window in a ``RolloutHistory`` and returns one action per call.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import nn

from kisa_lerobot.policy_common.features import action_dim, gather_states, state_dim, tasks_of
from kisa_lerobot.policy_common.history import RolloutHistory
from kisa_lerobot.policy_common.text import TEXT_DIM, get_instruction_embedder
from kisa_lerobot.policy_common.transformer import DecisionTransformer

from .configuration_lcbc import LCBCConfig


class LCBCPolicy(PreTrainedPolicy):
    config_class = LCBCConfig
    name = "lcbc"

    def __init__(self, config: LCBCConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.state_dim = state_dim(config)
        self.action_dim = action_dim(config)
        self.text = get_instruction_embedder(config.text_encoder)
        self.instruction_proj = nn.Sequential(
            nn.Linear(TEXT_DIM, config.d_model), nn.LayerNorm(config.d_model)
        )
        self.model = DecisionTransformer(
            self.state_dim,
            self.action_dim,
            config.context_length,
            d_model=config.d_model,
            n_heads=config.n_heads,
            n_layers=config.n_layers,
            dropout=config.dropout,
            action_tokens=config.action_history,
        )
        self.history = RolloutHistory(config.context_length)

    def get_optim_params(self) -> list[dict]:
        return [{"params": [p for p in self.parameters() if p.requires_grad]}]

    def reset(self) -> None:
        self.history.reset()

    def _prefix(self, tasks: list[str], device) -> torch.Tensor:
        return self.instruction_proj(self.text.pooled(tasks, device))[:, None]

    def forward(self, batch: dict, reduction: str = "mean") -> tuple[torch.Tensor, dict]:
        states, valid = gather_states(batch, self.config)
        if states.ndim == 2:  # a single frame: a window of one
            states, valid = (
                states[:, None],
                torch.ones(states.shape[0], 1, dtype=torch.bool, device=states.device),
            )
        actions = batch[ACTION].float()
        if actions.ndim == 2:
            actions = actions[:, None]
        if ACTION + "_is_pad" in batch:
            valid = valid & ~batch[ACTION + "_is_pad"].bool()
        prefix = self._prefix(tasks_of(batch, states.shape[0]), states.device)
        pred = self.model(states, actions, prefix, valid)
        err = F.mse_loss(pred, actions, reduction="none").mean(-1)  # [B, T]
        w = valid.float()
        per_sample = (err * w).sum(1) / w.sum(1).clamp(min=1.0)
        loss = per_sample if reduction == "none" else per_sample.mean()
        return loss, {"bc_loss": float(per_sample.mean().detach())}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """The action for the current frame, [B, 1, A]; updates the rollout history."""
        state, _ = gather_states(batch, self.config)
        if state.ndim == 3:
            state = state[:, -1]
        tasks = tasks_of(batch, state.shape[0])
        self.history.push(state, tasks, self.action_dim)
        h = self.history
        pred = self.model(h.states, h.actions, self._prefix(tasks, state.device), h.valid)
        action = pred[:, -1]
        h.record_action(action)
        return action[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        return self.predict_action_chunk(batch)[:, 0]

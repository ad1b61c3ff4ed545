"""LCBC: a decision transformer over (state, action) tokens, conditioned on the instruction.

Prefix token = projected MiniLM sentence embedding of ``task``; the window is the last
``context_length`` frames. Every state predicts a chunk of ``chunk_size`` actions (1: its own);
loss: MSE between predicted and dataset actions (normalised space; the gripper optionally a logit,
``kisa_lerobot.policy_common.actions``) at every non-padded position of the window. At rollout
``select_action`` keeps the same window in a ``RolloutHistory`` and returns one action per call,
taken from the chunks by a ``ChunkExecutor`` (queue or temporal ensembling).
"""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import nn

from kisa_lerobot.policy_common.actions import ActionHead, ChunkExecutor
from kisa_lerobot.policy_common.features import action_dim, state_dim
from kisa_lerobot.policy_common.history import (
    RolloutHistory,
    add_state_noise,
    current_state,
    training_window,
)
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
        self.model = DecisionTransformer.for_policy(config, config.n_layers)
        self.action_head = ActionHead(config, dataset_stats)
        self.history = RolloutHistory(config.context_length)
        self.executor = ChunkExecutor(
            config.chunk_size, config.n_action_steps, config.temporal_ensemble_coeff
        )

    def get_optim_params(self) -> list[dict]:
        return [{"params": [p for p in self.parameters() if p.requires_grad]}]

    def reset(self) -> None:
        self.history.reset()
        self.executor.reset()

    def reset_rows(self, rows) -> None:
        """Forget the rollout history of the given batch rows only (their next step starts afresh),
        for an evaluator that steps many envs in one batch and starts their episodes at different times."""
        self.history.reset_rows(rows)

    def _prefix(self, tasks: list[str], device) -> torch.Tensor:
        return self.instruction_proj(self.text.pooled(tasks, device))[:, None]

    def forward(self, batch: dict, reduction: str = "mean") -> tuple[torch.Tensor, dict]:
        w = training_window(batch, self.config)
        if self.training:
            w = add_state_noise(w, self.config.state_noise_std)
        prefix = self._prefix(w.tasks, w.states.device)
        pred = self.model(w.states, w.actions, prefix, w.action_valid)
        per_sample = self.action_head.loss(pred, w.targets, w.target_valid)
        loss = per_sample if reduction == "none" else per_sample.mean()
        return loss, {"bc_loss": float(per_sample.mean().detach())}

    def _chunk(self, batch: dict) -> torch.Tensor:
        """The chunk [B, k, A] predicted at the current frame, the frame pushed into the rollout history;
        rows whose history restarted (a new instruction) also restart their executor."""
        state, tasks = current_state(batch, self.config)
        self.executor.restart(self.history.push(state, tasks, self.action_dim))
        return self.action_head.decode(self.history.predict(self.model, self._prefix(tasks, state.device)))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """The chunk of ``chunk_size`` actions predicted for the current frame, [B, k, A], its first
        action recorded as the one taken (what ``select_action`` does without a queue or ensembling)."""
        chunk = self._chunk(batch)
        self.history.record_action(chunk[:, 0])
        return chunk

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        """The action to execute now, [B, A]: from this step's chunk by the executor."""
        action = self.executor.step(self._chunk(batch))
        self.history.record_action(action)
        return action

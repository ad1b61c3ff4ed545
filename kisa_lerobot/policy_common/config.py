"""What the LCBC and LISA configs share: a (state, action) history window and Adam.

Both policies see the last ``context_length`` frames through LeRobot's ``delta_timestamps`` and
train with plain Adam, so the LeRobot config hooks for that live here once.
"""

from __future__ import annotations

from lerobot.optim import AdamConfig

from kisa_lerobot.policy_common.features import action_dim, state_keys


class HistoryWindowConfig:
    """Mixin for a ``PreTrainedConfig`` with ``context_length``, ``d_model``, ``n_heads`` and
    ``optimizer_lr`` / ``optimizer_weight_decay`` / ``optimizer_grad_clip_norm`` fields."""

    def check_sizes(self) -> None:
        if self.context_length < 1:
            raise ValueError(f"context_length must be >= 1, got {self.context_length}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.context_length, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(1 - self.context_length, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        """Adam at the policy lr (LISA adds the skill predictor's lr as a param group)."""
        return AdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        state_keys(self)
        action_dim(self)

"""What the LCBC and LISA configs share: a (state, action) history window, Adam and its lr schedule.

Both policies see the last ``context_length`` frames through LeRobot's ``delta_timestamps`` and
train with Adam, so the LeRobot config hooks for that live here once.

The schedule: ``constant`` (the paper) or ``cosine``, a decay over the whole run (``--steps``, which
LeRobot hands the scheduler) to ``lr_final_ratio`` x the lr, after ``lr_warmup_steps`` of linear
warm-up. Why offer it: on short CPU runs the decay is what turns a noisy fit into a usable low level
(measured on the quick study preset's 100 GT-annotated demos, LISA's low level handed the true skill,
1000 x 64 steps, 24 chains: constant 1e-3 0.71 average length, constant 3e-3 1.71, cosine from 3e-3
2.38). LeRobot's own cosine scheduler needs the decay length in the config; this one reads the run's.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.optim import AdamConfig
from lerobot.optim.schedulers import LRSchedulerConfig
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR

from kisa_lerobot.model.lr_schedule import LR_SCHEDULES, lr_factor
from kisa_lerobot.policy_common.features import action_dim, state_keys


@LRSchedulerConfig.register_subclass("cosine_over_run")
@dataclass
class CosineOverRunSchedulerConfig(LRSchedulerConfig):
    """Linear warm-up for ``num_warmup_steps``, then cosine decay of every param group's lr to
    ``final_ratio`` x its value at the run's last step."""

    num_warmup_steps: int | None = 0
    final_ratio: float = 0.0

    def build(self, optimizer: Optimizer, num_training_steps: int) -> LambdaLR:
        warmup = int(self.num_warmup_steps or 0)
        return LambdaLR(
            optimizer,
            lambda step: lr_factor("cosine", step, int(num_training_steps), warmup, self.final_ratio),
        )


class HistoryWindowConfig:
    """Mixin for a ``PreTrainedConfig`` with ``context_length``, ``d_model``, ``n_heads``,
    ``optimizer_lr`` / ``optimizer_weight_decay`` / ``optimizer_grad_clip_norm`` and
    ``lr_schedule`` / ``lr_warmup_steps`` / ``lr_final_ratio`` fields."""

    def check_sizes(self) -> None:
        if self.context_length < 1:
            raise ValueError(f"context_length must be >= 1, got {self.context_length}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(
                f"--policy.lr_schedule={self.lr_schedule!r} is not one of {LR_SCHEDULES}: 'constant' keeps "
                "the lr (paper), 'cosine' decays it over the run's --steps."
            )
        if self.lr_warmup_steps < 0 or not 0.0 <= self.lr_final_ratio <= 1.0:
            raise ValueError(
                f"--policy.lr_warmup_steps must be >= 0 and --policy.lr_final_ratio in [0, 1], got "
                f"{self.lr_warmup_steps} and {self.lr_final_ratio}."
            )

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

    def get_scheduler_preset(self) -> CosineOverRunSchedulerConfig | None:
        if self.lr_schedule == "constant":
            return None
        return CosineOverRunSchedulerConfig(
            num_warmup_steps=self.lr_warmup_steps, final_ratio=self.lr_final_ratio
        )

    def validate_features(self) -> None:
        state_keys(self)
        action_dim(self)

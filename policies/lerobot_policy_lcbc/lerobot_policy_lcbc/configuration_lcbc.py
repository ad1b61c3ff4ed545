"""Configuration of LCBC (language-conditioned behaviour cloning), paper Table 9.

A decision transformer over a window of (state, action) tokens, conditioned on the frozen MiniLM
embedding of the instruction. The history window comes from LeRobot's ``delta_timestamps``: the
config's ``observation_delta_indices`` / ``action_delta_indices`` are the last
``context_length`` frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from kisa_lerobot.policy_common.features import action_dim, state_keys


@PreTrainedConfig.register_subclass("lcbc")
@dataclass
class LCBCConfig(PreTrainedConfig):
    context_length: int = 10
    """Frames of (state, action) history the transformer sees (the current frame included)."""
    d_model: int = 128
    n_heads: int = 4
    n_layers: int = 2
    dropout: float = 0.1
    text_encoder: str = "minilm"
    """Frozen instruction encoder (MiniLM, 384-d, bundled offline)."""

    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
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

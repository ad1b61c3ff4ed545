"""Configuration of LCBC (language-conditioned behaviour cloning), paper Table 9.

A decision transformer over a window of (state, action) tokens, conditioned on the frozen MiniLM
embedding of the instruction. The history window comes from LeRobot's ``delta_timestamps``: the
config's ``observation_delta_indices`` / ``action_delta_indices`` are the last
``context_length`` frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig

from kisa_lerobot.policy_common.config import HistoryWindowConfig


@PreTrainedConfig.register_subclass("lcbc")
@dataclass
class LCBCConfig(HistoryWindowConfig, PreTrainedConfig):
    context_length: int = 10
    """Frames of (state, action) history the transformer sees (the current frame included)."""
    d_model: int = 128
    n_heads: int = 4
    n_layers: int = 2
    dropout: float = 0.1
    action_history: bool = True
    """Past actions as tokens of the decision transformer (paper). False = a state-only history window,
    which avoids copying the previous action when demonstrations are few (the small study presets)."""
    text_encoder: str = "minilm"
    """Frozen instruction encoder (MiniLM, 384-d, bundled offline)."""

    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    lr_schedule: str = "constant"
    """'constant' (paper) or 'cosine': decay over the run's --steps to lr_final_ratio x the lr
    (kisa_lerobot.policy_common.config)."""
    lr_warmup_steps: int = 0
    lr_final_ratio: float = 0.0

    normalization_min_std: float = 0.01
    """Floor under the dataset stds used to normalise states and actions (0 = LeRobot's plain std):
    Playtable's hand roll / pitch are constant up to ~1e-4 in the demos, so without it a tiny drift in
    closed loop is a 9-sigma input (kisa_lerobot.policy_common.stats)."""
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
        self.check_sizes()

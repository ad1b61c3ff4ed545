"""Configuration of LCBC (language-conditioned behaviour cloning), paper Table 9.

A decision transformer over a window of (state, action) tokens, conditioned on the frozen MiniLM
embedding of the instruction. The history window comes from LeRobot's ``delta_timestamps``: the
config's ``observation_delta_indices`` / ``action_delta_indices`` are the last
``context_length`` frames.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from kisa_lerobot.policy_common.config import HistoryWindowConfig


@PreTrainedConfig.register_subclass("lcbc")
@dataclass
class LCBCConfig(HistoryWindowConfig, PreTrainedConfig):
    """The history window, widths, optimiser and normalisation fields are HistoryWindowConfig's."""

    n_layers: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_sizes()

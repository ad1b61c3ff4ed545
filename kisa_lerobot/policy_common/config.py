"""What the LCBC and LISA configs share: the (state, action) history window and widths, Adam and its lr
schedule, the normalisation.

Both policies see the last ``context_length`` frames and train with Adam, so those fields and
LeRobot's config hooks for them live here once.

The window: ``window_loading="memory"`` (default) declares no ``delta_timestamps`` to LeRobot, so
the dataset yields the current frame only, and the processor's ``HistoryWindowStep`` gathers the
windows by frame index from the dataset's state / action columns loaded once into tensors
(``kisa_lerobot.policy_common.windows``: the same windows and padding, at a small fraction of the
cost). ``"delta_timestamps"`` is LeRobot's own per-sample window assembly.

The defaults are the settings measured best for short CPU runs (docs/results.md); the paper's
(``--policy.optimizer_lr=1e-4 --policy.lr_schedule=constant --policy.dropout=0.1
--policy.action_history=true``, LISA also ``--policy.skill_predictor_lr=1e-5
--policy.instruction_view=tokens``) are what the study's ``full`` preset passes.

The schedule: ``constant`` (the paper) or ``cosine``, a decay over the whole run (``--steps``, which
LeRobot hands the scheduler) to ``lr_final_ratio`` x the lr, after ``lr_warmup_steps`` of linear
warm-up. Why offer it: on short CPU runs the decay is what turns a noisy fit into a usable low level
(figures in docs/results.md). LeRobot's own cosine scheduler needs the decay length in the config;
this one reads the run's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode
from lerobot.optim import AdamConfig
from lerobot.optim.schedulers import LRSchedulerConfig
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR

from kisa_lerobot.model.lr_schedule import LR_SCHEDULES, lr_factor
from kisa_lerobot.policy_common.features import action_dim, state_keys
from kisa_lerobot.policy_common.windows import WINDOW_LOADINGS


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


@dataclass
class HistoryWindowConfig:
    """The fields and LeRobot hooks both policies share; mixed in before ``PreTrainedConfig``
    (``class LCBCConfig(HistoryWindowConfig, PreTrainedConfig)``), so they parse as ``--policy.<field>``."""

    context_length: int = 10
    """Frames of (state, action) history the policy sees (the current frame included)."""
    d_model: int = 128
    """Transformer width (the paper's 128)."""
    n_heads: int = 4
    dropout: float = 0.0
    """Transformer dropout (paper 0.1; short CPU runs fit better without)."""
    action_history: bool = False
    """Past actions as tokens of the decision transformer (paper: True). False (default) = a state-only
    history window, which avoids copying the previous action when demonstrations are few."""
    window_loading: str = "memory"
    """How training batches get their history windows: 'memory' (the dataset's state / action columns
    loaded once into tensors, windows gathered by frame index in the preprocessor) or
    'delta_timestamps' (LeRobot's dataset assembles each sample's window). Same windows either way;
    'memory' reads the dataset's parquet files from its root, so it needs a local LeRobot v3 dataset."""
    text_encoder: str = "minilm"
    """Frozen instruction encoder (MiniLM, 384-d, bundled offline)."""

    chunk_size: int = 1
    """Actions predicted at every state: its own and the next ``chunk_size - 1`` (ACT's action chunks);
    training supervises every one of them. 1 = one action per state (the paper)."""
    n_action_steps: int = 1
    """Actions of a chunk executed before the policy predicts again (<= chunk_size)."""
    temporal_ensemble_coeff: float | None = None
    """Execute the exponentially weighted average of every chunk predicted for this step (ACT's temporal
    ensembling, LeRobot's ``ACTTemporalEnsembler``: weight exp(-coeff * i), i = 0 the oldest); needs
    ``n_action_steps=1``. None: execute the chunks as they come."""
    binary_gripper: bool = False
    """Predict the last action dimension (the gripper) as open / closed: a logit trained by binary
    cross-entropy, executed as the data's open or closed value; False: regressed like the others."""
    state_noise_std: float = 0.0
    """Gaussian noise added to the (normalised) state inputs in training only: robustness to the
    states a closed loop drifts into."""

    optimizer_lr: float = 6e-3
    """Adam lr of the policy (LISA: of its low level; the skill predictor has its own). Paper 1e-4
    constant; the default's 6e-3 with the cosine decay learns in the few thousand steps a CPU affords."""
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    lr_schedule: str = "cosine"
    """'cosine' (default): decay over the run's --steps to lr_final_ratio x the lr; 'constant' (paper)."""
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

    def check_sizes(self) -> None:
        if self.context_length < 1:
            raise ValueError(f"context_length must be >= 1, got {self.context_length}")
        if self.chunk_size < 1 or not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(
                f"--policy.chunk_size must be >= 1 and --policy.n_action_steps in [1, chunk_size], got "
                f"{self.chunk_size} and {self.n_action_steps}."
            )
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                "--policy.temporal_ensemble_coeff averages a new chunk every step: set --policy.n_action_steps=1 "
                f"(got {self.n_action_steps}), or drop the ensembling."
            )
        if self.state_noise_std < 0:
            raise ValueError(f"--policy.state_noise_std must be >= 0, got {self.state_noise_std}.")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")
        if self.window_loading not in WINDOW_LOADINGS:
            raise ValueError(
                f"--policy.window_loading={self.window_loading!r} is not one of {WINDOW_LOADINGS}: 'memory' "
                "gathers history windows from in-memory columns, 'delta_timestamps' lets LeRobot's dataset do it."
            )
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
    def window_offsets(self) -> list[int]:
        """Frame offsets of the history window relative to the current frame: ``1 - T, ..., 0``."""
        return list(range(1 - self.context_length, 1))

    @property
    def action_window_offsets(self) -> list[int]:
        """Frame offsets of the actions a training sample needs: the window's (one per state, the past
        ones are the history tokens) and the ``chunk_size - 1`` after the current frame (its chunk)."""
        return list(range(self.window_offsets[0], self.chunk_size))

    @property
    def observation_delta_indices(self) -> list[int] | None:
        return self.window_offsets if self.window_loading == "delta_timestamps" else None

    @property
    def action_delta_indices(self) -> list[int] | None:
        return self.action_window_offsets if self.window_loading == "delta_timestamps" else None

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

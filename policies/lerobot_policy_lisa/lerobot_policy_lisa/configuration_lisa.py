"""Configuration of LISA (learning interpretable skill abstractions), paper Table 10.

Two levels. The skill predictor (1-layer transformer over the instruction's MiniLM tokens and
the state history) picks a skill every ``horizon`` = H steps; the low level (1-layer decision
transformer over (state, action) tokens) acts given that skill.

``skill_source`` selects where the skills come from:

- ``vq`` (LISA): unsupervised; the predictor's output is quantised by a 20-code VQ codebook
  (dim 16, EMA 0.99, commitment 0.25, k-means init) and trained end to end with
  loss = BC + VQ commitment (the 0.25 weight is the commitment weight).
- ``annotations`` (LISA + KISA / ground truth): the dataset's per-frame ``skill_index`` column
  names the skill; the predictor learns it by cross-entropy, the low level learns actions given
  the annotated skill (teacher forcing), decoupled (paper eq. 19). ``num_skills`` and the skill
  library's hash are read from the dataset's ``meta/skills.json`` and stored here, so they
  survive save / reload / resume.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig

from kisa_lerobot.policy_common.config import HistoryWindowConfig
from kisa_lerobot.policy_common.text import DEFAULT_CLAUSE_SEPARATOR

SKILL_SOURCES = ("vq", "annotations")
INSTRUCTION_VIEWS = ("tokens", "clauses")


@PreTrainedConfig.register_subclass("lisa")
@dataclass
class LISAConfig(HistoryWindowConfig, PreTrainedConfig):
    skill_source: str = "vq"
    """'vq' (skill discovery) or 'annotations' (the dataset's skill_index column)."""
    horizon: int = 10
    """H: the skill predictor chooses a new skill every H steps."""
    context_length: int = 10
    """Frames of history seen by both levels (the current frame included)."""
    d_model: int = 128
    n_heads: int = 4
    policy_layers: int = 1
    skill_predictor_layers: int = 1
    dropout: float = 0.1
    action_history: bool = True
    """Past actions as tokens of the decision transformer (paper). False = a state-only history window,
    which avoids copying the previous action when demonstrations are few (the small study presets)."""
    text_encoder: str = "minilm"
    instruction_view: str = "tokens"
    """What the skill predictor reads of the instruction: 'tokens' (MiniLM's per-token states, the
    paper) or 'clauses' (one MiniLM sentence embedding per clause, split at ``clause_separator``): for
    chained instructions each clause then names its skill the same way in every chain, so the
    predictor only has to learn which clause is current."""
    clause_separator: str = DEFAULT_CLAUSE_SEPARATOR
    """Regular expression between clauses (instruction_view=clauses)."""
    max_instruction_tokens: int = 64
    """MiniLM tokens of the instruction the skill predictor reads; a 5-task Playtable chain instruction
    is ~40 tokens, so 32 would cut off its last task(s)."""

    num_codes: int = 20
    code_dim: int = 16
    vq_decay: float = 0.99
    vq_commitment: float = 0.25
    vq_kmeans_init: bool = True
    vq_dead_code_ratio: float = 0.1
    """Codes whose EMA cluster size falls below this fraction of the mean are re-seeded from the batch
    (0 = never). Not in the paper's table; vector-quantize-pytorch's standard remedy against codebook
    collapse (on the toy problem of tests/policies it keeps distinct behaviours on distinct codes)."""

    num_skills: int | None = None
    """Size of the skill library (annotations mode); filled from meta/skills.json at training time."""
    skill_names: list[str] | None = None
    skill_library_sha256: str | None = None
    fps: float | None = None
    """Dataset frame rate, to align training decision points with the rollout's every-H-steps schedule."""

    optimizer_lr: float = 1e-4
    """Low-level policy learning rate."""
    skill_predictor_lr: float = 1e-5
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
        if self.skill_source not in SKILL_SOURCES:
            raise ValueError(
                f"--policy.skill_source={self.skill_source!r} is not one of {SKILL_SOURCES}: "
                "use 'vq' for skill discovery or 'annotations' for a KISA / ground-truth annotated dataset."
            )
        if self.instruction_view not in INSTRUCTION_VIEWS:
            raise ValueError(
                f"--policy.instruction_view={self.instruction_view!r} is not one of {INSTRUCTION_VIEWS}: "
                "'tokens' reads MiniLM's token states, 'clauses' one embedding per clause of the instruction."
            )
        try:
            re.compile(self.clause_separator)
        except re.error as err:
            raise ValueError(
                f"--policy.clause_separator={self.clause_separator!r} is not a valid regular expression: {err}"
            ) from err
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        self.check_sizes()

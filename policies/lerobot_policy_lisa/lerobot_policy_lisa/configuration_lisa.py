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
from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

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
    policy_layers: int = 1
    skill_predictor_layers: int = 1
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

    skill_predictor_lr: float = 1e-5
    """Adam lr of the skill predictor (a param group beside the low level's optimizer_lr)."""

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

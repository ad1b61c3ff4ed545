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
SKILL_CONTEXTS = ("rollout", "window")
VQ_ESTIMATORS = ("straight_through", "rotation")
VQ_BC_POSITIONS = ("all", "governed")


@PreTrainedConfig.register_subclass("lisa")
@dataclass
class LISAConfig(HistoryWindowConfig, PreTrainedConfig):
    skill_source: str = "vq"
    """'vq' (skill discovery) or 'annotations' (the dataset's skill_index column)."""
    horizon: int = 10
    """H: the skill predictor chooses a new skill every H steps."""
    skill_context: str = "rollout"
    """What the skill predictor reads when it is trained: 'rollout' = exactly what ``select_action``
    gives it at a decision, the ``context_length`` frames ending at the sample's last decision frame
    (the training window then reaches ``horizon - 1`` frames further back); 'window' = the sample's own
    window truncated at the decision frame (shorter history, another position embedding; the earlier
    implementation)."""
    policy_layers: int = 1
    skill_predictor_layers: int = 1
    low_level_instruction: bool = False
    """The low level also reads the pooled instruction embedding (a second prefix token), not only the
    skill; LISA's low level sees the skill only (paper)."""
    instruction_view: str = "clauses"
    """What the skill predictor reads of the instruction: 'tokens' (MiniLM's per-token states, the
    paper) or 'clauses' (default: one MiniLM sentence embedding per clause, split at ``clause_separator``): for
    chained instructions each clause then names its skill the same way in every chain, so the
    predictor only has to learn which clause is current."""
    clause_separator: str = DEFAULT_CLAUSE_SEPARATOR
    """Regular expression between clauses (instruction_view=clauses)."""
    subtask_instruction_prob: float = 0.3
    """Share of training samples whose skill predictor reads only the clause of the subtask its decision
    frame is in, with its context cut at that subtask's start: what CALVIN's subtask mode gives it at
    rollout (one clause, the history reset at every subtask), which chain instructions alone never
    show it. Applies with skill_source=annotations (skill discovery has no segments to cut at); a
    sample whose instruction has another number of clauses than its episode has skill segments keeps
    the whole instruction. 0 = the chain instruction only (the paper)."""
    skill_memory: bool = False
    """The skill predictor also reads the skill its previous decision chose (a learned "none" at a row's
    first decision, after a restart, or where the demos' frame is unlabelled): a chain instruction then
    only asks it whether the current clause is done, not which of the clauses it is on, which the
    states alone leave open on unseen compositions. Trained on the annotated skill of the previous
    decision frame (teacher forcing; the training window reaches ``horizon`` frames further back).
    skill_source=annotations with skill_context=rollout only."""
    skill_memory_dropout: float = 0.0
    """With skill_memory, the share of training samples whose previous skill reads "none" instead: the
    predictor then also learns to find the due clause from the states, for when its own earlier choice
    was wrong (a teacher-forced memory is always right)."""
    instruction_noise_std: float = 0.0
    """Gaussian noise (per dimension) added to the unit-norm MiniLM embeddings the skill predictor reads,
    in training only. An unseen phrasing can embed about as close to the opposite task's phrasings as
    to its own ("open" / "close", "left" / "right"); with noise the predictor learns to settle those
    from the state, which in CALVIN's chains allows one of them only. 0.025 moves an embedding by about
    0.5, the distance from a held-out phrasing to its nearest training phrasing."""
    completion_weight: float = 0.0
    """Extra behaviour-cloning weight of the samples whose current frame lies within
    ``completion_frames`` of the end of its annotated skill segment (the frames that finish a subtask:
    the button's press, the drawer's last push), relative to 1 for the others; the batch's weights are
    scaled to mean 1. Those frames are few in every demo and decide whether the subtask is done.
    skill_source=annotations only; 0 = plain behaviour cloning."""
    completion_frames: int = 8
    """How many frames, up to and including the keyframe, count as a segment's completion."""
    max_instruction_tokens: int = 64
    """MiniLM tokens of the instruction the skill predictor reads; a 5-task Playtable chain instruction
    is ~40 tokens, so 32 would cut off its last task(s)."""

    num_codes: int = 20
    code_dim: int = 16
    vq_decay: float = 0.99
    vq_commitment: float = 0.25
    vq_kmeans_init: bool = True
    vq_estimator: str = "straight_through"
    """How the behaviour-cloning gradient crosses the quantiser: 'straight_through' (the paper's
    estimator: the code's gradient copied to the predictor's output) or 'rotation' (the rotation trick,
    vector-quantize-pytorch's default for dim > 1)."""
    vq_bc_positions: str = "all"
    """Which window positions behaviour cloning covers in vq mode: 'all' (each position conditioned on
    the code that governed it: the current decision's, or the previous one's for the frames before it,
    both chosen at rollout's context; the training window reaches 2 x horizon - 1 frames back) or
    'governed' (only the positions from the current decision on, all conditioned on its code)."""
    vq_dead_code_ratio: float = 0.1
    """Codes whose EMA cluster size falls below this fraction of the mean are re-seeded from the batch
    (0 = never). Not in the paper's table; vector-quantize-pytorch's standard remedy against codebook
    collapse (on the toy problem of tests/policies it keeps distinct behaviours on distinct codes)."""

    num_skills: int | None = None
    """Size of the skill library (annotations mode); filled from meta/skills.json at training time."""
    skill_names: list[str] | None = None
    skill_texts: list[str] | None = None
    """Per skill, its text in the library (what ``generate_text`` reports as the active skill)."""
    skill_library_sha256: str | None = None
    fps: float | None = None
    """Dataset frame rate, to align training decision points with the rollout's every-H-steps schedule."""

    skill_predictor_lr: float = 1e-3
    """Adam lr of the skill predictor (a param group beside the low level's optimizer_lr; paper 1e-5,
    at which the high level barely moves in a few thousand steps)."""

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
        if not 0.0 <= self.subtask_instruction_prob <= 1.0:
            raise ValueError(
                f"--policy.subtask_instruction_prob must be in [0, 1], got {self.subtask_instruction_prob}."
            )
        for name, value, choices in (
            ("skill_context", self.skill_context, SKILL_CONTEXTS),
            ("vq_estimator", self.vq_estimator, VQ_ESTIMATORS),
            ("vq_bc_positions", self.vq_bc_positions, VQ_BC_POSITIONS),
        ):
            if value not in choices:
                raise ValueError(f"--policy.{name}={value!r} is not one of {choices}.")
        if self.vq_bc_positions == "all" and self.skill_source == "vq" and self.skill_context != "rollout":
            raise ValueError(
                "--policy.vq_bc_positions=all conditions each position on the code chosen at rollout's context "
                "for it: use it with --policy.skill_context=rollout, or set --policy.vq_bc_positions=governed."
            )
        if not 0.0 <= self.skill_memory_dropout <= 1.0:
            raise ValueError(
                f"--policy.skill_memory_dropout must be in [0, 1], got {self.skill_memory_dropout}."
            )
        if self.instruction_noise_std < 0:
            raise ValueError(
                f"--policy.instruction_noise_std must be >= 0, got {self.instruction_noise_std}."
            )
        if self.completion_weight < 0 or self.completion_frames < 1:
            raise ValueError(
                "--policy.completion_weight must be >= 0 and --policy.completion_frames >= 1, got "
                f"{self.completion_weight} and {self.completion_frames}."
            )
        if self.completion_weight > 0 and self.skill_source != "annotations":
            raise ValueError(
                "--policy.completion_weight weights the frames before each annotated keyframe: use it with "
                "--policy.skill_source=annotations (skill discovery has no keyframes)."
            )
        if self.skill_memory and (self.skill_source != "annotations" or self.skill_context != "rollout"):
            raise ValueError(
                "--policy.skill_memory=true feeds the skill predictor the annotated skill of its previous "
                "decision: use it with --policy.skill_source=annotations and --policy.skill_context=rollout."
            )
        self.check_sizes()

    @property
    def window_offsets(self) -> list[int]:
        """The training window: the low level's ``context_length`` frames, reaching back far enough that
        the skill predictor's rollout context at the last decision (and, with vq_bc_positions=all or
        skill_memory, at the one before) is in it."""
        reach = self.context_length
        if self.skill_context == "rollout":
            two = self.skill_memory or (self.skill_source == "vq" and self.vq_bc_positions == "all")
            decisions = 2 if two else 1
            reach += decisions * self.horizon - 1
        return list(range(1 - reach, 1))

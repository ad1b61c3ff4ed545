"""LISA: a skill predictor picks a skill every H steps; a decision transformer acts given it.

Training sample = a window of the last ``T = context_length`` frames ending at frame ``t``.
The decision point inside the window is the frame where a rollout would last have chosen a
skill, ``t0 = t - (frame_index % H)`` (position ``j0``), so training sees the same schedule as
``select_action``. The skill predictor reads the instruction tokens and the states up to ``j0``.

- ``vq``: its output at ``j0`` is quantised (VQ, straight-through) and conditions the low level;
  the BC loss covers the positions ``j0..T-1`` the code governs; loss = BC + commitment.
- ``annotations``: it is trained by cross-entropy to predict the annotated skill at ``j0``; the
  low level is conditioned, per position, on the annotated skill (teacher forcing; unknown
  frames get a learned "unknown" embedding) and trained by BC on every position. No gradient
  crosses between the two levels (decoupled, paper eq. 19).
"""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import nn
from vector_quantize_pytorch import VectorQuantize

from kisa_lerobot.data.columns import SKILL_INDEX, UNKNOWN_SKILL
from kisa_lerobot.policy_common.annotations import (
    FINGERPRINT_KEY,
    load_skill_table,
    lookup_window,
    require_annotated,
    table_fingerprint,
)
from kisa_lerobot.policy_common.features import action_dim, state_dim
from kisa_lerobot.policy_common.history import RolloutHistory, current_state, training_window, window_bc_loss
from kisa_lerobot.policy_common.text import TEXT_DIM, get_instruction_embedder
from kisa_lerobot.policy_common.transformer import DecisionTransformer, causal_encoder, encode_after_prefix

from .configuration_lisa import LISAConfig

logger = logging.getLogger(__name__)


class SkillPredictor(nn.Module):
    """1-layer transformer over [instruction tokens ; states]; state j sees the instruction and states <= j.

    Instruction tokens carry a learned position embedding of their own: in a chain instruction the
    order of the clauses is what says which skill comes first, and MiniLM's contextual states keep
    little of the token order (without it the first skill of an unseen chain is often wrong;
    docs/results.md)."""

    def __init__(
        self,
        state_dim: int,
        out_dim: int,
        context_length: int,
        d_model: int,
        n_heads: int,
        n_layers: int,
        dropout: float,
        max_text_tokens: int = 64,
    ):
        super().__init__()
        self.embed_text = nn.Linear(TEXT_DIM, d_model)
        self.embed_text_position = nn.Embedding(max_text_tokens, d_model)
        self.embed_state = nn.Linear(state_dim, d_model)
        self.embed_position = nn.Embedding(context_length, d_model)
        self.embed_type = nn.Embedding(2, d_model)
        self.input_norm = nn.LayerNorm(d_model)
        self.encoder = causal_encoder(d_model, n_heads, n_layers, dropout)
        self.output_norm = nn.LayerNorm(d_model)
        self.head = nn.Linear(d_model, out_dim)

    def forward(
        self, text: torch.Tensor, text_mask: torch.Tensor, states: torch.Tensor, valid: torch.Tensor
    ) -> torch.Tensor:
        """text [B,L,384], text_mask [B,L], states [B,T,S], valid [B,T] -> outputs at every state [B,T,out]."""
        t = states.shape[1]
        pos = self.embed_position(torch.arange(t, device=states.device))[None]
        text_pos = self.embed_text_position(torch.arange(text.shape[1], device=text.device))[None]
        text_tokens = self.input_norm(self.embed_text(text) + text_pos + self.embed_type.weight[0])
        state_tokens = self.input_norm(self.embed_state(states) + pos + self.embed_type.weight[1])
        hidden = encode_after_prefix(self.encoder, text_tokens, ~text_mask, state_tokens, ~valid)
        return self.head(self.output_norm(hidden))


class LISAPolicy(PreTrainedPolicy):
    config_class = LISAConfig
    name = "lisa"

    def __init__(self, config: LISAConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self._dataset_fingerprint: str | None = None
        self._dataset_table: tuple[torch.Tensor, torch.Tensor] | None = None  # (skills, episode_from)
        self._warned_stale_table = False
        if dataset_meta is not None and config.fps is None:
            config.fps = float(dataset_meta.fps)
        if config.skill_source == "annotations":
            if dataset_meta is not None:
                self._bind_skill_library(dataset_meta)
            if config.num_skills is None:
                raise ValueError(
                    "--policy.skill_source=annotations needs the number of skills: build the policy from an "
                    "annotated dataset (lerobot-train does) or load a checkpoint that recorded num_skills."
                )
        self.state_dim = state_dim(config)
        self.action_dim = action_dim(config)
        self.text = get_instruction_embedder(config.text_encoder, config.max_instruction_tokens)
        annotated = config.skill_source == "annotations"
        self.skill_predictor = SkillPredictor(
            self.state_dim,
            config.num_skills if annotated else config.code_dim,
            config.context_length,
            config.d_model,
            config.n_heads,
            config.skill_predictor_layers,
            config.dropout,
            config.max_instruction_tokens,
        )
        if annotated:
            self.vq = None
            self.skill_embedding = nn.Embedding(config.num_skills + 1, config.d_model)  # last = unknown
        else:
            self.vq = VectorQuantize(
                dim=config.code_dim,
                codebook_size=config.num_codes,
                decay=config.vq_decay,
                commitment_weight=config.vq_commitment,
                kmeans_init=config.vq_kmeans_init,
                kmeans_iters=10,
                dead_code_threshold_ratio=config.vq_dead_code_ratio,
            )
            self.code_proj = nn.Linear(config.code_dim, config.d_model)
        self.policy = DecisionTransformer.for_policy(config, config.policy_layers)
        self.history = RolloutHistory(config.context_length)
        self._current: torch.Tensor | None = None  # per env row: skill index [B] or code [B, code_dim]

    # ----------------------------------------------------------------- set-up
    def _bind_skill_library(self, dataset_meta) -> None:
        """Record the dataset's skill library in the config (so it survives reload) and check it matches."""
        library = require_annotated(dataset_meta)
        if self.config.num_skills is not None and self.config.num_skills != len(library):
            raise ValueError(
                f"The checkpoint was trained with {self.config.num_skills} skills but dataset "
                f"{dataset_meta.repo_id!r} has {len(library)} in meta/skills.json; annotate with the same library."
            )
        if self.config.skill_library_sha256 not in (None, library.sha256()):
            raise ValueError(
                f"Skill library of {dataset_meta.repo_id!r} differs from the checkpoint's "
                f"(sha256 {library.sha256()[:12]} vs {self.config.skill_library_sha256[:12]}): skill indices would mean "
                "different skills. Annotate with the checkpoint's library or train from scratch."
            )
        self.config.num_skills = len(library)
        self.config.skill_names = list(library.names)
        self.config.skill_library_sha256 = library.sha256()
        self._dataset_table = load_skill_table(dataset_meta)
        self._dataset_fingerprint = table_fingerprint(*self._dataset_table)

    def get_optim_params(self) -> list[dict]:
        """Two Adam groups: the low-level policy at ``optimizer_lr`` (first, the one LeRobot logs),
        the skill predictor at ``skill_predictor_lr`` (paper Table 10: 1e-4 / 1e-5)."""
        predictor = [p for p in self.skill_predictor.parameters() if p.requires_grad]
        ids = {id(p) for p in predictor}
        rest = [p for p in self.parameters() if p.requires_grad and id(p) not in ids]
        return [
            {"params": rest, "lr": self.config.optimizer_lr},
            {"params": predictor, "lr": self.config.skill_predictor_lr},
        ]

    def reset(self) -> None:
        self.history.reset()
        self._current = None

    def reset_rows(self, rows) -> None:
        """Forget the rollout history of the given batch rows only (their next step starts afresh and
        chooses a new skill), for an evaluator that steps many envs in one batch and starts their
        episodes at different times."""
        self.history.reset_rows(rows)

    # --------------------------------------------------------------- training
    def _decision_positions(self, batch: dict, t: int, device) -> torch.Tensor:
        """Window position j0 of the last skill decision before each sample's frame."""
        b = batch[ACTION].shape[0]
        ts = batch.get("timestamp")
        if ts is None or self.config.fps is None:
            return torch.full((b,), t - 1, dtype=torch.long, device=device)
        frame = torch.round(torch.as_tensor(ts, device=device).float().reshape(b) * self.config.fps).long()
        phase = torch.remainder(frame, self.config.horizon).clamp(max=t - 1)
        return (t - 1) - phase

    def annotated_skills(self, batch: dict, t: int) -> torch.Tensor:
        """The annotated skill of every window position, [B, t] int64 (-1 unknown), as carried by the
        preprocessor; looked up again in the training dataset's own table when the preprocessor's
        table is from another dataset (its fingerprint differs)."""
        skills = batch.get(SKILL_INDEX)
        fp = batch.get(FINGERPRINT_KEY)
        stale = fp is not None and self._dataset_fingerprint is not None and fp != self._dataset_fingerprint
        if stale and self._dataset_table is not None and "index" in batch:
            if not self._warned_stale_table:
                logger.warning(
                    "The preprocessor's skill table was built from another dataset (a reused checkpoint); "
                    "looking skills up in the training dataset's own table instead."
                )
                self._warned_stale_table = True
            skills = lookup_window(*self._dataset_table, batch["index"], self.config.window_offsets)
        if skills is None:
            raise KeyError(
                f"Batch has no {SKILL_INDEX!r} although --policy.skill_source=annotations. Preprocess training "
                "batches with the pipeline from make_lisa_pre_post_processors built from the annotated dataset "
                "(lerobot-train does this); its SkillAnnotationLookupStep adds the column."
            )
        skills = torch.as_tensor(skills).long()
        if skills.ndim == 1:
            skills = skills[:, None]
        if skills.shape[1] != t:
            raise ValueError(
                f"{SKILL_INDEX} has {skills.shape[1]} steps per sample, expected the window of {t}"
            )
        if skills.max() >= self.config.num_skills or skills.min() < UNKNOWN_SKILL:
            raise ValueError(
                f"{SKILL_INDEX} values span [{int(skills.min())}, {int(skills.max())}] but the library has "
                f"{self.config.num_skills} skills (-1 = unknown)."
            )
        return skills

    def _instruction(self, tasks: list[str], device) -> tuple[torch.Tensor, torch.Tensor]:
        """What the skill predictor reads of the instructions (``instruction_view``): [B, L, 384] + mask."""
        if self.config.instruction_view == "clauses":
            return self.text.clauses(tasks, self.config.clause_separator, device)
        return self.text.tokens(tasks, device)

    def _embed_skills(self, skills: torch.Tensor) -> torch.Tensor:
        idx = torch.where(skills < 0, torch.full_like(skills, self.config.num_skills), skills)
        return self.skill_embedding(idx)

    def forward(self, batch: dict, reduction: str = "mean") -> tuple[torch.Tensor, dict]:
        w = training_window(batch, self.config)
        states, actions, valid, act_valid = w.states, w.actions, w.valid, w.action_valid
        b, t = states.shape[:2]
        device = states.device
        text, text_mask = self._instruction(w.tasks, device)
        j0 = self._decision_positions(batch, t, device)
        rows = torch.arange(b, device=device)
        hl_valid = valid & (torch.arange(t, device=device)[None] <= j0[:, None])
        hl_out = self.skill_predictor(text, text_mask, states, hl_valid)[rows, j0]  # [B, out]
        info: dict[str, float] = {}

        if self.config.skill_source == "annotations":
            skills = self.annotated_skills(batch, t).to(device)
            target = skills[rows, j0]
            ce = F.cross_entropy(
                hl_out, target, ignore_index=UNKNOWN_SKILL, reduction="none"
            )  # 0 where unknown
            cond = self._embed_skills(skills)  # teacher forcing, per position
            prefix = cond[:, -1:]
            bc_mask = act_valid
            hl_loss = ce
            known = target != UNKNOWN_SKILL
            if known.any():
                info["skill_accuracy"] = float((hl_out.argmax(-1)[known] == target[known]).float().mean())
        else:
            quantized, codes, commit = self.vq(hl_out[:, None])
            code_vec = self.code_proj(quantized[:, 0])
            cond = code_vec[:, None].expand(b, t, -1)
            prefix = code_vec[:, None]
            bc_mask = act_valid & (torch.arange(t, device=device)[None] >= j0[:, None])
            hl_loss = commit.reshape(()).expand(b) if commit.numel() == 1 else commit.reshape(b, -1).mean(1)
            info["codes_used"] = float(torch.unique(codes).numel())

        pred = self.policy(states, actions, prefix, valid, state_condition=cond)
        bc = window_bc_loss(pred, actions, bc_mask)
        per_sample = bc + hl_loss
        info["bc_loss"] = float(bc.mean().detach())
        info["vq_loss" if self.vq is not None else "skill_ce"] = float(hl_loss.mean().detach())
        loss = per_sample if reduction == "none" else per_sample.mean()
        return loss, info

    # ---------------------------------------------------------------- rollout
    @torch.no_grad()
    def choose_skills(self, tasks: list[str], states: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """High level at the last window position: skill indices [B] (annotations) or codes [B, code_dim]."""
        text, text_mask = self._instruction(tasks, states.device)
        out = self.skill_predictor(text, text_mask, states, valid)[:, -1]
        if self.vq is None:
            return out.argmax(-1)
        quantized, _, _ = self.vq(out[:, None])
        return quantized[:, 0]

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """The action for the current frame, [B, 1, A]; a new skill is chosen every H steps per row."""
        state, tasks = current_state(batch, self.config)
        b = state.shape[0]
        h = self.history
        restarted = h.push(state, tasks, self.action_dim)
        due = restarted | (torch.remainder(h.steps, self.config.horizon) == 0)
        if self._current is None or self._current.shape[0] != b:
            due = torch.ones(b, dtype=torch.bool, device=state.device)
        if due.any():
            chosen = self.choose_skills(tasks, h.states, h.valid)
            self._current = (
                chosen
                if self._current is None or self._current.shape[0] != b
                else torch.where(due.reshape(-1, *([1] * (chosen.ndim - 1))), chosen, self._current)
            )
        if self.vq is None:
            h.set_extra("skill", self._current)
            cond = self._embed_skills(h.extras["skill"])
            prefix = cond[:, -1:]
        else:
            code_vec = self.code_proj(self._current)
            cond = code_vec[:, None].expand(b, self.config.context_length, -1)
            prefix = code_vec[:, None]
        return h.act(self.policy, prefix, state_condition=cond)

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        return self.predict_action_chunk(batch)[:, 0]

    @property
    def current_skills(self) -> torch.Tensor | None:
        """The skill (annotations) or code vector (vq) each env row is executing; for logging / tests."""
        return self._current

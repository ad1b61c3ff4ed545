"""LISA: a skill predictor picks a skill every H steps; a decision transformer acts given it.

Training sample = a window ending at frame ``f``. The low level reads its last ``T = context_length``
frames. The skill decision that governs ``f`` was taken at frame ``d = f - (frame_index % H)`` (the
rollout decides every H steps), and the skill predictor is trained on exactly what ``select_action``
gives it there (``skill_context="rollout"``): the instruction and the T frames ending at ``d``, read at
its last position. The training window therefore reaches ``H - 1`` frames further back (``2H - 1`` with
``vq_bc_positions="all"``), which costs nothing with the in-memory windows. ``skill_context="window"``
is the earlier scheme: the sample's own window truncated at ``d``.

- ``vq``: the predictor's output is quantised (VQ, straight-through by default) and conditions the low
  level; loss = BC + commitment. ``vq_bc_positions="all"``: the code of the decision before ``d`` is
  computed too, at its own rollout context, and every window position is conditioned on the code that
  governed it, so BC covers the whole window (rollout conditions each step the same way);
  ``"governed"``: only the positions from ``d`` on, all conditioned on the current code. The batch's
  code perplexity is logged.
- ``annotations``: the predictor is trained by cross-entropy to predict the annotated skill at ``d``;
  the low level is conditioned, per position, on the annotated skill (teacher forcing; unknown
  frames get a learned "unknown" embedding) and trained by BC on every position. No gradient
  crosses between the two levels (decoupled, paper eq. 19). With ``skill_memory`` the predictor also
  reads the annotated skill at ``d - H`` (the decision before; at rollout the row's own last choice).
"""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import nn
from vector_quantize_pytorch import VectorQuantize

from kisa_lerobot.data.columns import SKILL_INDEX, UNKNOWN_SKILL
from kisa_lerobot.policy_common.actions import ActionHead, ChunkExecutor
from kisa_lerobot.policy_common.annotations import (
    FINGERPRINT_KEY,
    SKILL_FRAMES_LEFT,
    SKILL_SEGMENT,
    SKILL_SEGMENTS,
    load_skill_table,
    lookup_window,
    require_annotated,
    table_fingerprint,
)
from kisa_lerobot.policy_common.features import action_dim, state_dim
from kisa_lerobot.policy_common.history import (
    RolloutHistory,
    add_state_noise,
    current_state,
    training_window,
)
from kisa_lerobot.policy_common.text import TEXT_DIM, get_instruction_embedder, split_clauses
from kisa_lerobot.policy_common.transformer import DecisionTransformer, causal_encoder, encode_after_prefix

from .configuration_lisa import LISAConfig

logger = logging.getLogger(__name__)


def code_perplexity(codes: torch.Tensor, num_codes: int) -> float:
    """exp(entropy) of the codes' frequencies in a batch: 1 = one code used, ``num_codes`` = all equally."""
    p = torch.bincount(codes.reshape(-1).long().cpu(), minlength=num_codes).float()
    p = p[p > 0] / p.sum()
    return float(torch.exp(-(p * p.log()).sum()))


class SkillPredictor(nn.Module):
    """1-layer transformer over [instruction tokens ; states]; state j sees the instruction and states <= j.

    Instruction tokens carry a learned position embedding of their own: in a chain instruction the
    order of the clauses is what says which skill comes first, and MiniLM's contextual states keep
    little of the token order (without it the first skill of an unseen chain is often wrong;
    docs/results.md). With ``memory_skills`` (``skill_memory``) every state token also carries the
    embedding of the skill the previous decision chose (index ``memory_skills`` = none)."""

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
        memory_skills: int | None = None,
    ):
        super().__init__()
        self.embed_memory = None if memory_skills is None else nn.Embedding(memory_skills + 1, d_model)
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
        self,
        text: torch.Tensor,
        text_mask: torch.Tensor,
        states: torch.Tensor,
        valid: torch.Tensor,
        previous: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """text [B,L,384], text_mask [B,L], states [B,T,S], valid [B,T], previous [B] (the previous
        decision's skill, with ``memory_skills``) -> outputs at every state [B,T,out]."""
        if (self.embed_memory is None) != (previous is None):
            raise ValueError(
                "This skill predictor was built "
                + ("without" if self.embed_memory is None else "with")
                + " skill_memory: pass `previous` (the previous decision's skill, or the none index) exactly "
                "when the policy's config has skill_memory=true."
            )
        t = states.shape[1]
        pos = self.embed_position(torch.arange(t, device=states.device))[None]
        text_pos = self.embed_text_position(torch.arange(text.shape[1], device=text.device))[None]
        text_tokens = self.input_norm(self.embed_text(text) + text_pos + self.embed_type.weight[0])
        state_in = self.embed_state(states) + pos + self.embed_type.weight[1]
        if previous is not None:
            state_in = state_in + self.embed_memory(previous.long())[:, None]
        state_tokens = self.input_norm(state_in)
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
            memory_skills=config.num_skills if config.skill_memory else None,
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
                rotation_trick=config.vq_estimator
                == "rotation",  # the library's default is the rotation trick
            )
            self.code_proj = nn.Linear(config.code_dim, config.d_model)
        self.policy = DecisionTransformer.for_policy(config, config.policy_layers)
        self.instruction_proj = (
            nn.Sequential(nn.Linear(TEXT_DIM, config.d_model), nn.LayerNorm(config.d_model))
            if config.low_level_instruction
            else None
        )
        self.action_head = ActionHead(config, dataset_stats)
        self.history = RolloutHistory(config.context_length)
        self.executor = ChunkExecutor(
            config.chunk_size, config.n_action_steps, config.temporal_ensemble_coeff
        )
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
        self.config.skill_texts = list(library.texts)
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
        self.executor.reset()
        self._current = None

    def reset_rows(self, rows) -> None:
        """Forget the rollout history of the given batch rows only (their next step starts afresh),
        for an evaluator that steps many envs in one batch and starts their episodes at different times."""
        self.history.reset_rows(rows)

    # --------------------------------------------------------------- training
    def _phases(self, batch: dict, b: int, device) -> torch.Tensor:
        """Frames since each sample's last skill decision, ``frame_index % H`` ([B]; 0 without timestamps)."""
        ts = batch.get("timestamp")
        if ts is None or self.config.fps is None:
            return torch.zeros(b, dtype=torch.long, device=device)
        frame = torch.round(torch.as_tensor(ts, device=device).float().reshape(b) * self.config.fps).long()
        return torch.remainder(frame, self.config.horizon)

    def _context(self, states: torch.Tensor, valid: torch.Tensor, end: torch.Tensor):
        """The ``context_length`` frames of the window ending at position ``end`` per row (what the skill
        predictor reads at rollout when it decides there): [B, T, S] and [B, T]."""
        t = self.config.context_length
        if int(end.min()) < t - 1:
            raise ValueError(
                f"The training window of {states.shape[1]} frames does not reach {t} frames before the skill "
                f"decision; it must be the policy's window_offsets ({len(self.config.window_offsets)} frames)."
            )
        idx = end[:, None] + torch.arange(1 - t, 1, device=states.device)[None]
        rows = torch.arange(states.shape[0], device=states.device)[:, None]
        return states[rows, idx], valid[rows, idx]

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
        cfg = self.config
        window = training_window(batch, cfg)  # the whole window: the skill context reaches back further
        if self.training:
            window = add_state_noise(window, cfg.state_noise_std)
        states_w, valid_w = window.states, window.valid
        b, w = states_w.shape[:2]
        t = min(cfg.context_length, w)
        device = states_w.device
        low = window.last(t)  # what the low level reads: its own context_length frames
        states, valid, actions = low.states, low.valid, low.actions
        act_valid = low.target_valid
        rows = torch.arange(b, device=device)
        positions = torch.arange(t, device=device)[None]
        phase = self._phases(batch, b, device)
        j0 = (t - 1) - phase  # low-level window position of the last decision (< 0: before the window)
        decision = (w - 1) - phase  # the same frame's position in the whole training window
        if (
            cfg.skill_context == "window"
        ):  # the earlier scheme: a decision before the window counts at its start
            decision = decision.clamp(min=w - t)
        hl_tasks, hl_valid_w = window.tasks, valid_w
        if self.training and cfg.subtask_instruction_prob > 0 and cfg.skill_source == "annotations":
            hl_tasks, hl_valid_w = self._subtask_view(batch, window.tasks, valid_w, decision)
        text, text_mask = self._instruction(hl_tasks, device)
        if self.training and cfg.instruction_noise_std > 0:
            text = text + cfg.instruction_noise_std * torch.randn_like(text)
        skills_w = self.annotated_skills(batch, w).to(device) if cfg.skill_source == "annotations" else None
        previous = None
        if cfg.skill_memory:  # the annotated skill of the decision frame H before, as rollout's last choice
            before = decision - cfg.horizon
            prev = skills_w[rows, before]
            known = hl_valid_w[rows, before] & (prev != UNKNOWN_SKILL)
            if self.training and cfg.skill_memory_dropout > 0:
                known = known & (torch.rand(b, device=device) >= cfg.skill_memory_dropout)
            previous = torch.where(known, prev, torch.full_like(prev, cfg.num_skills))

        def predict(end: torch.Tensor) -> torch.Tensor:
            if cfg.skill_context == "rollout":
                ctx_states, ctx_valid = self._context(states_w, hl_valid_w, end)
                return self.skill_predictor(text, text_mask, ctx_states, ctx_valid, previous)[:, -1]
            j = (end - (w - t)).clamp(min=0)
            hl_valid = hl_valid_w[:, -t:] & (positions <= j[:, None])
            return self.skill_predictor(text, text_mask, states, hl_valid)[rows, j]

        info: dict[str, float] = {}
        if cfg.skill_source == "annotations":
            hl_out = predict(decision)
            target = skills_w[rows, decision]
            hl_loss = F.cross_entropy(hl_out, target, ignore_index=UNKNOWN_SKILL, reduction="none")
            cond = self._embed_skills(skills_w[:, -t:])  # teacher forcing, per position
            prefix = cond[:, -1:]
            bc_mask = act_valid
            known = target != UNKNOWN_SKILL
            if known.any():
                info["skill_accuracy"] = float((hl_out.argmax(-1)[known] == target[known]).float().mean())
        else:
            both = cfg.vq_bc_positions == "all"
            hl_out = predict(decision)
            if both:  # the decision before, which governs the window's frames before `decision`
                hl_out = torch.cat([hl_out, predict(decision - cfg.horizon)])
            quantized, codes, commit = self.vq(hl_out[:, None])
            code_vec = self.code_proj(quantized[:, 0])
            codes = codes.reshape(-1)
            current = code_vec[:b]
            if both:
                before = positions < j0[:, None]
                cond = torch.where(before[..., None], code_vec[b:, None], current[:, None])
                bc_mask = act_valid
            else:
                cond = current[:, None].expand(b, t, -1)
                bc_mask = act_valid & (positions >= j0[:, None])[..., None]
            prefix = current[:, None]
            hl_loss = commit.reshape(()).expand(b) if commit.numel() == 1 else commit.reshape(-1, b).mean(0)
            info["codes_used"] = float(torch.unique(codes[:b]).numel())
            info["code_perplexity"] = code_perplexity(codes[:b], cfg.num_codes)

        prefix = self._low_level_prefix(prefix, window.tasks)
        pred = self.policy(states, actions, prefix, valid, state_condition=cond)
        bc = self.action_head.loss(pred, low.targets, bc_mask)
        if self.training and cfg.completion_weight > 0:
            bc = bc * self._completion_weights(batch, b, device)
        per_sample = bc + hl_loss
        info["bc_loss"] = float(bc.mean().detach())
        info["vq_loss" if self.vq is not None else "skill_ce"] = float(hl_loss.mean().detach())
        loss = per_sample if reduction == "none" else per_sample.mean()
        return loss, info

    def _completion_weights(self, batch: dict, b: int, device) -> torch.Tensor:
        """[B] ``1 + completion_weight`` for samples in a segment's last ``completion_frames`` frames,
        1 elsewhere, scaled to mean 1 over the batch."""
        cfg = self.config
        if SKILL_FRAMES_LEFT not in batch:
            raise ValueError(
                f"--policy.completion_weight needs the batch's {SKILL_FRAMES_LEFT!r}, which the preprocessor's "
                "skill lookup step adds from the dataset: train through lerobot-train (or call the policy's "
                "preprocessor on the batch)."
            )
        left = torch.as_tensor(batch[SKILL_FRAMES_LEFT]).long().reshape(-1).to(device)
        if left.shape != (b,):
            raise ValueError(f"{SKILL_FRAMES_LEFT} has shape {tuple(left.shape)}, expected ({b},).")
        w = 1.0 + cfg.completion_weight * (left < cfg.completion_frames).float()
        return w / w.mean()

    def _subtask_view(
        self, batch: dict, tasks: list[str], valid_w: torch.Tensor, decision: torch.Tensor
    ) -> tuple[list[str], torch.Tensor]:
        """``subtask_instruction_prob``: the instructions and context validity [B, W] the skill predictor
        reads, with each picked sample's instruction cut to the clause of its decision frame's skill
        segment and its context to that segment's frames (CALVIN's subtask mode at rollout)."""
        cfg = self.config
        if SKILL_SEGMENT not in batch or SKILL_SEGMENTS not in batch:
            raise ValueError(
                f"--policy.subtask_instruction_prob needs the batch's {SKILL_SEGMENT!r} / {SKILL_SEGMENTS!r}, which "
                "the preprocessor's skill lookup step adds from the dataset: train through lerobot-train (or call "
                "the policy's preprocessor on the batch)."
            )
        segment_w = torch.as_tensor(batch[SKILL_SEGMENT]).long().to(valid_w.device)
        if segment_w.shape != valid_w.shape:
            raise ValueError(
                f"{SKILL_SEGMENT} has shape {tuple(segment_w.shape)}, expected {tuple(valid_w.shape)}."
            )
        counts = torch.as_tensor(batch[SKILL_SEGMENTS]).long().reshape(-1).tolist()
        segment = segment_w[torch.arange(len(tasks), device=valid_w.device), decision]
        picked = (torch.rand(len(tasks)) < cfg.subtask_instruction_prob).nonzero().reshape(-1).tolist()
        out, keep = list(tasks), torch.ones_like(valid_w)
        for i in picked:
            clauses = split_clauses(tasks[i], cfg.clause_separator)
            if len(clauses) > 1 and len(clauses) == counts[i]:
                out[i] = clauses[int(segment[i])]
                keep[i] = segment_w[i] == segment[i]
        return out, valid_w & keep

    def _low_level_prefix(self, skill_prefix: torch.Tensor, tasks: list[str]) -> torch.Tensor:
        """The low level's prefix tokens: the skill, and with ``low_level_instruction`` the pooled instruction."""
        if self.instruction_proj is None:
            return skill_prefix
        pooled = self.text.pooled(tasks, skill_prefix.device)
        return torch.cat([skill_prefix, self.instruction_proj(pooled)[:, None]], dim=1)

    # ---------------------------------------------------------------- rollout
    def skill_logits(
        self,
        tasks: list[str],
        states: torch.Tensor,
        valid: torch.Tensor,
        previous: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The skill predictor's output at the last window position, [B, num_skills] logits with
        annotations ([B, code_dim] before quantisation with vq); differentiable, for fine-tuning the
        high level alone (``kisa_lerobot.study.high_level_dagger``). ``previous`` [B]: with
        ``skill_memory``, each row's previous choice (``num_skills`` = none)."""
        text, text_mask = self._instruction(tasks, states.device)
        return self.skill_predictor(text, text_mask, states, valid, previous)[:, -1]

    @torch.no_grad()
    def choose_skills(
        self,
        tasks: list[str],
        states: torch.Tensor,
        valid: torch.Tensor,
        previous: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """High level at the last window position: skill indices [B] (annotations) or codes [B, code_dim]."""
        out = self.skill_logits(tasks, states, valid, previous)
        if self.vq is None:
            return out.argmax(-1)
        quantized, _, _ = self.vq(out[:, None])
        return quantized[:, 0]

    def _chunk(self, batch: dict) -> torch.Tensor:
        """The chunk [B, k, A] predicted at the current frame; a new skill is chosen every H steps per
        row. Rows whose history restarted or whose skill changed restart their executor too (what was
        queued or ensembled belongs to the old skill)."""
        state, tasks = current_state(batch, self.config)
        b = state.shape[0]
        h = self.history
        restarted = h.push(state, tasks, self.action_dim)
        due = restarted | (torch.remainder(h.steps, self.config.horizon) == 0)
        fresh = self._current is None or self._current.shape[0] != b
        if fresh:
            due = torch.ones(b, dtype=torch.bool, device=state.device)
        if due.any():
            previous = self._previous_skills(b, None if fresh else restarted, state.device)
            chosen = self.choose_skills(tasks, h.states, h.valid, previous)
            if fresh:
                self._current = chosen
            else:
                shape = (-1, *([1] * (chosen.ndim - 1)))
                differs = (chosen != self._current).reshape(b, -1).any(-1)
                restarted = restarted | (due & differs)
                self._current = torch.where(due.reshape(shape), chosen, self._current)
        self.executor.restart(restarted)
        if self.vq is None:
            h.set_extra("skill", self._current)
            cond = self._embed_skills(h.extras["skill"])
            prefix = cond[:, -1:]
        else:
            code_vec = self.code_proj(self._current)
            if self.config.vq_bc_positions == "all":  # each step conditioned on the code it ran under
                h.set_extra("code", self._current)
                cond = self.code_proj(h.extras["code"])
            else:
                cond = code_vec[:, None].expand(b, self.config.context_length, -1)
            prefix = code_vec[:, None]
        pred = h.predict(self.policy, self._low_level_prefix(prefix, tasks), state_condition=cond)
        return self.action_head.decode(pred)

    def _previous_skills(self, b: int, restarted: torch.Tensor | None, device) -> torch.Tensor | None:
        """Each row's current skill as the skill memory of its next decision [B]; none (``num_skills``) for
        rows that restarted, and for all with ``restarted=None`` (no choice yet). None without
        ``skill_memory`` (what ``choose_skills`` then takes)."""
        if not self.config.skill_memory:
            return None
        none = torch.full((b,), self.config.num_skills, dtype=torch.long, device=device)
        if restarted is None or self._current is None:
            return none
        return torch.where(restarted, none, self._current[:b].long())

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """The chunk of ``chunk_size`` actions predicted for the current frame, [B, k, A], its first
        action recorded as the one taken (what ``select_action`` does without a queue or ensembling)."""
        chunk = self._chunk(batch)
        self.history.record_action(chunk[:, 0])
        return chunk

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        """The action to execute now, [B, A]: from this step's chunk by the executor."""
        action = self.executor.step(self._chunk(batch))
        self.history.record_action(action)
        return action

    # ------------------------------------------------------- text (rollout --interactive)
    def supports_text_generation(self) -> bool:
        """LeRobot's rollout asks ``generate_text`` for the policy's text: LISA's is its active skill."""
        return True

    def skill_text(self, skill: int) -> str:
        """The library text of annotated skill ``skill`` (its name for a checkpoint without texts)."""
        texts = self.config.skill_texts or [n.replace("_", " ") for n in (self.config.skill_names or [])]
        if not 0 <= skill < len(texts):
            raise ValueError(f"Skill {skill} is not in this checkpoint's library of {len(texts)} skills.")
        return texts[skill]

    @torch.no_grad()
    def generate_text(self, batch: dict) -> str:
        """The skill the policy is executing, as text (LeRobot 0.6 ``PreTrainedPolicy`` text head, shown by
        ``lerobot-rollout --interactive``). ``batch`` is a preprocessed observation of one env row.

        - a question (``query_kind`` "vqa" or none): the active skill of row 0, e.g. "open the drawer"
          (vq: "skill code 7 of 20"); before the first action, the skill the high level would choose now;
        - ``query_kind`` "next_subtask" with the goal in ``query_text``: the skill the high level chooses
          for that goal from the current history and observation, as the subtask to run next (annotations
          only: a vq code has no text a task could be set to).

        Nothing the next action depends on changes (history, current skill)."""
        kind = batch.get("query_kind") or "vqa"
        if kind not in ("vqa", "next_subtask"):
            raise ValueError(f"LISA answers 'vqa' and 'next_subtask' queries, not {kind!r}.")
        if kind == "vqa" and self._current is not None:
            return self._describe(self._current[0])
        state, tasks = current_state(batch, self.config)
        state = state[:1]
        goal = batch.get("query_text") if kind == "next_subtask" else None
        tasks = [goal] if goal else tasks[:1]
        states, valid = self.history.peek(state)
        if kind == "next_subtask" and self.vq is not None:
            raise ValueError(
                "A LISA trained with --policy.skill_source=vq chooses codes, which name no subtask; "
                "next_subtask queries need a policy trained on annotations."
            )
        # row 0's skill so far, as its next decision would read it; a new goal restarts the row
        same_task = self.history.tasks is not None and self.history.tasks[0] == tasks[0]
        previous = self._previous_skills(1, torch.tensor([not same_task], device=state.device), state.device)
        return self._describe(self.choose_skills(tasks, states, valid, previous)[0])

    def _describe(self, skill: torch.Tensor) -> str:
        if self.vq is None:
            return self.skill_text(int(skill))
        code = int(torch.cdist(skill.reshape(1, -1).float(), self.vq.codebook.float()).argmin())
        return f"skill code {code} of {self.config.num_codes}"

    @property
    def current_skills(self) -> torch.Tensor | None:
        """The skill (annotations) or code vector (vq) each env row is executing; for logging / tests."""
        return self._current

"""KISA's training losses (paper eq. 3 and 4), implemented as the paper describes them.

Notation: ``x_t`` frozen frame features, ``v_i = Phi(x_0..x_i)_i`` the temporal module's output at frame
``i``, ``psi(l)`` the frozen text embedding of skill ``l``, ``S(a, b)`` cosine similarity, ``tau`` the
temperature. For a sampled *anchor* frame ``i`` of true skill ``l_i`` in true segment ``[s, e]``:

1. **Wrong skills** — InfoNCE over texts: ``-log exp(S(v_i, psi(l_i))/tau) / sum_l exp(S(v_i, psi(l))/tau)``.
   The sum holds the positive plus the negatives: with ``skill_negatives="library"`` (default) every
   other skill of the library (a superset of the skills other demonstrations show, and the set the
   annotator must discriminate at inference); with ``"batch"`` only skills that appear in *other*
   demonstrations of the batch (the paper's wording), which is weaker when batches are small.
   This term needs no re-encoding, so it is taken over EVERY valid frame of the batch, not only the
   sampled anchors (the anchors bound the cost of terms 2 and 3).
2. **Mismatched history** — InfoNCE over visual candidates for the text ``psi(l_i)``: the positive
   ``v_i`` against ``v'`` = the module's output at the current frame ``x_i`` appended to a wrong history,
   re-encoded through the module: (a) the first ``i`` frames of another demonstration whose skill at
   the splice is not ``l_i`` (same position ``i`` for the current frame), or (b) this demonstration's
   frames up to the end of another segment ``k'`` (not the current one, nor the one just before it,
   where ``x_i`` would legitimately follow, and of a different skill). Up to ``history_negatives``
   candidates per anchor, sampled with the generator.
3. **Reversal** — the chunk ``x_s..x_i`` reversed in time after the true history ``x_0..x_{s-1}``,
   re-encoded; its output at position ``i`` is the negative for ``psi(l_i)`` (needs ``i - s + 1 >= 2``).

The positive is in every denominator. Contrastive = sum of the enabled terms (each a mean over the
anchors that have at least one negative of its kind; 0 when no anchor of the batch has one, e.g. a
batch of one single-segment episode).

**Monotonic alignment** (eq. 4): ``MSE(S(v_i, psi(l_i)), g_i)`` over every valid frame, where
``g_i = (c_i - min_seg c) / (max_seg c - min_seg c)``, ``c_i = S(x_i, x_e)`` the frozen visual
similarity of frame ``i`` to its segment's terminal keyframe ``e``, normalised within the TRUE segment
(the official code's groups are shifted by one frame). Segments with a constant ``c`` get ``g = 1``.

Total = contrastive + ``alpha`` * monotonic (alpha 0.1, paper Table 7).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import Tensor

from kisa_lerobot.model.batch import EpisodeBatch
from kisa_lerobot.model.temporal import PrefixCache, TemporalModule


@dataclass
class LossConfig:
    """Weights, flags (the paper's Table 3 ablations) and sampling sizes of the KISA loss. The class
    defaults are the paper's loss; ``kisa-train`` defaults to :func:`library_wide_loss`.

    ``temperature`` 0.1 keeps cosine logits in [-10, 10]. ``anchors_per_episode`` and
    ``history_negatives`` bound the re-encoding cost: each anchor re-encodes up to
    ``history_negatives + 1`` spliced sequences of up to ``T`` frames. ``frames_per_forward`` caps the
    padded frames per re-encoding forward pass (memory).
    """

    alpha: float = 0.1
    temperature: float = 0.1
    use_monotonic: bool = True
    use_history_negatives: bool = True
    use_reversal_negatives: bool = True
    use_skill_negatives: bool = True
    skill_negatives: str = "library"
    anchors_per_episode: int = 8
    history_negatives: int = 4
    frames_per_forward: int = 65536

    def __post_init__(self) -> None:
        if self.skill_negatives not in ("library", "batch"):
            raise ValueError(
                f"LossConfig.skill_negatives must be 'library' or 'batch', got {self.skill_negatives!r}."
            )
        if self.temperature <= 0:
            raise ValueError(f"LossConfig.temperature must be > 0, got {self.temperature}.")
        if self.anchors_per_episode < 1 or self.history_negatives < 1:
            raise ValueError("LossConfig.anchors_per_episode and history_negatives must be >= 1.")
        if not (self.use_skill_negatives or self.use_history_negatives or self.use_reversal_negatives):
            if not self.use_monotonic:
                raise ValueError("LossConfig disables every loss term; enable at least one.")

    def to_dict(self) -> dict:
        return asdict(self)


def library_wide_loss() -> LossConfig:
    """``kisa-train``'s loss: the contrastive term with wrong-skill negatives only and the monotonic
    term at weight 1. Without instruction this scored above the paper's loss on the Playtable
    validation splits (docs/results.md, issue 18), at a fraction of the cost per step: each history
    or reversal negative re-encodes a spliced sequence."""
    return LossConfig(alpha=1.0, use_history_negatives=False, use_reversal_negatives=False)


def paper_loss(config: LossConfig) -> LossConfig:
    """``config`` with the paper's weights and negatives (alpha 0.1, history and reversal negatives
    on); its sampling sizes are kept."""
    return replace(config, alpha=0.1, use_history_negatives=True, use_reversal_negatives=True)


def monotonic_targets(batch: EpisodeBatch, visual_dim: int | None = None) -> Tensor:
    """float [B, T]: per-true-segment min-max normalised cos(x_i, x_end(i)); 0 in padding. Only the
    first ``visual_dim`` features (the frame embeddings, not a state stream after them) are compared."""
    x = F.normalize(batch.frames[..., :visual_dim].float(), dim=-1)
    valid = ~batch.padding_mask
    end = batch.segment_end.clamp(min=0)
    x_end = torch.gather(x, 1, end[..., None].expand_as(x))
    c = (x * x_end).sum(-1)
    batch_size, length = c.shape
    group = (torch.arange(batch_size, device=c.device)[:, None] * length + batch.segment_start.clamp(min=0))[
        valid
    ]
    cv = c[valid]
    lo = torch.full((batch_size * length,), float("inf"), device=c.device).scatter_reduce(
        0, group, cv, "amin"
    )
    hi = torch.full((batch_size * length,), float("-inf"), device=c.device).scatter_reduce(
        0, group, cv, "amax"
    )
    span = hi[group] - lo[group]
    g = torch.where(span > 1e-6, (cv - lo[group]) / span.clamp(min=1e-6), torch.ones_like(cv))
    out = torch.zeros_like(c)
    out[valid] = g
    return out


def _sample_anchors(
    batch: EpisodeBatch, per_episode: int, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    rows, cols = [], []
    for b, n in enumerate(batch.lengths.tolist()):
        pick = torch.randperm(n, generator=generator)[: min(per_episode, n)]
        rows.append(torch.full_like(pick, b))
        cols.append(pick)
    return torch.cat(rows), torch.cat(cols)


def _segments(batch: EpisodeBatch) -> list[list[tuple[int, int, int]]]:
    """Per episode: list of (start, end, skill) of its true segments, in order."""
    start, end, skill = batch.segment_start.cpu(), batch.segment_end.cpu(), batch.skill_index.cpu()
    out = []
    for b, n in enumerate(batch.lengths.tolist()):
        starts = torch.unique(start[b, :n]).tolist()
        out.append([(s, int(end[b, s]), int(skill[b, s])) for s in starts])
    return out


def _history_specs(
    batch: EpisodeBatch, rows: Tensor, cols: Tensor, max_neg: int, generator: torch.Generator
) -> list[list[tuple[int, int]]]:
    """For each anchor, up to ``max_neg`` (source_row, history_length) splice specs (see module doc)."""
    segs = _segments(batch)
    lengths = batch.lengths.tolist()
    episode_ids = batch.episode_ids.tolist()
    skill = batch.skill_index.cpu()
    seg_id = batch.segment_id.cpu()
    specs = []
    for b, i in zip(rows.tolist(), cols.tolist(), strict=True):
        label, k = int(skill[b, i]), int(seg_id[b, i])
        cands = []
        for b2, n2 in enumerate(lengths):
            if episode_ids[b2] == episode_ids[b]:
                continue
            h = min(i, n2)
            if h >= 1 and int(skill[b2, h - 1]) != label:
                cands.append((b2, h))
        for k2, (_, e2, s2) in enumerate(segs[b]):
            if k2 not in (k, k - 1) and s2 != label:
                cands.append((b, e2 + 1))
        if len(cands) > max_neg:
            pick = torch.randperm(len(cands), generator=generator)[:max_neg].tolist()
            cands = [cands[p] for p in sorted(pick)]
        specs.append(cands)
    return specs


def _encode_extensions(
    module: TemporalModule,
    cache: PrefixCache,
    frames: Tensor,
    specs: list[tuple[int, int, Tensor, Tensor]],
    frames_per_forward: int,
) -> Tensor:
    """Re-encode spliced sequences "the first ``prefix`` frames of batch row ``row``, then the frames
    ``frames[new_rows, new_cols]``" and return each one's output at its last frame, [N, Dt]. Causality
    makes the prefix's keys and values those of the main pass (``cache``), so only the appended frames
    are computed (``TemporalModule.extend``); sequences are grouped by appended length into passes of
    at most ``frames_per_forward`` (cached + appended) frames."""
    device = frames.device
    total = frames.shape[1]
    sizes = torch.tensor([len(r) for _, _, r, _ in specs])
    order = torch.argsort(sizes, descending=True).tolist()
    out: list[Tensor | None] = [None] * len(specs)
    pos = 0
    while pos < len(order):
        longest = int(sizes[order[pos]])
        # a pass pads every sequence to its longest one: take only sequences longer than half of it,
        # so padding never doubles the work (reversed clips range from 2 frames to a whole segment)
        room = max(1, frames_per_forward // (total + longest))
        end = pos + 1
        while end < len(order) and end - pos < room and 2 * int(sizes[order[end]]) > longest:
            end += 1
        chunk = order[pos:end]
        pos = end
        r = torch.zeros(len(chunk), longest, dtype=torch.long)
        c = torch.zeros(len(chunk), longest, dtype=torch.long)
        for j, n in enumerate(chunk):
            r[j, : sizes[n]], c[j, : sizes[n]] = specs[n][2], specs[n][3]
        rows = torch.tensor([specs[n][0] for n in chunk], device=device)
        prefix = torch.tensor([specs[n][1] for n in chunk], device=device)
        v = module.extend(cache, rows, prefix, frames[r.to(device), c.to(device)])
        last = v[torch.arange(len(chunk), device=device), (sizes[chunk] - 1).to(device)]
        for j, n in enumerate(chunk):
            out[n] = last[j]
    return torch.stack(out)


def _info_nce(pos: Tensor, neg: Tensor, neg_valid: Tensor, temperature: float) -> Tensor:
    """Mean over rows of -log softmax(pos) with ``[pos, valid negatives]`` in the denominator."""
    logits = torch.cat([pos[:, None], neg], dim=1) / temperature
    mask = torch.cat([torch.ones_like(neg_valid[:, :1]), neg_valid], dim=1)
    logits = logits.masked_fill(~mask, float("-inf"))
    return -torch.log_softmax(logits, dim=1)[:, 0].mean()


def kisa_loss(
    module: TemporalModule,
    batch: EpisodeBatch,
    text_embeddings: Tensor,
    config: LossConfig,
    generator: torch.Generator,
) -> dict[str, Tensor]:
    """KISA loss of one batch. ``text_embeddings`` [S, Dt] is the frozen skill library (row = skill
    index). Returns ``loss`` (to backpropagate), ``contrastive``, the enabled terms among
    ``skill_nce`` / ``history_nce`` / ``reversal_nce`` / ``monotonic``, and ``skill_accuracy`` (top-1 of
    every valid frame over the library, detached). ``generator`` (CPU) drives anchor and negative sampling."""
    if text_embeddings.ndim != 2:
        raise ValueError(f"text_embeddings must be [S, Dt], got {tuple(text_embeddings.shape)}.")
    num_skills = text_embeddings.shape[0]
    max_skill = int(batch.skill_index.max())
    if max_skill >= num_skills:
        raise ValueError(
            f"The batch uses skill index {max_skill} but the library has {num_skills} skills; "
            "build the batch and the text embeddings from the same skill library."
        )
    device = batch.frames.device
    text = F.normalize(text_embeddings.to(device).float(), dim=-1)
    v_raw, cache = module.forward_with_cache(batch.frames, batch.padding_mask)
    v = F.normalize(v_raw, dim=-1)
    rows, cols = _sample_anchors(batch, config.anchors_per_episode, generator)
    rows_d, cols_d = rows.to(device), cols.to(device)
    labels = batch.skill_index[rows_d, cols_d]
    v_anchor = v[rows_d, cols_d]
    t_anchor = text[labels]
    pos = (v_anchor * t_anchor).sum(-1)
    out: dict[str, Tensor] = {}
    contrastive = torch.zeros((), device=device)

    # The wrong-skill term needs no re-encoding, so it covers every valid frame, not only the anchors.
    valid = ~batch.padding_mask
    frame_rows = torch.nonzero(valid)[:, 0]
    frame_labels = batch.skill_index[valid]
    sims = v[valid] @ text.T
    out["skill_accuracy"] = (sims.argmax(dim=1) == frame_labels).float().mean().detach()
    if config.use_skill_negatives:
        allowed = torch.ones_like(sims, dtype=torch.bool)
        if config.skill_negatives == "batch":
            present = torch.zeros(batch.batch_size, num_skills, dtype=torch.bool, device=device)
            present[frame_rows, frame_labels] = True
            same = batch.episode_ids[:, None] == batch.episode_ids[None, :]
            other = (present[None, :, :] & ~same.to(device)[:, :, None]).any(dim=1)
            allowed = other[frame_rows]
        allowed[torch.arange(len(frame_labels), device=device), frame_labels] = True
        logits = (sims / config.temperature).masked_fill(~allowed, float("-inf"))
        out["skill_nce"] = F.cross_entropy(logits, frame_labels)
        contrastive = contrastive + out["skill_nce"]

    specs: list[tuple[int, int, Tensor, Tensor]] = []  # (prefix row, prefix length, appended rows, cols)
    owners: list[tuple[str, int, int]] = []  # (kind, anchor, slot)
    if config.use_history_negatives:
        hist = _history_specs(batch, rows, cols, config.history_negatives, generator)
        for a, (b, i, cands) in enumerate(zip(rows.tolist(), cols.tolist(), hist, strict=True)):
            for slot, (b2, h) in enumerate(cands):
                specs.append((b2, h, torch.tensor([b]), torch.tensor([i])))
                owners.append(("history", a, slot))
    if config.use_reversal_negatives:
        starts = batch.segment_start[rows_d, cols_d].tolist()
        for a, (b, i, s) in enumerate(zip(rows.tolist(), cols.tolist(), starts, strict=True)):
            if i - s + 1 >= 2:
                specs.append((b, s, torch.full((i - s + 1,), b), torch.arange(i, s - 1, -1)))
                owners.append(("reversal", a, 0))
    for kind, enabled in (
        ("history", config.use_history_negatives),
        ("reversal", config.use_reversal_negatives),
    ):
        if enabled:  # stays 0 when no anchor of this batch has a negative of this kind (stable keys)
            out[f"{kind}_nce"] = torch.zeros((), device=device)
    if specs:
        v_neg = F.normalize(
            _encode_extensions(module, cache, batch.frames, specs, config.frames_per_forward), dim=-1
        )
        for kind, width in (("history", config.history_negatives), ("reversal", 1)):
            picked = [(a, slot, n) for n, (k, a, slot) in enumerate(owners) if k == kind]
            if not picked:
                continue
            anchors = sorted({a for a, _, _ in picked})
            where = {a: j for j, a in enumerate(anchors)}
            neg = torch.zeros(len(anchors), width, device=device)
            neg_valid = torch.zeros(len(anchors), width, dtype=torch.bool, device=device)
            a_idx = torch.tensor([where[a] for a, _, _ in picked], device=device)
            s_idx = torch.tensor([slot for _, slot, _ in picked], device=device)
            n_idx = torch.tensor([n for _, _, n in picked], device=device)
            anchor_text = t_anchor[torch.tensor([a for a, _, _ in picked], device=device)]
            neg = neg.index_put((a_idx, s_idx), (v_neg[n_idx] * anchor_text).sum(-1))
            neg_valid[a_idx, s_idx] = True
            term = _info_nce(pos[torch.tensor(anchors, device=device)], neg, neg_valid, config.temperature)
            out[f"{kind}_nce"] = term
            contrastive = contrastive + term

    total = contrastive
    if config.use_monotonic:
        pred = (v * text[batch.skill_index.clamp(min=0)]).sum(-1)
        out["monotonic"] = F.mse_loss(pred[valid], monotonic_targets(batch, module.config.input_dim)[valid])
        total = total + config.alpha * out["monotonic"]
    out["contrastive"] = contrastive
    out["loss"] = total
    return out

"""Training the offline refiner (``kisa_lerobot.model.refiner``) on KISA's labelled episodes.

AdamW on batches of whole episodes; every ``val_every`` steps the validation episodes are segmented
under every rule of ``RefinerConfig.rules`` and scored by the mean of strict F1@100 and top-1 (the
criterion of KISA's early stopping), the best rule's score counting; after ``patience`` evaluations
without a better score it stops and keeps the best weights and that evaluation's best rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from kisa_lerobot.metrics import aggregate, selection_score
from kisa_lerobot.model.batch import EpisodeBatch, episode_batch
from kisa_lerobot.model.inference import Segmentation
from kisa_lerobot.model.refiner import (
    RefinerConfig,
    RefinerRule,
    refined_segmentation,
    refiner_probabilities,
    refiner_temporal_config,
    split_outputs,
)
from kisa_lerobot.model.temporal import TemporalModule
from kisa_lerobot.pipeline.episodes import LabelledEpisode
from kisa_lerobot.pipeline.predict import prediction_metrics, to_native


@dataclass
class FittedRefiner:
    module: TemporalModule
    rule: RefinerRule
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_checkpoint(cls, ckpt, device: str | torch.device = "cpu") -> FittedRefiner:
        """The refiner stored in a ``KisaCheckpoint`` (an error if it has none)."""
        doc = ckpt.refiner
        return cls(ckpt.build_refiner(device), RefinerRule(**doc["rule"]), doc.get("train", {}))

    def segment_inputs(self, inputs: torch.Tensor) -> Segmentation:
        """The refined segmentation of one episode's per-frame inputs [T', D] (sampled timeline)."""
        return refined_segmentation(*refiner_probabilities(self.module, inputs), self.rule)

    def segment(self, episode: LabelledEpisode) -> Segmentation:
        """The refined ``Segmentation`` of one episode on its native frames."""
        return to_native(self.segment_inputs(episode.inputs), episode.indices, episode.length)


def keyframe_targets(batch: EpisodeBatch) -> torch.Tensor:
    """float [B, T]: 1 on every frame that ends a ground-truth segment, except each episode's last."""
    t = torch.arange(batch.frames.shape[1])[None]
    return ((batch.segment_end == t) & (t < batch.lengths[:, None] - 1)).float()


def refiner_loss(
    module: TemporalModule,
    batch: EpisodeBatch,
    config: RefinerConfig,
    keyframe_episodes: torch.Tensor | None = None,
) -> torch.Tensor:
    """Skill cross-entropy on every frame plus the keyframe loss on the episodes ``keyframe_episodes``
    (bool [B]; default all) marks: pseudo-labelled episodes can teach the names without the boundaries."""
    skills, keys = split_outputs(module(batch.frames, batch.padding_mask))
    loss = F.cross_entropy(skills.flatten(0, 1), batch.skill_index.flatten(), ignore_index=-1)
    valid = ~batch.padding_mask
    if keyframe_episodes is not None:
        valid = valid & keyframe_episodes[:, None]
    if not valid.any():
        return loss
    key_loss = F.binary_cross_entropy_with_logits(
        keys[valid], keyframe_targets(batch)[valid], pos_weight=torch.tensor(config.keyframe_pos_weight)
    )
    return loss + config.keyframe_weight * key_loss


def refiner_scores(probs, episodes, rule: RefinerRule, mirror_of=None) -> dict[str, float]:
    """Mean test figures (``prediction_metrics``) of the segmentations ``rule`` reads off ``probs``."""
    rows = [
        prediction_metrics(
            to_native(refined_segmentation(lp, kp, rule), e.indices, e.length),
            e.truth,
            True,
            mirror_of,
        )
        for (lp, kp), e in zip(probs, episodes, strict=True)
    ]
    return {k: v["mean"] for k, v in aggregate(rows).items()}


def best_rule(probs, episodes, rules: list[RefinerRule]) -> tuple[RefinerRule, dict[str, float]]:
    """The rule with the best validation score (ties: the earlier rule) and its figures."""
    scored = [(rule, refiner_scores(probs, episodes, rule)) for rule in rules]
    return max(scored, key=lambda rs: selection_score(rs[1]))


def fit_refiner(
    train: list[LabelledEpisode],
    val: list[LabelledEpisode],
    num_skills: int,
    config: RefinerConfig,
    state_stats: dict[str, list[float]] | None = None,
    progress: bool = True,
) -> FittedRefiner:
    """Train a refiner on ``train`` with early stopping and the segmentation rule chosen on ``val``."""
    if not train or not val:
        raise ValueError("The refiner needs training and validation episodes.")
    state_dim = 0 if train[0].states is None else int(train[0].states.shape[1])
    input_dim = int(train[0].embeddings.shape[1])
    torch.manual_seed(config.seed)
    module = TemporalModule(refiner_temporal_config(config, input_dim, state_dim, num_skills))
    if state_dim:
        module.set_state_stats(torch.tensor(state_stats["mean"]), torch.tensor(state_stats["std"]))
    opt = torch.optim.AdamW(module.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    gen = torch.Generator().manual_seed(config.seed)
    rules = config.rules()
    best, best_step, best_weights, best_fit, history = None, 0, None, None, []
    module.train()
    bar = tqdm(range(1, config.steps + 1), desc="refiner", disable=not progress)
    for step in bar:
        picks = torch.randperm(len(train), generator=gen)[: config.batch_size].tolist()
        batch = [train[i] for i in picks]
        loss = refiner_loss(module, episode_batch(batch), config, torch.tensor([e.boundaries for e in batch]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
        opt.step()
        if step % config.val_every == 0 or step == config.steps:
            probs = [refiner_probabilities(module, e.inputs) for e in val]
            rule, figures = best_rule(probs, val, rules)
            score = selection_score(figures)
            history.append({"step": step, "train_loss": loss.item(), "val_score": score})
            bar.set_postfix(loss=f"{loss.item():.3f}", val=f"{score:.3f}")
            if best is None or score > best:
                best, best_step, best_fit = score, step, (rule, figures)
                best_weights = {k: v.detach().clone() for k, v in module.state_dict().items()}
            elif config.patience and step - best_step >= config.patience * config.val_every:
                break
    bar.close()
    module.load_state_dict(best_weights)
    module.eval()
    rule, chosen = best_fit
    info = {
        "best_step": best_step,
        "stopped_at": history[-1]["step"],
        "val_score": selection_score(chosen),
        "val_strict_f1_100": chosen["strict_f1_100"],
        "val_top1": chosen["top1"],
        "val_episodes": len(val),
        "rules_tried": len(rules),
        "history": history,
    }
    return FittedRefiner(module, rule, info)

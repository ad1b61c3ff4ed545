"""The supervised causal probe: KISA's temporal module with a linear head, trained with cross-entropy
on each frame's true skill. It is not an annotator of the paper; it is the ceiling of the features:
how well a causal model of this size can name the skill from these frame embeddings (and state) when it
is told the answer during training, with no contrastive alignment to the skill texts in between.

Inference: per frame the argmax skill; segments are the runs of equal labels, runs shorter than
``min_run`` sampled frames merged into the run before them (chosen on validation), keyframes their
last frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from kisa_lerobot.model.batch import episode_batch
from kisa_lerobot.model.inference import Segmentation, runs_segmentation
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


@dataclass
class ProbeConfig:
    num_layers: int = 2
    num_heads: int = 4
    width: int = 128
    dropout: float = 0.1
    motion: bool = True
    lr: float = 1e-3
    weight_decay: float = 2e-5
    batch_size: int = 16
    steps: int = 3000
    val_every: int = 100
    patience: int = 5
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


class SkillProbe:
    """``fit`` on labelled episodes (``LabelledEpisode``: ``inputs``, ``sampled_skills``), ``predict``
    a ``Segmentation`` per episode."""

    def __init__(
        self, input_dim: int, num_skills: int, config: ProbeConfig | None = None, state_dim: int = 0
    ):
        self.config = c = config or ProbeConfig()
        torch.manual_seed(c.seed)
        self.model = TemporalModule(
            TemporalConfig(
                input_dim=input_dim,
                text_dim=num_skills,  # the output head emits one logit per skill
                num_layers=c.num_layers,
                num_heads=c.num_heads,
                width=c.width,
                dropout=c.dropout,
                motion=c.motion,
                state_dim=state_dim,
            )
        )
        self.min_run = 1
        self.best_step = 0

    def _logits(self, episodes) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits [B, T, S] of a padded batch and the frames' true skills [B, T] (-1 in padding)."""
        batch = episode_batch(episodes)
        return self.model(batch.frames, batch.padding_mask), batch.skill_index

    def fit(self, train, evaluate: Callable[[], float] | None = None, progress: bool = True) -> None:
        """AdamW on batches of whole episodes; with ``evaluate`` (higher = better, every ``val_every``
        steps) stop after ``patience`` evaluations without a better score and keep the best weights."""
        c = self.config
        opt = torch.optim.AdamW(self.model.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        g = torch.Generator().manual_seed(c.seed)
        best, best_weights = None, None
        self.model.train()
        for step in tqdm(range(1, c.steps + 1), desc="probe fit", disable=not progress):
            picks = torch.randperm(len(train), generator=g)[: c.batch_size].tolist()
            logits, labels = self._logits([train[i] for i in picks])
            loss = F.cross_entropy(logits.flatten(0, 1), labels.flatten(), ignore_index=-1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
            opt.step()
            if evaluate is not None and (step % c.val_every == 0 or step == c.steps):
                score = evaluate()
                self.model.train()
                if best is None or score > best:
                    best, self.best_step = score, step
                    best_weights = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
                elif c.patience and step - self.best_step >= c.patience * c.val_every:
                    break
        if best_weights is not None:
            self.model.load_state_dict(best_weights)
        self.model.eval()

    @torch.no_grad()
    def probabilities(self, episode) -> np.ndarray:
        self.model.eval()
        return F.softmax(self.model(episode.inputs.float()[None])[0], dim=-1).double().numpy()

    def predict(self, episode, min_run: int | None = None) -> Segmentation:
        p = self.probabilities(episode)
        return runs_segmentation(p.argmax(axis=1), p, self.min_run if min_run is None else min_run)

    def select_min_run(self, val, score: Callable[[list, list], float], choices=(1, 2, 3, 5, 8)) -> int:
        """The ``min_run`` with the best ``score(predictions, episodes)`` on validation episodes."""
        probs = [self.probabilities(e) for e in val]
        best = max(
            choices,
            key=lambda m: score([runs_segmentation(p.argmax(1), p, m) for p in probs], val),
        )
        self.min_run = int(best)
        return self.min_run

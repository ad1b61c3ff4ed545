"""FT- (the paper's FT-R3M / FT-VIP / FT-LIV): frozen frame features + ONE per-frame MLP trained with
vanilla frame-level contrastive alignment to the skill texts — no temporal module, no history or
reversal negatives, no monotonic loss. It isolates what KISA's temporal module and losses add.

The loss is frame->text InfoNCE over the whole skill library (positive in the denominator), i.e.
cross-entropy of ``cos(MLP(x_i), psi(l)) / tau`` against the frame's skill. Inference is KISA's:
peaks of ``max_s cos`` and one skill per segment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm.auto import tqdm

from kisa_lerobot.model.inference import PeakConfig, Segmentation, annotate_embeddings
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


@dataclass
class FTConfig:
    width: int = 256
    dropout: float = 0.1
    lr: float = 1e-4
    weight_decay: float = 2e-5
    temperature: float = 0.1
    steps: int = 2000
    batch_frames: int = 256
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


class FrameAligner:
    """The FT- model: ``fit`` on labelled episodes, ``predict`` a ``Segmentation`` per episode."""

    def __init__(self, input_dim: int, text_dim: int, config: FTConfig | None = None):
        self.config = config or FTConfig()
        torch.manual_seed(self.config.seed)
        self.model = TemporalModule(
            TemporalConfig(
                input_dim=input_dim,
                text_dim=text_dim,
                width=self.config.width,
                dropout=self.config.dropout,
                temporal=False,
            )
        )

    def fit(
        self,
        frames: Sequence[Tensor],
        frame_skills: Sequence[Tensor],
        text: Tensor,
        progress: bool = True,
        evaluate: Callable[[], float] | None = None,
        every: int = 200,
        patience: int = 0,
    ) -> list[float]:
        """AdamW on random frame minibatches pooled over all episodes; returns the per-step losses.
        With ``evaluate`` (a validation score, higher = better) and ``patience`` > 0, the score is
        taken every ``every`` steps, training stops after ``patience`` evaluations without a better one
        and the best weights are kept (``best_step``)."""
        if len(frames) != len(frame_skills) or not frames:
            raise ValueError(
                "FT- fit needs one per-frame skill tensor per episode, and at least one episode."
            )
        x = torch.cat([torch.as_tensor(f).float() for f in frames])
        y = torch.cat([torch.as_tensor(s).long() for s in frame_skills])
        if len(x) != len(y):
            raise ValueError(f"{len(x)} frames but {len(y)} frame skills.")
        if y.min() < 0 or y.max() >= len(text):
            raise ValueError(
                f"Frame skills must index the {len(text)}-skill library (unknown frames cannot train FT-)."
            )
        t = F.normalize(torch.as_tensor(text).float(), dim=-1)
        c = self.config
        opt = torch.optim.AdamW(self.model.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        g = torch.Generator().manual_seed(c.seed)
        self.model.train()
        losses = []
        best_score, best_weights, self.best_step = None, None, c.steps
        for step in tqdm(range(1, c.steps + 1), desc="FT- fit", disable=not progress):
            idx = torch.randint(len(x), (min(c.batch_frames, len(x)),), generator=g)
            v = F.normalize(self.model(x[idx][None])[0], dim=-1)
            loss = F.cross_entropy(v @ t.T / c.temperature, y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            if evaluate is not None and patience and (step % every == 0 or step == c.steps):
                score = evaluate()
                self.model.train()
                if best_score is None or score > best_score:
                    best_score, self.best_step = score, step
                    best_weights = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
                elif step - self.best_step >= patience * every:
                    break
        if best_weights is not None:
            self.model.load_state_dict(best_weights)
        self.model.eval()
        return losses

    @torch.no_grad()
    def embed(self, frames: Tensor) -> Tensor:
        self.model.eval()
        return self.model(torch.as_tensor(frames).float()[None])[0]

    def predict(self, frames: Tensor, text: Tensor, peak_config: PeakConfig) -> Segmentation:
        return annotate_embeddings(self.model, frames, text, peak_config)

"""The offline refiner: re-reads the whole episode to place the keyframes and name each segment.

KISA's confidence ``f_i`` is causal, as in the paper: frame ``i`` sees only frames ``0..i``, so a
subtask is named before its end state is visible (the bulb lit or not, the block left or right of
where it started), and a keyframe is a peak that can only be judged after it. An annotator of a
recorded dataset has the whole episode, so nothing forces that. The refiner is KISA's temporal module
with bidirectional attention (``TemporalConfig(causal=False)``) over the same per-frame inputs (the
frame features, their change, the robot state), with two heads: one logit per library skill (cross-
entropy on each frame's true skill) and one "a subtask ends here" logit (binary cross-entropy on the
ground-truth keyframes, up-weighted because keyframes are rare). It trains on the same labelled
episodes as KISA and is stored in the same checkpoint.

Inference (``RefinerRule``, chosen on validation): either keyframes are the peaks of the keyframe
probability above a height (``scipy.signal.find_peaks``) and each segment takes the skill with the
largest summed log-probability over its frames, so the whole segment votes, not one frame; or the
segments are the runs of each frame's most likely skill, runs shorter than ``min_run`` frames merged
into their neighbour.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from scipy.signal import find_peaks

from kisa_lerobot.model.inference import Segmentation, runs_segmentation
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


@dataclass
class RefinerConfig:
    """``kisa-train --refiner.*``: the offline refiner trained after KISA (``enabled=false``: none; an
    annotator then uses KISA's confidence peaks alone, the paper's inference).

    keyframe_weight:     weight of the keyframe loss beside the skill cross-entropy.
    keyframe_pos_weight: weight of a keyframe frame against a non-keyframe one in that loss.
    state_windows:       with a state stream, its change over these many sampled frames back and
                         ahead is fed too (``TemporalConfig.state_windows``); [] = none.
    heights:             keyframe-probability floors of the "peaks" rule tried on validation.
    center_frames:       subtract each episode's mean frame embedding (``TemporalConfig.center_frames``):
                         a look that shifts a whole episode cancels out.
    min_runs:            shortest runs of the "runs" rule tried on validation (sampled frames).
    min_distance:        minimum sampled frames between two keyframes of the "peaks" rule.
    The best of all those rules on validation is stored with the weights.
    seed:                used by ``fit_refiner`` as given; kisa-train and kisa-eval replace it with the
                         run's ``--loop.seed``, so that every KISA seed has its own refiner.
    """

    enabled: bool = True
    num_layers: int = 2
    num_heads: int = 4
    width: int = 128
    dropout: float = 0.1
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch_size: int = 16
    steps: int = 4000
    val_every: int = 100
    patience: int = 6
    keyframe_weight: float = 1.0
    keyframe_pos_weight: float = 5.0
    state_windows: list[int] = field(default_factory=lambda: [3, 10])
    center_frames: bool = False
    heights: list[float] = field(default_factory=lambda: [0.3, 0.4, 0.5, 0.6, 0.7])
    min_runs: list[int] = field(default_factory=lambda: [2, 3, 5])
    min_distance: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.steps < 1 or self.val_every < 1 or self.batch_size < 1:
            raise ValueError("RefinerConfig.steps, val_every and batch_size must be >= 1.")
        if not self.heights or not all(0.0 < h < 1.0 for h in self.heights):
            raise ValueError(f"RefinerConfig.heights must be probabilities in (0, 1), got {self.heights}.")
        if self.min_distance < 1 or any(m < 1 for m in self.min_runs):
            raise ValueError(
                f"RefinerConfig.min_distance and min_runs must be >= 1, got {self.min_distance} / "
                f"{self.min_runs}."
            )

    def rules(self) -> list[RefinerRule]:
        """Every segmentation rule tried on validation."""
        peaks = [RefinerRule("peaks", height=float(h), min_distance=self.min_distance) for h in self.heights]
        return peaks + [RefinerRule("runs", min_run=int(m)) for m in self.min_runs]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RefinerRule:
    """How the segments are read off the refiner's outputs (see the module docstring)."""

    kind: str = "peaks"  # "peaks" or "runs"
    height: float = 0.5
    min_distance: int = 2
    min_run: int = 3

    def __post_init__(self) -> None:
        if self.kind not in ("peaks", "runs"):
            raise ValueError(f"RefinerRule.kind must be 'peaks' or 'runs', got {self.kind!r}.")

    def to_dict(self) -> dict:
        return asdict(self)


def refiner_temporal_config(
    config: RefinerConfig, input_dim: int, state_dim: int, num_skills: int
) -> TemporalConfig:
    """The refiner's module: bidirectional, the frame change fed, one output per skill + one keyframe
    logit."""
    return TemporalConfig(
        input_dim=input_dim,
        text_dim=num_skills + 1,
        num_layers=config.num_layers,
        num_heads=config.num_heads,
        width=config.width,
        dropout=config.dropout,
        motion=True,
        state_dim=state_dim,
        causal=False,
        state_windows=list(config.state_windows) if state_dim else [],
        center_frames=config.center_frames,
    )


def split_outputs(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Module outputs [..., S + 1] -> skill logits [..., S] and keyframe logits [...]."""
    return out[..., :-1], out[..., -1]


@torch.no_grad()
def refiner_probabilities(module: TemporalModule, inputs: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """One episode's per-frame inputs [T, D] -> skill log-probabilities [T, S] and keyframe
    probabilities [T] (float64)."""
    was_training = module.training
    module.eval()
    try:
        device = next(module.parameters()).device
        skills, keys = split_outputs(module(torch.as_tensor(inputs).float()[None].to(device))[0])
    finally:
        module.train(was_training)
    return F.log_softmax(skills, dim=-1).double().cpu().numpy(), torch.sigmoid(keys).double().cpu().numpy()


def refined_segmentation(log_probs: np.ndarray, keyframe_prob: np.ndarray, rule: RefinerRule) -> Segmentation:
    """One episode's segments from the refiner's skill log-probabilities [T, S] and keyframe
    probabilities [T] under ``rule``; the last frame always closes the last segment."""
    n = len(keyframe_prob)
    if n < 2 or log_probs.shape[0] != n:
        raise ValueError(
            f"refined_segmentation needs >= 2 frames and [T, S] log-probs, got {log_probs.shape}."
        )
    if rule.kind == "runs":
        probs = np.exp(log_probs)
        return runs_segmentation(probs.argmax(axis=1), probs, rule.min_run)
    # padded with zeros so that a peak on the first interior frame counts
    peaks, _ = find_peaks(np.r_[0.0, keyframe_prob, 0.0], height=rule.height, distance=rule.min_distance)
    peaks = peaks - 1
    keyframes = np.r_[peaks[(peaks >= 0) & (peaks < n - 1)], n - 1].astype(np.int64)
    starts = np.r_[0, keyframes[:-1] + 1]
    skills = [int(log_probs[a : b + 1].sum(axis=0).argmax()) for a, b in zip(starts, keyframes, strict=True)]
    return Segmentation(n, keyframes, np.asarray(skills), np.exp(log_probs.max(axis=1)).astype(np.float32))

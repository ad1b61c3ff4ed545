"""KISA's learned part: the causal temporal module, its training losses, and inference on its outputs.

Everything works on precomputed frame embeddings (``kisa_lerobot.encoders``); no images here.
"""

from kisa_lerobot.model.batch import EpisodeBatch
from kisa_lerobot.model.inference import (
    PeakConfig,
    Segmentation,
    annotate_embeddings,
    confidence_and_skills,
    find_keyframes,
    segment_episode,
    segment_from_similarity,
    segments_from_keyframes,
)
from kisa_lerobot.model.losses import LossConfig, kisa_loss, monotonic_targets
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule

__all__ = [
    "EpisodeBatch",
    "LossConfig",
    "PeakConfig",
    "Segmentation",
    "TemporalConfig",
    "TemporalModule",
    "annotate_embeddings",
    "confidence_and_skills",
    "find_keyframes",
    "kisa_loss",
    "monotonic_targets",
    "segment_episode",
    "segment_from_similarity",
    "segments_from_keyframes",
]

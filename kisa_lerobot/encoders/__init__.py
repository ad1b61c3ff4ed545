"""Frozen vision / text backbones behind one small interface, plus the frame-embedding cache.

Heavy libraries (torchvision, transformers) are imported only by the encoder that needs them.
"""

from kisa_lerobot.encoders.base import NonFiniteEmbeddingError, TextEncoder, VisionEncoder
from kisa_lerobot.encoders.cache import CacheKey, EmbeddingCache, dataset_fingerprint
from kisa_lerobot.encoders.embed import embed_dataset_episodes
from kisa_lerobot.encoders.registry import make_text_encoder, make_vision_encoder
from kisa_lerobot.encoders.sampling import EmptyEpisodeError, FrameSampling, to_native, to_sampled

__all__ = [
    "CacheKey",
    "EmbeddingCache",
    "EmptyEpisodeError",
    "FrameSampling",
    "NonFiniteEmbeddingError",
    "TextEncoder",
    "VisionEncoder",
    "dataset_fingerprint",
    "embed_dataset_episodes",
    "make_text_encoder",
    "make_vision_encoder",
    "to_native",
    "to_sampled",
]

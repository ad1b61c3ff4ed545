"""The weak annotator of the policy study: the analogue of the paper's LISA+LIV row.

The paper's weak baseline annotates with an off-the-shelf aligned backbone (LIV) and no temporal
reasoning. No aligned image-text backbone ships offline, so the closest honest analogue is built
from the project's baselines on the same frozen frame features as KISA:

- keyframes from UVD (unsupervised goal-distance decomposition, official defaults), and
- one skill per segment from FT- (one per-frame MLP aligned to the skill texts on the *same*
  labelled set KISA trains on, no temporal module, no history / reversal negatives): the argmax of
  the segment's mean similarity.

So it differs from KISA exactly in what the paper credits KISA for: temporal context and the
monotonic / history-aware training signal.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from kisa_lerobot.baselines.ft import FrameAligner, FTConfig
from kisa_lerobot.baselines.uvd import UVDConfig, uvd_keyframes
from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.model.inference import confidence_and_skills, segments_from_keyframes


@dataclass
class WeakAnnotatorConfig:
    ft: FTConfig = field(default_factory=lambda: FTConfig(steps=500, batch_frames=256, lr=1e-3))
    uvd: UVDConfig = field(default_factory=UVDConfig)

    def to_dict(self) -> dict:
        return asdict(self)


class WeakAnnotator:
    """UVD keyframes + FT- segment skills over a library's text embeddings."""

    def __init__(
        self, aligner: FrameAligner, text_embeddings: torch.Tensor, library, config: WeakAnnotatorConfig
    ):
        self.aligner = aligner
        self.text = torch.as_tensor(text_embeddings).float()
        self.library = library
        self.config = config

    @classmethod
    def fit(
        cls,
        labelled_episodes,
        text_embeddings,
        library,
        config: WeakAnnotatorConfig | None = None,
        progress=True,
    ):
        """Train FT- on ``LabelledEpisode``s (sampled-timeline embeddings + ground-truth skills)."""
        config = config or WeakAnnotatorConfig()
        if not labelled_episodes:
            raise ValueError("The weak annotator needs at least one labelled episode to fit FT-.")
        dim = int(labelled_episodes[0].embeddings.shape[1])
        aligner = FrameAligner(dim, int(text_embeddings.shape[1]), config.ft)
        aligner.fit(
            [e.embeddings for e in labelled_episodes],
            [torch.as_tensor(e.sampled_skills) for e in labelled_episodes],
            torch.as_tensor(text_embeddings).float(),
            progress=progress,
        )
        return cls(aligner, text_embeddings, library, config)

    def annotate_embeddings(
        self, embeddings, indices: np.ndarray, length: int, episode_index: int
    ) -> EpisodeAnnotation:
        from kisa_lerobot.pipeline.predict import to_native

        emb = torch.as_tensor(embeddings).float()
        keyframes = uvd_keyframes(emb.numpy(), self.config.uvd)
        _, sim = confidence_and_skills(self.aligner.embed(emb), self.text)
        seg = segments_from_keyframes(keyframes, sim, emb.shape[0], tail=1)
        return to_native(seg, np.asarray(indices), int(length)).to_annotation(episode_index)

    def annotate_dataset(
        self,
        dataset,
        vision_encoder,
        camera_key: str,
        sampling,
        cache_dir: str | Path | None = None,
        progress=True,
    ) -> dict[int, EpisodeAnnotation]:
        """One ``EpisodeAnnotation`` per episode of ``dataset`` (frames embedded through the cache)."""
        from kisa_lerobot.encoders.cache import EmbeddingCache
        from kisa_lerobot.encoders.embed import embed_dataset_episodes

        cache = EmbeddingCache(cache_dir) if cache_dir else None
        total = int(dataset.meta.total_episodes)
        out = {}
        stream = embed_dataset_episodes(dataset, vision_encoder, camera_key, sampling, cache, progress=False)
        for ep, indices, emb in tqdm(
            stream, total=total, desc="weak-annotate", unit="ep", disable=not progress
        ):
            length = int(dataset.meta.episodes[int(ep)]["length"])
            out[int(ep)] = self.annotate_embeddings(emb, indices, length, int(ep))
        return out

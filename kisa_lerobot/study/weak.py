"""The weak annotator of the policy study: the analogue of the paper's LISA+LIV row.

The paper's weak baseline annotates with an off-the-shelf aligned backbone (LIV) and no temporal
reasoning. No aligned image-text backbone ships offline, so the closest honest analogue is built
from the project's baselines on the same frozen frame features as KISA:

- keyframes from UVD (unsupervised goal-distance decomposition, official defaults), and
- one skill per segment from FT- (one per-frame MLP aligned to the skill texts on the *same*
  labelled set KISA trains on, no temporal module, no history / reversal negatives): the argmax of
  the segment's mean similarity.

So it differs from KISA exactly in what the paper credits KISA for: temporal context and the
monotonic / history-aware training signal. When the study aligns annotations to each demo's chain
instruction, the weak annotator aligns its FT- similarities the same way (the same duration prior
from the labelled set, its own parameters chosen on the labelled validation split).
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
from kisa_lerobot.data.dataset_io import episode_task
from kisa_lerobot.model.chain_alignment import (
    DEFAULT_SEPARATOR,
    ChainAlignConfig,
    DurationPrior,
    align_chain,
    parse_chain,
)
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
        self.chain: tuple[DurationPrior, ChainAlignConfig] | None = None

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

    def similarity(self, embeddings) -> np.ndarray:
        """FT-'s cosines [T', S] of each frame to each skill text."""
        _, sim = confidence_and_skills(self.aligner.embed(torch.as_tensor(embeddings).float()), self.text)
        return sim

    def fit_chain_alignment(self, prior_episodes, val_episodes) -> dict:
        """Duration prior from ``prior_episodes`` (the labelled training set), alignment parameters
        chosen on ``val_episodes``; enables ``task=`` in ``annotate_embeddings``. Returns the summary."""
        from kisa_lerobot.pipeline.predict import ChainSearchConfig, select_chain_alignment

        prior = DurationPrior.of_episodes(prior_episodes, len(self.library))
        sims = [self.similarity(e.embeddings) for e in val_episodes]
        config, summary = select_chain_alignment(sims, val_episodes, prior, ChainSearchConfig())
        self.chain = (prior, config)
        return {"config": config.to_dict(), **summary}

    def annotate_embeddings(
        self,
        embeddings,
        indices: np.ndarray,
        length: int,
        episode_index: int,
        task: str | None = None,
        task_separator: str = DEFAULT_SEPARATOR,
    ) -> EpisodeAnnotation:
        """UVD keyframes + FT- skills, or with ``task`` the FT- similarities aligned to the skills the
        task names (``fit_chain_alignment`` first)."""
        from kisa_lerobot.pipeline.predict import to_native

        emb = torch.as_tensor(embeddings).float()
        sim = self.similarity(emb)
        if task is None:
            keyframes = uvd_keyframes(emb.numpy(), self.config.uvd)
            seg = segments_from_keyframes(keyframes, sim, emb.shape[0], tail=1)
        else:
            if self.chain is None:
                raise RuntimeError("Call fit_chain_alignment before annotating with a task.")
            order = parse_chain(task, self.library.aliases(), task_separator)
            seg = align_chain(sim, order, np.asarray(indices), *self.chain)
        return to_native(seg, np.asarray(indices), int(length)).to_annotation(episode_index)

    def annotate_dataset(
        self,
        dataset,
        vision_encoder,
        camera_key: str,
        sampling,
        cache_dir: str | Path | None = None,
        progress=True,
        align_to_task: bool = False,
    ) -> dict[int, EpisodeAnnotation]:
        """One ``EpisodeAnnotation`` per episode of ``dataset`` (frames embedded through the cache);
        ``align_to_task``: aligned to each episode's task string."""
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
            task = episode_task(dataset, int(ep)) if align_to_task else None
            out[int(ep)] = self.annotate_embeddings(emb, indices, length, int(ep), task)
        return out

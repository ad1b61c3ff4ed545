"""``EpisodeBatch``: padded frame embeddings of whole episodes plus their ground-truth segments.

The losses need, for every frame, its skill and the bounds of its true segment (the contrastive
negatives splice histories at segment starts; the monotonic target is the similarity to the segment's
terminal keyframe). Computing these once per batch keeps the loss code free of Python bookkeeping.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor


def _segment_tuple(seg) -> tuple[int, int, int]:
    """Accept ``(start, end, skill)`` tuples or objects with ``start`` / ``end`` / ``skill`` attributes
    (e.g. ``kisa_lerobot.data.annotation.Segment``)."""
    if hasattr(seg, "start") and hasattr(seg, "end") and hasattr(seg, "skill"):
        return int(seg.start), int(seg.end), int(seg.skill)
    start, end, skill = seg
    return int(start), int(end), int(skill)


@dataclass
class EpisodeBatch:
    """A right-padded batch of ``B`` episodes, ``T`` = longest episode.

    frames:        float [B, T, Dv]  frozen frame embeddings, zeros after each episode's end
    lengths:       long  [B]         valid frames per episode (>= 1)
    skill_index:   long  [B, T]      skill of each frame (row of the text-embedding matrix), -1 in padding
    segment_id:    long  [B, T]      0..K-1 index of the frame's true segment within its episode, -1 in padding
    segment_start: long  [B, T]      first frame of the frame's segment, -1 in padding
    segment_end:   long  [B, T]      last frame (terminal keyframe) of the frame's segment, -1 in padding
    episode_ids:   long  [B]         dataset episode index (distinguishes demonstrations)
    """

    frames: Tensor
    lengths: Tensor
    skill_index: Tensor
    segment_id: Tensor
    segment_start: Tensor
    segment_end: Tensor
    episode_ids: Tensor

    @property
    def padding_mask(self) -> Tensor:
        """bool [B, T], True on padded frames."""
        t = torch.arange(self.frames.shape[1], device=self.frames.device)
        return t[None, :] >= self.lengths[:, None]

    @property
    def batch_size(self) -> int:
        return int(self.frames.shape[0])

    def to(self, device: torch.device | str) -> EpisodeBatch:
        return EpisodeBatch(**{k: getattr(self, k).to(device) for k in self.__dataclass_fields__})

    @classmethod
    def from_episodes(
        cls,
        frames: Sequence[Tensor],
        segments: Sequence[Sequence],
        episode_ids: Sequence[int] | None = None,
    ) -> EpisodeBatch:
        """Pad episodes; ``segments[b]`` lists ``(start, end, skill)`` (inclusive) covering ``0..T_b-1``."""
        if len(frames) == 0:
            raise ValueError("EpisodeBatch needs at least one episode.")
        if len(segments) != len(frames):
            raise ValueError(
                f"{len(frames)} episodes but {len(segments)} segment lists; give one per episode."
            )
        if episode_ids is None:
            episode_ids = list(range(len(frames)))
        dims = {int(f.shape[-1]) for f in frames}
        if len(dims) != 1 or any(f.ndim != 2 for f in frames):
            raise ValueError(
                f"All episodes must be [T, Dv] with one Dv; got shapes {[tuple(f.shape) for f in frames]}."
            )
        lengths = [int(f.shape[0]) for f in frames]
        batch, length, dim = len(frames), max(lengths), dims.pop()
        out = torch.zeros(batch, length, dim, dtype=frames[0].dtype)
        fields = {
            name: torch.full((batch, length), -1, dtype=torch.long)
            for name in ("skill", "id", "start", "end")
        }
        for b, (f, segs) in enumerate(zip(frames, segments, strict=True)):
            n = lengths[b]
            if n < 2:
                raise ValueError(f"Episode {episode_ids[b]} has {n} frame(s); training needs at least 2.")
            if not torch.isfinite(f).all():
                raise ValueError(
                    f"Episode {episode_ids[b]} has non-finite frame embeddings; recompute its cache."
                )
            out[b, :n] = f
            expected = 0
            for k, seg in enumerate(segs):
                start, end, skill = _segment_tuple(seg)
                if start != expected or end < start or end >= n or skill < 0:
                    raise ValueError(
                        f"Episode {episode_ids[b]}: segment {k} = ({start}, {end}, skill {skill}) is invalid; "
                        f"segments must be contiguous from frame 0, end inside the {n} frames and carry a "
                        "known skill (>= 0)."
                    )
                sl = slice(start, end + 1)
                fields["skill"][b, sl], fields["id"][b, sl] = skill, k
                fields["start"][b, sl], fields["end"][b, sl] = start, end
                expected = end + 1
            if expected != n:
                raise ValueError(f"Episode {episode_ids[b]}: segments cover frames 0..{expected - 1} of {n}.")
        return cls(
            frames=out,
            lengths=torch.tensor(lengths, dtype=torch.long),
            skill_index=fields["skill"],
            segment_id=fields["id"],
            segment_start=fields["start"],
            segment_end=fields["end"],
            episode_ids=torch.tensor(list(episode_ids), dtype=torch.long),
        )


def episode_batch(episodes) -> EpisodeBatch:
    """The padded batch of ``episodes``' inputs (frames, then any state) with their true segments;
    an episode is anything with ``inputs``, ``segments`` and ``episode_index`` (the pipeline's
    ``LabelledEpisode``), so the baselines batch episodes without the pipeline."""
    return EpisodeBatch.from_episodes(
        [e.inputs for e in episodes], [e.segments for e in episodes], [e.episode_index for e in episodes]
    )

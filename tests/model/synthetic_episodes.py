"""Synthetic episodes for the loss and training tests: each segment of skill ``s`` drifts from a
skill-specific start direction towards a skill-specific goal direction, so identity and progress are
both visible in the frame embeddings (real frozen features of a manipulation demo, in miniature). The
drift ``sqrt(1 - p^2) a_s + p g_s`` with orthonormal ``a_s, g_s`` makes the cosine to the goal grow
linearly with progress ``p``, so the terminal keyframe is a clear maximum of the monotonic target."""

import torch

from kisa_lerobot.model.batch import EpisodeBatch


def make_episodes(num, seed, num_skills=5, dim=16, segments=(2, 4), seg_len=(10, 16), noise=0.02):
    g = torch.Generator().manual_seed(seed)
    proto = torch.Generator().manual_seed(1234)  # the skills' clusters are shared by all episodes
    basis, _ = torch.linalg.qr(torch.randn(dim, 2 * num_skills, generator=proto))
    starts, goals = basis.T[:num_skills], basis.T[num_skills:]
    frames, segs = [], []
    for _ in range(num):
        k = int(torch.randint(segments[0], segments[1] + 1, (1,), generator=g))
        skills = torch.randperm(num_skills, generator=g)[:k].tolist()
        chunks, ep_segs, t = [], [], 0
        for s in skills:
            n = int(torch.randint(seg_len[0], seg_len[1] + 1, (1,), generator=g))
            p = torch.linspace(0, 1, n)[:, None]
            chunks.append(
                (1 - p**2).sqrt() * starts[s] + p * goals[s] + noise * torch.randn(n, dim, generator=g)
            )
            ep_segs.append((t, t + n - 1, s))
            t += n
        frames.append(torch.cat(chunks))
        segs.append(ep_segs)
    return frames, segs


def make_batch(num, seed, **kw) -> EpisodeBatch:
    frames, segs = make_episodes(num, seed, **kw)
    return EpisodeBatch.from_episodes(frames, segs, episode_ids=list(range(100 + seed, 100 + seed + num)))


def text_library(num_skills=5, dim=12, seed=7):
    return torch.randn(num_skills, dim, generator=torch.Generator().manual_seed(seed))

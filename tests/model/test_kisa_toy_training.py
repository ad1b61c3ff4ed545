"""End to end on synthetic episodes: a few hundred AdamW steps on kisa_loss lower the loss and the
causal module's confidence peaks recover held-out boundaries and skills."""

import numpy as np
import torch
from synthetic_episodes import make_episodes, text_library

from kisa_lerobot.metrics import aggregate, episode_metrics
from kisa_lerobot.model.batch import EpisodeBatch
from kisa_lerobot.model.inference import PeakConfig, annotate_embeddings
from kisa_lerobot.model.losses import LossConfig, kisa_loss
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


def test_training_lowers_loss_and_recovers_boundaries():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        frames, segs = make_episodes(16, seed=0)
        test_frames, test_segs = make_episodes(6, seed=99)
        text = text_library()
        module = TemporalModule(
            TemporalConfig(input_dim=16, text_dim=12, num_layers=2, num_heads=2, width=32, dropout=0.0)
        )
        # lr raised from the paper's 1e-4 and alpha from 0.1 so that 120 steps suffice on the toy.
        opt = torch.optim.AdamW(module.parameters(), lr=3e-3, weight_decay=2e-5)
        cfg = LossConfig(alpha=1.0, anchors_per_episode=4, history_negatives=2)
        full = EpisodeBatch.from_episodes(frames, segs)

        def held_loss() -> float:
            module.eval()
            with torch.no_grad():
                value = kisa_loss(module, full, text, cfg, torch.Generator().manual_seed(123))["loss"].item()
            module.train()
            return value

        before = held_loss()
        g = torch.Generator().manual_seed(0)
        for _ in range(120):
            idx = torch.randperm(len(frames), generator=g)[:8].tolist()
            batch = EpisodeBatch.from_episodes([frames[i] for i in idx], [segs[i] for i in idx], idx)
            out = kisa_loss(module, batch, text, cfg, g)
            opt.zero_grad()
            out["loss"].backward()
            opt.step()
        after = held_loss()
        assert after < 0.2 * before, (before, after)

        rows = []
        for f, s in zip(test_frames, test_segs, strict=True):
            seg = annotate_embeddings(module, f, text, PeakConfig(distance=5, prominence=0.1))
            gt_skills = np.concatenate([[k] * (e - st + 1) for st, e, k in s])
            rows.append(
                episode_metrics(
                    seg.keyframes,
                    [e for _, e, _ in s],
                    len(f),
                    seg.frame_skills(),
                    gt_skills,
                    native_window=2,
                )
            )
        stats = aggregate(rows)
        assert stats["f1_native"]["mean"] >= 0.85, stats
        assert stats["number_error"]["mean"] <= 0.15, stats
        assert stats["top1"]["mean"] >= 0.9, stats
    finally:
        torch.set_num_threads(threads)

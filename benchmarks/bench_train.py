"""Cost of one KISA training step against a plain forward + backward of the same module on the same batch.

    .venv/bin/python benchmarks/bench_train.py [--batch 16] [--width 128] [--frames 100] [--cameras 2] \
        [--motion] [--state_dim 0] [--repeats 10] [--threads 2]

The full step is ``kisa_loss`` (wrong-skill, disjoint-history and reversal InfoNCE terms with their
re-encoded negatives, plus the monotonic loss) + backward + AdamW; the baseline is one causal forward
pass of the batch, a loss that touches every output (cosine to each frame's skill text), backward and
AdamW. Both are timed in the same process, alternating, on synthetic episodes of the given size
(EfficientNet-Lite0 features are 1280-d per camera; segments of 5-20 frames), and the medians and
their ratio are printed, with CPU time per step. The ratio is what the loss's extra work costs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch.nn.functional as F

from kisa_lerobot.model.batch import EpisodeBatch
from kisa_lerobot.model.losses import LossConfig, kisa_loss
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule


def synthetic_batch(batch: int, frames: int, dim: int, skills: int, gen: torch.Generator) -> EpisodeBatch:
    eps, segs = [], []
    for _ in range(batch):
        eps.append(torch.randn(frames, dim, generator=gen))
        cuts, start = [], 0
        while start < frames:
            end = min(frames - 1, start + int(torch.randint(5, 21, (1,), generator=gen)))
            cuts.append((start, end, int(torch.randint(0, skills, (1,), generator=gen))))
            start = end + 1
        segs.append(cuts)
    return EpisodeBatch.from_episodes(eps, segs, list(range(batch)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--cameras", type=int, default=2)
    p.add_argument("--motion", action="store_true")
    p.add_argument("--state_dim", type=int, default=0)
    p.add_argument("--skills", type=int, default=20)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--no_history_negatives", action="store_true", help="the paper's ablation / best library-wide"
    )
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    dim = 1280 * args.cameras
    cfg = TemporalConfig(input_dim=dim, width=args.width, motion=args.motion, state_dim=args.state_dim)
    module = TemporalModule(cfg).train()
    opt = torch.optim.AdamW(module.parameters(), lr=1e-4)
    text = torch.randn(args.skills, cfg.text_dim, generator=g)
    loss_cfg = LossConfig(
        use_history_negatives=not args.no_history_negatives,
        use_reversal_negatives=not args.no_history_negatives,
    )
    batch = synthetic_batch(args.batch, args.frames, dim + args.state_dim, args.skills, g)

    def kisa_step():
        out = kisa_loss(module, batch, text, loss_cfg, g)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()

    def plain_step():
        v = F.normalize(module(batch.frames, batch.padding_mask), dim=-1)
        t = F.normalize(text, dim=-1)[batch.skill_index.clamp(min=0)]
        loss = -((v * t).sum(-1) * (~batch.padding_mask)).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    times = {"kisa": [], "plain": []}
    cpu = {"kisa": [], "plain": []}
    for i in range(args.repeats + 1):
        for name, fn in (("kisa", kisa_step), ("plain", plain_step)):
            c, w = time.process_time(), time.perf_counter()
            fn()
            if i:  # the first round warms up
                times[name].append(time.perf_counter() - w)
                cpu[name].append(time.process_time() - c)
    k, pl = statistics.median(times["kisa"]), statistics.median(times["plain"])
    print(
        f"batch {args.batch} x {args.frames} frames, input {dim}+{args.state_dim}, width {args.width}, "
        f"motion {args.motion}, history negatives {not args.no_history_negatives}, {args.threads} threads"
    )
    print(
        f"KISA step:              {1e3 * k:8.1f} ms wall ({1 / k:.2f} steps/s), {1e3 * statistics.median(cpu['kisa']):8.1f} ms CPU"
    )
    print(
        f"forward + backward:     {1e3 * pl:8.1f} ms wall ({1 / pl:.2f} steps/s), {1e3 * statistics.median(cpu['plain']):8.1f} ms CPU"
    )
    print(f"ratio KISA / plain:     {k / pl:8.2f}x")


if __name__ == "__main__":
    main()

"""Throughput of the default backbones on this machine: EfficientNet-Lite0 frames/s at several
input sizes and thread counts, and MiniLM texts/s. Prints the median of several runs.

    .venv/bin/python benchmarks/bench_encoders.py [--frames 64] [--repeats 5] [--sizes 96 112 128]

Why: the vision encoder dominates annotation time, so this number decides how many frames per
episode (FrameSampling) are affordable. Results depend on machine load: run it on an idle machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def _median_rate(fn, n_items: int, repeats: int) -> float:
    fn()  # warm-up (allocations, oneDNN kernel choice)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n_items / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=64, help="frames per timed call")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sizes", type=int, nargs="+", default=[96, 112, 128])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--source_hw", type=int, nargs=2, default=[200, 200], help="decoded frame H W")
    parser.add_argument("--texts", type=int, default=34, help="texts per MiniLM call (CALVIN has 34 tasks)")
    args = parser.parse_args()

    from kisa_lerobot.encoders import make_text_encoder, make_vision_encoder

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(args.frames, *args.source_hw, 3), dtype=np.uint8)
    print(
        f"torch {torch.__version__}, source frames {args.source_hw[0]}x{args.source_hw[1]}, "
        f"{args.frames} frames per call, median of {args.repeats}"
    )
    print(f"{'encoder':<46} {'threads':>7} {'frames/s':>10}")
    for size in args.sizes:
        enc = make_vision_encoder("efficientnet-lite0", image_size=size)
        for threads in args.threads:
            torch.set_num_threads(threads)
            rate = _median_rate(
                lambda enc=enc: enc.encode_frames(frames, batch_size=64), args.frames, args.repeats
            )
            print(f"{enc.name:<46} {threads:>7} {rate:>10.1f}")

    text_enc = make_text_encoder("minilm")
    texts = [f"pick up the block number {i} and place it in the drawer" for i in range(args.texts)]
    print(f"{'encoder':<46} {'threads':>7} {'texts/s':>10}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        rate = _median_rate(lambda: text_enc.encode_texts(texts), len(texts), args.repeats)
        print(f"{text_enc.name:<46} {threads:>7} {rate:>10.1f}")


if __name__ == "__main__":
    main()

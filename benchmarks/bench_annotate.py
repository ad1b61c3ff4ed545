"""Annotation throughput and memory: where the time goes, and that memory does not grow with episodes.

    python benchmarks/bench_annotate.py                       # generates 100 Playtable episodes
    python benchmarks/bench_annotate.py --dataset_root=DIR --checkpoint=CKPT --episodes=100

1. Annotates N episodes end to end through ``KisaAnnotator.annotate_dataset`` and prints seconds per
   phase: decode (PyAV), vision encoder, temporal module + peaks, write (the annotated copy), and the
   ratio (temporal + peaks + write) / encoder (target <= 10 %).
2. Runs the streamed part (decode -> encode -> module -> keyframes) over the first n episodes for
   several n, each in a fresh process, and prints its peak RSS: flat in n means the annotator streams.

Without ``--checkpoint`` a checkpoint with the default sizes and *untrained* weights is built (timing
does not depend on the weights; the text embeddings are real MiniLM embeddings of the library).
Threads are pinned (``--threads``, default 2) so the figures are comparable between runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def make_dataset(root: Path, episodes: int, workers: int) -> Path:
    from kisa_lerobot.sim.playtable.demos import DemoConfig, generate_demos

    cfg = DemoConfig(
        output_dir=str(root),
        train_episodes=episodes,
        test_episodes=0,
        gripper_camera=False,
        workers=workers,
        shard_size=10,
        contact_sheet=False,
        seed=7,
    )
    return generate_demos(cfg)["train"]


def make_checkpoint(dataset_root: Path, out: Path, camera_key: str, image_size: int) -> Path:
    import torch

    from kisa_lerobot.data import read_skill_library
    from kisa_lerobot.encoders import make_text_encoder, make_vision_encoder
    from kisa_lerobot.model.temporal import TemporalModule
    from kisa_lerobot.pipeline.checkpoint import save_checkpoint
    from kisa_lerobot.pipeline.training import TrainConfig, make_template

    cfg = TrainConfig(camera_key=camera_key, image_size=image_size)
    vision, text = make_vision_encoder(image_size=image_size), make_text_encoder()
    library = read_skill_library(dataset_root)
    ckpt = make_template(cfg, vision, text, library, {"note": "untrained weights (benchmark)"})
    ckpt.text_embeddings = text.encode_texts(list(library.texts))
    torch.manual_seed(0)
    return save_checkpoint(out, ckpt, TemporalModule(ckpt.temporal))


def child_stream(args) -> None:
    """Child process: stream the first n episodes and report peak RSS as JSON."""
    import torch

    torch.set_num_threads(args.threads)
    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.pipeline.annotator import KisaAnnotator

    annotator = KisaAnnotator.from_pretrained(args.checkpoint, device="cpu")
    ds = open_dataset(None, root=args.dataset_root)
    _ = annotator.vision_encoder
    base = _rss_mb()
    frames, kept = 0, []
    for _, res in annotator.annotate_episodes(ds, episodes=list(range(args.child_n)), progress=False):
        frames += res.length
        kept.append(res.to_episode_annotation(0))  # what annotate_dataset keeps per episode
    print(json.dumps({"n": args.child_n, "frames": frames, "rss_before_mb": base, "peak_rss_mb": _rss_mb()}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset_root", type=Path, default=None)
    p.add_argument("--checkpoint", type=Path, default=None)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--work_dir", type=Path, default=None)
    p.add_argument("--camera_key", default="observation.images.static")
    p.add_argument("--image_size", type=int, default=112)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--workers", type=int, default=2, help="demo-generation processes")
    p.add_argument("--rss_counts", default="", help="comma-separated episode counts (default: N/10, N/3, N)")
    p.add_argument("--child_n", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child_n is not None:
        child_stream(args)
        return

    import torch

    torch.set_num_threads(args.threads)
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="bench_annotate_"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.dataset_root is None:
        args.dataset_root = work / "playtable" / "train"
        if not args.dataset_root.exists():
            print(f"generating {args.episodes} Playtable episodes under {work / 'playtable'} ...", flush=True)
            args.dataset_root = make_dataset(work / "playtable", args.episodes, args.workers)
            print(f"  generated in {time.perf_counter() - t0:.0f} s", flush=True)
    if args.checkpoint is None:
        args.checkpoint = work / "checkpoint_untrained"
        if not args.checkpoint.exists():
            make_checkpoint(args.dataset_root, args.checkpoint, args.camera_key, args.image_size)

    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.pipeline.annotator import KisaAnnotator
    from kisa_lerobot.pipeline.streaming import PhaseTimes

    ds = open_dataset(None, root=args.dataset_root)
    n_eps, n_frames = int(ds.meta.total_episodes), int(ds.meta.total_frames)
    annotator = KisaAnnotator.from_pretrained(args.checkpoint, device="cpu")
    _ = annotator.vision_encoder
    times = PhaseTimes()
    out_dir = work / "annotated"
    t1 = time.perf_counter()
    annotator.annotate_dataset(ds, out_dir, overwrite=True, times=times, progress=True)
    total = time.perf_counter() - t1
    cp = annotator.checkpoint
    print(
        f"\n== annotation of {n_eps} episodes, {n_frames} frames ({n_frames / n_eps:.0f}/episode), "
        f"{cp.vision.id}, sampling {cp.sampling.id}, temporal {cp.temporal.num_layers}x{cp.temporal.width}, "
        f"{args.threads} threads =="
    )
    for phase in ("decode", "encoder", "temporal_peaks", "write"):
        print(f"  {phase:15s} {times[phase]:8.2f} s   ({1000 * times[phase] / n_eps:7.1f} ms/episode)")
    print(f"  {'total':15s} {total:8.2f} s")
    after = times["temporal_peaks"] + times["write"]
    print(
        f"  after the encoder (temporal + peaks + write) / encoder = {after / times['encoder']:.1%} "
        f"(temporal + peaks alone: {times['temporal_peaks'] / times['encoder']:.1%}); target <= 10%"
    )

    counts = [int(c) for c in args.rss_counts.split(",") if c] or sorted(
        {max(1, n_eps // 10), max(1, n_eps // 3), n_eps}
    )
    print("\n== peak RSS of the streamed annotation (fresh process per count) ==")
    for n in counts:
        cmd = [
            sys.executable,
            __file__,
            "--child_n",
            str(n),
            "--dataset_root",
            str(args.dataset_root),
            "--checkpoint",
            str(args.checkpoint),
            "--threads",
            str(args.threads),
        ]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        doc = json.loads(res.stdout.strip().splitlines()[-1])
        print(
            f"  {doc['n']:5d} episodes ({doc['frames']:6d} frames): peak RSS {doc['peak_rss_mb']:7.0f} MB "
            f"(after loading: {doc['rss_before_mb']:.0f} MB)"
        )
    print(f"\nwork dir: {work}")


if __name__ == "__main__":
    main()

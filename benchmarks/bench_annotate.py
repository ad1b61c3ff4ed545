"""Annotation throughput and memory: where the time goes, and that memory does not grow with episodes.

    python benchmarks/bench_annotate.py                       # generates 100 Playtable episodes
    python benchmarks/bench_annotate.py --dataset_root=DIR --checkpoint=CKPT --episodes=100

1. Annotates N episodes end to end through ``KisaAnnotator.annotate_dataset`` and prints seconds per
   phase: decode (PyAV), vision encoder, temporal module + peaks, write (the annotated copy), and the
   ratio (temporal + peaks + write) / encoder (target <= 10 %).
2. Runs the streamed part (decode -> encode -> module -> keyframes) over the first n episodes for
   several n, each in a fresh process, and prints its peak RSS: flat in n means the annotator streams.
3. ``--workers_axis=1,2``: the sharded annotation (``kisa-annotate --executor=local --workers=W``)
   with each W, through datatrove's LocalPipelineExecutor (its default start method, forkserver):
   episodes/s, the merge step's share of the time, and every rank's CPU seconds (start-up = imports,
   checkpoint, dataset, encoder; then annotation), with ``--threads`` split between the workers.
   On a machine shared with other jobs the wall times drift; the CPU figures and the CPU-bound rate
   (episodes / (slowest rank's CPU + the merge's CPU), i.e. one core per rank) do not. Compare
   worker counts at the same threads per process (``--threads=1``): on a busy host more threads
   per process cost CPU time of their own.
4. ``--episode_lengths=2000,20000``: ``kisa-annotate`` end to end on a dataset of ONE episode of each
   length (synthetic, 128 px video, its own untrained checkpoint sampling 100 frames, as kisa-train's
   default), each in a fresh process, and prints the command's peak RSS: flat in the length means
   the episode is never held whole (only the sampled frames are decoded into memory).

Without ``--checkpoint`` a checkpoint with the default sizes and *untrained* weights is built, with
the offline refiner that kisa-train fits by default (timing does not depend on the weights; the
text embeddings are real MiniLM embeddings of the library).
Threads are pinned (``--threads``, default 2) so the figures are comparable between runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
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

    from kisa_lerobot.data import open_dataset, read_skill_library
    from kisa_lerobot.data.state import state_statistics
    from kisa_lerobot.encoders import make_text_encoder, make_vision_encoder
    from kisa_lerobot.model.refiner import refiner_temporal_config
    from kisa_lerobot.model.temporal import TemporalModule
    from kisa_lerobot.pipeline.checkpoint import save_checkpoint
    from kisa_lerobot.pipeline.refinement import FittedRefiner
    from kisa_lerobot.pipeline.training import TrainConfig, attach_refiner, make_template

    cfg = TrainConfig(camera_key=camera_key, image_size=image_size)  # kisa-train's other defaults
    vision, text = make_vision_encoder(image_size=image_size), make_text_encoder()
    library = read_skill_library(dataset_root)
    mean, std = state_statistics(open_dataset(None, root=dataset_root), cfg.state_keys)
    stats = {"mean": mean.tolist(), "std": std.tolist()}
    ckpt = make_template(cfg, vision, text, library, {"note": "untrained weights (benchmark)"}, stats)
    ckpt.text_embeddings = text.encode_texts(list(library.texts))
    torch.manual_seed(0)
    # kisa-train's default checkpoint carries the offline refiner, which kisa-annotate runs per episode
    t = ckpt.temporal
    refiner = TemporalModule(refiner_temporal_config(cfg.refiner, t.input_dim, t.state_dim, len(library)))
    refiner.set_state_stats(mean, std)
    attach_refiner(
        ckpt, FittedRefiner(refiner, cfg.refiner.rules()[0], {"note": "untrained weights (benchmark)"})
    )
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
    p.add_argument("--workers_axis", default="1,2", help="local datatrove workers to time ('' = skip)")
    p.add_argument("--skip_phases", action="store_true", help="skip sections 1 and 2 (phases, RSS)")
    p.add_argument("--child_n", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--episode_lengths", default="", help="one-episode datasets of these lengths (section 4)")
    args = p.parse_args()
    if args.child_n is not None:
        child_stream(args)
        return
    if args.episode_lengths:
        bench_episode_lengths(args)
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
    if args.skip_phases:
        bench_workers(args, work, n_eps, n_frames)
        print(f"\nwork dir: {work}")
        return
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
    bench_workers(args, work, n_eps, n_frames)
    print(f"\nwork dir: {work}")


def bench_workers(args, work: Path, n_eps: int, n_frames: int) -> None:
    """Section 3: the sharded annotation with each worker count of ``--workers_axis``."""
    import shutil

    from kisa_lerobot.pipeline.sharded_annotation import AnnotateShard, MergeShards, shard_timing
    from kisa_lerobot.sharding.jobs import ShardedJobConfig, run_shards

    counts = [int(c) for c in args.workers_axis.split(",") if c]
    if not counts:
        return
    print(
        f"\n== sharded annotation on datatrove's local executor: {n_eps} episodes, {n_frames} frames, "
        f"{args.threads} threads split between the workers =="
    )
    rows = []
    for w in counts:
        run_dir = work / f"sharded_{w}"
        shutil.rmtree(run_dir, ignore_errors=True)
        shards = AnnotateShard(
            checkpoint=str(Path(args.checkpoint).resolve()),
            repo_id=None,
            root=str(Path(args.dataset_root).resolve()),
            episodes=None,
            camera_key=args.camera_key,
            cache_dir=None,
            align_to_task=False,
            task_separator=", then ",
            device="cpu",
            work_dir=str(run_dir),
            torch_threads=max(1, args.threads // w),
        )
        t0 = time.perf_counter()
        run_shards(ShardedJobConfig(executor="local", workers=w), shards, run_dir, "bench")
        t_shards = time.perf_counter() - t0
        ranks = [shard_timing(shards.shard_path(r)) for r in range(w)]
        c1, t1 = time.process_time(), time.perf_counter()
        MergeShards(shards, w, str(run_dir / "annotated"), None, overwrite=True)(0, 1)
        t_merge, c_merge = time.perf_counter() - t1, time.process_time() - c1
        total = t_shards + t_merge
        slowest = max(r["startup_cpu_s"] + r["annotate_cpu_s"] for r in ranks)
        rows.append((w, total, slowest + c_merge))
        print(
            f"  {w} worker(s): {n_eps / total:6.2f} episodes/s wall ({total:7.1f} s = ranks {t_shards:6.1f} s + "
            f"merge {t_merge:5.1f} s, merge share {t_merge / total:5.1%}); CPU-bound "
            f"{n_eps / (slowest + c_merge):6.2f} episodes/s (merge {c_merge / (slowest + c_merge):5.1%} of it)"
        )
        for r, t in enumerate(ranks):
            print(
                f"      rank {r}: {t['episodes']:4d} episodes, CPU start-up {t['startup_cpu_s']:6.1f} s + "
                f"annotation {t['annotate_cpu_s']:7.1f} s, wall {t['wall_s']:7.1f} s"
            )
        print(f"      merge: CPU {c_merge:6.1f} s, wall {t_merge:6.1f} s")
        shutil.rmtree(run_dir, ignore_errors=True)
    base = rows[0]
    for w, total, cpu in rows[1:]:
        print(
            f"  {w} vs {base[0]} worker(s): wall speed-up {base[1] / total:.2f}x, CPU-bound speed-up "
            f"{base[2] / cpu:.2f}x (same run)"
        )


def _high_water_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            return next((int(line.split()[1]) for line in f if line.startswith("VmHWM:")), 0)
    except OSError:  # it has just ended
        return 0


def bench_episode_lengths(args) -> None:
    """Section 4: peak RSS of kisa-annotate (a fresh process) on one-episode datasets of each length."""
    from kisa_lerobot.data.synthetic import make_synthetic_dataset

    work = args.work_dir or Path(tempfile.mkdtemp(prefix="bench_annotate_long_"))
    print(
        f"\n== peak RSS of kisa-annotate on one episode of N frames (128 px video, {args.threads} threads) =="
    )
    for n in [int(v) for v in args.episode_lengths.split(",") if v]:
        root = work / f"long_{n}"
        if not root.exists():  # the labelled copy: make_checkpoint reads its skill library
            from kisa_lerobot.data import write_annotated_dataset

            t0 = time.perf_counter()
            source, truth, library = make_synthetic_dataset(
                work / f"long_{n}_source",
                num_episodes=1,
                segment_lengths=[(n // 2, n - n // 2)],
                image_size=(128, 128),
                camera_keys=(args.camera_key,),
                use_videos=True,
            )
            write_annotated_dataset(source, truth, library, root)
            print(f"  (dataset of {n} frames written in {time.perf_counter() - t0:.0f} s)", flush=True)
        ckpt = work / f"checkpoint_{n}"
        if not ckpt.exists():
            make_checkpoint(root, ckpt, args.camera_key, args.image_size)
        out = work / f"annotated_{n}"
        if out.exists():
            shutil.rmtree(out)
        cmd = [
            str(Path(sys.executable).parent / "kisa-annotate"),
            f"--checkpoint={ckpt}",
            f"--root={root}",
            f"--new_root={out}",
            "--device=cpu",
            f"--torch_threads={args.threads}",
        ]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        peak_kb = 0
        while proc.poll() is None:  # the exec'd process's own high-water mark (rusage would also
            peak_kb = max(peak_kb, _high_water_kb(proc.pid))  # count this process's pages at the fork)
            time.sleep(0.2)
        if proc.returncode != 0:
            raise SystemExit(f"kisa-annotate failed on {root}: {proc.stderr.read()[-2000:]}")
        print(
            f"  {n:6d} frames: peak RSS {peak_kb / 1024:7.0f} MB, {time.perf_counter() - t0:6.1f} s",
            flush=True,
        )
    print(f"work dir: {work}")


if __name__ == "__main__":
    main()

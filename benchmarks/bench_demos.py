"""Time Playtable demo generation: long-horizon demos of 5 chained tasks on both cores.

    python benchmarks/bench_demos.py --num_episodes=100   # extrapolated; --num_episodes=1000 is the target run

Prints wall time, demos per minute and frames per second, the CPU milliseconds per frame of every stage
(measured inside the worker processes with process_time, so encoder threads count) and two 1000-demo
figures: the linear extrapolation of the wall time, and the CPU-bound estimate (worker CPU shared by
the workers, plus the serial merge): on a machine other jobs share, only the second means much.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

GENERATE = ["reset", "physics", "oracle", "state_obs", "render_static", "render_gripper", "expert", "record"]
WRITE = ["dataset create", "add_frame", "encode static", "encode gripper", "video_stats"]


@dataclass
class BenchConfig:
    num_episodes: int = 40
    tasks_per_demo: int = 5
    workers: int = 2
    shard_size: int = 10
    static_size: int = 128
    gripper_camera: bool = True
    video_codec: str = "libsvtav1"  # DemoConfig.video_codec: libsvtav1 (LeRobot's default) or h264
    keep_dir: str | None = None


def stage_table(shards: list[dict]) -> tuple[dict[str, float], int]:
    """Summed CPU seconds per stage over all shards, with the derived remainders; and the frame count."""
    cpu: dict[str, float] = defaultdict(float)
    for s in shards:
        for k, v in s["cpu"].items():
            cpu[k] += v
    frames = sum(s["frames"] for s in shards)
    cpu["generate: other (step checks, info, retries' bookkeeping)"] = cpu["generate (total)"] - sum(
        cpu[k] for k in GENERATE
    )
    # encoding and stats run inside save_episode; the rest is parquet, metadata and the mp4 concatenation
    cpu["save_episode: parquet, metadata, mp4 concat"] = cpu["save_episode"] - sum(
        cpu[k] for k in ("encode static", "encode gripper", "video_stats")
    )
    return cpu, frames


def main() -> None:
    import draccus

    from kisa_lerobot.sim.playtable.demos import DemoConfig, generate_demos

    bench = draccus.parse(BenchConfig)
    c = time.process_time()
    import lerobot.datasets.dataset_tools  # noqa: F401

    import kisa_lerobot.data  # noqa: F401  (what the merge imports: timed apart, it is paid once)

    main_imports = time.process_time() - c
    out = Path(bench.keep_dir) if bench.keep_dir else Path(tempfile.mkdtemp(prefix="bench_demos_"))
    cfg = DemoConfig(
        output_dir=str(out),
        train_episodes=bench.num_episodes,
        test_episodes=0,
        min_tasks=bench.tasks_per_demo,
        max_tasks=bench.tasks_per_demo,
        workers=bench.workers,
        shard_size=bench.shard_size,
        static_size=bench.static_size,
        gripper_camera=bench.gripper_camera,
        video_codec=bench.video_codec,
        contact_sheet=False,
    )
    load0 = os.getloadavg()[0]
    timings: list[dict] = []
    t0 = time.perf_counter()
    generate_demos(cfg, timings)
    wall = time.perf_counter() - t0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    shards = [t for t in timings if "cpu" in t]
    merge = sum(t["merge_annotate"]["cpu"] for t in timings if "merge_annotate" in t)
    if not shards:
        print(f"nothing generated: {out} already holds a finished dataset (use a fresh --keep_dir)")
        return
    cpu, frames = stage_table(shards)
    n = sum(s["episodes"] for s in shards)
    ms = 1000.0 / frames

    print(
        f"\n{n} demos x {bench.tasks_per_demo} tasks, {frames} frames ({frames / n:.0f} per demo), "
        f"{bench.workers} workers, cameras: static {bench.static_size}px"
        f"{' + gripper 84px' if bench.gripper_camera else ''}"
    )
    print(f"load average before / after: {load0:.2f} / {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"wall {wall:.1f} s  |  {n / wall * 60:.1f} demos/min  |  {frames / wall:.0f} frames/s")
    print("\nCPU ms per frame (all threads of the workers, process_time):")
    rows = [
        ("generate", [*GENERATE, "generate: other (step checks, info, retries' bookkeeping)"]),
        ("write", [*WRITE, "save_episode: parquet, metadata, mp4 concat", "finalize"]),
    ]
    for title, keys in rows:
        total = "generate (total)" if title == "generate" else "write (total)"
        print(f"  {title:<52} {cpu[total] * ms:7.2f}")
        for k in keys:
            print(f"    {k:<50} {cpu[k] * ms:7.2f}")
    per_frame = cpu["generate (total)"] + cpu["write (total)"]
    print(f"  {'generate + write':<52} {per_frame * ms:7.2f}")
    print(f"  {'worker start-up (imports, once per worker)':<52} {cpu['worker start'] * ms:7.2f}")
    child = children.ru_utime + children.ru_stime
    print(f"  {'all worker processes (getrusage children)':<52} {child * ms:7.2f}")
    print(f"  {'merge + annotate (main process, serial)':<52} {merge * ms:7.2f}")
    print(
        f"main process imports (once): {main_imports:.1f} s CPU; worker start-up: {cpu['worker start']:.1f} s"
    )

    # Per-frame work (measured inside the workers) scales with the demos; the rest of the workers' CPU
    # (start-up imports, pool plumbing, interpreter exit) is paid once per worker, the workers in parallel.
    # The merge is assumed linear in the frames.
    f1000 = frames / n * 1000
    work = cpu["generate (total)"] + cpu["write (total)"]
    once_per_worker = child - work
    est = main_imports + (once_per_worker + work / frames * f1000) / bench.workers + merge / frames * f1000
    print(
        f"\n1000 demos, CPU-bound estimate on {bench.workers} free cores: {est / 60:.1f} min (target <= 30): "
        f"{work * ms:.2f} ms worker CPU per frame x {f1000:.0f} frames / {bench.workers} workers "
        f"+ {merge / frames * f1000 / 60:.1f} min serial merge + {(main_imports + once_per_worker / bench.workers) / 60:.1f} "
        "min start-up"
    )
    if n != 1000:
        print(f"1000 demos, linear extrapolation of this run's wall time: {wall / n * 1000 / 60:.1f} min")
    summary = {
        "episodes": n,
        "frames": frames,
        "wall_s": wall,
        "cpu_ms_per_frame": {k: v * ms for k, v in cpu.items()},
    }
    (out / "bench_demos.json").write_text(json.dumps(summary, indent=1))
    if not bench.keep_dir:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()

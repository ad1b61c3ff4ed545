"""Time Playtable demo generation: long-horizon demos of 5 chained tasks on both cores.

    python benchmarks/bench_demos.py --num_episodes=1000   # the issue's target: <= 30 minutes

Prints wall time, demos per minute and frames per second; with fewer episodes it also prints the
linear extrapolation to 1000 demos (labelled as such).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


@dataclass
class BenchConfig:
    num_episodes: int = 40
    tasks_per_demo: int = 5
    workers: int = 2
    shard_size: int = 10
    static_size: int = 128
    gripper_camera: bool = True
    keep_dir: str | None = None


def main() -> None:
    import draccus

    from kisa_lerobot.sim.playtable.demos import EPISODES_META_FILE, DemoConfig, generate_demos

    bench = draccus.parse(BenchConfig)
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
        contact_sheet=False,
    )
    t0 = time.perf_counter()
    paths = generate_demos(cfg)
    wall = time.perf_counter() - t0
    summaries = json.loads((paths["train"] / EPISODES_META_FILE).read_text())
    frames = sum(s["length"] for s in summaries)
    print(
        f"\n{len(summaries)} demos x {bench.tasks_per_demo} tasks, {frames} frames, {bench.workers} workers"
    )
    print(
        f"wall {wall:.1f} s  |  {len(summaries) / wall * 60:.1f} demos/min  |  {frames / wall:.0f} frames/s"
    )
    if bench.num_episodes != 1000:
        print(
            f"linear extrapolation to 1000 demos: {wall / len(summaries) * 1000 / 60:.1f} min (target <= 30)"
        )
    if not bench.keep_dir:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()

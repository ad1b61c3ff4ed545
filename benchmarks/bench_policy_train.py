"""Time the policies' training data path and a ``lerobot-train`` step against a bare PyTorch loop.

    .venv/bin/python benchmarks/bench_policy_train.py                       # LISA, full preset's model
    .venv/bin/python benchmarks/bench_policy_train.py --policy=lcbc
    .venv/bin/python benchmarks/bench_policy_train.py \\
        --dataset_root=outputs/lisa_kisa_study/quick/policy_data/ground_truth/data --repo_id=local/playtable_policy_gt

Everything is measured in one process, one torch thread, one after the other, so the ratios compare
like with like on the same (possibly shared) machine:

1. the data path alone: batches from the DataLoader ``lerobot-train`` builds (its
   ``EpisodeAwareSampler``, shuffled over every frame) through the policy's preprocessor, for
   ``--policy.window_loading=memory`` (windows gathered from in-memory columns) and for
   ``delta_timestamps`` (LeRobot's dataset assembles each sample's window);
2. a ``lerobot-train`` step: LeRobot's own ``train()`` (what the ``lerobot-train`` command runs), called
   in this process for a short and a long run; the difference divided by the extra steps is the
   steady-state step (start-up, dataset / policy creation and the final checkpoint cancel out);
3. a bare PyTorch loop over the same model and batches: ``forward``, ``backward``, gradient clipping,
   Adam, on preprocessed batches already in memory: what a step costs with no data path at all.

Without ``--dataset_root`` a Playtable-shaped state-only dataset (state 8, scene 24, action 7, chained
skill segments with ground-truth skill columns) is written first; its values are random walks, which
do not change any cost measured here. CPU time (user + system) is printed beside each wall time;
wall times on a shared machine are only comparable within one run.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from kisa_lerobot.lerobot_compat import TRACKING_OFF  # noqa: E402

POLICIES = {
    "lisa": ["--policy.type=lisa", "--policy.skill_source=annotations"],
    "lisa_vq": ["--policy.type=lisa", "--policy.skill_source=vq"],
    "lcbc": ["--policy.type=lcbc"],
}


@dataclass
class BenchConfig:
    policy: str = "lisa"
    """lisa (annotations), lisa_vq or lcbc."""
    dataset_root: str | None = None
    """A state-only LeRobot dataset with skill columns (the study's policy_data); None = write one."""
    repo_id: str = "local/bench_policy_train"
    synth_episodes: int = 100
    synth_frames: int = 220
    """Frames per synthetic episode (the quick preset's demos average ~220)."""
    workdir: str = "outputs/bench_policy_train"
    batch_size: int = 128
    action_history: bool = True
    """The full preset's model: past actions as tokens (True), the skill predictor reading tokens."""
    instruction_view: str = "tokens"
    dropout: float | None = None
    """Transformer dropout (None: the policies' 0.1, the paper's and the full preset's)."""
    data_batches: int = 40
    baseline_data_batches: int = 4
    train_steps: tuple[int, int] = (10, 60)
    """Short and long lerobot-train runs (memory windows); per-step = time difference / step difference."""
    baseline_train_steps: tuple[int, int] = (2, 6)
    """The same for LeRobot's delta_timestamps windows (slow, so fewer steps)."""
    bare_steps: int = 50
    threads: int = 1
    output: str | None = None


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class Timer:
    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), _cpu()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.wall, _cpu() - self.cpu


# ------------------------------------------------------------------------------------ dataset
def write_playtable_shaped_dataset(
    root: Path, repo_id: str, episodes: int, frames: int, seed: int = 0
) -> Path:
    """A real LeRobot v3 dataset (no cameras) shaped like the study's policy data, with GT skill columns."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from kisa_lerobot.data.annotation import EpisodeAnnotation
    from kisa_lerobot.data.writer import write_annotated_dataset
    from kisa_lerobot.sim.playtable.state import ACTION_DIM, ROBOT_OBS_DIM, SCENE_OBS_DIM
    from kisa_lerobot.sim.playtable.tasks import TASKS, skill_index_of_task, skill_library, task_set

    names = task_set("articulated")
    library = skill_library(names)
    rng = np.random.default_rng(seed)
    raw = root.parent / f"{root.name}.raw"
    shutil.rmtree(raw, ignore_errors=True)
    features = {
        "observation.state": {"dtype": "float32", "shape": (ROBOT_OBS_DIM,), "names": None},
        "observation.environment_state": {"dtype": "float32", "shape": (SCENE_OBS_DIM,), "names": None},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
    }
    ds = LeRobotDataset.create(repo_id, 15, features, root=raw, robot_type="playtable", use_videos=False)
    annotations = {}
    for e in range(episodes):
        k = int(rng.integers(2, 6))
        skills = rng.choice(len(names), k, replace=False)
        cuts = np.sort(rng.choice(np.arange(20, frames - 20), k - 1, replace=False))
        bounds = [0, *cuts.tolist(), frames]
        task = ", then ".join(TASKS[names[s]].instruction for s in skills)
        state = rng.normal(0, 1, ROBOT_OBS_DIM).astype(np.float32)
        scene = rng.normal(0, 1, SCENE_OBS_DIM).astype(np.float32)
        for _ in range(frames):
            state = state + rng.normal(0, 0.05, ROBOT_OBS_DIM).astype(np.float32)
            scene = scene + rng.normal(0, 0.01, SCENE_OBS_DIM).astype(np.float32)
            action = rng.uniform(-1, 1, ACTION_DIM).astype(np.float32)
            ds.add_frame(
                {
                    "observation.state": state,
                    "observation.environment_state": scene,
                    "action": action,
                    "task": task,
                }
            )
        ds.save_episode()
        segs = [
            (bounds[i], bounds[i + 1] - 1, skill_index_of_task(names[s], names)) for i, s in enumerate(skills)
        ]
        annotations[e] = EpisodeAnnotation.from_segments(e, frames, segs)
    ds.finalize()
    source = LeRobotDataset(repo_id, root=raw, video_backend="pyav")
    out = write_annotated_dataset(
        source, annotations, library, root, repo_id=repo_id, overwrite=True, language_rows=False
    )
    shutil.rmtree(raw, ignore_errors=True)
    return Path(out)


# ------------------------------------------------------------------------------------ pieces
def train_argv(cfg: BenchConfig, root: Path, loading: str, steps: int, out: Path) -> list[str]:
    argv = [
        *POLICIES[cfg.policy],
        f"--dataset.repo_id={cfg.repo_id}",
        f"--dataset.root={root}",
        f"--output_dir={out}",
        f"--steps={steps}",
        f"--save_freq={steps}",
        f"--log_freq={max(1, steps)}",
        f"--batch_size={cfg.batch_size}",
        "--num_workers=0",
        "--seed=0",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        *TRACKING_OFF,
        f"--policy.window_loading={loading}",
        f"--policy.action_history={str(cfg.action_history).lower()}",
        "--dataset.video_backend=pyav",
    ]
    if cfg.dropout is not None:
        argv.append(f"--policy.dropout={cfg.dropout}")
    if cfg.policy.startswith("lisa"):
        argv.append(f"--policy.instruction_view={cfg.instruction_view}")
    return argv


def build(cfg: BenchConfig, root: Path, loading: str):
    """(dataset, policy, preprocessor, DataLoader) exactly as lerobot-train builds them."""
    import draccus
    import torch
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets import EpisodeAwareSampler
    from lerobot.datasets.factory import make_dataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    out = Path(cfg.workdir) / f"probe_{loading}"
    shutil.rmtree(out, ignore_errors=True)
    train_cfg = draccus.parse(TrainPipelineConfig, args=train_argv(cfg, root, loading, 1, out))
    train_cfg.validate()
    dataset = make_dataset(train_cfg)
    policy = make_policy(cfg=train_cfg.policy, ds_meta=dataset.meta)
    pre, _ = make_pre_post_processors(policy_cfg=train_cfg.policy, dataset_stats=dataset.meta.stats)
    sampler = EpisodeAwareSampler(
        dataset.meta.episodes["dataset_from_index"],
        dataset.meta.episodes["dataset_to_index"],
        episode_indices_to_use=dataset.episodes,
        shuffle=True,
        seed=0,
        absolute_to_relative_idx=dataset.absolute_to_relative_idx,
    )
    loader = torch.utils.data.DataLoader(dataset, batch_size=cfg.batch_size, sampler=sampler, num_workers=0)
    return dataset, policy, pre, loader


def time_data_path(pre, loader, batches: int) -> dict:
    it = iter(loader)
    pre(next(it))  # warm-up: first batch, lazy loads
    with Timer() as t:
        for _ in range(batches):
            pre(next(it))
    n = batches * loader.batch_size
    return {
        "samples_per_s": n / t.wall,
        "us_per_sample": 1e6 * t.wall / n,
        "cpu_us_per_sample": 1e6 * t.cpu / n,
    }


def time_bare_loop(policy, batches: list[dict], steps: int) -> dict:
    import torch

    policy.train()
    opt = torch.optim.Adam(policy.get_optim_params(), lr=1e-4)
    for b in batches[:2]:  # warm-up
        loss, _ = policy.forward(b)
        loss.backward()
        opt.step()
        opt.zero_grad()
    with Timer() as t:
        for i in range(steps):
            loss, _ = policy.forward(batches[i % len(batches)])
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
            opt.step()
            opt.zero_grad()
    return {"ms_per_step": 1e3 * t.wall / steps, "cpu_ms_per_step": 1e3 * t.cpu / steps}


def time_lerobot_train(cfg: BenchConfig, root: Path, loading: str, steps: tuple[int, int]) -> dict:
    """Steady-state ms per step of LeRobot's own train(), from a short and a long run in this process."""
    import contextlib

    from lerobot.scripts.lerobot_train import train

    runs = []
    for n in steps:
        out = Path(cfg.workdir) / f"train_{loading}_{n}"
        shutil.rmtree(out, ignore_errors=True)
        argv = sys.argv
        sys.argv = ["lerobot-train", *train_argv(cfg, root, loading, n, out)]
        log = Path(cfg.workdir) / f"train_{loading}_{n}.log"
        try:
            with (
                open(log, "w") as f,
                contextlib.redirect_stdout(f),
                contextlib.redirect_stderr(f),
                Timer() as t,
            ):
                train()
        finally:
            sys.argv = argv
        runs.append(t)
    extra = steps[1] - steps[0]
    wall = (runs[1].wall - runs[0].wall) / extra
    cpu = (runs[1].cpu - runs[0].cpu) / extra
    return {
        "ms_per_step": 1e3 * wall,
        "cpu_ms_per_step": 1e3 * cpu,
        "run_wall_s": [round(r.wall, 2) for r in runs],
        "steps": list(steps),
    }


def main() -> None:
    import draccus
    import torch
    from lerobot.utils.import_utils import register_third_party_plugins

    cfg = draccus.parse(BenchConfig)
    if cfg.policy not in POLICIES:
        raise SystemExit(f"--policy must be one of {sorted(POLICIES)}, got {cfg.policy!r}")
    torch.set_num_threads(cfg.threads)
    register_third_party_plugins()
    load_start = os.getloadavg()
    work = Path(cfg.workdir)
    work.mkdir(parents=True, exist_ok=True)
    if cfg.dataset_root is None:
        root = work / "dataset"
        if not (root / "meta" / "info.json").is_file():
            print(
                f"writing a Playtable-shaped dataset: {cfg.synth_episodes} x {cfg.synth_frames} frames -> {root}"
            )
            write_playtable_shaped_dataset(root, cfg.repo_id, cfg.synth_episodes, cfg.synth_frames)
    else:
        root = Path(cfg.dataset_root)

    rows: dict[str, dict] = {}
    dataset, policy, pre, loader = build(cfg, root, "memory")
    print(f"dataset: {dataset.num_frames} frames, {dataset.num_episodes} episodes; policy {cfg.policy}")
    rows["data_memory"] = time_data_path(pre, loader, cfg.data_batches)
    it = iter(loader)
    batches = [pre(next(it)) for _ in range(4)]
    rows["bare_loop"] = time_bare_loop(policy, batches, cfg.bare_steps)
    _, _, slow_pre, slow_loader = build(cfg, root, "delta_timestamps")
    rows["data_delta_timestamps"] = time_data_path(slow_pre, slow_loader, cfg.baseline_data_batches)
    rows["lerobot_train_memory"] = time_lerobot_train(cfg, root, "memory", cfg.train_steps)
    rows["lerobot_train_delta_timestamps"] = time_lerobot_train(
        cfg, root, "delta_timestamps", cfg.baseline_train_steps
    )

    b = cfg.batch_size
    bare = rows["bare_loop"]["ms_per_step"]
    fast = rows["lerobot_train_memory"]["ms_per_step"]
    slow = rows["lerobot_train_delta_timestamps"]["ms_per_step"]
    print(f"\nbatch {b}, {cfg.threads} torch thread(s); load average {load_start} -> {os.getloadavg()}")
    for name in ("data_memory", "data_delta_timestamps"):
        r = rows[name]
        print(
            f"  {name:<32} {r['samples_per_s']:>10.0f} samples/s  {r['us_per_sample']:>8.1f} us/sample "
            f"(CPU {r['cpu_us_per_sample']:.1f})"
        )
    for name in ("bare_loop", "lerobot_train_memory", "lerobot_train_delta_timestamps"):
        r = rows[name]
        print(
            f"  {name:<32} {1e3 * b / r['ms_per_step']:>10.0f} samples/s  {r['ms_per_step']:>8.1f} ms/step "
            f"(CPU {r['cpu_ms_per_step']:.1f})"
        )
    summary = {
        "lerobot_train_memory_over_bare": fast / bare,
        "lerobot_train_delta_timestamps_over_memory": slow / fast,
        "data_memory_speedup": rows["data_memory"]["samples_per_s"]
        / rows["data_delta_timestamps"]["samples_per_s"],
        "extrapolated_20k_steps_min": 20000 * fast / 1e3 / 60,
    }
    print(
        f"  lerobot-train (memory) / bare loop: {summary['lerobot_train_memory_over_bare']:.2f}x; "
        f"delta_timestamps / memory: {summary['lerobot_train_delta_timestamps_over_memory']:.1f}x; "
        f"data path memory vs delta_timestamps: {summary['data_memory_speedup']:.0f}x; "
        f"20k lerobot-train steps EXTRAPOLATED: {summary['extrapolated_20k_steps_min']:.1f} min"
    )
    if cfg.output:
        doc = {
            "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
            "rows": rows,
            "summary": summary,
        }
        Path(cfg.output).write_text(json.dumps(doc, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()

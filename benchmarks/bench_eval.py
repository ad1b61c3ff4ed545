"""Time the CALVIN-protocol evaluation of Playtable chains on this machine's CPU.

    .venv/bin/python benchmarks/bench_eval.py --num_chains=20
    .venv/bin/python benchmarks/bench_eval.py --num_chains=20 \\
        --checkpoint=outputs/lisa_kisa_study/quick/policies/lisa_kisa/seed0/train

Policies timed (each on the same chains, one vector env of ``num_envs`` worker processes):
- ``random``: uniform random actions, no network: the vector env and protocol alone (the ceiling);
- ``expert``: the scripted oracle (reads the simulator; finishes most chains, so ~5 subtasks each);
- ``untrained_lisa`` / ``untrained_lcbc``: the plugins with random weights, ONE batched forward per step
  for all slots (the network's cost; they fail the first subtask, i.e. one 180-step budget per chain);
- ``untrained_lisa_slots``: the same LISA with one policy copy per slot (one forward per slot and step,
  the unbatched reference);
- ``checkpoint``: a trained lcbc / lisa checkpoint from lerobot-train (``--checkpoint``), loaded and
  batched as ``kisa_lerobot.study.rollout`` does.

Also printed: physics alone (``PlaytableEnv.step`` in this process, no protocol, no IPC), in env steps
per CPU second of one core, measured in the same run, so the vector env's figures can be read as a
fraction of what two cores of physics could give.

Printed per policy: wall time, chains/s, env steps/s (wall, and per CPU second of this process plus
its env workers, the figure a shared machine does not distort), and the time for 1000 chains EXTRAPOLATED
linearly from the measured chains/s (and, as a worst case, from steps/s at the maximum of 5 x 180
steps per chain). The extrapolations are labelled as such; nothing here ran 1000 chains unless
``--num_chains=1000``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@dataclass
class BenchConfig:
    num_chains: int = 20
    num_envs: int = 2
    seed: int = 0
    instruction_mode: str = "subtask"
    task_set: str = "all"
    """Tasks the chains draw from (tasks.TASK_SETS); time a checkpoint on the set it was trained on."""
    policies: list[str] = field(
        default_factory=lambda: [
            "random",
            "untrained_lisa",
            "untrained_lisa_slots",
            "untrained_lcbc",
            "expert",
        ]
    )
    checkpoint: str | None = None
    """A lerobot-train output (or pretrained_model dir) to time as well."""
    render: bool = False
    """Render the cameras too (image-based policies need them; these state-based ones do not)."""
    torch_threads: int = 1
    output: str | None = None


def _policy(name: str, cfg: BenchConfig, vec):
    from kisa_lerobot.sim.playtable.chain_policies import BatchedPolicyAdapter, ExpertPolicy, RandomPolicy
    from kisa_lerobot.study.rollout import CheckpointChainPolicy, SlotPolicies, untrained_policy

    if name == "random":
        return RandomPolicy(cfg.seed)
    if name == "expert":
        return ExpertPolicy(vec)
    if name == "untrained_lisa_slots":
        return SlotPolicies([untrained_policy("lisa") for _ in range(vec.num_envs)])
    if name in ("untrained_lisa", "untrained_lcbc"):
        return BatchedPolicyAdapter(untrained_policy(name.removeprefix("untrained_")))
    if name == "checkpoint":
        return CheckpointChainPolicy(cfg.checkpoint)
    raise ValueError(
        f"Unknown policy {name!r}: random, expert, untrained_lisa, untrained_lisa_slots, untrained_lcbc or checkpoint."
    )


def physics_steps_per_cpu_s(steps: int = 600, seed: int = 0) -> float:
    """PlaytableEnv.step alone (no rendering, no protocol), random moves, per CPU second of this process."""
    import numpy as np

    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(render=False, gripper_camera=False)
    env.reset(seed=seed)
    actions = np.clip(np.random.default_rng(seed).normal(0, 0.5, (steps, 7)), -1, 1)
    cpu = 0.0
    for chunk in np.array_split(actions, max(1, steps // 150)):
        env.reset(seed=seed + len(chunk))
        c = time.process_time()
        for a in chunk:
            env.step(a)
        cpu += time.process_time() - c
    env.close()
    return steps / cpu


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and its live children (the vector env's workers)."""
    import psutil

    me = psutil.Process()
    total = 0.0
    for p in (me, *me.children(recursive=True)):
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def main() -> None:
    import draccus
    import torch

    from kisa_lerobot.sim.playtable.chains import sample_chains
    from kisa_lerobot.sim.playtable.evaluation import evaluate, make_vec_env
    from kisa_lerobot.sim.playtable.tasks import task_set

    cfg = draccus.parse(BenchConfig)
    torch.set_num_threads(cfg.torch_threads)
    names = list(cfg.policies) + (["checkpoint"] if cfg.checkpoint else [])
    physics = physics_steps_per_cpu_s()
    print(f"physics alone: {physics:.0f} env steps per CPU second (one core)")
    chains = sample_chains(cfg.num_chains, cfg.seed, 5, tasks=task_set(cfg.task_set))
    t0 = time.time()
    vec = make_vec_env(cfg.num_envs, True, {"render": cfg.render}, 5, instruction_mode=cfg.instruction_mode)
    print(f"vector env with {cfg.num_envs} workers started in {time.time() - t0:.1f} s")
    rows = []
    try:
        for name in names:
            policy = _policy(name, cfg, vec)
            cpu = _cpu_s()
            res = evaluate(policy, vec, chains, seed=cfg.seed, progress=True)
            cpu = _cpu_s() - cpu
            row = {
                "policy": name,
                "num_chains": res.num_chains,
                "avg_len": res.avg_len,
                "wall_s": round(res.wall_s, 2),
                "chains_per_s": res.num_chains / res.wall_s,
                "env_steps": res.env_steps,
                "steps_per_s": res.env_steps / res.wall_s,
                "cpu_s": round(cpu, 2),
                "steps_per_cpu_s": res.env_steps / cpu,
                "extrapolated_1000_chains_s": 1000 * res.wall_s / res.num_chains,
                "extrapolated_1000_chains_worst_case_s": 1000
                * 5
                * res.subtask_steps
                / (res.env_steps / res.wall_s),
            }
            rows.append(row)
            how = "MEASURED" if res.num_chains == 1000 else "EXTRAPOLATED"
            print(
                f"{name:>16}: {res.num_chains} chains in {res.wall_s:.1f} s (avg len {res.avg_len:.2f}, "
                f"{row['steps_per_s']:.0f} env steps/s, {row['steps_per_cpu_s']:.0f} per CPU second of "
                f"parent + workers) -> 1000 chains {how}: "
                f"{row['extrapolated_1000_chains_s'] / 60:.1f} min at this policy's chain lengths, "
                f"{row['extrapolated_1000_chains_worst_case_s'] / 60:.1f} min worst case (every subtask uses "
                f"its full {res.subtask_steps}-step budget)"
            )
    finally:
        vec.close()
    print(f"load average at the end: {os.getloadavg()}")
    meta = {
        "physics_steps_per_cpu_s": physics,
        "num_envs": cfg.num_envs,
        "render": cfg.render,
        "instruction_mode": cfg.instruction_mode,
        "task_set": cfg.task_set,
    }
    if cfg.output:
        Path(cfg.output).write_text(json.dumps({"config": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()

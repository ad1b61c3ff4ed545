"""Time the CALVIN-protocol evaluation of Playtable chains on this machine's CPU.

    .venv/bin/python benchmarks/bench_eval.py --num_chains=20
    .venv/bin/python benchmarks/bench_eval.py --num_chains=20 \\
        --checkpoint=outputs/lisa_kisa_study/quick/policies/lisa_kisa/seed0/train

Policies timed (each on the same chains, one vector env of ``num_envs`` worker processes):
- ``expert``: the scripted oracle (reads the simulator; finishes most chains, so ~5 subtasks each);
- ``untrained_lisa`` / ``untrained_lcbc``: the plugins with random weights (the network's cost; they
  fail the first subtask, i.e. one 180-step budget per chain);
- ``checkpoint``: a trained lcbc / lisa checkpoint from lerobot-train (``--checkpoint``), loaded as
  ``kisa_lerobot.study.rollout`` does.

Printed per policy: wall time, chains/s, env steps/s and the time for 1000 chains EXTRAPOLATED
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
    policies: list[str] = field(default_factory=lambda: ["expert", "untrained_lisa", "untrained_lcbc"])
    checkpoint: str | None = None
    """A lerobot-train output (or pretrained_model dir) to time as well."""
    render: bool = False
    """Render the cameras too (image-based policies need them; these state-based ones do not)."""
    torch_threads: int = 1
    output: str | None = None


def _policy(name: str, cfg: BenchConfig, vec):
    from kisa_lerobot.sim.playtable.chain_policies import ExpertPolicy
    from kisa_lerobot.study.rollout import CheckpointChainPolicy, SlotPolicies, untrained_policy

    if name == "expert":
        return ExpertPolicy(vec)
    if name.startswith("untrained_"):
        kind = name.removeprefix("untrained_")
        return SlotPolicies([untrained_policy(kind) for _ in range(vec.num_envs)])
    if name == "checkpoint":
        return CheckpointChainPolicy(cfg.checkpoint, vec.num_envs)
    raise ValueError(f"Unknown policy {name!r}: expert, untrained_lisa, untrained_lcbc or checkpoint.")


def main() -> None:
    import draccus
    import torch

    from kisa_lerobot.sim.playtable.chains import sample_chains
    from kisa_lerobot.sim.playtable.evaluation import evaluate, make_vec_env
    from kisa_lerobot.sim.playtable.tasks import task_set

    cfg = draccus.parse(BenchConfig)
    torch.set_num_threads(cfg.torch_threads)
    names = list(cfg.policies) + (["checkpoint"] if cfg.checkpoint else [])
    chains = sample_chains(cfg.num_chains, cfg.seed, 5, tasks=task_set(cfg.task_set))
    t0 = time.time()
    vec = make_vec_env(cfg.num_envs, True, {"render": cfg.render}, 5, instruction_mode=cfg.instruction_mode)
    print(f"vector env with {cfg.num_envs} workers started in {time.time() - t0:.1f} s")
    rows = []
    try:
        for name in names:
            policy = _policy(name, cfg, vec)
            res = evaluate(policy, vec, chains, seed=cfg.seed, progress=True)
            row = {
                "policy": name,
                "num_chains": res.num_chains,
                "avg_len": res.avg_len,
                "wall_s": round(res.wall_s, 2),
                "chains_per_s": res.num_chains / res.wall_s,
                "env_steps": res.env_steps,
                "steps_per_s": res.env_steps / res.wall_s,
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
                f"{row['steps_per_s']:.0f} env steps/s) -> 1000 chains {how}: "
                f"{row['extrapolated_1000_chains_s'] / 60:.1f} min at this policy's chain lengths, "
                f"{row['extrapolated_1000_chains_worst_case_s'] / 60:.1f} min worst case (every subtask uses "
                f"its full {res.subtask_steps}-step budget)"
            )
    finally:
        vec.close()
    meta = {
        "num_envs": cfg.num_envs,
        "render": cfg.render,
        "instruction_mode": cfg.instruction_mode,
        "task_set": cfg.task_set,
    }
    if cfg.output:
        Path(cfg.output).write_text(json.dumps({"config": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()

"""CALVIN's long-horizon evaluation protocol on Playtable, batched over a vector env.

Protocol (calvin_models/.../evaluation/evaluate_policy.py): N chains of 5 tasks (default 1000,
start states spread over the 192 symbolic states); every subtask has its own step budget (360 steps
at CALVIN's 30 Hz = 12 s, i.e. 180 of our 15 Hz steps); the oracle compares the scene at the
subtask's start with the current one; a chain stops at its first failure. Reported: success at
k = fraction of chains with >= k subtasks done (k = 1..5), average length = mean subtasks done,
and per task how often it was attempted and achieved.

Instruction modes: "subtask" (CALVIN's original: each subtask's instruction in turn, the policy
reset at each subtask as CALVIN's `model.reset()`), or "chain" (the whole chain's instruction,
given once: the policy is reset only at the chain's start).

Batching: B sub-envs are stepped in lockstep and the policy is called on the batched observation;
a sub-env whose chain ends immediately starts the next chain (continuous batching), so the batch
stays full until the queue is empty. The sub-envs are `ChainEpisode`-wrapped `PlaytableEnv`s in a
gymnasium SyncVectorEnv or AsyncVectorEnv (worker processes; 2 on this machine).

CLI: python -m kisa_lerobot.commands.playtable_eval --policy=expert --num_chains=100 --num_envs=2
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from kisa_lerobot.sim.playtable.chain_policies import (
    ChainPolicy,
    ExpertPolicy,
    LeRobotPolicyAdapter,
    RandomPolicy,
)
from kisa_lerobot.sim.playtable.chain_protocol import IDLE, ChainEpisode
from kisa_lerobot.sim.playtable.chains import current_instruction, sample_chains
from kisa_lerobot.sim.playtable.state import ACTION_DIM, SymbolicState
from kisa_lerobot.sim.playtable.tasks import TASKS

Chain = tuple[SymbolicState, list[str]]
__all__ = [
    "ChainPolicy",
    "ExpertPolicy",
    "LeRobotPolicyAdapter",
    "RandomPolicy",
    "evaluate",
    "make_vec_env",
    "run",
]


# ---------------------------------------------------------------------------------- results
@dataclass
class ChainRecord:
    initial_state: dict[str, Any]
    tasks: list[str]
    seed: int
    subtasks_done: int
    steps: int


@dataclass
class EvalResult:
    num_chains: int
    instruction_mode: str
    subtask_steps: int
    success_at: list[float]  # success_at[k-1] = fraction of chains with >= k subtasks done
    avg_len: float
    task_attempts: dict[str, int]
    task_successes: dict[str, int]
    task_success_rate: dict[str, float]
    wall_s: float
    env_steps: int
    chains: list[ChainRecord] = field(default_factory=list)

    def to_json(self, path: str | Path | None = None) -> str:
        text = json.dumps(asdict(self), indent=2)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text + "\n", encoding="utf-8")
        return text

    def summary(self) -> str:
        sr = "  ".join(f"{k + 1}: {v * 100:5.1f}%" for k, v in enumerate(self.success_at))
        return f"{self.num_chains} chains ({self.instruction_mode} mode)  success at {sr}  avg len {self.avg_len:.3f}"


def summarise(
    records: list[ChainRecord],
    chain_length: int,
    instruction_mode: str,
    subtask_steps: int,
    wall_s: float = 0.0,
) -> EvalResult:
    """CALVIN's numbers from per-chain outcomes (count_success / avg seq len of evaluate_policy)."""
    n = len(records)
    done = np.array([r.subtasks_done for r in records])
    attempts = {t: 0 for t in TASKS}
    successes = {t: 0 for t in TASKS}
    for r in records:
        for i, t in enumerate(r.tasks):
            if i > r.subtasks_done:
                break
            attempts[t] += 1
            successes[t] += int(i < r.subtasks_done)
    return EvalResult(
        num_chains=n,
        instruction_mode=instruction_mode,
        subtask_steps=subtask_steps,
        success_at=[float(np.mean(done >= k)) if n else 0.0 for k in range(1, chain_length + 1)],
        avg_len=float(done.mean()) if n else 0.0,
        task_attempts=attempts,
        task_successes=successes,
        task_success_rate={t: successes[t] / attempts[t] for t in TASKS if attempts[t]},
        wall_s=wall_s,
        env_steps=int(sum(r.steps for r in records)),
        chains=records,
    )


# ---------------------------------------------------------------------------------- envs
def make_chain_env(
    env_kwargs: dict[str, Any] | None = None,
    chain_length: int = 5,
    subtask_steps: int | None = None,
    instruction_mode: str = "subtask",
    phrasing: str = "eval",
    task_set: str = "all",
) -> ChainEpisode:
    """A `ChainEpisode`-wrapped Playtable env (module-level so worker processes can build it)."""
    import kisa_lerobot.sim.playtable.env  # noqa: F401  (registers Playtable-v0)

    env = gym.make("Playtable-v0", disable_env_checker=True, **(env_kwargs or {}))
    return ChainEpisode(
        env, chain_length, subtask_steps, instruction_mode, phrasing=phrasing, task_set=task_set
    )


def make_vec_env(
    num_envs: int = 2,
    use_async: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    chain_length: int = 5,
    subtask_steps: int | None = None,
    instruction_mode: str = "subtask",
    phrasing: str = "eval",
) -> gym.vector.VectorEnv:
    """B chain envs stepped in lockstep; autoreset off (the evaluator resets each slot itself)."""
    fn = functools.partial(
        make_chain_env, env_kwargs, chain_length, subtask_steps, instruction_mode, phrasing
    )
    mode = gym.vector.AutoresetMode.DISABLED
    if use_async and num_envs > 1:
        return gym.vector.AsyncVectorEnv([fn] * num_envs, autoreset_mode=mode, context="forkserver")
    return gym.vector.SyncVectorEnv([fn] * num_envs, autoreset_mode=mode)


# ---------------------------------------------------------------------------------- protocol
def _state_dict(s: SymbolicState) -> dict[str, Any]:
    return asdict(s)


def evaluate(
    policy: ChainPolicy,
    vec_env: gym.vector.VectorEnv,
    chains: Sequence[Chain],
    seed: int = 0,
    progress: bool = True,
) -> EvalResult:
    """Run every chain once under CALVIN's protocol on `vec_env` (from `make_vec_env`); chain i
    uses env seed `seed + i` for its continuous start poses, so results are reproducible."""
    if not chains:
        raise ValueError("No chains to evaluate; pass at least one (state, tasks) pair.")
    b = vec_env.num_envs
    lengths = {len(t) for _, t in chains}
    if len(lengths) != 1:
        raise ValueError(
            f"All chains must have the same length for success-at-k, got lengths {sorted(lengths)}."
        )
    chain_length = lengths.pop()
    subtask_steps, mode = vec_env.get_attr("subtask_steps")[0], vec_env.get_attr("instruction_mode")[0]
    phrasing = vec_env.get_attr("phrasing")[0]
    if isinstance(policy, ExpertPolicy) and policy.vec_env is None:
        policy.bind(vec_env)

    queue = list(range(len(chains)))[::-1]
    slot_chain: list[int | None] = [None] * b
    slot_steps = [0] * b
    slot_k = [0] * b
    records: dict[int, ChainRecord] = {}

    def assign(mask: np.ndarray, first: bool = False) -> None:
        """Give each masked slot the next chain; with the queue empty, park it (IDLE). A slot can
        only park after it has run something, so at the start a spare slot runs a copy of chain 0
        whose outcome is ignored."""
        pending: list[Any] = [None] * b
        for i in np.flatnonzero(mask):
            if queue:
                c = queue.pop()
                state, tasks = chains[c]
                pending[i] = (state, list(tasks), seed + c)
                slot_chain[i], slot_steps[i], slot_k[i] = c, 0, 0
            else:
                pending[i] = (chains[0][0], list(chains[0][1]), seed) if first else IDLE
                slot_chain[i] = None
        vec_env.set_attr("pending_chain", pending)

    t0 = time.time()
    assign(np.ones(b, dtype=bool), first=True)
    obs, _ = vec_env.reset()
    policy.reset([i for i in range(b) if slot_chain[i] is not None])
    bar = tqdm(total=len(chains), desc=f"Playtable eval ({mode})", disable=not progress, unit="chain")
    while any(c is not None for c in slot_chain):
        instructions = []
        for i in range(b):
            c = slot_chain[i]
            if c is None:
                instructions.append("")
            else:
                instructions.append(current_instruction(chains[c][1], slot_k[i], mode, phrasing))
        actions = np.asarray(policy.act(obs, instructions), dtype=np.float32)
        if actions.shape != (b, ACTION_DIM):
            raise ValueError(
                f"Policy returned actions of shape {actions.shape}; expected ({b}, {ACTION_DIM})."
            )
        obs, _, terminated, truncated, info = vec_env.step(actions)
        ended = np.zeros(b, dtype=bool)
        spare_over = np.asarray(terminated | truncated) & np.array([c is None for c in slot_chain])
        new_subtask = []
        for i in range(b):
            c = slot_chain[i]
            if c is None:
                continue
            slot_steps[i] += 1
            k = int(info["subtasks_done"][i])
            if k != slot_k[i]:
                slot_k[i] = k
                new_subtask.append(i)
            if terminated[i] or truncated[i]:
                state, tasks = chains[c]
                records[c] = ChainRecord(_state_dict(state), list(tasks), seed + c, k, slot_steps[i])
                ended[i] = True
        if mode == "subtask":
            new_subtask = [i for i in new_subtask if not ended[i]]
            if new_subtask:
                policy.reset(new_subtask)
        if ended.any() or spare_over.any():
            bar.update(int(ended.sum()))
            reset_mask = ended | spare_over
            assign(reset_mask)
            obs, _ = vec_env.reset(options={"reset_mask": reset_mask})
            started = [i for i in np.flatnonzero(ended) if slot_chain[i] is not None]
            if started:
                policy.reset(started)
            if progress and ended.any():
                partial = summarise([records[c] for c in sorted(records)], chain_length, mode, subtask_steps)
                bar.set_postfix(avg_len=f"{partial.avg_len:.2f}", sr5=f"{partial.success_at[-1]:.2f}")
    bar.close()
    ordered = [records[c] for c in range(len(chains))]
    return summarise(ordered, chain_length, mode, subtask_steps, wall_s=time.time() - t0)


# ------------------------------------------------------- the CLI's config (kisa_lerobot.commands)
@dataclass
class EvalConfig:
    policy: str = "expert"  # "expert" (scripted oracle) or "random"
    num_chains: int = 1000
    chain_length: int = 5
    seed: int = 0  # chains are sample_chains(num_chains, seed); chain i's env seed is seed + i
    instruction_mode: str = "subtask"  # "subtask" (CALVIN's) or "chain"
    phrasing: str = "eval"  # "eval": held-out instructions no demo contains (CALVIN's); "train"
    num_envs: int = 2
    use_async: bool = True
    subtask_steps: int | None = None  # default: CALVIN's 360 steps at 30 Hz scaled to the env's rate
    static_size: int = 128
    gripper_camera: bool = True
    render: bool = True
    output: str | None = None  # write the result JSON here
    progress: bool = True


def run(cfg: EvalConfig) -> EvalResult:
    if cfg.policy not in ("expert", "random"):
        raise ValueError(f"--policy must be 'expert' or 'random', got {cfg.policy!r}.")
    chains = sample_chains(cfg.num_chains, cfg.seed, cfg.chain_length)
    env_kwargs = {"static_size": cfg.static_size, "gripper_camera": cfg.gripper_camera, "render": cfg.render}
    vec = make_vec_env(
        cfg.num_envs,
        cfg.use_async,
        env_kwargs,
        cfg.chain_length,
        cfg.subtask_steps,
        cfg.instruction_mode,
        cfg.phrasing,
    )
    try:
        policy: ChainPolicy = ExpertPolicy(vec) if cfg.policy == "expert" else RandomPolicy(cfg.seed)
        result = evaluate(policy, vec, chains, seed=cfg.seed, progress=cfg.progress)
    finally:
        vec.close()
    if cfg.output:
        result.to_json(cfg.output)
    return result

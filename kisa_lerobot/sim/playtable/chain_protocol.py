"""One episode = one chain under CALVIN's protocol: the gymnasium wrapper both evaluators use.

`PlaytableEnv` already follows the current subtask with the oracle (the scene at each subtask's
start is kept, and the env moves on when `task_success` says the subtask is done). What CALVIN adds
on top is the *per-subtask step budget* (360 steps at 30 Hz) and "the chain stops at its first
failure": this wrapper supplies that, plus the choice of chain at reset, so that

- our batched evaluator (evaluation.py) can hand each sub-env of a vector env its own chain through
  `VectorEnv.set_attr("pending_chain", [...])` (gymnasium passes one `options` dict to all sub-envs);
- `lerobot-eval`, which only passes a seed, gets one seeded chain per episode (sampled with
  chains.sample_chain from that seed), `info["is_success"]` = the whole chain done.

It also runs the scripted expert *inside* the env's process (`expert_action()`), so an oracle policy
works with an AsyncVectorEnv: experts need the privileged simulator state, which lives in the worker.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np

from kisa_lerobot.sim.playtable.chains import sample_chain
from kisa_lerobot.sim.playtable.state import ACTION_DIM, SymbolicState
from kisa_lerobot.sim.playtable.tasks import task_set as named_task_set

CALVIN_SUBTASK_STEPS = 360
CALVIN_HZ = 30
logger = logging.getLogger(__name__)
IDLE = "idle"  # a `pending_chain` value: park the sub-env (no physics) until the next real chain


def subtask_budget(control_hz: float, calvin_steps: int = CALVIN_SUBTASK_STEPS) -> int:
    """CALVIN's per-subtask budget expressed in our control steps: the same 12 seconds."""
    return int(round(calvin_steps * control_hz / CALVIN_HZ))


def env_control_hz(env: gym.Env) -> float:
    hz = env.unwrapped.metadata.get("render_fps")
    if not hz:
        raise ValueError(
            f"{type(env.unwrapped).__name__}.metadata has no 'render_fps' (its control rate); "
            "pass subtask_steps explicitly."
        )
    return float(hz)


class ChainEpisode(gym.Wrapper):
    """Run one chain per episode with a step budget per subtask.

    reset: the chain comes from `options["chain"]`, else from `self.pending_chain` (consumed), else
    it is sampled from `seed`. A chain is `(SymbolicState, [task, ...])` or `(state, tasks, seed)`.
    step: `terminated` when every subtask is done, `truncated` when the current subtask used its
    budget without being done (or the inner env truncated). info gains `subtasks_done`,
    `chain_length`, `subtask_steps_used`, `chain_failed`.
    """

    def __init__(
        self,
        env: gym.Env,
        chain_length: int = 5,
        subtask_steps: int | None = None,
        instruction_mode: str = "chain",
        exclude: Iterable[tuple[str, ...]] = frozenset(),
        phrasing: str = "eval",
        task_set: str = "all",
    ):
        super().__init__(env)
        if instruction_mode not in ("chain", "subtask"):
            raise ValueError(f"instruction_mode must be 'chain' or 'subtask', got {instruction_mode!r}.")
        self.chain_length = int(chain_length)
        self.subtask_steps = int(subtask_steps or subtask_budget(env_control_hz(env)))
        if self.subtask_steps < 1:
            raise ValueError(f"subtask_steps must be >= 1, got {self.subtask_steps}.")
        self.instruction_mode = instruction_mode
        if phrasing not in ("eval", "train"):
            raise ValueError(f"phrasing must be 'eval' (held out) or 'train', got {phrasing!r}.")
        self.phrasing = phrasing
        self.task_names = named_task_set(task_set)  # what a chain sampled from a seed draws from
        self.exclude = frozenset(tuple(c) for c in exclude)
        # lerobot-eval reads this (env.call("_max_episode_steps")) as the rollout's step cap.
        self._max_episode_steps = self.chain_length * self.subtask_steps
        self.pending_chain: Any = None
        self.chain: tuple[SymbolicState, list[str]] | None = None
        self._idle = False
        self._last: tuple[Any, dict] | None = None
        self._k = 0
        self._used = 0
        self._expert = None
        self._expert_k = -1
        self._expert_rng: np.random.Generator | None = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        chain = options.pop("chain", None)
        if chain is None:
            chain, self.pending_chain = self.pending_chain, None
        if isinstance(chain, str) and chain == IDLE:
            if self._last is None:
                raise RuntimeError("A sub-env can only idle after it has run a chain.")
            self._idle = True
            obs, info = self._last
            return obs, {**info, "idle": True}
        self._idle = False
        if chain is None:
            state, tasks = sample_chain(
                np.random.default_rng(seed), self.chain_length, exclude=self.exclude, tasks=self.task_names
            )
        else:
            state, tasks, *rest = chain
            if rest and seed is None:
                seed = rest[0]
        tasks = list(tasks)
        self.chain = (state, tasks)
        obs, info = self.env.reset(
            seed=seed,
            options={
                "initial_state": state,
                "tasks": tasks,
                "instruction_mode": self.instruction_mode,
                "phrasing": self.phrasing,
            },
        )
        self._k, self._used = 0, 0
        self._expert, self._expert_k = None, -1
        self._expert_rng = np.random.default_rng(seed)
        info = self._extend(info, failed=False)
        self._last = (obs, info)
        return obs, info

    def step(self, action):
        if self._idle:
            obs, info = self._last
            return obs, 0.0, False, False, {**info, "idle": True}
        obs, reward, terminated, truncated, info = self.env.step(action)
        k = int(info["subtask_index"])
        if k != self._k:
            self._k, self._used = k, 0
        else:
            self._used += 1
        failed = not terminated and (truncated or self._used >= self.subtask_steps)
        info = self._extend(info, failed=failed)
        self._last = (obs, info)
        return obs, reward, bool(terminated), bool(truncated or failed), info

    def _extend(self, info: dict, failed: bool) -> dict:
        return {
            **info,
            "subtasks_done": self._k,
            "chain_length": len(self.chain[1]) if self.chain else 0,
            "subtask_steps_used": self._used,
            "chain_failed": failed,
            "idle": False,
            # LeRobot 0.7 keeps each episode's last value of these in eval_info.json (per_episode)
            "metrics": {"subtasks_done": float(self._k)},
        }

    # ------------------------------------------------------------------ what the policy is told
    @property
    def task_description(self) -> str:
        """The current instruction, a string: LeRobot 0.7's vector env reads it as an attribute."""
        return self.env.get_wrapper_attr("task_description")()

    @property
    def task(self) -> str:
        """LeRobot looks for `task` besides `task_description`; both are the current instruction."""
        return self.task_description

    # ------------------------------------------------------------------ scripted expert
    def expert_action(self) -> np.ndarray:
        """The scripted expert's action for the current subtask (zeros once the chain is over)."""
        if self._idle or self.chain is None or self._k >= len(self.chain[1]):
            return np.zeros(ACTION_DIM, dtype=np.float32)
        if self._expert_k != self._k:
            from kisa_lerobot.sim.playtable.experts import make_expert

            self._expert = make_expert(self.chain[1][self._k], self._expert_rng)
            self._expert_k = self._k
        if self._expert is not None:
            try:
                return np.asarray(self._expert.act(self.env.unwrapped), dtype=np.float32)
            except RuntimeError as e:
                # The expert found no plan from this physical state (e.g. the block it needs is not
                # where the symbolic state says): like a policy that gives up, it fails this subtask.
                warnings.warn(f"Expert for {self.chain[1][self._k]!r} gave up: {e}", stacklevel=2)
                self._expert = None
        hold = np.zeros(ACTION_DIM, dtype=np.float32)
        hold[-1] = self.env.unwrapped.robot_obs()[-1]  # keep the gripper as it is
        return hold


class ChainResults(gym.vector.VectorWrapper):
    """CALVIN's figures for the chains a vector env of `ChainEpisode`s ran under lerobot-eval.

    lerobot-eval reports success only at the whole chain (`pc_success`) and the mean of each episode's
    summed reward; the env pays 1 per completed subtask, so an episode's summed reward is the number of
    subtasks done (lerobot-eval's per-episode `sum_reward`, its `avg_sum_reward` the average length).
    This wrapper keeps that count per chain, from each explicit reset to the chain's end, and logs
    success at 1..chain_length and the average length when the env is closed (lerobot-eval closes
    it right after its rollouts). The count covers every chain run: lerobot-eval's own figures use
    its first `n_episodes`, the same chains when n_episodes is a multiple of eval.batch_size."""

    def __init__(self, env: gym.vector.VectorEnv, chain_length: int, instruction_mode: str = ""):
        super().__init__(env)
        self.chain_length = int(chain_length)
        self.instruction_mode = instruction_mode
        self.subtasks_done: list[int] = []
        self._live = np.zeros(self.num_envs, dtype=bool)
        self._sum = np.zeros(self.num_envs)
        self._reported = False

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._live[:] = True
        self._sum[:] = 0.0
        return obs, info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        live = self._live.copy()
        self._sum[live] += np.asarray(reward, dtype=np.float64)[live]
        ended = live & np.asarray(terminated | truncated, dtype=bool)
        self.subtasks_done += [int(round(self._sum[i])) for i in np.flatnonzero(ended)]
        self._live &= ~ended
        return obs, reward, terminated, truncated, info

    # gymnasium's VectorWrapper does not forward these; lerobot-eval and our evaluator use them.
    def call(self, name: str, *args, **kwargs):
        return self.env.call(name, *args, **kwargs)

    def get_attr(self, name: str):
        return self.env.get_attr(name)

    def set_attr(self, name: str, values):
        return self.env.set_attr(name, values)

    def results(self) -> dict[str, Any]:
        """{"num_chains", "success_at" (fractions, k = 1..chain_length), "avg_len"}."""
        return chain_results_from(self.subtasks_done, self.chain_length)

    def close(self, **kwargs):
        if self.subtasks_done and not self._reported:
            r = self.results()
            rates = "  ".join(f"{k + 1}: {100 * v:.1f}%" for k, v in enumerate(r["success_at"]))
            mode = f", {self.instruction_mode} instructions" if self.instruction_mode else ""
            logger.info(
                f"Playtable, CALVIN protocol ({r['num_chains']} chains{mode}): success at {rates}  "
                f"average length {r['avg_len']:.3f}"
            )
            self._reported = True
        return self.env.close(**kwargs)


def chain_results_from(subtasks_done: Iterable[int], chain_length: int) -> dict[str, Any]:
    """CALVIN's figures from the subtasks each chain got done: {"num_chains", "success_at"
    (fractions of chains with >= k done, k = 1..chain_length), "avg_len"}."""
    done = np.asarray(list(subtasks_done))
    n = len(done)
    return {
        "num_chains": n,
        "success_at": [float(np.mean(done >= k)) if n else 0.0 for k in range(1, chain_length + 1)],
        "avg_len": float(done.mean()) if n else 0.0,
    }


def chain_results(eval_info: dict, chain_length: int) -> dict[str, Any]:
    """CALVIN's figures from a LeRobot 0.7 evaluation of `--env.type=playtable`: its eval_info.json
    (parsed), or `eval_policy`'s return value, whose episodes keep their last `subtasks_done` metric."""
    if "per_episode" in eval_info:
        episodes = eval_info["per_episode"]
    else:  # eval_info.json: per_task[i]["metrics"]["per_episode"]
        episodes = [e for task in eval_info.get("per_task", []) for e in task["metrics"]["per_episode"]]
    try:
        done = [int(e["metrics"]["subtasks_done"]) for e in episodes]
    except KeyError as e:
        raise ValueError(
            "eval_info has no per-episode `subtasks_done` metric: it comes from lerobot-eval on LeRobot >= 0.7 "
            "with --env.type=playtable (on 0.6 the env logs CALVIN's figures when it closes)."
        ) from e
    return chain_results_from(done, chain_length)

"""Policies the Playtable evaluator can drive (evaluation.evaluate), behind one small protocol.

The evaluator steps B sub-envs in lockstep and calls the policy once per step on the batched
observation; chains start and subtasks change at different times in different slots, so the
protocol resets *slots*, not the whole policy.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from kisa_lerobot.sim.playtable.state import ACTION_DIM


@runtime_checkable
class ChainPolicy(Protocol):
    """What the evaluator drives. `reset(batch_indices)`: forget the history of those batch slots
    (a new chain, or in "subtask" mode a new subtask, starts there). `act(obs, instructions)`:
    `obs` is the vector env's batched observation (`pixels` = {camera: [B, H, W, 3] uint8},
    `agent_pos` [B, 8], `environment_state` [B, 24]; LeRobot's `preprocess_observation` accepts it
    as is), `instructions` the B current instructions; returns actions [B, 7] in [-1, 1]."""

    def reset(self, batch_indices: Sequence[int]) -> None: ...

    def act(self, obs: dict[str, Any], instructions: list[str]) -> np.ndarray: ...


class RandomPolicy:
    """Uniform random actions: the floor every learned policy must beat (scores ~0)."""

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def reset(self, batch_indices: Sequence[int]) -> None:
        pass

    def act(self, obs: dict[str, Any], instructions: list[str]) -> np.ndarray:
        b = len(instructions)
        return self.rng.uniform(-1.0, 1.0, (b, ACTION_DIM)).astype(np.float32)


class ExpertPolicy:
    """The scripted experts as a policy (an oracle: it ignores the observation and reads the
    simulator inside each sub-env through `ChainEpisode.expert_action`). Bind it to the vector env
    it will drive; it scores near 5.0 if the experts are as good as issue #3 asks."""

    def __init__(self, vec_env: gym.vector.VectorEnv | None = None):
        self.vec_env = vec_env

    def bind(self, vec_env: gym.vector.VectorEnv) -> None:
        self.vec_env = vec_env

    def reset(self, batch_indices: Sequence[int]) -> None:
        pass  # the sub-env makes a fresh expert for every subtask

    def act(self, obs: dict[str, Any], instructions: list[str]) -> np.ndarray:
        if self.vec_env is None:
            raise RuntimeError("ExpertPolicy is not bound to a vector env; call bind(vec_env) first.")
        return np.stack(self.vec_env.call("expert_action")).astype(np.float32)


class BatchedPolicyAdapter:
    """One LeRobot policy driving every slot of the vector env with ONE batched call per step.

    The policy must be able to restart single rows of its batch (``reset_rows(rows)``, as LCBC and
    LISA can): the evaluator starts a new chain (or, in "subtask" mode, a new subtask) in one slot
    while the others go on. A parked slot (the evaluator passes it an empty instruction once the
    chain queue is empty) keeps its last instruction and its row is computed and discarded (it gets
    a zero action), so the batch keeps its size and no other row is restarted. Observations go
    through LeRobot's ``preprocess_observation`` and the instructions become the batch's ``task``,
    as in lerobot-eval's rollout.
    """

    def __init__(self, policy, preprocessor=None, postprocessor=None):
        if not callable(getattr(policy, "reset_rows", None)):
            raise TypeError(
                f"{type(policy).__name__} cannot restart single rows of its batch (no reset_rows(rows)); "
                "drive it with LeRobotPolicyAdapter (one policy copy per env slot) instead."
            )
        policy.eval()
        self.policy = policy
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self._tasks: list[str] | None = None

    def reset(self, batch_indices: Sequence[int]) -> None:
        self.policy.reset_rows(list(batch_indices))

    def act(self, obs: dict[str, Any], instructions: list[str]) -> np.ndarray:
        import torch
        from lerobot.envs.utils import preprocess_observation

        live = [bool(text) for text in instructions]
        if not any(live):
            return np.zeros((len(instructions), ACTION_DIM), dtype=np.float32)
        if self._tasks is None or len(self._tasks) != len(instructions):
            first = next(t for t in instructions if t)
            self._tasks = [first] * len(instructions)
        self._tasks = [text if text else old for text, old in zip(instructions, self._tasks, strict=True)]
        batch: dict[str, Any] = dict(preprocess_observation(obs))
        batch["task"] = list(self._tasks)
        if self.preprocessor is not None:
            batch = self.preprocessor(batch)
        with torch.inference_mode():
            action = self.policy.select_action(batch)
        if self.postprocessor is not None:
            action = self.postprocessor(action)
        actions = action.detach().to("cpu").float().numpy().reshape(len(instructions), -1)[:, :ACTION_DIM]
        actions = np.ascontiguousarray(actions, dtype=np.float32)
        actions[~np.asarray(live)] = 0.0
        return actions


class LeRobotPolicyAdapter:
    """A LeRobot `PreTrainedPolicy` (with its pre/post-processors, as `make_pre_post_processors`
    builds them) as a `ChainPolicy`.

    LeRobot policies keep one action queue / history for the whole batch and can only `reset()`
    all of it, while here slots restart independently; so each slot gets its own copy of the policy
    and is run with batch size 1. Observations go through LeRobot's `preprocess_observation` and
    the slot's instruction becomes the batch's `task`, exactly as in lerobot-eval's rollout.
    """

    def __init__(self, policy, num_envs: int, preprocessor=None, postprocessor=None):
        policy.eval()
        self.policies = [policy] + [copy.deepcopy(policy) for _ in range(num_envs - 1)]
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor

    def reset(self, batch_indices: Sequence[int]) -> None:
        for i in batch_indices:
            self.policies[i].reset()

    def act(self, obs: dict[str, Any], instructions: list[str]) -> np.ndarray:
        import torch
        from lerobot.envs.utils import preprocess_observation

        if len(instructions) != len(self.policies):
            raise ValueError(
                f"LeRobotPolicyAdapter was built for {len(self.policies)} envs but got {len(instructions)} "
                "instructions; build it with num_envs=vec_env.num_envs."
            )
        batch = preprocess_observation(obs)
        actions = []
        for i, policy in enumerate(self.policies):
            item: dict[str, Any] = {k: v[i : i + 1] for k, v in batch.items()}
            item["task"] = [instructions[i]]
            if self.preprocessor is not None:
                item = self.preprocessor(item)
            with torch.inference_mode():
                a = policy.select_action(item)
            if self.postprocessor is not None:
                a = self.postprocessor(a)
            actions.append(a.detach().to("cpu").float().numpy().reshape(-1)[:ACTION_DIM])
        return np.stack(actions).astype(np.float32)

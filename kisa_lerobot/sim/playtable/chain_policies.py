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

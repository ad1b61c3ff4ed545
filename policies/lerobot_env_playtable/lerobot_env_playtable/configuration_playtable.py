"""`--env.type=playtable`: the Playtable benchmark as a LeRobot env (lerobot-eval, lerobot-train's eval).

Each lerobot-eval episode is one chain of `chain_length` tasks sampled from the episode's seed
(`chains.sample_chain`, start state uniform over CALVIN's 192), run under CALVIN's protocol by
`ChainEpisode`: every subtask has its own step budget, the chain stops at its first failure, and
`info["is_success"]` is true only when the whole chain is done, so lerobot-eval's `pc_success` is
CALVIN's success at `chain_length`. The task string is the whole chain's instruction
(`instruction_mode="chain"`) or the current subtask's (`"subtask"`). For success at 1..5, average
length and per-task rates use `python -m kisa_lerobot.sim.playtable.evaluation`.

Observations map to LeRobot keys as every dataset written by the demo generator names them:
pixels/static -> observation.images.static, pixels/gripper -> observation.images.gripper,
agent_pos -> observation.state, environment_state -> observation.environment_state.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from kisa_lerobot.sim.playtable.state import ACTION_DIM, ROBOT_OBS_DIM, SCENE_OBS_DIM

PLAYTABLE_CONTROL_HZ = 15  # kisa_lerobot.sim.playtable.env.CONTROL_HZ (checked when envs are made)
GRIPPER_CAMERA_SIZE = 84


@EnvConfig.register_subclass("playtable")
@dataclass
class PlaytableEnvConfig(EnvConfig):
    task: str | None = "Playtable-v0"
    fps: int = PLAYTABLE_CONTROL_HZ
    chain_length: int = 5
    instruction_mode: str = "chain"  # "chain": the whole chain's instruction; "subtask": CALVIN's
    subtask_steps: int | None = None  # None: CALVIN's 360 steps at 30 Hz scaled to `fps` (180)
    static_size: int = 128
    gripper_camera: bool = True
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        if self.instruction_mode not in ("chain", "subtask"):
            raise ValueError(
                f"env.instruction_mode must be 'chain' or 'subtask', got {self.instruction_mode!r}."
            )
        if self.chain_length < 1:
            raise ValueError(f"env.chain_length must be >= 1, got {self.chain_length}.")
        s = self.static_size
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(ROBOT_OBS_DIM,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(SCENE_OBS_DIM,)),
            "pixels/static": PolicyFeature(type=FeatureType.VISUAL, shape=(s, s, 3)),
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels/static": f"{OBS_IMAGES}.static",
        }
        if self.gripper_camera:
            g = GRIPPER_CAMERA_SIZE
            self.features["pixels/gripper"] = PolicyFeature(type=FeatureType.VISUAL, shape=(g, g, 3))
            self.features_map["pixels/gripper"] = f"{OBS_IMAGES}.gripper"

    @property
    def gym_kwargs(self) -> dict:
        return {"static_size": self.static_size, "gripper_camera": self.gripper_camera, "render": True}

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        from lerobot.envs.utils import freeze_after_episode_end

        from kisa_lerobot.sim.playtable.env import CONTROL_HZ
        from kisa_lerobot.sim.playtable.evaluation import make_chain_env

        if self.fps != CONTROL_HZ:
            raise ValueError(
                f"env.fps={self.fps} but Playtable runs at {CONTROL_HZ} Hz; leave env.fps at {CONTROL_HZ}."
            )
        if self.task != "Playtable-v0":
            raise ValueError(f"env.task must be 'Playtable-v0' (the only Playtable env), got {self.task!r}.")
        fn = freeze_after_episode_end(
            functools.partial(
                make_chain_env, self.gym_kwargs, self.chain_length, self.subtask_steps, self.instruction_mode
            )
        )
        mode = gym.vector.AutoresetMode.SAME_STEP
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv([fn] * n_envs, autoreset_mode=mode, context="forkserver")
        else:
            vec = gym.vector.SyncVectorEnv([fn] * n_envs, autoreset_mode=mode)
        return {self.type: {0: vec}}

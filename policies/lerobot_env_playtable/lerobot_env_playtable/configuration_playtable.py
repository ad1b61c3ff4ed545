"""`--env.type=playtable`: the Playtable benchmark as a LeRobot env (lerobot-eval, lerobot-train's eval).

Each lerobot-eval episode is one chain of `chain_length` tasks sampled from the episode's seed
(`chains.sample_chain` over `task_set`, start state uniform over CALVIN's 192), run under CALVIN's
protocol by `ChainEpisode`: every subtask has its own step budget, the chain stops at its first
failure, the env pays a reward of 1 per subtask done and `info["is_success"]` is true only when the
whole chain is done. So lerobot-eval's `pc_success` is success at `chain_length`, its per-episode
`sum_reward` the subtasks done and `avg_sum_reward` the average length; when the env closes it also
logs success at 1..chain_length (`ChainResults`).

Instructions (`instruction_mode`): "subtask" is CALVIN's protocol, each subtask's own instruction
in turn; "chain" gives the whole chain's instruction once (the paper's general instruction). Both
speak the held-out evaluation phrasings no demo contains (`phrasing="eval"`). lerobot-eval resets a
policy only when an episode starts; LCBC and LISA restart a slot's history whenever its instruction
changes, which in subtask mode is at each subtask (CALVIN's `model.reset()`), while a policy that
keeps state without watching the instruction (ACT's action queue, for one) carries it across
subtasks. `python -m kisa_lerobot.sim.playtable.evaluation` resets any policy per subtask.

Observations map to LeRobot keys as every dataset written by the demo generator names them:
pixels/static -> observation.images.static, pixels/gripper -> observation.images.gripper,
agent_pos -> observation.state, environment_state -> observation.environment_state.

LeRobot 0.6 builds the envs through `create_envs` (a gymnasium vector env, wrapped to log success at
1..chain_length when closed); 0.7 through `sim_settings()`: the gymnasium id `GYM_ID` under
LeRobot's own `lerobot.sim` vector env, which records each episode's `subtasks_done` metric in
eval_info.json (`chain_results` turns those into CALVIN's figures). There, subtask mode needs
`--eval.use_async_envs=false` (`kisa_lerobot.lerobot_compat.require_live_instruction`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from kisa_lerobot.lerobot_compat import ENVS_FROM_SIM_SETTINGS, require_live_instruction
from kisa_lerobot.sim.playtable.state import (
    ACTION_DIM,
    ACTION_NAMES,
    ROBOT_OBS_DIM,
    ROBOT_OBS_NAMES,
    SCENE_OBS_DIM,
)

PLAYTABLE_CONTROL_HZ = 15  # kisa_lerobot.sim.playtable.env.CONTROL_HZ (checked when envs are made)
GRIPPER_CAMERA_SIZE = 84
# The chain env as gymnasium registers it for LeRobot 0.7's "gym" simulator integration, which
# imports the package before the slash to find it.
GYM_ID = "lerobot_env_playtable/Playtable-v0"


@EnvConfig.register_subclass("playtable")
@dataclass
class PlaytableEnvConfig(EnvConfig):
    task: str | None = "Playtable-v0"
    fps: int = PLAYTABLE_CONTROL_HZ
    chain_length: int = 5
    instruction_mode: str = "chain"  # "chain": the whole chain's instruction; "subtask": CALVIN's
    phrasing: str = "eval"  # "eval": held-out phrasings no demo contains (CALVIN's); "train"
    task_set: str = "all"  # the tasks the chains draw from (kisa_lerobot.sim.playtable.tasks.TASK_SETS)
    subtask_steps: int | None = None  # None: CALVIN's 360 steps at 30 Hz scaled to `fps` (180)
    static_size: int = 128
    gripper_camera: bool = True
    variation: str = "none"  # a scene variation level (kisa_lerobot.sim.playtable.variation.LEVELS)
    embodiment: str = "hand"  # "hand" (the training one) or "arm" (kisa_lerobot.sim.playtable.embodiments)
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        if self.instruction_mode not in ("chain", "subtask"):
            raise ValueError(
                f"env.instruction_mode must be 'chain' or 'subtask', got {self.instruction_mode!r}."
            )
        if self.phrasing not in ("eval", "train"):
            raise ValueError(f"env.phrasing must be 'eval' (held out) or 'train', got {self.phrasing!r}.")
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
        return {
            "static_size": self.static_size,
            "gripper_camera": self.gripper_camera,
            "render": True,
            "variation": self.variation,
            "embodiment": self.embodiment,
        }

    @property
    def chain_env_kwargs(self) -> dict:
        """The keyword arguments of `kisa_lerobot.sim.playtable.evaluation.make_chain_env`."""
        self._check()
        return {
            "env_kwargs": self.gym_kwargs,
            "chain_length": self.chain_length,
            "subtask_steps": self.subtask_steps,
            "instruction_mode": self.instruction_mode,
            "phrasing": self.phrasing,
            "task_set": self.task_set,
        }

    def sim_settings(self) -> dict:
        """LeRobot 0.7: the chain env through `lerobot.sim`'s gymnasium integration, 7-d relative actions."""
        from kisa_lerobot.sim.playtable.embodiments import get_embodiment

        return {
            "type": "gym",
            "task": self.task,
            "fps": self.fps,
            "control_mode": "delta",
            "semantics": "playtable-delta-v1",
            "state_names": list(ROBOT_OBS_NAMES),
            "action_names": list(ACTION_NAMES),
            "robot_type": get_embodiment(self.embodiment).robot_type,
            "kwargs": {"gym_id": GYM_ID, "gym_kwargs": self.chain_env_kwargs, "disable_env_checker": True},
        }

    def _check(self) -> None:
        from kisa_lerobot.sim.playtable.env import CONTROL_HZ
        from kisa_lerobot.sim.playtable.tasks import task_set

        if self.fps != CONTROL_HZ:
            raise ValueError(
                f"env.fps={self.fps} but Playtable runs at {CONTROL_HZ} Hz; leave env.fps at {CONTROL_HZ}."
            )
        if self.task != "Playtable-v0":
            raise ValueError(f"env.task must be 'Playtable-v0' (the only Playtable env), got {self.task!r}.")
        task_set(self.task_set)  # an unknown name fails here, naming the known sets


def make_lerobot_chain_env(**chain_env_kwargs):
    """`GYM_ID`'s entry point: the chain env, refused where LeRobot would not see its instructions."""
    from kisa_lerobot.sim.playtable.evaluation import make_chain_env

    if chain_env_kwargs.get("instruction_mode") == "subtask":
        require_live_instruction("--env.instruction_mode=subtask")
    return make_chain_env(**chain_env_kwargs)


def _create_envs(
    self: PlaytableEnvConfig, n_envs: int, use_async_envs: bool = False
) -> dict[str, dict[int, gym.vector.VectorEnv]]:
    """LeRobot 0.6's env factory: a vector env of chain envs that freeze once their chain ends."""
    from lerobot.envs.utils import freeze_after_episode_end

    from kisa_lerobot.sim.playtable.chain_protocol import ChainResults
    from kisa_lerobot.sim.playtable.evaluation import make_chain_env

    fn = freeze_after_episode_end(functools.partial(make_chain_env, **self.chain_env_kwargs))
    mode = gym.vector.AutoresetMode.SAME_STEP
    if use_async_envs and n_envs > 1:
        vec = gym.vector.AsyncVectorEnv([fn] * n_envs, autoreset_mode=mode, context="forkserver")
    else:
        vec = gym.vector.SyncVectorEnv([fn] * n_envs, autoreset_mode=mode)
    return {self.type: {0: ChainResults(vec, self.chain_length, self.instruction_mode)}}


if not ENVS_FROM_SIM_SETTINGS:
    PlaytableEnvConfig.create_envs = _create_envs

if GYM_ID not in gym.registry:
    # order_enforce=False: gym.make returns the chain env itself, whose `task_description` LeRobot reads
    gym.register(id=GYM_ID, entry_point=make_lerobot_chain_env, order_enforce=False)

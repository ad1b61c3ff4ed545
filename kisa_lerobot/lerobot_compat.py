"""What differs between the LeRobot releases this plugin supports (0.6.x and 0.7.x), in one place.

Everything else in the project is written against the API both releases share; a difference that
matters is named here once and the rest of the code reads the name, never the version.

- Experiment tracking: 0.6 tracks with Weights & Biases (`--wandb.enable`), 0.7 with Trackio
  (`--trackio.enable`, on by default). Our `lerobot-train` calls turn it off with `TRACKING_OFF`.
- Envs: 0.6's `make_env` calls `EnvConfig.create_envs`; 0.7 builds every env from
  `EnvConfig.sim_settings()` through `lerobot.sim` (and refuses a config that overrides
  `create_envs`). `ENVS_FROM_SIM_SETTINGS` says which one the installed release takes.
- Scores: 0.7 stores per-frame values beside a dataset (`lerobot.datasets.scores`,
  `scores/<name>.parquet`); `SCORES_AVAILABLE` says whether annotated copies carry one.
- 0.7's `LocalVectorEnv` copies an env's `task_description` out of a worker process only at reset,
  so an instruction that changes inside an episode (CALVIN's subtask mode) needs envs in the main
  process there: `require_live_instruction` refuses the worker case with the fix.
- EMA: 0.7's lerobot-train keeps an EMA of the policy weights (`--ema.type`, `ema_choices`).
"""

from __future__ import annotations

import inspect
from importlib.metadata import version

from packaging.version import Version

LEROBOT_VERSION = Version(version("lerobot"))
SUPPORTED = (Version("0.6.1"), Version("0.8"))  # pyproject.toml: lerobot>=0.6.1,<0.8

if not SUPPORTED[0] <= LEROBOT_VERSION < SUPPORTED[1]:
    raise ImportError(
        f"kisa-lerobot supports lerobot >= {SUPPORTED[0]}, < {SUPPORTED[1]}; lerobot {LEROBOT_VERSION} is "
        "installed. Install a supported release: pip install 'lerobot>=0.6.1,<0.8'."
    )

LEROBOT_07 = LEROBOT_VERSION >= Version("0.7")

# lerobot-train flags that keep a run on this machine: no experiment tracker.
TRACKING_OFF = ("--trackio.enable=false",) if LEROBOT_07 else ("--wandb.enable=false",)


def ema_choices() -> tuple[str, ...]:
    """lerobot-train's ``--ema.type`` choices: an EMA of the policy weights, saved beside the
    checkpoint as ``pretrained_model_ema/`` (0.7); none in 0.6. Imported on demand (torch)."""
    if not LEROBOT_07:
        return ()
    from lerobot.optim.ema import EMAConfig

    return tuple(EMAConfig.get_known_choices())


# True: make_env builds envs from EnvConfig.sim_settings() (0.7); False: from EnvConfig.create_envs (0.6).
ENVS_FROM_SIM_SETTINGS = LEROBOT_07

# True: lerobot.datasets.scores and lerobot.rewards.scoring exist (0.7).
SCORES_AVAILABLE = LEROBOT_07

# True: lerobot-rollout drives a sim env as a robot (--robot.type=sim --robot.env.type=...) (0.7).
ROLLOUT_DRIVES_SIM_ENVS = LEROBOT_07

# The function LeRobot 0.7 runs in each env worker process (lerobot.sim.local_vector_env).
_LEROBOT_ENV_WORKER = ("lerobot.sim.local_vector_env", "_env_worker")


def require_live_instruction(what: str) -> None:
    """Raise if this env is being built inside LeRobot 0.7's env worker process.

    There the parent reads `task_description` only after each reset, so a policy would be told the
    first subtask's instruction for the whole chain. `what` names the setting that needs it.
    """
    if not LEROBOT_07:
        return
    for frame in inspect.stack(context=0):
        if (frame.frame.f_globals.get("__name__"), frame.function) == _LEROBOT_ENV_WORKER:
            raise ValueError(
                f"{what} changes the instruction inside an episode, which LeRobot {LEROBOT_VERSION} reads "
                "from an env worker process only at reset: pass --eval.use_async_envs=false."
            )

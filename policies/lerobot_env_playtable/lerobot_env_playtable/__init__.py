"""The Playtable benchmark as a LeRobot env plugin (lerobot-eval --env.type=playtable).

Importing this package registers `PlaytableEnvConfig` under the env type "playtable"; LeRobot's
entry points import every installed `lerobot_env_*` distribution, so nothing else is needed.
"""

from lerobot_env_playtable.configuration_playtable import PlaytableEnvConfig

__all__ = ["PlaytableEnvConfig"]

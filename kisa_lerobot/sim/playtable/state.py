"""The state layout shared by the Playtable scene, its task oracle and the datasets it writes.

CALVIN's oracle only ever looks at the scene state, the robot state and which surfaces each block
touches; fixing that contract here lets the physics, the oracle and the experts evolve separately.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# scene_obs, 24-d, CALVIN's order.
SLIDER = 0  # sliding door joint position (m); 0 = door at the left end, larger = further right
DRAWER = 1  # drawer joint position (m); 0 = closed, larger = more open
BUTTON = 2  # button joint position (m); larger = pressed deeper
SWITCH = 3  # switch joint position (m); larger = further up / on side
LIGHTBULB = 4  # 0.0 or 1.0
GREEN_LED = 5  # 0.0 or 1.0
BLOCKS = ("red", "blue", "pink")
BLOCK_SLICES = {name: slice(6 + 6 * i, 12 + 6 * i) for i, name in enumerate(BLOCKS)}  # xyz + euler
SCENE_OBS_DIM = 24

# agent_pos / robot_obs, 8-d (CALVIN's 15 minus the 7 arm joints: our hand is mocap-driven).
TCP_POS = slice(0, 3)
TCP_EULER = slice(3, 6)
GRIPPER_WIDTH = 6
GRIPPER_ACTION = 7  # last commanded gripper action: -1 close, 1 open
ROBOT_OBS_DIM = 8

ACTION_DIM = 7  # dpos (3), deuler (3), gripper (-1 close / 1 open), each in [-1, 1]

# Names a block's contacts are reported with.
SURFACES = ("table", "slider", "drawer")  # "slider" = the shelf inside the sliding-door cabinet
GRIPPER = "gripper"


def block_geom_name(color: str) -> str:
    return f"{color}_block"


@dataclass(frozen=True)
class SceneInfo:
    """Everything the task oracle may look at, captured at one instant.

    `contacts[color]` holds the names touching that block: any of SURFACES, GRIPPER, or another
    block's name (e.g. "blue_block").
    """

    scene_obs: np.ndarray
    robot_obs: np.ndarray
    contacts: dict[str, frozenset[str]] = field(default_factory=dict)

    def block_pos(self, color: str) -> np.ndarray:
        return self.scene_obs[BLOCK_SLICES[color]][:3]

    def block_euler(self, color: str) -> np.ndarray:
        return self.scene_obs[BLOCK_SLICES[color]][3:]


# Where a block can be in a symbolic (CALVIN-style) state. "slider_left" / "slider_right" are the
# two halves of the shelf behind the sliding door; the door covers one half at a time.
BLOCK_PLACES = ("table", "slider_left", "slider_right", "drawer")


@dataclass(frozen=True)
class SymbolicState:
    """A CALVIN-style discrete start state; the env samples continuous block poses within it."""

    led: bool = False
    lightbulb: bool = False
    slider: str = "left"  # "left" or "right": where the sliding door is
    drawer: str = "closed"  # "closed" or "open"
    red_block: str = "table"
    blue_block: str = "table"
    pink_block: str = "table"

    def block_place(self, color: str) -> str:
        return getattr(self, f"{color}_block")

"""The state layout shared by the Playtable scene, its task oracle and the datasets it writes.

CALVIN's oracle only ever looks at the scene state, the robot state, what each block and the robot
touch, and the blocks' velocities; fixing that contract here lets the physics, the oracle and the experts evolve separately.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kisa_lerobot.data.calvin.vocabulary import ACTION_NAMES as CALVIN_ACTION_NAMES
from kisa_lerobot.data.calvin.vocabulary import BLOCK_COLORS
from kisa_lerobot.data.calvin.vocabulary import ROBOT_OBS_NAMES as CALVIN_ROBOT_OBS_NAMES
from kisa_lerobot.data.calvin.vocabulary import SCENE_OBS_NAMES as CALVIN_SCENE_OBS_NAMES

# scene_obs, 24-d, CALVIN's order.
SLIDER = 0  # sliding door joint position (m); 0 = door at the left end, larger = further right
DRAWER = 1  # drawer joint position (m); 0 = closed, larger = more open
BUTTON = 2  # button joint position (m); larger = pressed deeper
SWITCH = 3  # switch joint position (m); larger = further up / on side
LIGHTBULB = 4  # 0.0 or 1.0
GREEN_LED = 5  # 0.0 or 1.0
BLOCKS = BLOCK_COLORS
BLOCK_SLICES = {name: slice(6 + 6 * i, 12 + 6 * i) for i, name in enumerate(BLOCKS)}  # xyz + euler
SCENE_OBS_DIM = 24

# agent_pos / robot_obs, 8-d (CALVIN's 15 minus the 7 arm joints: our hand is mocap-driven).
TCP_POS = slice(0, 3)
TCP_EULER = slice(3, 6)
GRIPPER_WIDTH = 6
GRIPPER_ACTION = 7  # last commanded gripper action: -1 close, 1 open
ROBOT_OBS_DIM = 8

ACTION_DIM = 7  # dpos (3), deuler (3), gripper (-1 close / 1 open), each in [-1, 1]

# What each dimension is, as datasets (`names`) and LeRobot's env descriptors name them: CALVIN's
# words for robot_obs / scene_obs / rel_actions, in CALVIN's order, less the 7 arm joints.
ROBOT_OBS_NAMES = tuple(n for n in CALVIN_ROBOT_OBS_NAMES if not n.startswith("arm_joint_"))
SCENE_OBS_NAMES = CALVIN_SCENE_OBS_NAMES
ACTION_NAMES = CALVIN_ACTION_NAMES

# Names a block's contacts are reported with: one label per *link* of CALVIN's scene. CALVIN's
# fixed table is one body whose links are the desk with the cabinet housing (base_link), the shelf
# behind the sliding door (plank_link), the drawer, the sliding door, the button and the switch;
# the robot is one body; each block is a body. Every colliding geom of the scene has one of these.
SURFACES = ("table", "slider", "drawer")  # "table" = base_link, "slider" = the cabinet shelf
FIXTURE_PARTS = (*SURFACES, "door", "button", "switch")  # the links of CALVIN's table body
GRIPPER = "gripper"
TABLE_BODY = "table"


def block_geom_name(color: str) -> str:
    return f"{color}_block"


def contact_body(label: str) -> str:
    """The body a contact label belongs to (CALVIN compares body uids for most contact rules):
    every fixture part -> the table, the gripper -> itself, a block -> itself."""
    return TABLE_BODY if label in FIXTURE_PARTS else label


@dataclass(frozen=True)
class SceneInfo:
    """Everything the task oracle may look at, captured at one instant.

    `contacts[color]` holds the labels touching that block (FIXTURE_PARTS, GRIPPER, or another
    block's name, e.g. "blue_block"); `gripper_contacts` the labels touching the gripper (CALVIN's
    robot contacts, which place_object reads); `block_velocities[color]` the block's linear (m/s)
    and angular (rad/s) velocity in the world frame, 6 numbers (a block left out is at rest).
    """

    scene_obs: np.ndarray
    robot_obs: np.ndarray
    contacts: dict[str, frozenset[str]] = field(default_factory=dict)
    gripper_contacts: frozenset[str] = frozenset()
    block_velocities: dict[str, np.ndarray] = field(default_factory=dict)

    def block_pos(self, color: str) -> np.ndarray:
        return self.scene_obs[BLOCK_SLICES[color]][:3]

    def block_euler(self, color: str) -> np.ndarray:
        return self.scene_obs[BLOCK_SLICES[color]][3:]

    def block_velocity(self, color: str) -> np.ndarray:
        v = self.block_velocities.get(color)
        return np.zeros(6) if v is None else np.asarray(v, dtype=np.float64)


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

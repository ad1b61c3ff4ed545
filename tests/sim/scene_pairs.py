"""Hand-built `SceneInfo` snapshots for the oracle tests (the task oracle only ever sees these)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from kisa_lerobot.sim.playtable import tasks as T
from kisa_lerobot.sim.playtable.state import (
    BLOCK_SLICES,
    BLOCKS,
    DRAWER,
    ROBOT_OBS_DIM,
    SCENE_OBS_DIM,
    SLIDER,
    SceneInfo,
)

TABLE_POS = {"red": (0.05, -0.10, 0.02), "blue": (0.20, -0.05, 0.02), "pink": (-0.10, -0.12, 0.02)}


def scene(joints=None, poses=None, contacts=None, gripper=(), velocities=None) -> SceneInfo:
    """A scene with every block on the table unless overridden.

    joints: {index: value}; poses: {color: (xyz, euler)}; contacts: {color: set}; the gripper
    touches every block whose contacts name it, plus the labels in `gripper`; velocities:
    {color: 6 numbers} (others at rest).
    """
    obs = np.zeros(SCENE_OBS_DIM)
    obs[SLIDER] = 0.02
    obs[DRAWER] = 0.01
    for c in BLOCKS:
        obs[BLOCK_SLICES[c]][:3] = TABLE_POS[c]
    for i, v in (joints or {}).items():
        obs[i] = v
    for c, (xyz, euler) in (poses or {}).items():
        obs[BLOCK_SLICES[c]] = np.concatenate([xyz, euler])
    cont = {c: frozenset({"table"}) for c in BLOCKS}
    for c, s in (contacts or {}).items():
        cont[c] = frozenset(s)
    held = {f"{c}_block" for c, labels in cont.items() if "gripper" in labels}
    return SceneInfo(
        scene_obs=obs,
        robot_obs=np.zeros(ROBOT_OBS_DIM),
        contacts=cont,
        gripper_contacts=frozenset(held | set(gripper)),
        block_velocities={c: np.asarray(v, float) for c, v in (velocities or {}).items()},
    )


def at(color, dx=0.0, dy=0.0, dz=0.0, euler=(0.0, 0.0, 0.0)):
    x, y, z = TABLE_POS[color]
    return (np.array([x + dx, y + dy, z + dz]), np.array(euler))


def yaw(deg):
    return tuple(Rotation.from_euler("z", deg, degrees=True).as_euler(T.EULER_SEQ))

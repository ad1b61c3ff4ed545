"""Playtable's 34 tasks and their oracle, mirroring CALVIN's task definitions.

CALVIN defines a task as a *change* between the scene at the task's start and the scene now
(calvin_env/envs/tasks.py with the thresholds of new_playtable_tasks.yaml); success is never a
goal pose. We keep exactly that: every predicate here takes two `SceneInfo` snapshots, so the same
oracle serves the demo generator (keyframe = first frame a subtask is reported done) and the
evaluation protocol (state kept at each subtask's start).

Conventions the scene (scene.py) must follow for these predicates to mean what their names say:
- world x points to the robot's right when it faces the desk, z up (CALVIN's "push right" is +x);
- block euler angles in `scene_obs` are extrinsic "xyz" (scipy `Rotation.from_euler("xyz", ...)`,
  as pybullet reports them in CALVIN); a *left* rotation is counter-clockwise seen from above (+z);
- `SLIDER` grows when the door moves right, `DRAWER` grows when the drawer opens;
- `LIGHTBULB` / `GREEN_LED` are 0.0 or 1.0.

Contacts are reported per part, one label per link of CALVIN's scene (state.FIXTURE_PARTS: the
desk with the cabinet housing is CALVIN's base_link, the shelf its plank_link, and so on), and every
colliding geom of the scene carries one, so a block touching a cabinet wall, the door, a knob or the
button counts as touching the table body, as in CALVIN. Each rule compares bodies or parts exactly
where calvin_env's does (body uids for lift / place / stack / unstack / rotate, body + link for push,
push into drawer and the lift / place surfaces), and stack / unstack check the block's velocities.
docs/calvin_conformance.md lists every rule beside CALVIN's, with the remaining departures.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

# Playtable's tasks are CALVIN's: their names, categories, skills and phrasings are CALVIN's vocabulary,
# which the CALVIN converter shares; imported here for the oracle and for Playtable's users.
from kisa_lerobot.data.calvin.vocabulary import (  # noqa: F401
    CATEGORIES,
    PHRASINGS,
    SKILL_INSTRUCTIONS,
    SKILL_TITLES,
    SKILLS,
    TASK_SETS,
    TASKS,
    Task,
    draw_instructions,
    get_task,
    skill_index_of_task,
    skill_library,
    skills_of,
    task_set,
)
from kisa_lerobot.sim.playtable.state import (
    BLOCKS,
    DRAWER,
    GREEN_LED,
    GRIPPER,
    LIGHTBULB,
    SLIDER,
    SceneInfo,
    block_geom_name,
    contact_body,
)

EULER_SEQ = "xyz"  # extrinsic, CALVIN's / pybullet's convention for block orientation

# CALVIN's thresholds (new_playtable_tasks.yaml and the defaults of calvin_env's Tasks methods).
ROTATE_Z_DEG = 60.0
ROTATE_XY_MAX_DEG = 30.0
ROTATE_Z_MAX_DEG = 180.0
ROTATE_MAX_MOVE = 0.1
PUSH_DX = 0.1
SLIDER_DELTA = 0.15
DRAWER_DELTA = 0.12
LIFT_DZ = {"table": 0.05, "slider": 0.03, "drawer": 0.05}
MAX_BLOCK_VELOCITY = 1.0  # stack_objects / unstack_objects max_vel (m/s and rad/s, per component)

BLOCK_NAMES = frozenset(block_geom_name(c) for c in BLOCKS)


# ----------------------------------------------------------------------------------------------
# Oracle primitives (each mirrors one base function of calvin_env's Tasks class).


def _contacts(info: SceneInfo, color: str) -> frozenset[str]:
    return info.contacts.get(color, frozenset())


def _bodies(labels: frozenset[str]) -> frozenset[str]:
    return frozenset(contact_body(label) for label in labels)


def _at_rest(velocity: np.ndarray) -> bool:
    """CALVIN's stack / unstack check: every linear and angular velocity component below 1."""
    return bool(np.all(np.abs(velocity) < MAX_BLOCK_VELOCITY))


def _rotated(color: str, left: bool, start: SceneInfo, now: SceneInfo) -> bool:
    """z-rotation beyond 60 deg (ccw for left), tilt under 30 deg, moved at most 0.1 m, and at the
    end touching something other than the gripper."""
    if np.linalg.norm(now.block_pos(color) - start.block_pos(color)) > ROTATE_MAX_MOVE:
        return False
    if not (_contacts(now, color) - {GRIPPER}):
        return False
    r0 = Rotation.from_euler(EULER_SEQ, start.block_euler(color))
    r1 = Rotation.from_euler(EULER_SEQ, now.block_euler(color))
    x, y, z = (r1 * r0.inv()).as_euler(EULER_SEQ, degrees=True)
    if abs(x) >= ROTATE_XY_MAX_DEG or abs(y) >= ROTATE_XY_MAX_DEG:
        return False
    if left:
        return ROTATE_Z_DEG < z < ROTATE_Z_MAX_DEG
    return -ROTATE_Z_MAX_DEG < z < -ROTATE_Z_DEG


def _pushed(color: str, right: bool, start: SceneInfo, now: SceneInfo) -> bool:
    """Moved more than 0.1 m along x, touching something other than the gripper at both ends, and
    still touching at the end every part it touched at the start (CALVIN: start contacts a subset of
    the end contacts, per body and link)."""
    s = _contacts(start, color) - {GRIPPER}
    e = _contacts(now, color) - {GRIPPER}
    if not s or not e or not s <= e:
        return False
    dx = now.block_pos(color)[0] - start.block_pos(color)[0]
    return dx > PUSH_DX if right else dx < -PUSH_DX


def _lifted(color: str, source: str, start: SceneInfo, now: SceneInfo) -> bool:
    """Raised above the threshold, touching the gripper and no other body now, and resting on
    `source` at the start (CALVIN's lift_object; like CALVIN, the gripper may touch it at the start)."""
    s = _contacts(start, color)
    e = _contacts(now, color)
    dz = now.block_pos(color)[2] - start.block_pos(color)[2]
    return dz > LIFT_DZ[source] and GRIPPER in e and len(_bodies(e)) == 1 and source in s


def _placed(dest: str, start: SceneInfo, now: SceneInfo) -> bool:
    """CALVIN's place_object: at the start the gripper touches exactly one body, a block that
    touches nothing but the gripper; now the gripper is off that block and the block touches `dest`."""
    held = _bodies(start.gripper_contacts)
    if len(held) != 1:
        return False
    (block,) = held
    color = block.removesuffix("_block")
    if block not in BLOCK_NAMES or _bodies(_contacts(start, color)) != {GRIPPER}:
        return False
    return block not in now.gripper_contacts and dest in _contacts(now, color)


def _pushed_into_drawer(start: SceneInfo, now: SceneInfo) -> bool:
    """A block touching only the table top at the start is in the drawer now, untouched by the
    gripper at both instants."""
    for color in BLOCKS:
        s = _contacts(start, color)
        e = _contacts(now, color)
        if GRIPPER not in s | e and s == {"table"} and "drawer" in e:
            return True
    return False


def _stacked(start: SceneInfo, now: SceneInfo) -> bool:
    """A block that touched no block at the start now touches blocks and no other body, and is at
    rest (every velocity component below 1, CALVIN's max_vel)."""
    for color in BLOCKS:
        s = _bodies(_contacts(start, color))
        e = _bodies(_contacts(now, color))
        if not (s & BLOCK_NAMES) and (e & BLOCK_NAMES) and not (e - BLOCK_NAMES):
            if _at_rest(now.block_velocity(color)):
                return True
    return False


def _unstacked(start: SceneInfo, now: SceneInfo) -> bool:
    """A block that touched only blocks at the start touches no block now; like CALVIN, its
    velocity is checked (below 1) at the start."""
    for color in BLOCKS:
        s = _bodies(_contacts(start, color))
        e = _bodies(_contacts(now, color))
        if (s & BLOCK_NAMES) and not (s - BLOCK_NAMES) and not (e & BLOCK_NAMES):
            if _at_rest(start.block_velocity(color)):
                return True
    return False


def _joint_moved(index: int, delta: float, start: SceneInfo, now: SceneInfo) -> bool:
    d = float(now.scene_obs[index] - start.scene_obs[index])
    return d > delta if delta > 0 else d < delta


def _toggled(index: int, on: bool, start: SceneInfo, now: SceneInfo) -> bool:
    was_on = float(start.scene_obs[index]) > 0.5
    is_on = float(now.scene_obs[index]) > 0.5
    return was_on != on and is_on == on


def _build_oracle() -> dict[str, Callable[[SceneInfo, SceneInfo], bool]]:
    def bind(fn, *args):
        return lambda start, now: fn(*args, start, now)

    oracle: dict[str, Callable[[SceneInfo, SceneInfo], bool]] = {}
    for color in BLOCKS:
        oracle[f"rotate_{color}_block_right"] = bind(_rotated, color, False)
        oracle[f"rotate_{color}_block_left"] = bind(_rotated, color, True)
        oracle[f"push_{color}_block_right"] = bind(_pushed, color, True)
        oracle[f"push_{color}_block_left"] = bind(_pushed, color, False)
        for source in ("table", "slider", "drawer"):
            oracle[f"lift_{color}_block_{source}"] = bind(_lifted, color, source)
    oracle["move_slider_right"] = bind(_joint_moved, SLIDER, SLIDER_DELTA)
    oracle["move_slider_left"] = bind(_joint_moved, SLIDER, -SLIDER_DELTA)
    oracle["open_drawer"] = bind(_joint_moved, DRAWER, DRAWER_DELTA)
    oracle["close_drawer"] = bind(_joint_moved, DRAWER, -DRAWER_DELTA)
    oracle["place_in_slider"] = bind(_placed, "slider")
    oracle["place_in_drawer"] = bind(_placed, "drawer")
    oracle["push_into_drawer"] = _pushed_into_drawer
    oracle["stack_block"] = _stacked
    oracle["unstack_block"] = _unstacked
    oracle["turn_on_lightbulb"] = bind(_toggled, LIGHTBULB, True)
    oracle["turn_off_lightbulb"] = bind(_toggled, LIGHTBULB, False)
    oracle["turn_on_led"] = bind(_toggled, GREEN_LED, True)
    oracle["turn_off_led"] = bind(_toggled, GREEN_LED, False)
    assert set(oracle) == set(TASKS), set(oracle) ^ set(TASKS)
    return oracle


_ORACLE = _build_oracle()


def task_success(name: str, start: SceneInfo, now: SceneInfo) -> bool:
    """Whether task `name` has been achieved between `start` (the scene when the task began) and
    `now`, by CALVIN's definition of that task."""
    try:
        fn = _ORACLE[name]
    except KeyError:
        raise KeyError(f"Unknown Playtable task {name!r}; the 34 tasks are {list(TASKS)}.") from None
    return bool(fn(start, now))


def completed_tasks(start: SceneInfo, now: SceneInfo) -> list[str]:
    """Every task achieved between `start` and `now`, in `TASKS` order (CALVIN's get_task_info)."""
    return [name for name in TASKS if _ORACLE[name](start, now)]

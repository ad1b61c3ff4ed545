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

Departures from CALVIN, and why:
- CALVIN's stack / unstack also require the block's velocities below 1 (m/s, rad/s); `SceneInfo`
  carries no velocities (the contract in state.py), and a block whose only contacts are another
  block is at rest in practice, so that check is dropped.
- CALVIN's place_object requires the robot to touch exactly one body at the start; `SceneInfo`
  reports contacts per block only, so we require exactly one block to touch the gripper.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.sim.playtable.state import (
    BLOCKS,
    DRAWER,
    GREEN_LED,
    GRIPPER,
    LIGHTBULB,
    SLIDER,
    SceneInfo,
    block_geom_name,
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

BLOCK_NAMES = frozenset(block_geom_name(c) for c in BLOCKS)


@dataclass(frozen=True)
class Task:
    """One CALVIN task: its identifier, its CALVIN evaluation category (chains of 5 never repeat a
    category), the coarse skill of the paper's skill library it belongs to, and one instruction."""

    name: str
    category: str
    skill: str
    instruction: str


# CALVIN's 11 evaluation categories (multistep_sequences.task_categories): rotating and pushing a
# block share one category, the three lift sources are separate, all four light toggles are one.
CATEGORIES = (
    "rotate_push_block",
    "slider",
    "drawer",
    "lift_table",
    "lift_slider",
    "lift_drawer",
    "place",
    "lights",
    "push_into_drawer",
    "stack",
    "unstack",
)

# The paper's 20 skills (name -> display title); identifiers are snake_case so they can key files.
SKILL_TITLES = {
    "rotate_block_right": "Rotate Block Right",
    "rotate_block_left": "Rotate Block Left",
    "push_block_right": "Push Block Right",
    "push_block_left": "Push Block Left",
    "slider_door_right": "Slider Door Right",
    "slider_door_left": "Slider Door Left",
    "open_drawer": "Open Drawer",
    "close_drawer": "Close Drawer",
    "lift_block_from_table": "Lift Block from Table",
    "lift_block_from_slider": "Lift Block from Slider",
    "lift_block_from_drawer": "Lift Block from Drawer",
    "put_in_slider": "Put in Slider",
    "put_in_drawer": "Put in Drawer",
    "push_into_drawer": "Push into Drawer",
    "stack_block": "Stack Block",
    "unstack_block": "Unstack Block",
    "turn_on_lightbulb": "Turn on Lightbulb",
    "turn_off_lightbulb": "Turn off Lightbulb",
    "turn_on_led": "Turn on LED",
    "turn_off_led": "Turn off LED",
}
SKILLS = tuple(SKILL_TITLES)

# A colour-free natural phrase per skill: what a skill label "says" when embedded or written.
SKILL_INSTRUCTIONS = {
    "rotate_block_right": "rotate the block to the right",
    "rotate_block_left": "rotate the block to the left",
    "push_block_right": "push the block to the right",
    "push_block_left": "push the block to the left",
    "slider_door_right": "slide the door to the right",
    "slider_door_left": "slide the door to the left",
    "open_drawer": "open the drawer",
    "close_drawer": "close the drawer",
    "lift_block_from_table": "lift the block from the table",
    "lift_block_from_slider": "lift the block from the sliding cabinet",
    "lift_block_from_drawer": "lift the block from the drawer",
    "put_in_slider": "put the block in the sliding cabinet",
    "put_in_drawer": "put the block in the drawer",
    "push_into_drawer": "push the block into the drawer",
    "stack_block": "stack the blocks",
    "unstack_block": "unstack the blocks",
    "turn_on_lightbulb": "turn on the light bulb",
    "turn_off_lightbulb": "turn off the light bulb",
    "turn_on_led": "turn on the green led",
    "turn_off_led": "turn off the green led",
}


def _build_tasks() -> dict[str, Task]:
    tasks: list[Task] = []
    for color in BLOCKS:
        for side in ("right", "left"):
            tasks.append(
                Task(
                    f"rotate_{color}_block_{side}",
                    "rotate_push_block",
                    f"rotate_block_{side}",
                    f"rotate the {color} block to the {side}",
                )
            )
    for color in BLOCKS:
        for side in ("right", "left"):
            tasks.append(
                Task(
                    f"push_{color}_block_{side}",
                    "rotate_push_block",
                    f"push_block_{side}",
                    f"push the {color} block to the {side}",
                )
            )
    tasks += [
        Task("move_slider_left", "slider", "slider_door_left", "slide the door to the left"),
        Task("move_slider_right", "slider", "slider_door_right", "slide the door to the right"),
        Task("open_drawer", "drawer", "open_drawer", "open the drawer"),
        Task("close_drawer", "drawer", "close_drawer", "close the drawer"),
    ]
    where = {"table": "on the table", "slider": "in the sliding cabinet", "drawer": "in the drawer"}
    for source in ("table", "slider", "drawer"):
        for color in BLOCKS:
            tasks.append(
                Task(
                    f"lift_{color}_block_{source}",
                    f"lift_{source}",
                    f"lift_block_from_{source}",
                    f"pick up the {color} block {where[source]}",
                )
            )
    tasks += [
        Task("place_in_slider", "place", "put_in_slider", "put the block in the sliding cabinet"),
        Task("place_in_drawer", "place", "put_in_drawer", "put the block in the drawer"),
        Task("push_into_drawer", "push_into_drawer", "push_into_drawer", "push the block into the drawer"),
        Task("stack_block", "stack", "stack_block", "stack the blocks"),
        Task("unstack_block", "unstack", "unstack_block", "unstack the blocks"),
        Task("turn_on_lightbulb", "lights", "turn_on_lightbulb", "turn on the light bulb"),
        Task("turn_off_lightbulb", "lights", "turn_off_lightbulb", "turn off the light bulb"),
        Task("turn_on_led", "lights", "turn_on_led", "turn on the green led"),
        Task("turn_off_led", "lights", "turn_off_led", "turn off the green led"),
    ]
    return {t.name: t for t in tasks}


TASKS: dict[str, Task] = _build_tasks()


def get_task(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"Unknown Playtable task {name!r}; the 34 tasks are {list(TASKS)}.") from None


# Named task subsets. "articulated" keeps the 8 tasks that move the scene's fixed mechanisms (drawer,
# sliding door, switch, button): their targets never move, so a policy can learn them from tens of
# demonstrations; the study's quick preset uses it to fit its 15-minute budget (CALVIN has no subsets).
TASK_SETS: dict[str, tuple[str, ...]] = {
    "all": tuple(TASKS),
    "articulated": (
        "move_slider_left",
        "move_slider_right",
        "open_drawer",
        "close_drawer",
        "turn_on_lightbulb",
        "turn_off_lightbulb",
        "turn_on_led",
        "turn_off_led",
    ),
}


def task_set(name: str) -> tuple[str, ...]:
    """The tasks of a named subset, in TASKS order."""
    try:
        return TASK_SETS[name]
    except KeyError:
        raise ConfigError(
            f"Unknown Playtable task set {name!r}; choose one of {sorted(TASK_SETS)}."
        ) from None


def skills_of(tasks: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The skills the given tasks belong to (default: all 20), in SKILLS order."""
    if tasks is None:
        return SKILLS
    used = {get_task(t).skill for t in tasks}
    return tuple(s for s in SKILLS if s in used)


def skill_library(tasks: tuple[str, ...] | None = None):
    """The skills of `tasks` (default: the paper's 20) as a `SkillLibrary`, in SKILLS order, so a
    dataset's skill_index is stable for a given task set. Each skill's first instruction is its own
    (the text encoders embed it); the instructions of its tasks follow ("pick up the red block from
    the drawer" for lift_block_from_drawer), so a chain instruction of tasks names library skills
    (`kisa-annotate --align_to_task`)."""
    from kisa_lerobot.data.skill_library import Skill, SkillLibrary

    names = tuple(TASKS) if tasks is None else tasks
    phrases = {name: [SKILL_INSTRUCTIONS[name]] for name in skills_of(tasks)}
    for t in (get_task(n) for n in names):
        if t.instruction not in phrases[t.skill]:
            phrases[t.skill].append(t.instruction)
    return SkillLibrary(tuple(Skill(name, tuple(p)) for name, p in phrases.items()))


def skill_index_of_task(name: str, tasks: tuple[str, ...] | None = None) -> int:
    """Index of the task's skill in `skill_library(tasks)`."""
    return skills_of(tasks).index(get_task(name).skill)


# ----------------------------------------------------------------------------------------------
# Oracle primitives (each mirrors one base function of calvin_env's Tasks class).


def _contacts(info: SceneInfo, color: str) -> frozenset[str]:
    return info.contacts.get(color, frozenset())


def _rotated(color: str, left: bool, start: SceneInfo, now: SceneInfo) -> bool:
    """z-rotation beyond 60 deg (ccw for left), tilt under 30 deg, moved at most 0.1 m, and at the
    end resting on something other than the gripper."""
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
    """Moved more than 0.1 m along x while touching the same (non-gripper) surfaces at both ends."""
    s = _contacts(start, color) - {GRIPPER}
    e = _contacts(now, color) - {GRIPPER}
    if not s or s != e:
        return False
    dx = now.block_pos(color)[0] - start.block_pos(color)[0]
    return dx > PUSH_DX if right else dx < -PUSH_DX


def _lifted(color: str, source: str, start: SceneInfo, now: SceneInfo) -> bool:
    """Raised above the threshold, held only by the gripper now, not touched by it at the start,
    and resting on `source` at the start."""
    s = _contacts(start, color)
    e = _contacts(now, color)
    dz = now.block_pos(color)[2] - start.block_pos(color)[2]
    return dz > LIFT_DZ[source] and GRIPPER not in s and e == {GRIPPER} and source in s


def _held_block(info: SceneInfo) -> str | None:
    held = [c for c in BLOCKS if GRIPPER in _contacts(info, c)]
    return held[0] if len(held) == 1 else None


def _placed(dest: str, start: SceneInfo, now: SceneInfo) -> bool:
    """The one block held only by the gripper at the start is released and touches `dest` now."""
    color = _held_block(start)
    if color is None or _contacts(start, color) != {GRIPPER}:
        return False
    e = _contacts(now, color)
    return GRIPPER not in e and dest in e


def _pushed_into_drawer(start: SceneInfo, now: SceneInfo) -> bool:
    """A block resting only on the table at the start is in the drawer now, untouched by the gripper
    at both instants."""
    for color in BLOCKS:
        s = _contacts(start, color)
        e = _contacts(now, color)
        if GRIPPER not in s | e and s == {"table"} and "drawer" in e:
            return True
    return False


def _stacked(start: SceneInfo, now: SceneInfo) -> bool:
    """A block that touched no block at the start now touches only blocks."""
    for color in BLOCKS:
        s = _contacts(start, color)
        e = _contacts(now, color)
        if not (s & BLOCK_NAMES) and (e & BLOCK_NAMES) and not (e - BLOCK_NAMES):
            return True
    return False


def _unstacked(start: SceneInfo, now: SceneInfo) -> bool:
    """A block that rested only on blocks at the start touches no block now."""
    for color in BLOCKS:
        s = _contacts(start, color)
        e = _contacts(now, color)
        if (s & BLOCK_NAMES) and not (s - BLOCK_NAMES) and not (e & BLOCK_NAMES):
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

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


@dataclass(frozen=True)
class Task:
    """One CALVIN task: its identifier, its CALVIN evaluation category (chains of 5 never repeat a
    category), the coarse skill of the paper's skill library it belongs to, and its phrasings.

    As CALVIN splits its annotations into training and validation sentences, every task has
    `instructions` (training phrasings: demos are labelled with these, the skill library lists
    them) and held-out `eval_instructions` that no demo ever contains; evaluation tells the policy
    `eval_instructions[0]` (CALVIN's `val_annotations[subtask][0]`)."""

    name: str
    category: str
    skill: str
    instructions: tuple[str, ...]
    eval_instructions: tuple[str, ...]

    @property
    def instruction(self) -> str:
        """The first training phrasing (what a demo says when no phrasing is drawn)."""
        return self.instructions[0]

    def phrase(self, phrasing: str = "eval") -> str:
        """The instruction evaluation gives for `phrasing`: "eval" (held out, the default) or
        "train" (the first training phrasing)."""
        if phrasing == "eval":
            return self.eval_instructions[0]
        if phrasing == "train":
            return self.instructions[0]
        raise ValueError(f"Unknown phrasing {phrasing!r}; use one of {PHRASINGS}.")


PHRASINGS = ("eval", "train")
"""Which phrasing evaluation gives: "eval" (held out from every demo, CALVIN's protocol) or "train"."""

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


# Phrasings per task: (training phrasings, held-out evaluation phrasings); written for Playtable, in
# the spirit of CALVIN's new_playtable.yaml / new_playtable_validation.yaml (not copied). Rules the
# tests check: every phrasing is unique across tasks (so a clause names one task), no evaluation
# phrasing is part of a training one (so none can occur in a demo's chain instruction), and none
# contains "then", ";" or ". " (the chain instruction's and the policies' clause separators).
_COLOR_PHRASINGS = {
    "rotate": (
        (
            "rotate the {c} block to the {side}",
            "turn the {c} block {side}",
            "grasp the {c} block and rotate it {side}",
            "twist the {c} block towards the {side}",
        ),
        ("take the {c} block and turn it to the {side}",),
    ),
    "push": (
        (
            "push the {c} block to the {side}",
            "slide the {c} block {side}",
            "shove the {c} block towards the {side}",
            "move the {c} block to the {side} by pushing it",
        ),
        ("nudge the {c} block over to the {side}",),
    ),
    "lift_table": (
        (
            "pick up the {c} block on the table",
            "lift the {c} block from the table",
            "grasp the {c} block on the table and lift it",
            "raise the {c} block off the table",
        ),
        ("take the {c} block off the table and hold it up",),
    ),
    "lift_slider": (
        (
            "pick up the {c} block in the sliding cabinet",
            "lift the {c} block from the sliding cabinet",
            "grasp the {c} block in the cabinet and lift it",
            "take the {c} block out of the sliding cabinet",
        ),
        ("reach into the cabinet and pick the {c} block up",),
    ),
    "lift_drawer": (
        (
            "pick up the {c} block in the drawer",
            "lift the {c} block from the drawer",
            "grasp the {c} block in the drawer and lift it",
            "take the {c} block out of the drawer",
        ),
        ("reach into the drawer and pick the {c} block up",),
    ),
}
_PHRASINGS = {
    "move_slider_left": (
        (
            "slide the door to the left",
            "move the sliding door left",
            "push the sliding door to the left",
            "shift the cabinet door to the left",
        ),
        ("move the door of the cabinet leftwards",),
    ),
    "move_slider_right": (
        (
            "slide the door to the right",
            "move the sliding door right",
            "push the sliding door to the right",
            "shift the cabinet door to the right",
        ),
        ("move the door of the cabinet rightwards",),
    ),
    "open_drawer": (
        (
            "open the drawer",
            "pull the drawer open",
            "pull out the drawer",
            "grab the drawer handle and open it",
        ),
        ("pull the handle to slide the drawer out",),
    ),
    "close_drawer": (
        (
            "close the drawer",
            "push the drawer shut",
            "push the drawer in",
            "grab the drawer handle and close it",
        ),
        ("push the handle to slide the drawer back in",),
    ),
    "place_in_slider": (
        (
            "put the block in the sliding cabinet",
            "place the block in the cabinet",
            "set the block down in the sliding cabinet",
            "store the block in the cabinet",
        ),
        ("leave the block you are holding inside the cabinet",),
    ),
    "place_in_drawer": (
        (
            "put the block in the drawer",
            "place the block in the drawer",
            "set the block down in the drawer",
            "drop the block into the drawer",
        ),
        ("leave the block you are holding inside the drawer",),
    ),
    "push_into_drawer": (
        (
            "push the block into the drawer",
            "sweep the block off the table into the drawer",
            "shove the block into the open drawer",
            "slide the block into the drawer",
        ),
        ("push the block off the edge so it falls into the drawer",),
    ),
    "stack_block": (
        (
            "stack the blocks",
            "put the block on top of another block",
            "place the block on another block",
            "stack the block you hold on another one",
        ),
        ("build a tower of two blocks",),
    ),
    "unstack_block": (
        (
            "unstack the blocks",
            "take the top block off the stack",
            "remove the block from the top of the stack",
            "knock the top block off the other",
        ),
        ("separate the two stacked blocks",),
    ),
    "turn_on_lightbulb": (
        (
            "turn on the light bulb",
            "switch on the light bulb",
            "slide the switch to turn on the light bulb",
            "make the light bulb light up",
        ),
        ("move the switch so the yellow lamp comes on",),
    ),
    "turn_off_lightbulb": (
        (
            "turn off the light bulb",
            "switch off the light bulb",
            "slide the switch to turn off the light bulb",
            "make the light bulb go dark",
        ),
        ("move the switch so the yellow lamp goes out",),
    ),
    "turn_on_led": (
        (
            "turn on the green led",
            "switch on the green led",
            "press the button to turn on the green led",
            "make the green led light up",
        ),
        ("push the button so the green light comes on",),
    ),
    "turn_off_led": (
        (
            "turn off the green led",
            "switch off the green led",
            "press the button to turn off the green led",
            "make the green led go dark",
        ),
        ("push the button so the green light goes out",),
    ),
}


def _colored(kind: str, **fields: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    train, held_out = _COLOR_PHRASINGS[kind]
    return tuple(p.format(**fields) for p in train), tuple(p.format(**fields) for p in held_out)


def _build_tasks() -> dict[str, Task]:
    tasks: list[Task] = []
    for kind in ("rotate", "push"):
        for color in BLOCKS:
            for side in ("right", "left"):
                phrasings = _colored(kind, c=color, side=side)
                tasks.append(
                    Task(
                        f"{kind}_{color}_block_{side}",
                        "rotate_push_block",
                        f"{kind}_block_{side}",
                        *phrasings,
                    )
                )
    for name, skill in (
        ("move_slider_left", "slider_door_left"),
        ("move_slider_right", "slider_door_right"),
    ):
        tasks.append(Task(name, "slider", skill, *_PHRASINGS[name]))
    tasks += [Task(n, "drawer", n, *_PHRASINGS[n]) for n in ("open_drawer", "close_drawer")]
    for source in ("table", "slider", "drawer"):
        for color in BLOCKS:
            tasks.append(
                Task(
                    f"lift_{color}_block_{source}",
                    f"lift_{source}",
                    f"lift_block_from_{source}",
                    *_colored(f"lift_{source}", c=color),
                )
            )
    for name, category, skill in (
        ("place_in_slider", "place", "put_in_slider"),
        ("place_in_drawer", "place", "put_in_drawer"),
        ("push_into_drawer", "push_into_drawer", "push_into_drawer"),
        ("stack_block", "stack", "stack_block"),
        ("unstack_block", "unstack", "unstack_block"),
        ("turn_on_lightbulb", "lights", "turn_on_lightbulb"),
        ("turn_off_lightbulb", "lights", "turn_off_lightbulb"),
        ("turn_on_led", "lights", "turn_on_led"),
        ("turn_off_led", "lights", "turn_off_led"),
    ):
        tasks.append(Task(name, category, skill, *_PHRASINGS[name]))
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
    (the text encoders embed it); the training phrasings of its tasks follow ("pick up the red block
    in the drawer" for lift_block_from_drawer), so a demo's chain instruction names library skills
    (`kisa-annotate --align_to_task`). Held-out evaluation phrasings are never in the library."""
    from kisa_lerobot.data.skill_library import Skill, SkillLibrary

    names = tuple(TASKS) if tasks is None else tasks
    phrases = {name: [SKILL_INSTRUCTIONS[name]] for name in skills_of(tasks)}
    for t in (get_task(n) for n in names):
        phrases[t.skill] += [p for p in t.instructions if p not in phrases[t.skill]]
    return SkillLibrary(tuple(Skill(name, tuple(p)) for name, p in phrases.items()))


def draw_instructions(chain, rng: np.random.Generator) -> list[str]:
    """One training phrasing per task of `chain`, drawn uniformly (a demo's subtask labels)."""
    return [str(TASKS[t].instructions[int(rng.integers(len(TASKS[t].instructions)))]) for t in chain]


def skill_index_of_task(name: str, tasks: tuple[str, ...] | None = None) -> int:
    """Index of the task's skill in `skill_library(tasks)`."""
    return skills_of(tasks).index(get_task(name).skill)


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

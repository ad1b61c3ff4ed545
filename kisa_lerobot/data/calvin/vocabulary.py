"""CALVIN's task vocabulary: the 34 task names, their 11 evaluation categories, the paper's 20 skills
and every task's phrasings, plus how a chain of tasks reads as one instruction.

Why one module: Playtable (its oracle, experts, demos and evaluation) and the converter of CALVIN's
own recordings (``kisa_lerobot.data.calvin.convert``) must name, group and phrase tasks identically,
or a KISA checkpoint trained on one would not read the other's skill library. Nothing here needs the
simulator, so the converter imports it without importing MuJoCo.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kisa_lerobot.cli import ConfigError

BLOCK_COLORS = ("red", "blue", "pink")  # CALVIN's three blocks, in scene_obs order

# What each dimension of CALVIN's robot_obs (15), scene_obs (24) and rel_actions (7) is, in CALVIN's
# order: the `names` of observation.state, observation.environment_state and action in every dataset
# we write (Playtable's 8-d state drops the arm joints: its hand is mocap-driven).
_EULER = ("roll", "pitch", "yaw")
ROBOT_OBS_NAMES = (
    *(f"tcp_{a}" for a in "xyz"),
    *(f"tcp_{a}" for a in _EULER),
    "gripper_opening_width",
    *(f"arm_joint_{i}" for i in range(1, 8)),
    "gripper_action",
)
SCENE_OBS_NAMES = (
    "sliding_door",
    "drawer",
    "button",
    "switch",
    "lightbulb",
    "green_light",
    *(f"{color}_block_{a}" for color in BLOCK_COLORS for a in (*"xyz", *_EULER)),
)
ACTION_NAMES = (*(f"d_tcp_{a}" for a in "xyz"), *(f"d_tcp_{a}" for a in _EULER), "gripper")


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
        for color in BLOCK_COLORS:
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
        for color in BLOCK_COLORS:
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


def chain_instruction(chain: Sequence[str], phrasing: str = "eval") -> str:
    """The whole chain as one instruction: its tasks' instructions joined by ", then ", in the
    held-out evaluation phrasings ("eval") or the first training ones ("train")."""
    return join_instructions([TASKS[t].phrase(phrasing) for t in chain])


def join_instructions(instructions: Sequence[str]) -> str:
    """Subtask instructions as one chain instruction (what a demo's `task` holds)."""
    return ", then ".join(instructions)

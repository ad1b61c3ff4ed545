"""The task oracle on hand-built scene pairs: each task is reported for a pair that does it, and for
no other pair (no-op pairs and pairs doing any of the other 33 tasks)."""

from __future__ import annotations

import numpy as np
import pytest
from scene_pairs import at, scene, yaw
from scipy.spatial.transform import Rotation

from kisa_lerobot.sim.playtable import tasks as T
from kisa_lerobot.sim.playtable.state import (
    BLOCKS,
    DRAWER,
    GREEN_LED,
    LIGHTBULB,
    SLIDER,
    SceneInfo,
)


def pairs() -> dict[str, tuple[SceneInfo, SceneInfo]]:
    p: dict[str, tuple[SceneInfo, SceneInfo]] = {}
    for c in BLOCKS:
        other = [o for o in BLOCKS if o != c][0]
        for side, sign in (("right", -1), ("left", 1)):
            # Rotated in place by 75 deg, a little displaced, resting on the table at the end.
            p[f"rotate_{c}_block_{side}"] = (scene(), scene(poses={c: at(c, dx=0.02, euler=yaw(sign * 75))}))
        for side, sign in (("right", 1), ("left", -1)):
            # Pushed along x by 12 cm with the gripper touching at the end; table contact throughout.
            p[f"push_{c}_block_{side}"] = (
                scene(),
                scene(poses={c: at(c, dx=sign * 0.12)}, contacts={c: {"table", "gripper"}}),
            )
        p[f"lift_{c}_block_table"] = (scene(), scene(poses={c: at(c, dz=0.08)}, contacts={c: {"gripper"}}))
        shelf = (np.array([0.1, 0.2, 0.3]), np.zeros(3))
        p[f"lift_{c}_block_slider"] = (
            scene(poses={c: shelf}, contacts={c: {"slider"}}),
            scene(poses={c: (shelf[0] + [0, 0, 0.04], shelf[1])}, contacts={c: {"gripper"}}),
        )
        in_drawer = (np.array([0.1, -0.2, -0.05]), np.zeros(3))
        p[f"lift_{c}_block_drawer"] = (
            scene(joints={DRAWER: 0.18}, poses={c: in_drawer}, contacts={c: {"drawer"}}),
            scene(
                joints={DRAWER: 0.18},
                poses={c: (in_drawer[0] + [0, 0, 0.07], in_drawer[1])},
                contacts={c: {"gripper"}},
            ),
        )
        del other
    p["move_slider_right"] = (scene(), scene(joints={SLIDER: 0.2}))
    p["move_slider_left"] = (scene(joints={SLIDER: 0.22}), scene(joints={SLIDER: 0.03}))
    p["open_drawer"] = (scene(), scene(joints={DRAWER: 0.16}))
    p["close_drawer"] = (scene(joints={DRAWER: 0.17}), scene(joints={DRAWER: 0.02}))
    held = (np.array([0.0, 0.1, 0.2]), np.zeros(3))
    p["place_in_slider"] = (
        scene(poses={"blue": held}, contacts={"blue": {"gripper"}}),
        scene(poses={"blue": (np.array([0.0, 0.2, 0.3]), np.zeros(3))}, contacts={"blue": {"slider"}}),
    )
    p["place_in_drawer"] = (
        scene(joints={DRAWER: 0.18}, poses={"pink": held}, contacts={"pink": {"gripper"}}),
        scene(
            joints={DRAWER: 0.18},
            poses={"pink": (np.array([0.1, -0.2, -0.05]), np.zeros(3))},
            contacts={"pink": {"drawer"}},
        ),
    )
    p["push_into_drawer"] = (
        scene(joints={DRAWER: 0.18}),
        scene(
            joints={DRAWER: 0.18},
            poses={"red": (np.array([0.05, -0.25, -0.05]), np.zeros(3))},
            contacts={"red": {"drawer"}},
        ),
    )
    top = (np.array([0.20, -0.05, 0.07]), np.zeros(3))
    p["stack_block"] = (
        scene(poses={"red": held}, contacts={"red": {"gripper"}}),
        scene(poses={"red": top}, contacts={"red": {"blue_block"}, "blue": {"table", "red_block"}}),
    )
    p["unstack_block"] = (
        scene(poses={"red": top}, contacts={"red": {"blue_block"}, "blue": {"table", "red_block"}}),
        scene(),
    )
    p["turn_on_lightbulb"] = (scene(), scene(joints={LIGHTBULB: 1.0}))
    p["turn_off_lightbulb"] = (scene(joints={LIGHTBULB: 1.0}), scene())
    p["turn_on_led"] = (scene(), scene(joints={GREEN_LED: 1.0}))
    p["turn_off_led"] = (scene(joints={GREEN_LED: 1.0}), scene())
    return p


PAIRS = pairs()


def test_catalogue():
    assert len(T.TASKS) == 34
    assert len(T.CATEGORIES) == 11 and {t.category for t in T.TASKS.values()} == set(T.CATEGORIES)
    assert len(T.SKILLS) == 20 and {t.skill for t in T.TASKS.values()} == set(T.SKILLS)
    assert len({t.eval_instructions[0] for t in T.TASKS.values()}) == 34
    assert set(PAIRS) == set(T.TASKS)
    lib = T.skill_library()
    assert lib.names == T.SKILLS
    assert lib.index(T.TASKS["lift_pink_block_drawer"].skill) == T.skill_index_of_task(
        "lift_pink_block_drawer"
    )


@pytest.mark.parametrize("name", list(T.TASKS))
def test_pair_does_exactly_its_task(name):
    start, now = PAIRS[name]
    assert T.completed_tasks(start, now) == [name]
    assert T.task_success(name, start, now)
    # Doing nothing from either end never completes anything.
    assert T.completed_tasks(start, start) == []
    assert T.completed_tasks(now, now) == []


@pytest.mark.parametrize("name", list(T.TASKS))
def test_other_tasks_pairs_do_not_satisfy(name):
    for other, (start, now) in PAIRS.items():
        if other != name:
            assert not T.task_success(name, start, now), f"{name} fired on the pair of {other}"


def test_thresholds_are_strict():
    # Below-threshold changes do not count.
    assert not T.task_success("open_drawer", scene(), scene(joints={DRAWER: 0.01 + 0.11}))
    assert not T.task_success("push_red_block_right", scene(), scene(poses={"red": at("red", dx=0.09)}))
    # Rotating 50 deg is too little; rotating with a 40 deg tilt does not count.
    assert not T.task_success(
        "rotate_red_block_left", scene(), scene(poses={"red": at("red", euler=yaw(50))})
    )
    tilted = tuple(
        (Rotation.from_euler("x", 40, degrees=True) * Rotation.from_euler("z", 80, degrees=True)).as_euler(
            "xyz"
        )
    )
    assert not T.task_success("rotate_red_block_left", scene(), scene(poses={"red": at("red", euler=tilted)}))
    # A rotation while held in the air is not a rotation on the table.
    assert not T.task_success(
        "rotate_red_block_left",
        scene(),
        scene(poses={"red": at("red", euler=yaw(80))}, contacts={"red": {"gripper"}}),
    )
    # Lifting a block that is still touching the table does not count.
    assert not T.task_success(
        "lift_red_block_table",
        scene(),
        scene(poses={"red": at("red", dz=0.08)}, contacts={"red": {"gripper", "table"}}),
    )
    # Pushed off the table onto the drawer: contacts changed, so it is no push.
    assert not T.task_success(
        "push_red_block_right", scene(), scene(poses={"red": at("red", dx=0.2)}, contacts={"red": {"drawer"}})
    )


def test_unknown_task_names_the_catalogue():
    with pytest.raises(KeyError, match="open_drawer"):
        T.task_success("open_the_drawer", scene(), scene())

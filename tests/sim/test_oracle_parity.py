"""CALVIN's contact, velocity and fixture rules (calvin_env/envs/tasks.py) on constructed states:
real MuJoCo contacts where the rule is about the scene, hand-built SceneInfo pairs elsewhere."""

from __future__ import annotations

import mujoco
import numpy as np
from scene_pairs import at, scene

from kisa_lerobot.sim.playtable import scene as S
from kisa_lerobot.sim.playtable import tasks as T
from kisa_lerobot.sim.playtable.state import DRAWER, SLIDER, SymbolicState

SHELF_STATE = SymbolicState(slider="right", red_block="slider_left", blue_block="table", pink_block="table")


def test_every_colliding_geom_is_labelled(physics_env):
    m, ids = physics_env.model, physics_env.ids
    for g in range(m.ngeom):
        if m.geom_contype[g] or m.geom_conaffinity[g]:
            assert ids["geom_label"][g] >= 0, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)


def _set_block(env, color, xyz, grip=False):
    """Put the block at `xyz` (upright, at rest) and, with `grip`, the closed pads on its y faces."""
    d, ids = env.data, env.ids
    q = ids[f"{color}_q"]
    d.qpos[q : q + 7] = (*xyz, 1, 0, 0, 0)
    d.qvel[ids[f"{color}_v"] : ids[f"{color}_v"] + 6] = 0
    if grip:
        h = ids["hand_q"]
        d.qpos[h : h + 7] = (*xyz, 1, 0, 0, 0)  # yaw 0: the pads close along y
        d.qpos[ids["pad_l"]] = d.qpos[ids["pad_r"]] = S.BLOCK_HALF - 0.0002
    mujoco.mj_forward(env.model, d)
    return env.scene_info()


def test_a_block_touching_a_wall_is_not_held_only_by_the_gripper(physics_env):
    env = physics_env
    env.reset(seed=0, options={"initial_state": SHELF_STATE})
    x_wall = -0.30 + S.BLOCK_HALF - 0.0003  # the left cabinet wall's inner face is at x = -0.30
    z = S.SHELF_Z + S.BLOCK_HALF
    start = _set_block(env, "red", (x_wall, 0.25, z))
    assert start.contacts["red"] == {"slider", "table"}  # the wall is the table's base, as in CALVIN
    lifted = (x_wall, 0.25, z + 0.04)
    against_wall = _set_block(env, "red", lifted, grip=True)
    assert against_wall.contacts["red"] == {"gripper", "table"}
    assert "red_block" in against_wall.gripper_contacts
    assert not T.task_success("lift_red_block_slider", start, against_wall)
    free = _set_block(env, "red", (x_wall + 0.012, 0.25, z + 0.04), grip=True)
    assert free.contacts["red"] == {"gripper"}
    assert T.task_success("lift_red_block_slider", start, free)
    # The door and its knob are the table's too: a block against the door is not held only by the hand.
    door_y = S.DOOR_Y - 0.005 - S.BLOCK_HALF + 0.0003
    door_x = -0.15 + env.scene_obs()[SLIDER]
    at_door = _set_block(env, "red", (door_x, door_y, 0.26), grip=True)
    assert at_door.contacts["red"] == {"gripper", "door"}
    assert not T.task_success("lift_red_block_slider", start, at_door)


def test_a_drawer_released_short_of_the_threshold_stays_unopened(physics_env):
    """No detent: released at 0.11 m it stays there (CALVIN's drawer stays where it is let go)."""
    env = physics_env
    hold = np.array([0, 0, 0, 0, 0, 0, 1.0])
    for released, opened in ((0.11, False), (0.125, True)):
        env.reset(seed=1, options={"initial_state": SymbolicState(), "tasks": ["open_drawer"]})
        env.data.qpos[env.ids["drawer"]] = released
        mujoco.mj_forward(env.model, env.data)
        for _ in range(15):  # one second
            _, _, _, _, info = env.step(hold)
        assert abs(env.scene_obs()[DRAWER] - released) < 0.002
        assert (info["subtask_index"] == 1) == opened


def test_block_velocities_are_world_frame(physics_env):
    env = physics_env
    env.reset(seed=2, options={"initial_state": SymbolicState()})
    d, ids = env.data, env.ids
    q, v = ids["red_q"], ids["red_v"]
    d.qpos[q + 3 : q + 7] = (np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4))  # yawed 90 deg
    d.qvel[v : v + 6] = (0.3, 0, 0, 1.0, 0, 0)  # angular velocity about the block's own x
    mujoco.mj_forward(env.model, d)
    np.testing.assert_allclose(env.block_velocities()["red"], [0.3, 0, 0, 0, 1.0, 0], atol=1e-9)


TOP = (np.array([0.20, -0.05, 0.07]), np.zeros(3))
STACKED = {"red": {"blue_block"}, "blue": {"table", "red_block"}}


def test_stack_and_unstack_need_a_block_at_rest():
    held = scene(poses={"red": at("red", dz=0.1)}, contacts={"red": {"gripper"}})
    for speed, ok in ((0.5, True), (1.2, False)):
        moving = {"red": [0, 0, -speed, 0, 0, 0]}
        assert (
            T.task_success(
                "stack_block", held, scene(poses={"red": TOP}, contacts=STACKED, velocities=moving)
            )
            == ok
        )
        spinning = {"red": [0, 0, 0, 0, 0, speed]}
        # CALVIN checks unstack's velocity at the start: a block spinning on the stack is not unstacked
        start = scene(poses={"red": TOP}, contacts=STACKED, velocities=spinning)
        assert T.task_success("unstack_block", start, scene()) == ok
    # a block on another block that also touches a wall (the table body) is not stacked
    walled = {**STACKED, "red": {"blue_block", "table"}}
    assert not T.task_success("stack_block", held, scene(poses={"red": TOP}, contacts=walled))


def test_place_counts_every_body_the_gripper_touches():
    held = scene(poses={"blue": (np.array([0.0, 0.1, 0.2]), np.zeros(3))}, contacts={"blue": {"gripper"}})
    shelf = scene(poses={"blue": (np.array([0.0, 0.25, 0.13]), np.zeros(3))}, contacts={"blue": {"slider"}})
    assert T.task_success("place_in_slider", held, shelf)
    # the hand also touching the drawer knob at the start: two bodies, not a place (CALVIN's rule)
    knob = scene(
        poses={"blue": (held.block_pos("blue"), np.zeros(3))},
        contacts={"blue": {"gripper"}},
        gripper={"drawer"},
    )
    assert not T.task_success("place_in_slider", knob, shelf)
    # the block also touching another block at the start is not held only by the robot
    two = scene(contacts={"blue": {"gripper", "red_block"}, "red": {"table", "blue_block"}})
    assert not T.task_success("place_in_slider", two, shelf)
    # still touched by the gripper now: not placed
    still = scene(
        poses={"blue": (shelf.block_pos("blue"), np.zeros(3))}, contacts={"blue": {"slider", "gripper"}}
    )
    assert not T.task_success("place_in_slider", held, still)


def test_push_keeps_its_start_contacts():
    moved = at("red", dx=0.12)
    # CALVIN: start contacts a subset of the end contacts, so ending against another block counts ...
    assert T.task_success(
        "push_red_block_right",
        scene(),
        scene(poses={"red": moved}, contacts={"red": {"table", "pink_block"}}),
    )
    # ... but leaving the table for the drawer does not
    assert not T.task_success(
        "push_red_block_right", scene(), scene(poses={"red": moved}, contacts={"red": {"drawer"}})
    )

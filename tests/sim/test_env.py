"""PlaytableEnv on real MuJoCo physics: spaces, action validation, determinism, exact replay,
rendered colours, LED / lightbulb switching and the task tracking."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from kisa_lerobot.sim.playtable import scene as S
from kisa_lerobot.sim.playtable.env import PlaytableEnv
from kisa_lerobot.sim.playtable.experts import run_expert
from kisa_lerobot.sim.playtable.state import (
    BLOCKS,
    GREEN_LED,
    LIGHTBULB,
    ROBOT_OBS_DIM,
    SCENE_OBS_DIM,
    SymbolicState,
)
from kisa_lerobot.sim.playtable.tasks import TASKS, completed_tasks

START = SymbolicState(
    led=False,
    lightbulb=False,
    slider="left",
    drawer="closed",
    red_block="table",
    blue_block="table",
    pink_block="slider_right",
)


def test_gym_make_reset_step_shapes_and_dtypes():
    env = gym.make("Playtable-v0", static_size=96)
    obs, info = env.reset(seed=1)
    assert set(obs) == {"pixels", "agent_pos", "environment_state"}
    assert obs["pixels"]["static"].shape == (96, 96, 3) and obs["pixels"]["static"].dtype == np.uint8
    assert obs["pixels"]["gripper"].shape == (84, 84, 3) and obs["pixels"]["gripper"].dtype == np.uint8
    assert obs["agent_pos"].shape == (ROBOT_OBS_DIM,) and obs["agent_pos"].dtype == np.float32
    assert obs["environment_state"].shape == (SCENE_OBS_DIM,) and obs["environment_state"].dtype == np.float32
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert {"is_success", "subtask_index", "completed_subtasks", "subtask_success"} <= set(info)
    assert info["is_success"] is False and not terminated
    env.close()


def test_gripper_camera_can_be_off():
    env = PlaytableEnv(static_size=64, gripper_camera=False)
    obs, _ = env.reset(seed=0)
    assert set(obs["pixels"]) == {"static"} and obs["pixels"]["static"].shape == (64, 64, 3)
    env.close()
    with pytest.raises(ValueError, match="static_size"):
        PlaytableEnv(static_size=256)


@pytest.mark.parametrize(
    "action, match",
    [
        (np.zeros(6), "shape"),
        (np.zeros((1, 7)), "shape"),
        (np.array([0, 0, np.nan, 0, 0, 0, 1.0]), "non-finite"),
        (np.array([np.inf, 0, 0, 0, 0, 0, 1.0]), "non-finite"),
    ],
)
def test_bad_actions_raise(physics_env, action, match):
    physics_env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        physics_env.step(action)


def test_action_moves_the_hand_by_calvin_scale(physics_env):
    physics_env.reset(seed=0, options={"initial_state": START})
    p0 = physics_env.robot_obs()[:3]
    for _ in range(5):
        physics_env.step(np.array([1.0, 0, 0, 0, 0, 0, 1.0]))
    moved = physics_env.robot_obs()[:3] - p0
    assert 0.08 < moved[0] < 0.105 and abs(moved[1]) < 0.01 and abs(moved[2]) < 0.01


def test_same_seed_and_actions_give_identical_states():
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (40, 7))
    runs = []
    for _ in range(2):
        env = PlaytableEnv(render=False)
        env.reset(seed=11)
        for a in actions:
            env.step(a)
        runs.append(env.get_state())
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_set_state_replays_exactly(physics_env, rng):
    physics_env.reset(seed=5)
    for a in rng.uniform(-1, 1, (10, 7)):
        physics_env.step(a)
    saved = physics_env.get_state()
    actions = rng.uniform(-1, 1, (15, 7))
    for a in actions:
        physics_env.step(a)
    first = physics_env.get_state()
    physics_env.set_state(saved)
    for a in actions:
        physics_env.step(a)
    np.testing.assert_array_equal(first, physics_env.get_state())
    with pytest.raises(ValueError, match="get_state"):
        physics_env.set_state(saved[:-1])


def test_reset_follows_the_symbolic_state(physics_env):
    st = SymbolicState(
        led=True,
        lightbulb=True,
        slider="right",
        drawer="open",
        red_block="slider_left",
        blue_block="table",
        pink_block="table",
    )
    physics_env.reset(seed=2, options={"initial_state": st})
    so = physics_env.scene_obs()
    assert so[GREEN_LED] == 1.0 and so[LIGHTBULB] == 1.0
    assert so[0] == pytest.approx(S.DOOR_RANGE, abs=1e-3) and so[1] == pytest.approx(S.DRAWER_RANGE, abs=1e-3)
    contacts = physics_env.block_contacts()
    assert contacts == {"red": {"slider"}, "blue": {"table"}, "pink": {"table"}}
    red = physics_env.scene_info().block_pos("red")
    assert red[0] < 0 and red[2] == pytest.approx(S.SHELF_Z + S.BLOCK_HALF, abs=2e-3)
    # Seeded continuous block poses: another seed gives other poses in the same places.
    physics_env.reset(seed=3, options={"initial_state": st})
    assert not np.allclose(physics_env.scene_info().block_pos("red"), red)
    assert physics_env.block_contacts()["red"] == {"slider"}


def _color_fraction(img: np.ndarray, rgb, tol=60) -> float:
    return float((np.abs(img.astype(int) - np.array(rgb)).max(axis=-1) < tol).mean())


def test_static_frame_shows_the_blocks(camera_env):
    st = SymbolicState(red_block="table", blue_block="table", pink_block="table", slider="right")
    obs, _ = camera_env.reset(seed=4, options={"initial_state": st})
    img = obs["pixels"]["static"]
    for color in BLOCKS:
        rgb = np.array(S.DEFAULT_BLOCK_RGB[color]) * 255
        assert _color_fraction(img, rgb) > 0.001, f"no {color} pixels in the static frame"
    assert img.std() > 20  # not a blank frame


def _green(img):
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(((g > 170) & (r < 110) & (b < 110)).sum())


def _yellow(img):
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(((r > 200) & (g > 200) & (b < 120)).sum())


def test_led_and_bulb_colour_change_when_toggled(camera_env, rng):
    camera_env.reset(seed=0, options={"initial_state": START, "tasks": ["turn_on_led", "turn_on_lightbulb"]})
    before = camera_env.render()
    assert camera_env.scene_obs()[GREEN_LED] == 0.0 and camera_env.scene_obs()[LIGHTBULB] == 0.0
    assert run_expert(camera_env, "turn_on_led", rng)[0]
    assert camera_env.scene_obs()[GREEN_LED] == 1.0
    assert run_expert(camera_env, "turn_on_lightbulb", rng)[0]
    assert camera_env.scene_obs()[LIGHTBULB] == 1.0
    after = camera_env.render()
    assert _green(after) >= _green(before) + 3, "the LED did not turn visibly green"
    assert _yellow(after) >= _yellow(before) + 3, "the lightbulb did not turn visibly yellow"
    info = camera_env._info(False)
    assert info["is_success"] and info["completed_subtasks"] == ["turn_on_led", "turn_on_lightbulb"]


def test_task_description_modes(physics_env):
    tasks = ["open_drawer", "turn_on_led"]
    physics_env.reset(seed=0, options={"initial_state": START, "tasks": tasks, "instruction_mode": "subtask"})
    held_out = [TASKS[t].eval_instructions[0] for t in tasks]  # evaluation's phrasings, never a demo's
    assert physics_env.task_description() == held_out[0]
    physics_env.reset(seed=0, options={"initial_state": START, "tasks": tasks, "instruction_mode": "chain"})
    assert physics_env.task_description() == f"{held_out[0]}, then {held_out[1]}"
    with pytest.raises(ValueError, match="instruction_mode"):
        physics_env.reset(seed=0, options={"instruction_mode": "both"})
    with pytest.raises(KeyError, match="open_the_drawer"):
        physics_env.reset(seed=0, options={"tasks": ["open_the_drawer"]})


def test_truncation_after_max_episode_steps(physics_env):
    physics_env.reset(
        seed=0, options={"initial_state": START, "tasks": ["open_drawer"], "max_episode_steps": 3}
    )
    outs = [physics_env.step(np.zeros(7))[3] for _ in range(3)]
    assert outs == [False, False, True]
    physics_env.reset(seed=0, options={"max_episode_steps": None})


def test_doing_nothing_never_satisfies_the_oracle(physics_env):
    from kisa_lerobot.sim.playtable.initial_states import INITIAL_STATES

    rng = np.random.default_rng(7)
    for i in rng.choice(len(INITIAL_STATES), 6, replace=False):
        physics_env.reset(seed=int(i), options={"initial_state": INITIAL_STATES[i]})
        start = physics_env.scene_info()
        for k in range(60):
            physics_env.step(np.array([0, 0, 0, 0, 0, 0, 1.0 if k < 30 else -1.0]))
            if k % 10 == 9:
                assert completed_tasks(start, physics_env.scene_info()) == []


def test_scene_variation_changes_geometry_and_looks():
    env = PlaytableEnv(static_size=64, gripper_camera=False, variation="all")
    seen_shapes, frames = set(), []
    for seed in range(4):
        obs, _ = env.reset(seed=seed, options={"initial_state": START})
        seen_shapes |= {g.shape for g in env.block_geoms.values()}
        frames.append(obs["pixels"]["static"])
        assert env.block_contacts()["pink"] == {"slider"}
    assert seen_shapes == {"box", "cylinder"}
    assert not np.array_equal(frames[0], frames[1])
    env.close()
    plain = PlaytableEnv(render=False)
    plain.reset(seed=0)
    assert {g.shape for g in plain.block_geoms.values()} == {"box"}

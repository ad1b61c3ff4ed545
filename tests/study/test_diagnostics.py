"""The per-level diagnostics' arithmetic on hand-made inputs (the whole path runs beside the ci study
in test_ab_policy_levers.py)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from kisa_lerobot.sim.playtable.chains import is_possible
from kisa_lerobot.sim.playtable.tasks import TASKS
from kisa_lerobot.study.diagnostics import (
    _decision_frames,
    conditional_success,
    joint_start,
    one_task_episodes,
    oracle_skills,
    scene_state_bound,
    skill_confusions,
    summarise_skill_choices,
)


def test_success_at_k_given_k_minus_1():
    doc = {"success_at": [0] * 5, "chains": [{"subtasks_done": d} for d in (0, 1, 1, 2, 5)]}
    got = conditional_success(doc)
    assert got[:3] == [4 / 5, 2 / 4, 1 / 2]  # 4 of 5 do one; of those, 2 do two; of those, 1 does three
    assert got[3:] == [1.0, 1.0]
    assert math.isnan(conditional_success({"success_at": [0] * 2, "chains": [{"subtasks_done": 0}]})[1])


def test_decisions_every_horizon_from_each_history_start():
    assert _decision_frames(25, [0], 10) == [(0, 0), (10, 0), (20, 0)]
    assert _decision_frames(25, [0, 12], 10) == [(0, 0), (10, 0), (12, 12), (22, 12)]


def test_the_oracle_names_the_skill_of_the_instructions_task_in_any_phrasing():
    names = ["open_drawer", "close_drawer", "turn_on_led"]
    policy = SimpleNamespace(config=SimpleNamespace(skill_names=names))
    drawer = TASKS["open_drawer"]
    got = oracle_skills(
        policy, [drawer.instructions[0], drawer.eval_instructions[0], TASKS["close_drawer"].phrase()]
    )
    assert got.tolist() == [names.index(drawer.skill), names.index(drawer.skill), names.index("close_drawer")]
    with pytest.raises(ValueError, match="No library skill"):
        oracle_skills(policy, ["do a dance"])


def test_one_task_episodes_start_where_the_task_is_possible():
    episodes = one_task_episodes("close_drawer", 12, seed=3)
    assert len(episodes) == 12 and all(
        t == ["close_drawer"] and is_possible(s, "close_drawer") for s, t in episodes
    )
    assert episodes == one_task_episodes("close_drawer", 12, seed=3)
    # a held block (place_in_drawer) or a stack only ever follows another task: no one-task episode
    assert one_task_episodes("place_in_drawer", 12, seed=3) == []


def test_skill_choices_split_failures_into_the_low_level_and_the_high_levels_clause():
    tasks = ["open_drawer", "turn_on_led", "move_slider_left"]
    names = [TASKS[t].skill for t in tasks] + [TASKS["turn_on_lightbulb"].skill]
    drawer, led, slider, bulb = range(4)
    attempts = [
        (tasks, 0, [drawer] * 4, True),  # done on its own skill
        (tasks, 1, [drawer, drawer, led, led], True),  # handed over after 2 steps
        (tasks, 2, [slider, slider, slider, led], False),  # right skill, the low level failed
        (tasks, 2, [led, led, led, slider], False),  # ran an earlier clause's skill
        (tasks, 1, [slider, slider, slider], False),  # a later clause's, never handed over
        (tasks, 0, [bulb, bulb, drawer], False),  # a skill of no clause
    ]
    got = summarise_skill_choices(attempts, names)
    assert got["attempts"] == 6 and got["failed"] == 4
    assert got["right_skill_steps"] == pytest.approx((4 + 2 + 3 + 1 + 0 + 1) / 22)
    assert got["right_skill_done"] == pytest.approx((1 + 0.5) / 2)
    assert [got[f"failed_{k}"] for k in ("right_skill", "earlier_clause", "later_clause", "other_skill")] == [
        0.25
    ] * 4
    assert got["handover_steps"] == 2.0  # median of 2 (k=1), 0 and 3 (k=2): the never-reached k=1 is apart
    assert got["handover_never"] == pytest.approx(1 / 4)
    conf = skill_confusions(attempts, names)
    assert conf[f"{names[slider]} -> {names[led]}"] == pytest.approx(4 / 11)  # of the 11 wrong steps
    assert conf[f"{names[led]} -> {names[slider]}"] == pytest.approx(3 / 11)
    assert sum(conf.values()) == pytest.approx(1.0)


def test_a_scene_only_high_level_stops_where_a_chain_returns_to_a_scene_asking_for_another_task():
    from dataclasses import replace

    from kisa_lerobot.sim.playtable.initial_states import INITIAL_STATES

    start = replace(INITIAL_STATES[0], led=False, drawer="closed")
    toggles = ["turn_on_led", "turn_off_led"] * 2 + ["turn_on_led"]
    back_and_other = ["turn_on_led", "turn_off_led", "open_drawer", "close_drawer", "turn_on_led"]
    on_then_drawer = ["turn_on_led", "turn_off_led", "turn_on_led", "open_drawer", "close_drawer"]
    assert scene_state_bound([(start, toggles)]) == 5.0  # each scene again asks for the same task again
    assert scene_state_bound([(start, back_and_other)]) == 2.0  # the start scene, now asking for the drawer
    assert scene_state_bound([(start, on_then_drawer)]) == 3.0  # the LED-on scene, now the drawer
    assert scene_state_bound([(start, toggles), (start, back_and_other)]) == 3.5


def test_a_joint_task_starts_at_an_end_of_its_range_or_part_way():
    import numpy as np

    from kisa_lerobot.sim.playtable.scene import DOOR_RANGE, DRAWER_RANGE
    from kisa_lerobot.sim.playtable.state import DRAWER, SCENE_OBS_DIM, SLIDER

    scene = np.zeros(SCENE_OBS_DIM)
    assert joint_start("open_drawer", scene) == "end" and joint_start("move_slider_right", scene) == "end"
    scene[DRAWER], scene[SLIDER] = 0.4 * DRAWER_RANGE, DOOR_RANGE  # a drawer left part-way, the door right
    assert (
        joint_start("open_drawer", scene) == "part-way" and joint_start("close_drawer", scene) == "part-way"
    )
    assert (
        joint_start("move_slider_left", scene) == "end"
        and joint_start("move_slider_right", scene) == "part-way"
    )

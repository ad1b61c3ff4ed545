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
    one_task_episodes,
    oracle_skills,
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

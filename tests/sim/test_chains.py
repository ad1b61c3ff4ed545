"""Initial states and the chain sampler against CALVIN's rules."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from itertools import product

import numpy as np
import pytest

from kisa_lerobot.sim.playtable import chains as C
from kisa_lerobot.sim.playtable.initial_states import (
    INITIAL_STATES,
    balanced_initial_states,
    is_valid_initial_state,
    sample_initial_state,
)
from kisa_lerobot.sim.playtable.state import BLOCKS, SymbolicState
from kisa_lerobot.sim.playtable.tasks import TASKS


def test_192_initial_states():
    assert len(INITIAL_STATES) == 192 == len(set(INITIAL_STATES))
    for s in INITIAL_STATES:
        places = Counter(s.block_place(c) for c in BLOCKS)
        assert places["table"] in (1, 2) and places["slider_left"] <= 1 and places["slider_right"] <= 1
        assert places["drawer"] == 0
    # Brute force over every assignment, independent of the module's enumeration.
    n = sum(
        1
        for places in product(("table", "slider_left", "slider_right", "drawer"), repeat=3)
        if places.count("table") in (1, 2)
        and "drawer" not in places
        and len(set(places) - {"table"}) == 3 - places.count("table")
    )
    assert n * 16 == 192
    assert not is_valid_initial_state(
        SymbolicState(red_block="table", blue_block="table", pink_block="table")
    )
    assert not is_valid_initial_state(
        SymbolicState(red_block="drawer", blue_block="table", pink_block="table")
    )
    assert not is_valid_initial_state(
        SymbolicState(red_block="table", blue_block="slider_left", pink_block="slider_left")
    )
    rng = np.random.default_rng(0)
    assert all(sample_initial_state(rng) in INITIAL_STATES for _ in range(20))
    spread = Counter(balanced_initial_states(384, np.random.default_rng(1)))
    assert set(spread.values()) == {2} and len(spread) == 192


def test_rules_examples():
    s = SymbolicState(
        slider="right", drawer="closed", red_block="table", blue_block="slider_left", pink_block="table"
    )
    assert C.is_possible(s, "lift_blue_block_slider")  # door right leaves the left half open
    assert not C.is_possible(s, "lift_blue_block_drawer")
    assert not C.is_possible(s, "push_into_drawer")  # drawer closed
    held = C.apply_task(s, "lift_red_block_table")
    assert held.red_block == C.GRASPED
    # While holding a block, only placing / stacking is possible.
    assert {t for t, _ in C.possible_tasks(held)} <= {"place_in_slider", "place_in_drawer", "stack_block"}
    assert C.is_possible(held, "stack_block")  # pink is the only block left on the table
    # CALVIN's place_in_slider: the half named by the door's side, occupied or not.
    assert C.apply_task(held, "place_in_slider").red_block == "slider_right"
    assert C.apply_task(replace(held, slider="left"), "place_in_slider").red_block == "slider_left"
    assert not C.is_possible(held, "place_in_drawer")
    stacked = C.apply_task(held, "stack_block")
    assert (stacked.red_block, stacked.pink_block) == (C.STACKED_TOP, C.STACKED_BOTTOM)
    assert not C.is_possible(stacked, "rotate_pink_block_left")
    assert C.apply_task(stacked, "unstack_block") == s
    # Two blocks on the table: stacking is ambiguous, so not offered.
    s2 = SymbolicState(red_block="table", blue_block="table", pink_block="slider_left")
    assert len(C.transitions(C.apply_task(s2, "lift_red_block_table"), "stack_block")) == 1
    s3 = SymbolicState(red_block="table", blue_block="table", pink_block="table")
    assert len(C.transitions(C.apply_task(s3, "lift_red_block_table"), "stack_block")) == 2
    assert not C.is_possible(C.apply_task(s3, "lift_red_block_table"), "stack_block")
    with pytest.raises(ValueError, match="impossible"):
        C.apply_task(s, "close_drawer")
    for task in TASKS:  # every task is possible from some reachable state
        assert any(C.is_possible(st, task) for st in _reachable()), task


def _reachable(depth: int = 3) -> set[SymbolicState]:
    frontier = set(INITIAL_STATES)
    seen = set(frontier)
    for _ in range(depth):
        frontier = {nxt for s in frontier for _, nxt in C.possible_tasks(s)} - seen
        seen |= frontier
    return seen


def _check(state: SymbolicState, chain: list[str], distinct: bool) -> None:
    cats = [TASKS[t].category for t in chain]
    if distinct:
        assert len(set(cats)) == len(cats), chain
    else:
        assert all(a != b for a, b in zip(cats, cats[1:], strict=False)), chain
    for task in chain:
        assert len(C.transitions(state, task)) == 1, (state, task)
        state = C.apply_task(state, task)


def test_five_chains_valid_distinct_and_cover_all_tasks():
    chains = C.sample_chains(300, seed=3)
    assert len(chains) == 300
    for state, chain in chains:
        assert state in INITIAL_STATES and len(chain) == 5
        _check(state, chain, distinct=True)
        assert C.is_valid_chain(state, chain)
    seen = Counter(t for _, ch in chains for t in ch)
    assert set(seen) == set(TASKS)
    # Valid-chain counts agree with brute-force enumeration for one state.
    s = INITIAL_STATES[17]
    brute = sum(1 for _ in _enumerate(s, 3, frozenset()))
    assert C.count_chains(s, 3, True, frozenset()) == brute > 0


def _enumerate(state, length, used):
    if length == 0:
        yield ()
        return
    for task in TASKS:
        cat = TASKS[task].category
        if cat not in used and len(C.transitions(state, task)) == 1:
            for rest in _enumerate(C.apply_task(state, task), length - 1, used | {cat}):
                yield (task, *rest)


def test_uniform_over_valid_chains():
    s = INITIAL_STATES[5]
    every = list(_enumerate(s, 2, frozenset()))
    rng = np.random.default_rng(0)
    draws = Counter(tuple(C.sample_chain(rng, 2, s)[1]) for _ in range(40 * len(every)))
    assert set(draws) == set(every)
    assert max(draws.values()) < 3 * min(draws.values())


def test_long_chains_no_immediate_category_repeat():
    for length in (2, 7, 10):
        for state, chain in C.sample_chains(30, seed=length, length=length):
            assert len(chain) == length
            _check(state, chain, distinct=length <= 5)
    # Long chains do repeat categories somewhere (otherwise the rule would be needlessly strict).
    assert any(len({TASKS[t].category for t in ch}) < 10 for _, ch in C.sample_chains(30, seed=0, length=10))


def test_deterministic_and_exclusion():
    a = C.sample_chains(50, seed=11)
    b = C.sample_chains(50, seed=11)
    assert a == b
    assert a != C.sample_chains(50, seed=12)
    s = SymbolicState(
        slider="left", drawer="closed", red_block="table", blue_block="table", pink_block="slider_left"
    )
    every = set(_enumerate(s, 2, frozenset()))
    keep = sorted(every)[0]
    exclude = every - {keep}
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert tuple(C.sample_chain(rng, 2, s, exclude=exclude)[1]) == keep
    train = {tuple(ch) for _, ch in C.sample_chains(200, seed=1)}
    test = C.sample_chains(200, seed=2, exclude=train)
    assert not train & {tuple(ch) for _, ch in test}
    with pytest.raises(ValueError, match="excluded"):
        C.sample_chain(rng, 2, s, exclude=every)


def test_chain_instruction():
    text = C.chain_instruction(["open_drawer", "turn_on_led"])
    held_out = [TASKS[t].eval_instructions[0] for t in ("open_drawer", "turn_on_led")]
    assert text == f"{held_out[0]}, then {held_out[1]}"
    assert C.chain_instruction(["open_drawer"], "train") == TASKS["open_drawer"].instructions[0]
    assert C.current_instruction(["open_drawer", "turn_on_led"], 1, "chain") == text
    assert C.current_instruction(["open_drawer", "turn_on_led"], 1, "subtask") == held_out[1]


def test_articulated_task_set_chains():
    from kisa_lerobot.sim.playtable.tasks import task_set

    tasks = task_set("articulated")
    assert len(tasks) == 8 and len({TASKS[t].category for t in tasks}) == 3
    chains = C.sample_chains(60, seed=4, tasks=tasks)
    assert chains == C.sample_chains(60, seed=4, tasks=tasks)
    used = Counter()
    for state, chain in chains:
        assert len(chain) == 5 and set(chain) <= set(tasks)
        cats = [TASKS[t].category for t in chain]
        assert all(a != b for a, b in zip(cats, cats[1:], strict=False))  # 3 categories: no immediate repeat
        assert C.is_valid_chain(state, chain, tasks=tasks)
        used.update(chain)
    assert set(used) == set(tasks)  # every articulated task is drawn
    # CALVIN's distinct-category rule still applies to the full task set, and a chain with a task
    # outside the subset is not valid for it
    state, chain = next((s, c) for s, c in C.sample_chains(10, seed=0) if not set(c) <= set(tasks))
    assert len({TASKS[t].category for t in chain}) == 5
    assert C.is_valid_chain(state, chain) and not C.is_valid_chain(state, chain, tasks=tasks)
    assert C.sample_chains(5, seed=1) == C.sample_chains(5, seed=1, tasks=tuple(TASKS))


def test_task_set_errors():
    from kisa_lerobot.sim.playtable.tasks import task_set

    with pytest.raises(ValueError, match="articulated"):
        task_set("doors")
    with pytest.raises(ValueError, match="open_the_drawer"):
        C.sample_chain(np.random.default_rng(0), 2, tasks=["open_the_drawer"])


def test_skill_library_of_a_task_set():
    from kisa_lerobot.sim.playtable.tasks import SKILLS, skill_index_of_task, skill_library, task_set

    lib = skill_library(task_set("articulated"))
    assert [s.name for s in lib.skills] == [
        "slider_door_right",
        "slider_door_left",
        "open_drawer",
        "close_drawer",
        "turn_on_lightbulb",
        "turn_off_lightbulb",
        "turn_on_led",
        "turn_off_led",
    ]
    assert skill_index_of_task("close_drawer", task_set("articulated")) == 3
    assert skill_index_of_task("close_drawer") == SKILLS.index("close_drawer")
    assert skill_library() == skill_library(task_set("all"))


def test_a_chain_instruction_names_the_library_skills_of_its_tasks():
    """Every training phrasing of a task names its skill, so --align_to_task can read any demo."""
    from kisa_lerobot.model.chain_alignment import parse_chain
    from kisa_lerobot.sim.playtable.tasks import (
        draw_instructions,
        skill_index_of_task,
        skill_library,
        task_set,
    )

    for name in ("all", "articulated"):
        tasks = task_set(name)
        lib = skill_library(tasks)
        rng = np.random.default_rng(3)
        _, chain = C.sample_chain(rng, 5, tasks=list(tasks))
        demo_task = C.join_instructions(draw_instructions(chain, rng))
        assert parse_chain(demo_task, lib.aliases()) == [skill_index_of_task(t, tasks) for t in chain]
        for s in lib.skills:  # the skill's own phrase stays first: it is what the text encoders embed
            assert s.text == s.instructions[0]
    lift = skill_library().skills[skill_library().index("lift_block_from_drawer")]
    assert lift.text == "lift the block from the drawer"
    assert TASKS["lift_pink_block_drawer"].instruction in lift.instructions

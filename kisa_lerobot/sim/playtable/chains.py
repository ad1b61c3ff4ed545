"""Symbolic task preconditions / effects and the chain sampler (CALVIN's multistep_sequences).

Each task has a list of (condition -> effect) rules over the symbolic state; a task is *possible*
from a state when exactly one of its rules applies (CALVIN's check_sequence: `len(states) == 1`).
E.g. "stack the blocks" while holding the red block with both others on the table has two
outcomes, so the instruction is ambiguous and the task is not offered.

Beyond `SymbolicState`'s start places, a block can be "grasped", "stacked_top" or
"stacked_bottom" along a chain; the robot holds something iff some block is "grasped".

place_in_slider follows CALVIN's rule: the block is recorded in the cabinet half *named by* the
door's side (door right -> slider_right), with no check that the half is empty. Read against CALVIN's
scene (calvin_table_D.urdf: the door's link spans 0..0.35 m of its joint along +x, the joint moves
it to -x and starts at 0 for "right"; scaled 0.8, the door covers the right half at "right"), that
half is the one the door *covers*: the block lands physically in the open half, in CALVIN as here,
and CALVIN's lift_*_block_slider rule (door right -> the left half is reachable) agrees with the
geometry. So a chain that places a block in the cabinet, moves the door and then lifts that block
from the cabinet is valid for both but cannot be done in either; docs/calvin_conformance.md gives
the numbers. We keep CALVIN's rule so that the valid chains, and hence the evaluation chains, are
CALVIN's.

Sampling. A chain of `length` tasks is drawn *uniformly among all valid chains* from its start
state: CALVIN draws 5 distinct tasks uniformly and rejects invalid ones, which is the same
distribution; we count valid completions instead (memoised), so sampling never loops. Constraint:
- length <= 5 (the evaluation chains): all task categories distinct (CALVIN's rule);
- longer chains (demos of up to 10 tasks): there are only 11 categories and the lift -> place
  structure makes distinct categories too restrictive, so categories may repeat, but never two
  tasks of the same category in a row (no "open the drawer, close the drawer").
Pass `distinct_categories=` to override. `tasks=` restricts chains to a subset of the tasks (e.g.
tasks.TASK_SETS["articulated"]); a subset with fewer categories than the chain length uses the
no-immediate-repeat rule (the 8 articulated tasks span only 3 categories). Excluded compositions
(ordered task tuples) are rejected and redrawn, so a test split can hold compositions never seen
in training.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace
from functools import cache

import numpy as np

from kisa_lerobot.data.calvin.vocabulary import TASKS, chain_instruction, join_instructions  # noqa: F401
from kisa_lerobot.sim.playtable.initial_states import balanced_initial_states, sample_initial_state
from kisa_lerobot.sim.playtable.state import BLOCKS, SymbolicState

GRASPED = "grasped"
STACKED_TOP = "stacked_top"
STACKED_BOTTOM = "stacked_bottom"
SLIDER_HALVES = ("slider_left", "slider_right")
MAX_REDRAWS = 10_000
MIN_CHAIN_OVERLAP = 2  # a demo shares an evaluation chain when it starts with 2+ of its tasks, in order


def grasped_block(state: SymbolicState) -> str | None:
    held = [c for c in BLOCKS if state.block_place(c) == GRASPED]
    return held[0] if held else None


def open_slider_half(state: SymbolicState) -> str:
    """The cabinet half the sliding door leaves open: door right -> left half, and vice versa."""
    return "slider_left" if state.slider == "right" else "slider_right"


def _put(state: SymbolicState, **places: str) -> SymbolicState:
    return replace(state, **{f"{c}_block": p for c, p in places.items()})


def transitions(state: SymbolicState, task: str) -> list[SymbolicState]:
    """Every next state one of `task`'s rules yields from `state` (CALVIN's valid_task)."""
    if task not in TASKS:
        raise KeyError(f"Unknown Playtable task {task!r}; the 34 tasks are {list(TASKS)}.")
    held = grasped_block(state)
    free = held is None
    place = state.block_place
    out: list[SymbolicState] = []

    parts = task.split("_")
    if parts[0] in ("rotate", "push") and parts[-2] == "block":
        color = parts[1]
        if free and place(color) == "table":
            out.append(state)
    elif task == "move_slider_left":
        if free and state.slider == "right":
            out.append(replace(state, slider="left"))
    elif task == "move_slider_right":
        if free and state.slider == "left":
            out.append(replace(state, slider="right"))
    elif task == "open_drawer":
        if free and state.drawer == "closed":
            out.append(replace(state, drawer="open"))
    elif task == "close_drawer":
        if free and state.drawer == "open":
            out.append(replace(state, drawer="closed"))
    elif parts[0] == "lift":
        color, source = parts[1], parts[3]
        p = place(color)
        ok = {
            "table": p == "table",
            "slider": p in SLIDER_HALVES and p == open_slider_half(state),
            "drawer": p == "drawer" and state.drawer == "open",
        }[source]
        if free and ok:
            out.append(_put(state, **{color: GRASPED}))
    elif task == "place_in_slider":
        if held is not None:  # CALVIN's rule: the half named by the door's side (see the docstring)
            out.append(_put(state, **{held: f"slider_{state.slider}"}))
    elif task == "place_in_drawer":
        if held is not None and state.drawer == "open":
            out.append(_put(state, **{held: "drawer"}))
    elif task == "stack_block":
        if held is not None:
            for other in BLOCKS:
                if other != held and place(other) == "table":
                    out.append(_put(state, **{held: STACKED_TOP, other: STACKED_BOTTOM}))
    elif task == "unstack_block":
        tops = [c for c in BLOCKS if place(c) == STACKED_TOP]
        bottoms = [c for c in BLOCKS if place(c) == STACKED_BOTTOM]
        if free:
            for top in tops:
                for bottom in bottoms:
                    out.append(_put(state, **{top: "table", bottom: "table"}))
    elif task == "push_into_drawer":
        if free and state.drawer == "open":
            for color in BLOCKS:
                others = [c for c in BLOCKS if c != color]
                if place(color) == "table" and all(place(o) in SLIDER_HALVES for o in others):
                    out.append(_put(state, **{color: "drawer"}))
    elif task in ("turn_on_lightbulb", "turn_off_lightbulb"):
        on = task == "turn_on_lightbulb"
        if free and state.lightbulb != on:
            out.append(replace(state, lightbulb=on))
    elif task in ("turn_on_led", "turn_off_led"):
        on = task == "turn_on_led"
        if free and state.led != on:
            out.append(replace(state, led=on))
    else:  # pragma: no cover - guarded by the test that every task has rules
        raise AssertionError(f"No symbolic rules for task {task!r}")
    return out


def is_possible(state: SymbolicState, task: str) -> bool:
    """Exactly one valid transition: the instruction is unambiguous and achievable."""
    return len(transitions(state, task)) == 1


def apply_task(state: SymbolicState, task: str) -> SymbolicState:
    """The state after `task`; ValueError if the task is impossible or ambiguous from `state`."""
    nxt = transitions(state, task)
    if len(nxt) != 1:
        why = "impossible" if not nxt else f"ambiguous ({len(nxt)} outcomes)"
        raise ValueError(f"Task {task!r} is {why} from {state}; choose a task possible from this state.")
    return nxt[0]


@cache
def possible_tasks(state: SymbolicState) -> tuple[tuple[str, SymbolicState], ...]:
    """(task, next state) for every task possible from `state`, in TASKS order."""
    return tuple((t, apply_task(state, t)) for t in TASKS if is_possible(state, t))


def _options(state: SymbolicState, tasks: frozenset[str] | None) -> tuple[tuple[str, SymbolicState], ...]:
    options = possible_tasks(state)
    return options if tasks is None else tuple(o for o in options if o[0] in tasks)


def default_distinct(length: int, tasks: Iterable[str] | None = None) -> bool:
    """CALVIN's rule (distinct categories) for chains of <= 5 tasks, when the task set has enough
    categories; otherwise only no immediate repeat."""
    n_categories = len({TASKS[t].category for t in (TASKS if tasks is None else tasks)})
    return length <= min(5, n_categories)


def _task_filter(tasks: Iterable[str] | None) -> frozenset[str] | None:
    if tasks is None:
        return None
    chosen = frozenset(tasks)
    unknown = sorted(chosen - set(TASKS))
    if unknown or not chosen:
        raise ValueError(f"tasks= must be a non-empty subset of the 34 Playtable tasks; unknown: {unknown}.")
    return chosen


def _allowed(category: str, constraint, distinct: bool) -> bool:
    return category not in constraint if distinct else category != constraint


def _advance(category: str, constraint, distinct: bool):
    return constraint | {category} if distinct else category


@cache
def count_chains(
    state: SymbolicState, length: int, distinct: bool, constraint=None, tasks: frozenset[str] | None = None
) -> int:
    """Number of valid chains of `length` tasks (from `tasks`, default all) from `state`.
    `constraint` is the frozenset of used categories (distinct) or the previous task's category
    (no immediate repeat)."""
    if length == 0:
        return 1
    if constraint is None and distinct:
        constraint = frozenset()
    total = 0
    for task, nxt in _options(state, tasks):
        cat = TASKS[task].category
        if _allowed(cat, constraint, distinct):
            total += count_chains(nxt, length - 1, distinct, _advance(cat, constraint, distinct), tasks)
    return total


def is_valid_chain(
    state: SymbolicState,
    chain: Sequence[str],
    distinct_categories: bool | None = None,
    tasks: Iterable[str] | None = None,
) -> bool:
    """Every task (of `tasks`, default all) possible from the state it starts in, and the category
    rule respected."""
    tasks = _task_filter(tasks)
    if tasks is not None and not set(chain) <= tasks:
        return False
    distinct = default_distinct(len(chain), tasks) if distinct_categories is None else distinct_categories
    cats = [TASKS[t].category for t in chain]
    if distinct and len(set(cats)) != len(cats):
        return False
    if not distinct and any(a == b for a, b in zip(cats, cats[1:], strict=False)):
        return False
    for task in chain:
        if not is_possible(state, task):
            return False
        state = apply_task(state, task)
    return True


def _draw(
    rng: np.random.Generator, state: SymbolicState, length: int, distinct: bool, tasks: frozenset[str] | None
) -> list[str]:
    constraint = frozenset() if distinct else None
    chain: list[str] = []
    for remaining in range(length, 0, -1):
        options = []
        for task, nxt in _options(state, tasks):
            cat = TASKS[task].category
            if _allowed(cat, constraint, distinct):
                new_c = _advance(cat, constraint, distinct)
                options.append((task, nxt, new_c, count_chains(nxt, remaining - 1, distinct, new_c, tasks)))
        weights = np.array([w for *_, w in options], dtype=np.int64)
        r = int(rng.integers(weights.sum()))
        k = int(np.searchsorted(np.cumsum(weights), r, side="right"))
        task, state, constraint, _ = options[k]
        chain.append(task)
    return chain


def sample_chain(
    rng: np.random.Generator,
    length: int = 5,
    initial_state: SymbolicState | None = None,
    exclude: Iterable[tuple[str, ...]] = frozenset(),
    distinct_categories: bool | None = None,
    tasks: Iterable[str] | None = None,
) -> tuple[SymbolicState, list[str]]:
    """A start state (uniform over the 192 unless given) and a chain drawn uniformly among the
    valid chains of `length` (of `tasks`, default all 34) from it, avoiding the ordered
    compositions in `exclude`."""
    if length < 1:
        raise ValueError(f"Chain length must be at least 1, got {length}.")
    tasks = _task_filter(tasks)
    distinct = default_distinct(length, tasks) if distinct_categories is None else bool(distinct_categories)
    exclude = frozenset(tuple(c) for c in exclude)
    state = sample_initial_state(rng) if initial_state is None else initial_state
    total = count_chains(state, length, distinct, frozenset() if distinct else None, tasks)
    if total == 0:
        raise ValueError(
            f"No valid chain of {length} tasks (distinct_categories={distinct}) starts from {state}; "
            "use a shorter chain, another start state, or distinct_categories=False."
        )
    for _ in range(MAX_REDRAWS):
        chain = _draw(rng, state, length, distinct, tasks)
        if tuple(chain) not in exclude:
            return state, chain
    raise ValueError(
        f"Every one of {MAX_REDRAWS} draws of a {length}-task chain from {state} was excluded "
        f"(the state has {total} valid chains); the exclusion set covers (nearly) all of them."
    )


def sample_chains(
    n: int,
    seed: int,
    length: int = 5,
    exclude: Iterable[tuple[str, ...]] = frozenset(),
    distinct_categories: bool | None = None,
    tasks: Iterable[str] | None = None,
) -> list[tuple[SymbolicState, list[str]]]:
    """`n` (start state, chain) pairs, deterministic for `seed`; start states spread evenly over
    the 192 as in CALVIN's evaluation."""
    rng = np.random.default_rng(seed)
    exclude = frozenset(tuple(c) for c in exclude)
    tasks = None if tasks is None else tuple(tasks)
    return [
        sample_chain(rng, length, s, exclude, distinct_categories, tasks)
        for s in balanced_initial_states(n, rng)
    ]


def current_instruction(chain: Sequence[str], subtask: int, mode: str, phrasing: str = "eval") -> str:
    """What evaluation tells the policy at subtask `subtask` of `chain`: the whole chain ("chain"
    mode, the paper's general instruction) or that subtask's instruction ("subtask", CALVIN's)."""
    if mode == "chain":
        return chain_instruction(chain, phrasing)
    if mode != "subtask":
        raise ValueError(f"instruction_mode must be 'chain' or 'subtask', got {mode!r}.")
    return TASKS[chain[min(subtask, len(chain) - 1)]].phrase(phrasing)


def eval_chain_keys(chains: Iterable[tuple[SymbolicState, Sequence[str]]]) -> frozenset:
    """(start state, task prefix) for every prefix of 2 or more tasks of each evaluation chain: what
    no demo from that start state may begin with (`eval_chain_overlap`)."""
    return frozenset(
        (state, tuple(tasks[:k])) for state, tasks in chains for k in range(MIN_CHAIN_OVERLAP, len(tasks) + 1)
    )


def eval_chain_overlap(state: SymbolicState, tasks: Sequence[str], keys: frozenset) -> int:
    """How many tasks a demo (start state, tasks) shares, from its start, with an evaluation chain
    from the same start state: the longest prefix in `keys` (0 when it shares fewer than two; a
    single task from a start state is no chain). A demo that contains a whole evaluation chain
    scores its length, one that only begins like it scores less."""
    return max(
        (k for k in range(MIN_CHAIN_OVERLAP, len(tasks) + 1) if (state, tuple(tasks[:k])) in keys), default=0
    )

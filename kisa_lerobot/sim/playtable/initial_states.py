"""CALVIN's symbolic start states for long-horizon evaluation.

CALVIN (calvin_models/.../evaluation/multistep_sequences.get_sequences) starts every evaluation
chain from one of the discrete states below; the env then samples continuous block poses inside
that state. The valid states are all combinations of

    LED on/off x lightbulb on/off x sliding door left/right x drawer closed/open
    x each block on the table or in one half of the sliding cabinet,

kept when one or two blocks are on the table and no cabinet half holds two blocks. That gives
2 * 2 * 2 * 2 * 12 = 192 states: with one block on the table the other two fill both halves
(3 choices of table block x 2 orders = 6), with two on the table the third is in one half
(3 x 2 = 6). No block starts in the drawer, as in CALVIN.
"""

from __future__ import annotations

from collections import Counter
from itertools import product

import numpy as np

from kisa_lerobot.sim.playtable.state import BLOCKS, SymbolicState

START_BLOCK_PLACES = ("table", "slider_left", "slider_right")


def is_valid_initial_state(state: SymbolicState) -> bool:
    """CALVIN's rule: 1 or 2 blocks on the table, at most one block per cabinet half, none elsewhere."""
    places = [state.block_place(c) for c in BLOCKS]
    if any(p not in START_BLOCK_PLACES for p in places):
        return False
    counts = Counter(places)
    return (
        counts["table"] in (1, 2)
        and counts["slider_left"] < 2
        and counts["slider_right"] < 2
        and state.slider in ("left", "right")
        and state.drawer in ("closed", "open")
    )


def _enumerate() -> tuple[SymbolicState, ...]:
    states = []
    for led, bulb, slider, drawer, *places in product(
        (False, True),
        (False, True),
        ("left", "right"),
        ("closed", "open"),
        *[START_BLOCK_PLACES] * len(BLOCKS),
    ):
        s = SymbolicState(
            led=led,
            lightbulb=bulb,
            slider=slider,
            drawer=drawer,
            **{f"{c}_block": p for c, p in zip(BLOCKS, places, strict=True)},
        )
        if is_valid_initial_state(s):
            states.append(s)
    return tuple(states)


INITIAL_STATES: tuple[SymbolicState, ...] = _enumerate()


def sample_initial_state(rng: np.random.Generator) -> SymbolicState:
    """One of the 192 valid start states, uniformly."""
    return INITIAL_STATES[int(rng.integers(len(INITIAL_STATES)))]


def balanced_initial_states(n: int, rng: np.random.Generator) -> list[SymbolicState]:
    """`n` start states spread as evenly as possible over the 192, in a seeded random order.

    CALVIN splits its 1000 chains with np.array_split over the states in enumeration order; we
    shuffle the states first so that n < 192 (or any n not a multiple of 192) does not favour the
    first states of the enumeration (LED off, lightbulb off, ...)."""
    pool = [INITIAL_STATES[i] for i in rng.permutation(len(INITIAL_STATES))]
    per_state = [len(a) for a in np.array_split(np.arange(n), len(pool))]
    states = [s for s, k in zip(pool, per_state, strict=True) for _ in range(k)]
    return [states[i] for i in rng.permutation(len(states))]

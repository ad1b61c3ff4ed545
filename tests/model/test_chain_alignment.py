"""Aligning similarities to an instruction's chain of skills, on hand-made cases with known answers."""

import numpy as np
import pytest

from kisa_lerobot.model.chain_alignment import (
    ChainAlignConfig,
    DurationPrior,
    TaskNotInLibraryError,
    align_chain,
    parse_chain,
)

ALIASES = [["open_drawer", "open the drawer"], ["turn_on_led", "turn on the green led", "press the button"]]


def test_parse_chain_matches_names_texts_and_instructions_in_order():
    task = "Press the button, then open the drawer , then turn_on_led"
    assert parse_chain(task, ALIASES) == [1, 0, 1]
    assert parse_chain("open the drawer; press the button", ALIASES, separator="; ") == [0, 1]


def test_parse_chain_names_the_clause_that_is_not_a_skill():
    with pytest.raises(TaskNotInLibraryError, match="lift the block"):
        parse_chain("open the drawer, then lift the block", ALIASES)
    # the wrong separator leaves the whole chain as one clause, which no skill matches
    with pytest.raises(TaskNotInLibraryError, match="split on '; '"):
        parse_chain("open the drawer, then press the button", ALIASES, separator="; ")


def _flat_prior(num_skills):
    return DurationPrior([np.log(10.0)] * num_skills, [1.0] * num_skills, [5] * num_skills)


def test_similarities_place_the_boundaries_of_a_chain_with_a_repeated_skill():
    rng = np.random.default_rng(0)
    truth = [0] * 12 + [2] * 20 + [0] * 8  # skill 0, then 2, then 0 again
    sim = rng.normal(0.0, 0.05, (40, 3))
    sim[np.arange(40), truth] += 0.5
    sim[:, 1] += 0.45  # a distractor the instruction does not name: never chosen
    seg = align_chain(sim, [0, 2, 0], np.arange(40), _flat_prior(3), ChainAlignConfig(0.1, 0.0))
    assert seg.keyframes.tolist() == [11, 31, 39]
    assert seg.segment_skills.tolist() == [0, 2, 0]
    assert np.array_equal(seg.frame_skills(), truth)
    assert np.allclose(seg.frame_confidence, sim.max(axis=1))


def test_durations_alone_split_by_the_prior_in_native_frames():
    prior = DurationPrior([np.log(10.0), np.log(30.0)], [0.1, 0.1], [4, 4])
    indices = np.arange(0, 40, 2)  # 20 sampled frames of a 40-frame episode, the last is frame 39
    indices[-1] = 39
    seg = align_chain(None, [0, 1], indices, prior, ChainAlignConfig(), num_skills=2)
    # segment 0 can end at native frame 8 (9 frames, then 31) or 10 (11 frames, then 29): in log
    # space 11 / 10 and 29 / 30 are closer than 9 / 10 and 31 / 30 (summed squares 0.0102 vs 0.0122)
    assert seg.keyframes.tolist() == [5, 19]
    assert indices[seg.keyframes].tolist() == [10, 39]


def test_the_prior_outweighs_flat_similarities_only_as_much_as_its_weight():
    sim = np.zeros((30, 2))
    sim[:20, 0] = 1.0  # the similarities say 20 + 10
    sim[20:, 1] = 1.0
    prior = DurationPrior([np.log(10.0), np.log(20.0)], [0.2, 0.2], [4, 4])  # the prior says 10 + 20
    follow_sim = align_chain(sim, [0, 1], np.arange(30), prior, ChainAlignConfig(0.1, 0.0))
    follow_prior = align_chain(sim, [0, 1], np.arange(30), prior, ChainAlignConfig(10.0, 100.0))
    assert follow_sim.keyframes.tolist() == [19, 29]
    assert follow_prior.keyframes.tolist() == [9, 29]


def test_bad_chains_are_refused():
    with pytest.raises(ValueError, match="names 3 subtasks but only 2 frames"):
        align_chain(np.zeros((2, 2)), [0, 1, 0], np.array([0, 5]), _flat_prior(2), ChainAlignConfig())
    with pytest.raises(ValueError, match="no subtasks"):
        align_chain(np.zeros((2, 2)), [], np.array([0, 5]), _flat_prior(2), ChainAlignConfig())
    with pytest.raises(ValueError, match="temperature > 0"):
        ChainAlignConfig(temperature=0.0)


def test_duration_prior_pools_skills_seen_fewer_than_twice():
    prior = DurationPrior.fit({0: [10, 10, 40, 40], 1: [25]}, num_skills=3)
    assert prior.log_mean[0] == pytest.approx(np.log(20.0))
    assert prior.log_std[0] == pytest.approx(np.log(2.0))
    pooled = np.log([10, 10, 40, 40, 25])
    for s in (1, 2):  # one segment, and none: the pooled fit
        assert prior.log_mean[s] == pytest.approx(pooled.mean())
        assert prior.log_std[s] == pytest.approx(pooled.std())
    assert prior.count == [4, 1, 0]
    with pytest.raises(ValueError, match="at least one labelled segment"):
        DurationPrior.fit({}, num_skills=2)

"""LISA's skill predictor trained on CALVIN's subtask-mode view too (``--policy.subtask_instruction_prob``):
the annotated skill segments, the clause of each, and the context cut at the segment's start."""

from __future__ import annotations

from itertools import groupby

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.collate import lerobot_collate_fn
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.data.columns import SKILL_INDEX
from kisa_lerobot.policy_common.annotations import SKILL_SEGMENT, SKILL_SEGMENTS, segment_table
from kisa_lerobot.policy_common.history import training_window
from kisa_lerobot.policy_common.text import split_clauses
from kisa_lerobot.study.rollout import untrained_policy

REPO = "local/policy_annotated"


def test_segments_count_runs_of_one_skill_from_each_episode_start():
    skills = torch.tensor([3, 3, 1, 1, 4, 4, 4, 2, 2, 5])
    episode_from = torch.tensor([0, 0, 0, 0, 4, 4, 4, 4, 4, 9])  # episodes of 4, 5 and 1 frames
    segment, count = segment_table(skills, episode_from)
    assert segment.tolist() == [0, 0, 1, 1, 0, 0, 0, 1, 1, 0]
    assert count.tolist() == [2, 2, 2, 2, 2, 2, 2, 2, 2, 1]
    # an episode that starts on the skill the one before ended with is a new segment 0
    segment, count = segment_table(torch.tensor([3, 1, 1, 2]), torch.tensor([0, 0, 2, 2]))
    assert segment.tolist() == [0, 1, 0, 1] and count.tolist() == [2, 2, 2, 2]


def _lisa(root, **kw):
    register_third_party_plugins()
    meta = LeRobotDatasetMetadata(REPO, root=root)
    cfg = PreTrainedConfig.get_choice_class("lisa")(
        device="cpu", push_to_hub=False, context_length=4, horizon=3, skill_source="annotations", **kw
    )
    policy = make_policy(cfg, ds_meta=meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(REPO, root=root, video_backend="pyav")
    return policy, pre, ds, meta


def _runs(ds, meta) -> tuple[list[int], list[int]]:
    """Per frame: its run of one skill in its episode, and its episode's number of runs (groupby)."""
    skills = [int(v) for v in ds.hf_dataset[SKILL_INDEX]]
    segment, count = [], []
    for lo, hi in zip(meta.episodes["dataset_from_index"], meta.episodes["dataset_to_index"], strict=True):
        runs = [len(list(g)) for _, g in groupby(skills[int(lo) : int(hi)])]
        for r, length in enumerate(runs):
            segment += [r] * length
        count += [len(runs)] * (int(hi) - int(lo))
    return segment, count


def test_the_lookup_step_gives_each_window_frame_its_segment(annotated_dataset_root):
    policy, pre, ds, meta = _lisa(annotated_dataset_root)
    segment, count = _runs(ds, meta)
    assert max(count) > 1
    starts = [int(s) for s in meta.episodes["dataset_from_index"]]
    idx = list(range(len(ds)))
    batch = pre(lerobot_collate_fn([ds[i] for i in idx]))
    for row, i in enumerate(idx):
        start = max(s for s in starts if s <= i)
        for j, off in enumerate(policy.config.window_offsets):
            assert int(batch[SKILL_SEGMENT][row, j]) == segment[max(i + off, start)]
        assert int(batch[SKILL_SEGMENTS][row]) == count[i]


def test_picked_samples_read_their_segments_clause_and_context_only(annotated_dataset_root):
    policy, pre, ds, meta = _lisa(annotated_dataset_root, subtask_instruction_prob=1.0)
    idx = list(range(0, len(ds), 3))
    batch = pre(lerobot_collate_fn([ds[i] for i in idx]))
    window = training_window(batch, policy.config)
    w = window.states.shape[1]
    decision = (w - 1) - policy._phases(batch, len(idx), window.states.device)
    tasks, valid = policy._subtask_view(batch, window.tasks, window.valid, decision)
    texts = policy.config.skill_texts  # the library's text of each skill: the demos' clause for it
    for row in range(len(idx)):
        skill = int(batch[SKILL_INDEX][row, decision[row]])
        assert len(split_clauses(window.tasks[row])) == int(batch[SKILL_SEGMENTS][row]) > 1
        assert tasks[row] == texts[skill]  # the clause of the decision's subtask
        same = batch[SKILL_SEGMENT][row] == batch[SKILL_SEGMENT][row, decision[row]]
        assert torch.equal(valid[row], window.valid[row] & same)  # its context: that subtask's frames
    assert any(not torch.equal(valid[r], window.valid[r]) for r in range(len(idx)))  # some windows cross one
    policy.train()
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and "skill_accuracy" in info


def test_without_it_training_reads_the_whole_instruction(annotated_dataset_root):
    policy, pre, ds, _ = _lisa(annotated_dataset_root, subtask_instruction_prob=0.5)
    batch = pre(lerobot_collate_fn([ds[i] for i in range(0, len(ds), 5)]))
    seen = []
    original = policy._instruction
    policy._instruction = lambda tasks, device: seen.append(list(tasks)) or original(tasks, device)
    policy.eval()  # evaluation losses read the whole instruction
    policy.forward(batch)
    assert seen[-1] == list(batch["task"])
    policy.train()
    torch.manual_seed(0)
    policy.forward(batch)
    cut = sum(a != b for a, b in zip(seen[-1], batch["task"], strict=True))
    assert 0 < cut < len(batch["task"])  # about half the samples read one clause


def test_the_subtask_view_is_checked_and_skill_discovery_trains_without_it():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        untrained_policy("lisa", skill_source="annotations", num_skills=3, subtask_instruction_prob=1.5)
    policy = untrained_policy("lisa", skill_source="vq")  # the default share: vq has no segments to cut at
    assert policy.config.subtask_instruction_prob > 0

"""LISA's skill predictor trained on CALVIN's subtask-mode view too (``--policy.subtask_instruction_prob``):
the annotated skill segments, the clause of each, and the context cut at the segment's start."""

from __future__ import annotations

import pytest
import torch
from conftest import EPISODES, SKILLS, chain_text
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.collate import lerobot_collate_fn
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.policy_common.annotations import SKILL_SEGMENT, SKILL_SEGMENTS, segment_table
from kisa_lerobot.policy_common.history import training_window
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


def test_the_lookup_step_gives_each_window_frame_its_segment(annotated_dataset_root):
    policy, pre, ds, meta = _lisa(annotated_dataset_root)
    starts = [int(s) for s in meta.episodes["dataset_from_index"]]
    idx = list(range(len(ds)))
    batch = pre(lerobot_collate_fn([ds[i] for i in idx]))
    offsets = policy.config.window_offsets
    for row, i in enumerate(idx):
        e = max(k for k, s in enumerate(starts) if s <= i)
        bounds = torch.tensor([length for _, length in EPISODES[e]]).cumsum(0).tolist()
        for j, off in enumerate(offsets):
            frame = max(i + off, starts[e]) - starts[e]
            assert int(batch[SKILL_SEGMENT][row, j]) == sum(frame >= b for b in bounds)
        assert int(batch[SKILL_SEGMENTS][row]) == len(EPISODES[e])


def test_picked_samples_read_their_segments_clause_and_context_only(annotated_dataset_root):
    policy, pre, ds, meta = _lisa(annotated_dataset_root, subtask_instruction_prob=1.0)
    idx = list(range(0, len(ds), 3))
    batch = pre(lerobot_collate_fn([ds[i] for i in idx]))
    window = training_window(batch, policy.config)
    w = window.states.shape[1]
    decision = (w - 1) - policy._phases(batch, len(idx), window.states.device)
    tasks, valid = policy._subtask_view(batch, window.tasks, window.valid, decision)
    starts = [int(s) for s in meta.episodes["dataset_from_index"]]
    for row, i in enumerate(idx):
        e = max(k for k, s in enumerate(starts) if s <= i)
        segment = int(batch[SKILL_SEGMENT][row, decision[row]])
        assert window.tasks[row] == chain_text(EPISODES[e])
        assert tasks[row] == SKILLS[EPISODES[e][segment][0]][1]  # the clause of the decision's subtask
        same = batch[SKILL_SEGMENT][row] == segment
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
